"""The maneuver: the paper's two inputs (Fig. 3) as replaceable data.

* rack displacement ``s(t)`` (m, positive = rack to the left, steers right), the steering
  by kinematic guidance;
* traction/braking torque ``T(t)`` (N m) on EACH rear wheel, positive driving forward.

Each input is a :class:`SmoothProfile`: knots ``(t_i, u_i)`` joined by quintic smoothsteps,
so the input and its first two time derivatives are continuous and the derivative is
analytic (the rheonomic constraint of the rack needs ``ds/dt``).
A maneuver file is TOML::

    name = "..."
    t_end_s = 22.9
    [rack_m]
    knots = [[0.0, 0.0], [13.0, 0.0], ...]
    [rear_torque_N_m]
    knots = [[0.0, 0.0], [0.5, 650.0], ...]
    [course]            # optional: where the ISO 3888-1 course starts (vehicle/iso_course.py)
    start_x_m = 150.0
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_MANEUVER_FILE = Path(__file__).parent / "data" / "maneuver_iso3888.toml"


class ManeuverError(ValueError):
    """A maneuver file or value is invalid; the message names it."""


@dataclass(frozen=True)
class SmoothProfile:
    """Piecewise quintic-smoothstep interpolation of knots ``(t_i, u_i)``.

    Between knots ``i`` and ``i+1``, with ``s = (t - t_i) / (t_{i+1} - t_i)``::

        u(t)  = u_i + (u_{i+1} - u_i) (10 s^3 - 15 s^4 + 6 s^5)
        du/dt = (u_{i+1} - u_i) (30 s^2 - 60 s^3 + 30 s^4) / (t_{i+1} - t_i)

    Constant before the first and after the last knot.
    """

    times: tuple[float, ...]
    values: tuple[float, ...]

    @classmethod
    def from_knots(cls, knots: Any, name: str) -> SmoothProfile:
        """Validate ``[[t, u], ...]`` and build the profile."""
        try:
            arr = np.asarray(knots, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ManeuverError(f"'{name}.knots' must be a list of [t, value] pairs") from exc
        if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 1:
            raise ManeuverError(
                f"'{name}.knots' must be a list of [t, value] pairs, got shape {arr.shape}"
            )
        if not np.all(np.isfinite(arr)):
            bad = arr[~np.all(np.isfinite(arr), axis=1)][0].tolist()
            raise ManeuverError(f"'{name}.knots' has a non-finite knot {bad}")
        dt = np.diff(arr[:, 0])
        if np.any(dt <= 0.0):
            i = int(np.argmax(dt <= 0.0))
            raise ManeuverError(
                f"'{name}.knots' times must increase strictly: knot {i + 1} at "
                f"t = {arr[i + 1, 0]} s follows t = {arr[i, 0]} s"
            )
        return cls(tuple(arr[:, 0].tolist()), tuple(arr[:, 1].tolist()))

    def _segment(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        times = np.asarray(self.times)
        values = np.asarray(self.values)
        if times.size == 1:
            zero = np.zeros_like(t)
            return zero, np.ones_like(t), np.full_like(t, values[0]), zero
        i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, times.size - 2)
        span = times[i + 1] - times[i]
        s = np.clip((t - times[i]) / span, 0.0, 1.0)
        return s, span, values[i], values[i + 1] - values[i]

    def value(self, t: float | np.ndarray) -> float | np.ndarray:
        """``u(t)``."""
        tt = np.asarray(t, dtype=float)
        s, _, u0, du = self._segment(tt)
        out = u0 + du * s**3 * (10.0 - 15.0 * s + 6.0 * s**2)
        return float(out) if np.ndim(t) == 0 else out

    def derivative(self, t: float | np.ndarray) -> float | np.ndarray:
        """``du/dt``."""
        tt = np.asarray(t, dtype=float)
        s, span, _, du = self._segment(tt)
        out = du * 30.0 * s**2 * (1.0 - s) ** 2 / span
        return float(out) if np.ndim(t) == 0 else out

    @property
    def peak(self) -> float:
        """Largest absolute value (the smoothstep never overshoots its knots)."""
        return float(np.max(np.abs(self.values)))


@dataclass(frozen=True)
class Maneuver:
    """The two inputs of the paper's Fig. 3 and the run length."""

    name: str
    t_end_s: float
    rack_m: SmoothProfile
    rear_torque_N_m: SmoothProfile
    course_start_x_m: float | None = None
    source: str = ""

    def rack(self, t: float) -> float:
        """Rack displacement s(t), m."""
        return self.rack_m.value(t)  # type: ignore[return-value]

    def rack_rate(self, t: float) -> float:
        """ds/dt, m/s."""
        return self.rack_m.derivative(t)  # type: ignore[return-value]

    def torque(self, t: float) -> float:
        """Torque on each rear wheel, N m."""
        return self.rear_torque_N_m.value(t)  # type: ignore[return-value]

    def check_rack_travel(self, travel_m: float) -> None:
        """Raise if the rack demand exceeds the rack's travel."""
        if self.rack_m.peak > travel_m:
            raise ManeuverError(
                f"maneuver '{self.name}': rack demand {self.rack_m.peak:.4f} m exceeds the "
                f"rack travel {travel_m:.4f} m"
            )


def maneuver_from_dict(data: dict[str, Any], source: str = "") -> Maneuver:
    """Validate a parsed maneuver file."""
    known = {"name", "t_end_s", "rack_m", "rear_torque_N_m", "course"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ManeuverError(f"unknown key(s) {unknown} in maneuver; known: {sorted(known)}")
    for key in ("name", "t_end_s", "rack_m", "rear_torque_N_m"):
        if key not in data:
            raise ManeuverError(f"missing key '{key}' in maneuver")
    t_end = data["t_end_s"]
    if isinstance(t_end, bool) or not isinstance(t_end, (int, float)) or not np.isfinite(t_end) or t_end <= 0:
        raise ManeuverError(f"'t_end_s' must be a positive number, got {t_end!r}")
    profiles = {}
    for key in ("rack_m", "rear_torque_N_m"):
        table = data[key]
        if not isinstance(table, dict) or set(table) != {"knots"}:
            raise ManeuverError(f"'{key}' must be a table with exactly the key 'knots'")
        profiles[key] = SmoothProfile.from_knots(table["knots"], key)
        if profiles[key].times[0] > 0.0 and profiles[key].values[0] != 0.0:
            raise ManeuverError(f"'{key}.knots' must start at t = 0 or with value 0")
    start = None
    if "course" in data:
        course = data["course"]
        if not isinstance(course, dict) or set(course) != {"start_x_m"}:
            raise ManeuverError("'course' must be a table with exactly the key 'start_x_m'")
        start = float(course["start_x_m"])
        if not np.isfinite(start):
            raise ManeuverError(f"'course.start_x_m' must be finite, got {start!r}")
    return Maneuver(
        name=str(data["name"]),
        t_end_s=float(t_end),
        rack_m=profiles["rack_m"],
        rear_torque_N_m=profiles["rear_torque_N_m"],
        course_start_x_m=start,
        source=source,
    )


def load_maneuver(path: str | Path | None = None) -> Maneuver:
    """Load a maneuver file; default: acceleration plus ISO 3888-1 double lane change."""
    path = Path(path) if path is not None else DEFAULT_MANEUVER_FILE
    if not path.is_file():
        raise ManeuverError(f"maneuver file not found: {path}")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ManeuverError(f"{path}: not valid TOML: {exc}") from exc
    return maneuver_from_dict(data, source=str(path))
