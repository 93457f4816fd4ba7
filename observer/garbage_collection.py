"""Python's cyclic garbage collector kept out of an online loop's updates.

CPython collects a generation of its tracked objects when a count passes its threshold:
the youngest when allocations less deallocations since its last collection pass
``gc.get_threshold()[0]`` (700), an older one when the collections of the one below it
since its own last collection pass its threshold (10 and 10). A collection stops the
program while it traverses the generations it collects, and where that falls inside an
update, it is that update's latency. Measured on this project's machine with the car, its
observers and Exudyn loaded (about 206 000 tracked objects): a collection of the youngest
generation 0.05-0.3 ms, of the middle one up to 1.1 ms, a full collection 65-140 ms.

Inside :func:`collection_between_updates`:

* every object alive at its entry is frozen (``gc.freeze``): a collection never
  traverses them again, so that even a full one only traverses what the loop made;
* automatic collection is off, and :meth:`GarbageBetweenUpdates.collect_due` makes the
  collection the collector would have made by now, at the time the loop chooses: after
  an update's estimate is out, beside ``run_deferred()``.

At the outermost exit, automatic collection is as it was at the outermost entry, and the
objects that entry froze are unfrozen (unless others were frozen before it: those, and
what it froze with them, stay frozen). Nothing of the estimates depends on it.
"""

from __future__ import annotations

import gc


class GarbageBetweenUpdates:
    """The context of :func:`collection_between_updates`: one per process, counting how
    deep it is entered (only the outermost entry and exit change the collector)."""

    def __init__(self) -> None:
        self._depth = 0
        self._was_enabled = True
        self._froze = False

    def __enter__(self) -> GarbageBetweenUpdates:
        if self._depth == 0:
            self._was_enabled = gc.isenabled()
            self._froze = gc.get_freeze_count() == 0     # others' frozen objects stay theirs
            gc.disable()
            gc.freeze()
        self._depth += 1
        return self

    def __exit__(self, *exc_info) -> bool:
        self._depth -= 1
        if self._depth == 0:
            if self._froze:
                gc.unfreeze()
            if self._was_enabled:
                gc.enable()
        return False

    @staticmethod
    def due_generation() -> int:
        """The oldest generation whose count has passed its threshold, or -1 if none has.

        CPython's own rule, but for the oldest generation: the collector also waits there
        until the objects that survived since its last full collection are a quarter of
        those it had then; here a full collection, which traverses only what the loop
        made (the rest is frozen), is made when its count passes its threshold.
        """
        counts, thresholds = gc.get_count(), gc.get_threshold()
        for generation in (2, 1, 0):
            if thresholds[generation] > 0 and counts[generation] > thresholds[generation]:
                return generation
        return -1

    def collect_due(self) -> int:
        """Collect the generation that is due (:meth:`due_generation`) and those younger;
        return it, or -1 (nothing collected)."""
        generation = self.due_generation()
        if generation >= 0:
            gc.collect(generation)
        return generation


_GARBAGE_BETWEEN_UPDATES = GarbageBetweenUpdates()


def collection_between_updates() -> GarbageBetweenUpdates:
    """The garbage collector out of the updates of a loop (module docstring)::

        with collection_between_updates() as garbage:
            for t, y in samples:
                estimate = observer.update(t, y)
                ...                        # the estimate goes out
                observer.run_deferred()
                garbage.collect_due()

    Entered inside itself, it changes nothing more.
    """
    return _GARBAGE_BETWEEN_UPDATES
