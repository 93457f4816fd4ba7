"""The garbage collector out of an online loop's updates (observer.garbage_collection)."""

import gc
import weakref

import pytest

from observer.garbage_collection import GarbageBetweenUpdates, collection_between_updates


class _Node:
    def __init__(self) -> None:
        self.other = self


@pytest.fixture
def collector_as_usual():
    """Leave the collector enabled and unfrozen, whatever a test did."""
    yield
    gc.unfreeze()
    gc.enable()


def test_inside_the_collector_is_off_and_what_lived_at_entry_is_frozen(collector_as_usual):
    gc.enable()
    before = gc.get_count()[0]
    with collection_between_updates() as garbage:
        assert isinstance(garbage, GarbageBetweenUpdates)
        assert not gc.isenabled()
        assert gc.get_freeze_count() > 0
        assert gc.get_count()[0] <= before + 50     # frozen: the youngest generation starts empty
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_a_cycle_waits_for_collect_due_and_collect_due_collects_it_when_due(collector_as_usual):
    with collection_between_updates() as garbage:
        gc.collect(0)
        assert garbage.collect_due() == -1          # nothing due just after a collection
        node = _Node()
        gone = weakref.ref(node)
        del node
        threshold = gc.get_threshold()[0]
        kept = [[] for _ in range(2 * threshold)]    # tracked allocations past the threshold
        assert gone() is not None                   # the collector is off: the cycle is still there
        assert garbage.due_generation() >= 0
        assert garbage.collect_due() >= 0
        assert gone() is None
        assert garbage.collect_due() == -1
        del kept


def test_the_generation_due_is_the_oldest_past_its_threshold(collector_as_usual):
    thresholds = gc.get_threshold()
    try:
        with collection_between_updates() as garbage:
            gc.collect(0)
            gc.set_threshold(5, 1, 1000)
            gc.collect(0)          # the middle generation's count is 1 then 2: past its threshold 1
            gc.collect(0)
            assert gc.get_count()[1] > 1
            assert garbage.due_generation() == 1
            assert garbage.collect_due() == 1
            assert gc.get_count()[1] == 0
    finally:
        gc.set_threshold(*thresholds)


def test_only_the_outermost_exit_restores_the_collector_also_after_an_error(collector_as_usual):
    gc.enable()
    with pytest.raises(RuntimeError):
        with collection_between_updates():
            with collection_between_updates():
                pass
            assert not gc.isenabled() and gc.get_freeze_count() > 0     # the inner exit changed nothing
            raise RuntimeError("a failed loop")
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_a_disabled_collector_stays_disabled_and_others_frozen_objects_stay_frozen(collector_as_usual):
    gc.disable()
    gc.freeze()
    frozen = gc.get_freeze_count()
    with collection_between_updates():
        pass
    assert not gc.isenabled()
    assert gc.get_freeze_count() >= frozen
