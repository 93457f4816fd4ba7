"""Quasi-static kinematics of one suspension corner with the chassis held fixed.

A small, self-contained solver used to design and check the parameter file: motion
ratios of the springs, toe and camber change, the rack-to-steer ratio. It is not part of
either dynamic engine. The knuckle pose is ``x = (rotation vector, translation)``
relative to the design pose; the corner's constraint equations plus one prescribed
quantity (wheel-centre height or rack displacement) are solved by Newton-Raphson.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from vehicle.parameters import McPhersonData, MultiLinkData


@dataclass(frozen=True)
class CornerPose:
    """Knuckle pose: ``x_global = rotation @ (x_design - reference) + reference + translation``."""

    rotation: np.ndarray
    translation: np.ndarray
    reference: np.ndarray

    def point(self, design_point: np.ndarray) -> np.ndarray:
        """Where a knuckle point given in the design frame has moved to."""
        d = np.asarray(design_point, dtype=float) - self.reference
        return self.rotation @ d + self.reference + self.translation

    def axis(self, design_axis: np.ndarray) -> np.ndarray:
        """Where a knuckle-fixed direction has turned to."""
        return self.rotation @ np.asarray(design_axis, dtype=float)


def _pose(x: np.ndarray, reference: np.ndarray) -> CornerPose:
    return CornerPose(Rotation.from_rotvec(x[:3]).as_matrix(), x[3:].copy(), reference)


def _constraints_mcpherson(c: McPhersonData, rack_y: float) -> Callable[[CornerPose], np.ndarray]:
    p = {k: np.asarray(getattr(c, k), dtype=float) for k in (
        "lower_arm_front_pivot_m", "lower_arm_rear_pivot_m", "ball_joint_m", "strut_top_m",
        "strut_lower_m", "tie_rod_inner_m", "tie_rod_outer_m")}
    l_front = np.linalg.norm(p["ball_joint_m"] - p["lower_arm_front_pivot_m"])
    l_rear = np.linalg.norm(p["ball_joint_m"] - p["lower_arm_rear_pivot_m"])
    l_tie = np.linalg.norm(p["tie_rod_outer_m"] - p["tie_rod_inner_m"])
    axis0 = p["strut_top_m"] - p["strut_lower_m"]
    axis0 /= np.linalg.norm(axis0)
    # two knuckle-fixed directions normal to the strut axis
    n1 = np.cross(axis0, [1.0, 0.0, 0.0])
    n1 /= np.linalg.norm(n1)
    n2 = np.cross(axis0, n1)
    inner = p["tie_rod_inner_m"] + np.array([0.0, rack_y, 0.0])

    def phi(pose: CornerPose) -> np.ndarray:
        b = pose.point(p["ball_joint_m"])
        s = pose.point(p["strut_lower_m"])
        d = p["strut_top_m"] - s
        return np.array([
            np.linalg.norm(b - p["lower_arm_front_pivot_m"]) - l_front,
            np.linalg.norm(b - p["lower_arm_rear_pivot_m"]) - l_rear,
            d @ pose.axis(n1),
            d @ pose.axis(n2),
            np.linalg.norm(pose.point(p["tie_rod_outer_m"]) - inner) - l_tie,
        ])

    return phi


def _constraints_multilink(c: MultiLinkData) -> Callable[[CornerPose], np.ndarray]:
    links = [(np.asarray(a, float), np.asarray(b, float)) for a, b in c.links]
    lengths = [np.linalg.norm(b - a) for a, b in links]

    def phi(pose: CornerPose) -> np.ndarray:
        return np.array([
            np.linalg.norm(pose.point(b) - a) - length for (a, b), length in zip(links, lengths)
        ])

    return phi


def solve_corner(
    corner: McPhersonData | MultiLinkData,
    wheel_lift_m: float = 0.0,
    rack_m: float = 0.0,
    *,
    tol: float = 1e-12,
    max_iter: int = 30,
) -> CornerPose:
    """Knuckle pose with the wheel centre ``wheel_lift_m`` above design, rack at ``rack_m``.

    Raises
    ------
    RuntimeError
        If Newton-Raphson does not converge (an impossible geometry).
    """
    reference = np.asarray(corner.wheel_centre_m, dtype=float)
    if isinstance(corner, McPhersonData):
        phi = _constraints_mcpherson(corner, rack_m)
    else:
        phi = _constraints_multilink(corner)

    def residual(x: np.ndarray) -> np.ndarray:
        pose = _pose(x, reference)
        return np.append(phi(pose), pose.point(reference)[2] - reference[2] - wheel_lift_m)

    x = np.zeros(6)
    for _ in range(max_iter):
        r = residual(x)
        if np.max(np.abs(r)) < tol:
            return _pose(x, reference)
        jac = np.empty((6, 6))
        h = 1e-7
        for j in range(6):
            dx = np.zeros(6)
            dx[j] = h
            jac[:, j] = (residual(x + dx) - residual(x - dx)) / (2.0 * h)
        x = x - np.linalg.solve(jac, r)
    raise RuntimeError(
        f"corner kinematics did not converge for wheel lift {wheel_lift_m} m, rack {rack_m} m: "
        f"residual {np.max(np.abs(residual(x))):.3e}"
    )


def spring_points(corner: McPhersonData | MultiLinkData) -> tuple[np.ndarray, np.ndarray]:
    """(chassis end, knuckle end) of the corner's spring-damper, design frame."""
    if isinstance(corner, McPhersonData):
        return np.asarray(corner.strut_top_m, float), np.asarray(corner.strut_lower_m, float)
    return np.asarray(corner.spring_top_m, float), np.asarray(corner.spring_lower_m, float)


def spring_length(corner: McPhersonData | MultiLinkData, pose: CornerPose) -> float:
    """Spring length in the given knuckle pose."""
    top, lower = spring_points(corner)
    return float(np.linalg.norm(top - pose.point(lower)))


def motion_ratio(corner: McPhersonData | MultiLinkData, h: float = 1e-4) -> float:
    """``-dL_spring / dz_wheel_centre`` at design: spring compression per wheel lift."""
    up = spring_length(corner, solve_corner(corner, h))
    down = spring_length(corner, solve_corner(corner, -h))
    return float(-(up - down) / (2.0 * h))


def wheel_rate(corner: McPhersonData | MultiLinkData, h: float = 1e-3) -> float:
    """Vertical stiffness at the wheel centre from the spring, N/m, at design.

    By virtual work the spring's vertical force at the wheel centre is
    ``F_w(z) = F_s(L(z)) * MR(z)`` with ``F_s = preload + k (L_design - L)`` and
    ``MR = -dL/dz``; the wheel rate is ``dF_w/dz``. Besides ``k MR^2`` it contains the
    preload's geometric term ``F_s dMR/dz``, which the spring rate alone misses.
    """
    top, lower = spring_points(corner)
    design = float(np.linalg.norm(top - lower))
    spring = corner.spring

    def vertical_force(z: float) -> float:
        lengths = [spring_length(corner, solve_corner(corner, z + dz)) for dz in (-1e-5, 1e-5)]
        ratio = -(lengths[1] - lengths[0]) / 2e-5
        length = spring_length(corner, solve_corner(corner, z))
        return (spring.preload_N + spring.stiffness_N_per_m * (design - length)) * ratio

    return float((vertical_force(h) - vertical_force(-h)) / (2.0 * h))
