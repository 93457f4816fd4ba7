"""Vectorized evaluation of like force elements: one numpy pass instead of one per element.

:meth:`observer.natural.multibody.MultibodySystem.applied_forces` is evaluated several
times per Newton iteration of the observer. Force elements are written one at a time, for
clarity; an element class that offers ``batched(elements, n) -> list`` has all its
instances of a system replaced by what that returns (one or a few vectorized elements),
so that each kind costs a few array operations. The laws are the same source, and tests
hold the two evaluations equal
(:meth:`~observer.natural.multibody.MultibodySystem.applied_forces_one_by_one`).

* :class:`SpringDamperBatch`: with the stacked difference expression ``d = G q + g0`` of
  every spring's end points, ``L = |d|``, ``u = d / L``, ``dL/dt = u . (G qd)``,
  ``F = preload + k (L0 - L) - c dL/dt`` and ``Q += G^T (F u)``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def cross_last(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` along the last axis, broadcasting (numpy.cross costs 7 times more here)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=-1)


class SpringDamperBatch:
    """All :class:`~observer.natural.forces.PointSpringDamper` elements of a system at once."""

    def __init__(self, springs: Sequence, n: int) -> None:
        self.count = len(springs)
        self.g = np.vstack([(s.a - s.b).matrix(n) for s in springs])
        self.g0 = np.concatenate([np.subtract(s.a.const, s.b.const) for s in springs])
        self.stiffness = np.array([s.stiffness for s in springs])
        self.damping = np.array([s.damping for s in springs])
        self.preload = np.array([s.preload for s in springs])
        self.length0 = np.array([s.length0 for s in springs])

    def add_to(self, qforce: np.ndarray, q: np.ndarray, qd: np.ndarray, t: float) -> None:
        d = (self.g @ q + self.g0).reshape(self.count, 3)
        length = np.sqrt(np.einsum("ki,ki->k", d, d))
        unit = d / length[:, None]
        rate = np.einsum("ki,ki->k", unit, (self.g @ qd).reshape(self.count, 3))
        force = self.preload + self.stiffness * (self.length0 - length) - self.damping * rate
        qforce += self.g.T @ (force[:, None] * unit).ravel()


def batch_force_elements(elements: Sequence, n: int) -> list:
    """The elements with every batchable kind replaced by its batches.

    Elements without ``batched`` come first, in their order; then the batches, kind by
    kind in the order each kind first appears. The order of the sum changes, not its terms.
    """
    kinds: dict[type, list] = {}
    out = []
    for element in elements:
        if hasattr(type(element), "batched"):
            kinds.setdefault(type(element), []).append(element)
        else:
            out.append(element)
    for kind, items in kinds.items():
        out.extend(kind.batched(items, n))
    return out
