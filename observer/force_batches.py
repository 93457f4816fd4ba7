"""Vectorized evaluation of like force elements: one numpy pass instead of one per element.

:meth:`observer.multibody.MultibodySystem.applied_forces` is evaluated several times per
Newton iteration of the observer. The elements of :mod:`observer.forces` are written
one at a time, for clarity; here the springs of a system and its tires are stacked so that
each kind costs a few array operations. The laws are the same source (the tires call
:func:`vehicle.tire.tire_expressions` on arrays), and a test holds the two evaluations equal.

* :class:`SpringDamperBatch`: with the stacked difference expression ``d = G q + g0`` of
  every spring's end points, ``L = |d|``, ``u = d / L``, ``dL/dt = u . (G qd)``,
  ``F = preload + k (L0 - L) - c dL/dt`` and ``Q += G^T (F u)``.
* :class:`TireBatch`: wheel centres, spin axes and bases gathered as arrays,
  ``omega = 1/2 sum_i v_i x dv_i/dt``, the tire law on all wheels at once, and the wrench
  scattered as ``Q[r0] += F``, ``Q[v_i] += 1/2 M x v_i``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from observer.forces import PointSpringDamper, WheelTire
from vehicle.tire import tire_expressions


class NumpyMath:
    """:class:`vehicle.tire.TireMath` on numpy arrays (elementwise)."""

    sqrt = staticmethod(np.sqrt)
    atan = staticmethod(np.arctan)
    tanh = staticmethod(np.tanh)
    maximum = staticmethod(np.maximum)

    @staticmethod
    def positive(x: np.ndarray) -> np.ndarray:
        return np.where(x > 0.0, 1.0, 0.0)


NUMPY_MATH = NumpyMath()


def cross_last(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` along the last axis, broadcasting (numpy.cross costs 7 times more here)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=-1)


class SpringDamperBatch:
    """All :class:`~observer.forces.PointSpringDamper` elements of a system at once."""

    def __init__(self, springs: Sequence[PointSpringDamper], n: int) -> None:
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


class TireBatch:
    """All :class:`~observer.forces.WheelTire` elements that share one set of tire data."""

    def __init__(self, tires: Sequence[WheelTire]) -> None:
        data = tires[0].tire
        if any(t.tire != data for t in tires):
            raise ValueError("a TireBatch needs the same tire data on every wheel")
        self.tire = data
        self.origin = np.array([np.arange(t.wheel.origin, t.wheel.origin + 3) for t in tires])        # (k, 3)
        self.spin_axis = np.array([np.arange(t.spin_axis_block, t.spin_axis_block + 3) for t in tires])
        self.axes = np.array([[np.arange(s, s + 3) for s in t.wheel.axes] for t in tires])           # (k, 3, 3)
        touched = np.concatenate([self.origin.ravel(), self.axes.ravel()])
        if len(np.unique(touched)) != touched.size:
            raise ValueError("wheels of a TireBatch must not share coordinate blocks")

    def add_to(self, qforce: np.ndarray, q: np.ndarray, qd: np.ndarray, t: float) -> None:
        e = q[self.spin_axis]
        if np.min(e[:, 0] ** 2 + e[:, 1] ** 2) < 1e-18:
            raise ValueError(f"a wheel spin axis is normal to the road: {e.tolist()}; tire law undefined")
        basis = q[self.axes]
        omega = 0.5 * cross_last(basis, qd[self.axes]).sum(axis=1)
        force, moment, *_ = tire_expressions(q[self.origin].T, qd[self.origin].T, e.T, omega.T, self.tire,
                                             NUMPY_MATH)
        qforce[self.origin] += np.array(force).T
        qforce[self.axes] += 0.5 * cross_last(np.array(moment).T[:, None, :], basis)


def batch_force_elements(elements: Sequence, n: int) -> list:
    """The elements with springs and tires (grouped by tire data) replaced by batches.

    Order of the sum changes, not its terms; other elements are kept as they are.
    """
    springs = [e for e in elements if type(e) is PointSpringDamper]
    tires = [e for e in elements if type(e) is WheelTire]
    out = [e for e in elements if type(e) not in (PointSpringDamper, WheelTire)]
    if springs:
        out.append(SpringDamperBatch(springs, n))
    for data in {id(t.tire): t.tire for t in tires}.values():
        out.append(TireBatch([t for t in tires if t.tire is data]))
    return out
