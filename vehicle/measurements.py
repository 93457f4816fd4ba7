"""Definitions of the measured quantities, shared by every engine.

The 14 position-level channels of the paper's Section 5, in this order:

* ``p1_x, p1_y, p1_z``: ground-frame coordinates of the chassis point p1 (m);
* ``v1_y, v1_z, v2_z``: components of the chassis unit vectors v1 (chassis x axis,
  forward) and v2 (chassis y axis, left). For small angles ``v1_y ~ yaw``,
  ``v1_z ~ -pitch`` and ``v2_z ~ roll``: together they capture the three rotations
  (well defined while |yaw| < 90 deg and |pitch| < 90 deg);
* ``d_fl, d_fr, d_rl, d_rr``: suspension distances, the spring-damper lengths (m);
* ``theta_fl, ..., theta_rr``: wheel-to-knuckle angles about the spin axis, continuous
  (unwrapped), positive when rolling forward (rad).

Cardan angles of the chassis: Z-Y-X (yaw psi, pitch theta, roll phi),
``A = Rz(psi) Ry(theta) Rx(phi)`` as in ISO 8855 vehicle dynamics.
"""

from __future__ import annotations

import numpy as np

CORNERS: tuple[str, ...] = ("fl", "fr", "rl", "rr")

CHANNEL_NAMES: tuple[str, ...] = (
    "p1_x", "p1_y", "p1_z", "v1_y", "v1_z", "v2_z",
    *(f"d_{c}" for c in CORNERS),
    *(f"theta_{c}" for c in CORNERS),
)

#: unit of each channel, for plots and tables
CHANNEL_UNITS: dict[str, str] = {
    name: ("rad" if name.startswith("theta") else "-" if name.startswith("v") else "m")
    for name in CHANNEL_NAMES
}


#: The sensors a car carries (issue 9), each a group of channels, as both engines define
#: them (vehicle/prototype.py with Exudyn's sensors, observer/ in-house). Frames: the
#: chassis axes are the chassis body's basis (x forward, y left, z up at design); the
#: ground frame is the road's (z up). Mounting points are in the design frame
#: (``params.sensors``).
#:
#: * ``accelerometer``: specific force at the IMU point, ``A^T (a_P - g)`` in chassis axes,
#:   with ``g = (0, 0, -gravity)``: +gravity on z at rest (m/s^2);
#: * ``gyro``: chassis angular velocity in chassis axes (rad/s);
#: * ``wheel_speed``: spin rate of each wheel relative to its knuckle about the spin axis,
#:   positive rolling forward, the rate of ``theta_*`` (rad/s);
#: * ``steering``: rack displacement along the chassis y axis from its design position,
#:   the achieved ``s(t)`` (m);
#: * ``suspension``: the four spring-damper lengths (m);
#: * ``gnss_position``, ``gnss_velocity``: position and velocity of the GNSS antenna point,
#:   ground frame (m, m/s);
#: * ``paper``: the 14 position-level channels above.
SENSOR_CHANNELS: dict[str, tuple[str, ...]] = {
    "accelerometer": ("accelerometer_x", "accelerometer_y", "accelerometer_z"),
    "gyro": ("gyro_x", "gyro_y", "gyro_z"),
    "wheel_speed": tuple(f"wheel_speed_{c}" for c in CORNERS),
    "steering": ("rack",),
    "suspension": tuple(f"d_{c}" for c in CORNERS),
    "gnss_position": ("gnss_x", "gnss_y", "gnss_z"),
    "gnss_velocity": ("gnss_vx", "gnss_vy", "gnss_vz"),
    "paper": CHANNEL_NAMES,
}

#: unit of each sensor's channels
SENSOR_UNITS: dict[str, str] = {
    "accelerometer": "m/s^2", "gyro": "rad/s", "wheel_speed": "rad/s", "steering": "m",
    "suspension": "m", "gnss_position": "m", "gnss_velocity": "m/s", "paper": "(per channel)",
}


def cardan_angles(rotation: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (rad) of rotation matrices ``(N, 3, 3)``; yaw unwrapped."""
    a = np.asarray(rotation)
    yaw = np.unwrap(np.arctan2(a[:, 1, 0], a[:, 0, 0]))
    pitch = -np.arcsin(np.clip(a[:, 2, 0], -1.0, 1.0))
    roll = np.arctan2(a[:, 2, 1], a[:, 2, 2])
    return np.column_stack([roll, pitch, yaw])


def relative_spin_angle(knuckle: np.ndarray, wheel: np.ndarray, wheel_frame: np.ndarray) -> np.ndarray:
    """Continuous wheel-to-knuckle angle about the spin axis.

    Parameters
    ----------
    knuckle, wheel
        Global rotation matrices ``(N, 3, 3)`` of the knuckle and wheel bodies.
    wheel_frame
        Design orientation of the wheel frame in the knuckle frame (local y = spin axis).

    Returns
    -------
    numpy.ndarray
        ``(N,)`` angle, unwrapped across samples: sample spacing must keep the wheel's
        rotation per sample below pi.
    """
    rel = np.einsum("ji,njk->nik", wheel_frame, np.einsum("nji,njk->nik", knuckle, wheel))
    # rotation about local y: [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    return np.unwrap(np.arctan2(rel[:, 0, 2], rel[:, 0, 0]))


#: Quantities the users of an observer want and no production car measures (issue 9,
#: item 4): name -> (unit, channels per instant). Defined once, here, for every engine
#: (:func:`vehicle_quantities`): the prototype's truth and the observers' estimates come
#: from the same formulas.
#:
#: * ``sideslip_deg``: ``atan2(v_y, v_x)`` of the chassis CoM velocity in chassis axes;
#: * ``speed_m_s``: horizontal speed of the CoM (ground frame);
#: * ``longitudinal_velocity_m_s``, ``lateral_velocity_m_s``: ``v_x``, ``v_y`` above;
#: * ``roll_deg``, ``pitch_deg``: Cardan angles of the chassis (:func:`cardan_angles`);
#: * ``yaw_rate_deg_s``: vertical (ground z) component of the chassis angular velocity;
#: * ``wheel_load_N``, ``longitudinal_force_N``, ``lateral_force_N``: the road's force on
#:   each tire (fl, fr, rl, rr) in the tire's frame of vehicle/tire.py, ``F . n``,
#:   ``F . e_x`` and ``F . e_y`` with ``e_x = e x n / |e x n|`` (the wheel's heading on the
#:   road, e its spin axis), ``e_y = n x e_x``, ``n`` the road normal.
VEHICLE_QUANTITIES: dict[str, tuple[str, int]] = {
    "sideslip_deg": ("deg", 1), "speed_m_s": ("m/s", 1), "longitudinal_velocity_m_s": ("m/s", 1),
    "lateral_velocity_m_s": ("m/s", 1), "roll_deg": ("deg", 1), "pitch_deg": ("deg", 1),
    "yaw_rate_deg_s": ("deg/s", 1), "wheel_load_N": ("N", 4), "longitudinal_force_N": ("N", 4),
    "lateral_force_N": ("N", 4),
}


def quantities_from_motion(com_velocity: np.ndarray, rotation: np.ndarray, angular_velocity: np.ndarray,
                           tire_force: np.ndarray, spin_axis: np.ndarray) -> dict[str, np.ndarray]:
    """:data:`VEHICLE_QUANTITIES` of N instants: ``(N,)`` or ``(N, 4)`` arrays.

    Parameters
    ----------
    com_velocity, angular_velocity
        ``(N, 3)`` CoM velocity and chassis angular velocity, ground frame.
    rotation
        ``(N, 3, 3)`` chassis rotation matrices (columns: chassis axes).
    tire_force, spin_axis
        ``(N, 4, 3)`` force of the road on each wheel and its unit spin axis, ground frame.
    """
    v_local = np.einsum("nji,nj->ni", rotation, com_velocity)
    cardan = cardan_angles(rotation)
    n = np.array([0.0, 0.0, 1.0])
    e_x = np.cross(spin_axis, n)
    e_x /= np.linalg.norm(e_x, axis=-1, keepdims=True)
    e_y = np.cross(n, e_x)
    return {
        "sideslip_deg": np.degrees(np.arctan2(v_local[:, 1], v_local[:, 0])),
        "speed_m_s": np.hypot(com_velocity[:, 0], com_velocity[:, 1]),
        "longitudinal_velocity_m_s": v_local[:, 0],
        "lateral_velocity_m_s": v_local[:, 1],
        "roll_deg": np.degrees(cardan[:, 0]),
        "pitch_deg": np.degrees(cardan[:, 1]),
        "yaw_rate_deg_s": np.degrees(angular_velocity[:, 2]),
        "wheel_load_N": tire_force[..., 2],
        "longitudinal_force_N": np.einsum("nki,nki->nk", tire_force, e_x),
        "lateral_force_N": np.einsum("nki,nki->nk", tire_force, e_y),
    }


def vehicle_quantities(run) -> dict[str, np.ndarray]:
    """:data:`VEHICLE_QUANTITIES` of a recorded :class:`~vehicle.run.VehicleRun` (any engine)."""
    if run.wheel_spin_axis is None:
        raise ValueError("the run has no wheel spin axes (recorded before VehicleRun.wheel_spin_axis existed): "
                         "run it again")
    return quantities_from_motion(run.com_velocity, run.chassis_rotation, run.chassis_angular_velocity,
                                  run.tire_force, run.wheel_spin_axis)
