"""Virtual sensors: what the observer estimates that no production car measures.

Sideslip angle at the CoM, speed, longitudinal and lateral velocity, roll, pitch, yaw rate,
and the vertical load and longitudinal and lateral force of each tire
(:data:`vehicle.measurements.VEHICLE_QUANTITIES`, whose formulas
:func:`vehicle.measurements.quantities_from_motion` are shared with the prototype's truth),
evaluated at an estimate ``x = (z, w)`` with their standard deviations from P::

    sigma_i = sqrt([G P G^T]_ii),        G = dg/dx

``G`` by forward differences along the constraint manifold (a z-column moves the
configuration along R, ``q + eps R e_j``, consistent to O(eps^2); a w-column keeps q and
changes the velocities; as the EKF's A), one kinematic evaluation per state; a standard
deviation is a first-order figure, which this Jacobian gives to a few digits. The tire
forces come from the tire law at the estimate (:class:`observer.car.tire_force.WheelTire`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from observer.car.model import CarModel
from observer.natural.matrix_r import KinematicState
from vehicle.measurements import VEHICLE_QUANTITIES, quantities_from_motion


@dataclass(frozen=True)
class VirtualEstimate:
    """The virtual sensors at one estimate: values and standard deviations (None: not computed)."""

    t: float
    values: dict[str, np.ndarray]
    std: dict[str, np.ndarray] | None


class CarVirtualSensors:
    """:data:`~vehicle.measurements.VEHICLE_QUANTITIES` of the in-house car at a kinematic state."""

    def __init__(self, car: CarModel, eps: float = 1e-6) -> None:
        self.car, self.eps = car, eps
        self._com = car.chassis.point(car.chassis.com_local)

    def values(self, q: np.ndarray, qd: np.ndarray) -> dict[str, np.ndarray]:
        """The quantities at (q, qd): ``(1,)`` or ``(4,)`` arrays."""
        car = self.car
        rotation = np.column_stack([q[s:s + 3] for s in car.chassis.axes])
        forces = np.array([c.tire.evaluate(q, qd).force for c in car.corners])
        axes = np.array([q[c.spin_axis:c.spin_axis + 3] for c in car.corners])
        out = quantities_from_motion(self._com.rate(qd)[None], rotation[None], car.chassis.angular_velocity(q, qd)[None],
                                     forces[None], axes[None])
        return {k: v[0] if v.ndim == 2 else v for k, v in out.items()}

    def evaluate(self, state: KinematicState, p: np.ndarray | None = None) -> VirtualEstimate:
        """Values at ``state``; with P also their standard deviations.

        P is an observer's covariance with z and w first (its ``(z, w)`` block is used;
        parameter states after them, such as sensor offsets, do not enter).
        """
        g0 = self.values(state.q, state.qd)
        if p is None:
            return VirtualEstimate(state.t, g0, None)
        k, eps = self.car.kinematics, self.eps
        ni = k.n_independent
        w = state.qd[k.iz]
        flat0 = _flatten(g0)
        jac = np.empty((flat0.size, 2 * ni))
        for j in range(ni):
            moved = k.at_configuration(state.q + eps * state.r[:, j], w, state.t)
            jac[:, j] = (_flatten(self.values(moved.q, moved.qd)) - flat0) / eps
            e = np.zeros(ni)
            e[j] = eps
            faster = k.with_velocity(state, w + e)
            jac[:, ni + j] = (_flatten(self.values(faster.q, faster.qd)) - flat0) / eps
        p_xw = np.asarray(p)[:2 * ni, :2 * ni]
        var = np.einsum("ij,jk,ik->i", jac, p_xw, jac)
        std = np.sqrt(np.maximum(var, 0.0))
        out, i = {}, 0
        for name in VEHICLE_QUANTITIES:
            size = g0[name].size
            out[name] = std[i:i + size]
            i += size
        return VirtualEstimate(state.t, g0, out)


def _flatten(values: dict[str, np.ndarray]) -> np.ndarray:
    return np.concatenate([np.atleast_1d(values[name]) for name in VEHICLE_QUANTITIES])
