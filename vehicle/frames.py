"""Body frames shared by both engines."""

from __future__ import annotations

import numpy as np


def frame_with_y_axis(axis) -> np.ndarray:
    """Smallest rotation that takes e_y onto ``axis``: the frame of a wheel (local y = spin axis)."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    ey = np.array([0.0, 1.0, 0.0])
    v = np.cross(ey, a)
    s, c = np.linalg.norm(v), float(ey @ a)
    if s < 1e-14:
        if c < 0.0:
            raise ValueError(f"axis {axis!r} is antiparallel to e_y: give it with a positive y component")
        return np.eye(3)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]]) / s
    return np.eye(3) + s * k + (1 - c) * k @ k
