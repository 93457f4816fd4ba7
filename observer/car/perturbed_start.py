"""A plausible wrong start for the car observer: the chassis displaced, the wheels on the road.

An observer started online does not know the car's state: it starts from a guess. The
guess built here is the model at rest in its static equilibrium with the chassis moved
as a whole, about its centre of mass,

* ``height_m`` up (or down),
* ``roll_rad`` about the ground x axis and ``pitch_rad`` about the ground y axis,

with each suspension distance re-solved so that every wheel centre keeps its height at
rest (the wheels stay on the road with their static tire deflection; the springs are
extended or compressed instead), and moving forward at ``speed_m_s`` with the wheels
rolling at ``speed / r`` (``r`` the wheel-centre height at rest).
"""

from __future__ import annotations

import numpy as np

from observer.car.model import CarModel
from observer.natural.matrix_r import KinematicState


def _rotation(roll: float, pitch: float) -> np.ndarray:
    """``Ry(pitch) Rx(roll)``, ground-frame rotations."""
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    return ry @ rx


def _solve(car: CarModel, q_guess: np.ndarray, z: np.ndarray) -> KinematicState:
    return car.kinematics.kinematics(q_guess, z, np.zeros_like(z), 0.0)


def perturbed_start(car: CarModel, z_rest: np.ndarray, *, height_m: float = 0.05, roll_rad: float = 0.0,
                    pitch_rad: float = 0.0, speed_m_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Independent positions and velocities ``(z0, w0)`` of a displaced start (module docstring).

    Parameters
    ----------
    car
        The in-house car.
    z_rest
        Its independent coordinates at rest (:func:`observer.car.simulate.model_static_state`).
    height_m, roll_rad, pitch_rad
        Displacement of the chassis about its centre of mass.
    speed_m_s
        Forward speed of the start.

    Raises
    ------
    ValueError
        If a displacement is not finite, or the wheels cannot be kept on the road (the
        suspension would leave its range).
    """
    for name, value in (("height_m", height_m), ("roll_rad", roll_rad), ("pitch_rad", pitch_rad),
                        ("speed_m_s", speed_m_s)):
        if not np.isfinite(value):
            raise ValueError(f"{name} = {value!r} must be finite")
    k = car.kinematics
    names = car.independent_names
    rest = _solve(car, car.system.coordinates.initial_vector(), np.asarray(z_rest, dtype=float))
    q = rest.q
    o, axes = car.chassis.origin, car.chassis.axes
    a0 = np.column_stack([q[s:s + 3] for s in axes])
    p1 = q[o:o + 3]
    com = p1 + a0 @ np.asarray(car.chassis.com_local)
    rot = _rotation(roll_rad, pitch_rad)
    a = rot @ a0
    z = rest.q[k.iz].copy()
    z[[names.index(n) for n in ("chassis.r0.x", "chassis.r0.y", "chassis.r0.z")]] = (
        com + rot @ (p1 - com) + np.array([0.0, 0.0, height_m]))
    z[names.index("chassis.v1.y")], z[names.index("chassis.v1.z")] = a[1, 0], a[2, 0]
    z[names.index("chassis.v2.z")] = a[2, 1]

    distances = [names.index(f"d_{c.name}") for c in car.corners]
    centres = [c.knuckle.origin + 2 for c in car.corners]        # wheel-centre heights in q
    target = q[centres]
    state = _solve(car, q, z)
    for _ in range(20):
        gap = state.q[centres] - target
        if np.max(np.abs(gap)) < 1e-10:
            break
        # d(wheel-centre height)/d(distance): the columns of R, one corner each
        jac = state.r[np.ix_(centres, distances)]
        z[distances] -= np.linalg.solve(jac, gap)
        state = _solve(car, state.q, z)
    else:
        raise ValueError(f"the wheels cannot stay on the road with height {height_m} m, roll {roll_rad} rad, "
                         f"pitch {pitch_rad} rad (wheel-centre gap {np.max(np.abs(gap)):.3g} m)")
    w = np.zeros_like(z)
    w[names.index("chassis.r0.x")] = speed_m_s
    for c in car.corners:
        w[names.index(f"theta_{c.name}")] = speed_m_s / target[car.corners.index(c)]
    return state.q[k.iz].copy(), w
