"""The ISO 3888-1 double-lane-change course and the car's clearance of its cones.

Course (b = vehicle width), sections along the road from the course start:

====  ========  ==========  =======================
sec.  length m  lane        lane width
====  ========  ==========  =======================
1     15        entry       1.1 b + 0.25
2     30        (free)
3     25        side lane   1.2 b + 0.25
4     25        (free)
5     15        exit        1.3 b + 0.25
6     15        exit        1.3 b + 0.25
====  ========  ==========  =======================

Reading of the lateral offset (sources disagree): the 3.5 m is taken between the lane
CENTRELINES of the entry and the side lane; the side lane is to the LEFT (+y). The exit
lane is on the entry's centreline. The body must stay within the lane boundaries over the
whole length of every coned section (a continuous boundary, stricter than cones at the
section ends only).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LATERAL_OFFSET_M = 3.5


@dataclass(frozen=True)
class Lane:
    """A coned section: ``x`` from ``x_start`` to ``x_end``, centre ``y_centre``, ``width``."""

    name: str
    x_start: float
    x_end: float
    y_centre: float
    width: float


def iso3888_lanes(start_x_m: float, vehicle_width_m: float) -> tuple[Lane, ...]:
    """The coned sections of the course starting at ``start_x_m``."""
    b = vehicle_width_m
    x0 = start_x_m
    return (
        Lane("entry", x0, x0 + 15.0, 0.0, 1.1 * b + 0.25),
        Lane("side", x0 + 45.0, x0 + 70.0, LATERAL_OFFSET_M, 1.2 * b + 0.25),
        Lane("exit", x0 + 95.0, x0 + 125.0, 0.0, 1.3 * b + 0.25),
    )


def reference_path(
    x: np.ndarray, start_x_m: float, *, first: tuple[float, float] = (10.0, 52.0),
    second: tuple[float, float] = (62.0, 104.0), offset_m: float = 3.5,
) -> np.ndarray:
    """A smooth centre-of-mass path through the course, for the tuning driver.

    Quintic transitions to ``offset_m`` over ``first`` and back over ``second`` (metres
    from the course start). The defaults maximize the clearance, 0.15 m from every lane
    boundary, of a body that follows the path exactly, heading along its tangent, among
    paths whose lateral acceleration stays below 7 m/s^2 at 24.7 m/s (a grid search over
    transition ends in 2 m steps and offsets of 3.3-3.5 m).
    """
    x = np.asarray(x, dtype=float) - start_x_m

    def step(u: np.ndarray) -> np.ndarray:
        u = np.clip(u, 0.0, 1.0)
        return u**3 * (10.0 - 15.0 * u + 6.0 * u**2)

    return offset_m * (step((x - first[0]) / (first[1] - first[0]))
                       - step((x - second[0]) / (second[1] - second[0])))


def body_corners(
    position: np.ndarray, rotation: np.ndarray, com_design: np.ndarray,
    length: float, width: float, front_overhang: float,
) -> np.ndarray:
    """Road-plane (x, y) of the body's four corners, ``(N, 4, 2)``.

    ``position``: chassis CoM (N, 3); ``rotation``: chassis rotation (N, 3, 3);
    ``com_design``: CoM in the design frame, whose origin is the front axle centre.
    """
    x_front, x_rear = front_overhang, front_overhang - length
    corners = np.array([
        [x_front, 0.5 * width, 0.0], [x_front, -0.5 * width, 0.0],
        [x_rear, 0.5 * width, 0.0], [x_rear, -0.5 * width, 0.0],
    ]) - np.asarray(com_design)
    world = position[:, None, :] + np.einsum("nij,kj->nki", rotation, corners)
    return world[:, :, :2]


def cone_violation(corners_xy: np.ndarray, lanes: tuple[Lane, ...]) -> np.ndarray:
    """Per sample, the largest distance (m) by which a body corner is outside its lane."""
    x, y = corners_xy[..., 0], corners_xy[..., 1]
    worst = np.zeros(corners_xy.shape[0])
    for lane in lanes:
        inside = (x >= lane.x_start) & (x <= lane.x_end)
        excess = np.abs(y - lane.y_centre) - 0.5 * lane.width
        worst = np.maximum(worst, np.max(np.where(inside, np.maximum(excess, 0.0), 0.0), axis=1))
    return worst
