"""A path-following driver, used only to TUNE the open-loop maneuver on the prototype.

Pure pursuit (Coulter 1992) with a speed-proportional preview on a reference path: the
road-wheel angle that puts the front axle on a circle through the preview point,
``delta = atan(2 L sin(alpha) / l_d)``, turned into rack displacement with the steering
ratio of the front suspension at the straight-ahead position. The recorded rack history,
written as maneuver knots, is what the study replays open loop.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from vehicle.corner_kinematics import solve_corner
from vehicle.parameters import VehicleParameters


def steer_per_rack(params: VehicleParameters, h: float = 1e-4) -> float:
    """d(road-wheel angle)/d(rack) of the left front wheel at straight ahead, rad/m."""
    def angle(s: float) -> float:
        axis = solve_corner(params.front, 0.0, s).axis(params.front.spin_axis)
        return math.atan2(-axis[0], axis[1])

    return (angle(h) - angle(-h)) / (2.0 * h)


@dataclass
class PurePursuitDriver:
    """Steers the chassis centre of mass along ``path(x) -> y`` after ``t_start``."""

    path: Callable[[np.ndarray], np.ndarray]
    wheelbase_m: float
    steer_per_rack_rad_per_m: float
    t_start: float
    preview_s: float = 0.8
    gain: float = 1.0

    def __call__(self, t: float, prototype) -> float:
        if t < self.t_start:
            return 0.0
        com, rot, vel = prototype.chassis_state()
        speed = max(float(np.hypot(vel[0], vel[1])), 1.0)
        ld = max(speed * self.preview_s, 3.0)
        target = np.array([com[0] + ld, float(self.path(np.array([com[0] + ld]))[0])])
        heading = math.atan2(rot[1, 0], rot[0, 0])
        dx, dy = target[0] - com[0], target[1] - com[1]
        alpha = math.atan2(dy, dx) - heading
        delta = self.gain * math.atan(2.0 * self.wheelbase_m * math.sin(alpha) / ld)
        return delta / self.steer_per_rack_rad_per_m
