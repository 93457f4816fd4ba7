"""Applied-force elements Q(q, qd, t) in natural coordinates.

Every point or direction is a :class:`~observer.natural.coordinates.Linear3` ``C q + c0``, so a
force f at it contributes ``C^T f`` (for each term ``(coef, start)``:
``Q[start:start+3] += coef f``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from observer.natural.bodies import NaturalBody
from observer.natural.coordinates import Linear3


def add_at(qforce: np.ndarray, point: Linear3, force: np.ndarray) -> None:
    """``Q += C^T force`` for the point expression ``C q + c0``."""
    for coef, start in point.terms:
        qforce[start:start + 3] += coef * force


@dataclass(frozen=True)
class PointSpringDamper:
    """Linear spring with preload and damper between two points.

    Axial force, positive in compression: ``F = preload + k (L0 - L) - d dL/dt``; it
    pushes ``a`` away from ``b``.
    """

    a: Linear3
    b: Linear3
    stiffness: float
    damping: float
    preload: float
    length0: float

    @classmethod
    def batched(cls, springs: Sequence[PointSpringDamper], n: int) -> list:
        """The springs as one vectorized element (:mod:`observer.natural.force_batches`)."""
        from observer.natural.force_batches import SpringDamperBatch
        return [SpringDamperBatch(springs, n)]

    @classmethod
    def compiled(cls, springs: Sequence[PointSpringDamper]) -> list:
        """The springs for the compiled path (:func:`~observer.natural.compiled.force_kernels.spring_damper_kernel`)."""
        from observer.natural.compiled.force_kernels import CompiledForce, spring_damper_kernel
        idata, fdata = [0, len(springs)], []
        for s in springs:
            d = s.a - s.b
            idata += [len(d.terms), *(start for _, start in d.terms)]
            fdata += [s.stiffness, s.damping, s.preload, s.length0, *d.const, *(coef for coef, _ in d.terms)]
        return [CompiledForce(spring_damper_kernel, np.array(fdata, dtype=float), np.array(idata, dtype=np.int64))]

    def length(self, q: np.ndarray) -> float:
        return float(np.linalg.norm(self.a.value(q) - self.b.value(q)))

    def add_to(self, qforce: np.ndarray, q: np.ndarray, qd: np.ndarray, t: float) -> None:
        d = self.a.value(q) - self.b.value(q)
        length = float(np.linalg.norm(d))
        unit = d / length
        rate = float(unit @ (self.a.rate(qd) - self.b.rate(qd)))
        force = self.preload + self.stiffness * (self.length0 - length) - self.damping * rate
        add_at(qforce, self.a, force * unit)
        add_at(qforce, self.b, -force * unit)


@dataclass(frozen=True)
class CoordinateDifferenceSpring:
    """Anti-roll bar on two distance coordinates: ``V = k/2 (q_l - q_r)^2``.

    With the suspension distances as coordinates the generalized force is exact and
    sits on them alone: ``Q[l] -= k (q_l - q_r)``, ``Q[r] += k (q_l - q_r)``.
    """

    left: int
    right: int
    stiffness: float

    @classmethod
    def compiled(cls, springs: Sequence[CoordinateDifferenceSpring]) -> list:
        """The springs for the compiled path (:func:`~observer.natural.compiled.force_kernels.coordinate_difference_kernel`)."""
        from observer.natural.compiled.force_kernels import CompiledForce, coordinate_difference_kernel
        idata = [0, len(springs), *(i for s in springs for i in (s.left, s.right))]
        return [CompiledForce(coordinate_difference_kernel, np.array([s.stiffness for s in springs], dtype=float),
                              np.array(idata, dtype=np.int64))]

    def add_to(self, qforce: np.ndarray, q: np.ndarray, qd: np.ndarray, t: float) -> None:
        f = self.stiffness * (q[self.left] - q[self.right])
        qforce[self.left] -= f
        qforce[self.right] += f


@dataclass(frozen=True)
class AxleTorque:
    """Torque ``T(t)`` on ``body`` about the unit vector ``axis``, ``-T`` on ``reaction``."""

    body: NaturalBody
    reaction: NaturalBody | None
    axis_block: int
    torque: Callable[[float], float]

    @classmethod
    def compiled(cls, torques: Sequence[AxleTorque]) -> list:
        """The torques for the compiled path (:func:`~observer.natural.compiled.force_kernels.axle_torque_kernel`);
        each ``T(t)`` is evaluated in Python once per instant."""
        from observer.natural.compiled.force_kernels import CompiledForce, axle_torque_kernel
        idata = [0, len(torques)]
        for e in torques:
            reaction = e.reaction.axes if e.reaction is not None else (-1, -1, -1)
            idata += [e.axis_block, *e.body.axes, *reaction]
        return [CompiledForce(axle_torque_kernel, np.zeros(0), np.array(idata, dtype=np.int64), len(torques),
                              lambda t: [float(e.torque(t)) for e in torques])]

    def add_to(self, qforce: np.ndarray, q: np.ndarray, qd: np.ndarray, t: float) -> None:
        vector = self.torque(t) * q[self.axis_block:self.axis_block + 3]
        self.body.add_torque(qforce, q, vector)
        if self.reaction is not None:
            self.reaction.add_torque(qforce, q, -vector)
