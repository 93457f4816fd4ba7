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
