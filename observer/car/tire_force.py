"""The tire law of :mod:`vehicle.tire` as a force element of the car's natural-coordinate model.

:class:`WheelTire` evaluates one wheel, for clarity and as the reference;
:class:`TireBatch` evaluates all wheels that share one set of tire data at once (the same
law, :func:`vehicle.tire.tire_expressions`, run on arrays): wheel centres, spin axes and
bases gathered as arrays, ``omega = 1/2 sum_i v_i x dv_i/dt``, the law on all wheels, and
the wrench scattered as ``Q[r0] += F``, ``Q[v_i] += 1/2 M x v_i``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from observer.natural.bodies import NaturalBody
from observer.natural.force_batches import cross_last
from vehicle.parameters import TireData
from vehicle.tire import tire_expressions, tire_wrench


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


@dataclass(frozen=True)
class WheelTire:
    """The tire law of :mod:`vehicle.tire` on a wheel whose basis origin is its centre."""

    wheel: NaturalBody
    spin_axis_block: int
    tire: TireData

    @classmethod
    def batched(cls, tires: Sequence[WheelTire], n: int) -> list:
        """One :class:`TireBatch` per distinct set of tire data."""
        return [TireBatch([t for t in tires if t.tire is data])
                for data in {id(t.tire): t.tire for t in tires}.values()]

    @classmethod
    def compiled(cls, tires: Sequence[WheelTire]) -> list:
        """One compiled group (:func:`observer.car.tire_kernel.tire_kernel`) per distinct set of tire data."""
        from observer.car.tire_kernel import TIRE_FIELDS, tire_kernel
        from observer.natural.compiled.force_kernels import CompiledForce
        groups = []
        for data in {id(t.tire): t.tire for t in tires}.values():
            wheels = [t for t in tires if t.tire is data]
            idata = [0, len(wheels), *(i for t in wheels for i in (t.wheel.origin, t.spin_axis_block, *t.wheel.axes))]
            groups.append(CompiledForce(tire_kernel, np.array([float(getattr(data, f)) for f in TIRE_FIELDS]),
                                        np.array(idata, dtype=np.int64)))
        return groups

    def evaluate(self, q: np.ndarray, qd: np.ndarray):
        o, e = self.wheel.origin, self.spin_axis_block
        omega = self.wheel.angular_velocity(q, qd)
        return tire_wrench(tuple(q[o:o + 3]), tuple(qd[o:o + 3]), tuple(q[e:e + 3]), tuple(omega), self.tire)

    def add_to(self, qforce: np.ndarray, q: np.ndarray, qd: np.ndarray, t: float) -> None:
        out = self.evaluate(q, qd)
        o = self.wheel.origin
        qforce[o:o + 3] += out.force
        self.wheel.add_torque(qforce, q, np.asarray(out.moment))


class TireBatch:
    """All :class:`WheelTire` elements that share one set of tire data."""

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
