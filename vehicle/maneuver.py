"""The maneuver: the paper's two inputs (Fig. 3) as replaceable data.

* rack displacement ``s(t)`` (m, positive = rack to the left, steers right), the steering
  by kinematic guidance;
* traction/braking torque ``T(t)`` (N m) on EACH rear wheel, positive driving forward.

Each input is a :class:`SmoothProfile`: knots ``(t_i, u_i)`` joined by a shape-preserving
cubic, so the input and its time derivative are continuous and the derivative is analytic
(the rheonomic constraint of the rack needs ``ds/dt``).
A maneuver file is TOML::

    name = "..."
    t_end_s = 22.9
    [rack_m]
    knots = [[0.0, 0.0], [13.0, 0.0], ...]
    [rear_torque_N_m]
    knots = [[0.0, 0.0], [0.5, 650.0], ...]
    [course]            # optional: where the ISO 3888-1 course starts (vehicle/iso_course.py)
    start_x_m = 150.0

Validation raises :class:`ManeuverError` naming the key: an unknown key with the closest
known one (``unknown key 't_end' (did you mean 't_end_s'?)``), a missing key, a ``name``
that is not a string, and every number (``t_end_s``, ``course.start_x_m``, each knot
time and value) that is not an int or a float, element by element
(``'rack_m.knots[3][1]' must be a number, got True``): a bool or a string is none.
"""

from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.interpolate import PchipInterpolator

from vehicle.toml_file import check_keys, number, numeric_array, read_toml

DEFAULT_MANEUVER_FILE = Path(__file__).parent / "data" / "maneuver_iso3888.toml"


class ManeuverError(ValueError):
    """A maneuver file or value is invalid; the message names it."""


@dataclass(frozen=True)
class SmoothProfile:
    """Shape-preserving piecewise cubic (PCHIP, Fritsch-Carlson) through knots ``(t_i, u_i)``.

    The input and its first time derivative are continuous and analytic, also into the
    constant extensions before the first and after the last knot (the end slopes are
    zero); the curve never overshoots its knots (flat stretches stay flat, monotone ramps
    stay monotone), so the knot values bound the input. Between knots ``i`` and ``i+1``, with
    ``h = t_{i+1} - t_i``, ``s = (t - t_i) / h`` and knot slopes ``m_i``::

        u(t) = h00(s) u_i + h h10(s) m_i + h01(s) u_{i+1} + h h11(s) m_{i+1}

    (cubic Hermite basis). Constant before the first and after the last knot.
    """

    times: tuple[float, ...]
    values: tuple[float, ...]
    slopes: tuple[float, ...]

    @classmethod
    def from_knots(cls, knots: Any, name: str) -> SmoothProfile:
        """Validate ``[[t, u], ...]`` and build the profile.

        Every time and value must be an int or a float (no bool, no string), and finite.

        Raises
        ------
        ManeuverError
            Naming the knot, e.g. ``'rack_m.knots[3][1]' must be a number, got True``.
        """
        arr = numeric_array(knots, (None, 2), f"{name}.knots", ManeuverError, "a list of [t, value] pairs")
        dt = np.diff(arr[:, 0])
        if np.any(dt <= 0.0):
            i = int(np.argmax(dt <= 0.0))
            raise ManeuverError(
                f"'{name}.knots' times must increase strictly: '{name}.knots[{i + 1}]' at "
                f"t = {arr[i + 1, 0]} s follows t = {arr[i, 0]} s"
            )
        if arr.shape[0] == 1:
            slopes = np.zeros(1)
        else:
            slopes = PchipInterpolator(arr[:, 0], arr[:, 1])(arr[:, 0], 1)
            # zero slope at the end knots: the input is C1 into its constant extensions (a
            # kink in the rack input would be an impulse through the rheonomic constraint)
            slopes[0] = slopes[-1] = 0.0
        return cls(tuple(arr[:, 0].tolist()), tuple(arr[:, 1].tolist()), tuple(slopes.tolist()))

    def _segment(self, t: float) -> tuple[float, float, float, float, float, float]:
        """``h, s, u_i, u_{i+1}, m_i, m_{i+1}`` of the knot interval holding t (inside the knots)."""
        times = self.times
        i = bisect_right(times, t) - 1
        h = times[i + 1] - times[i]
        return h, (t - times[i]) / h, self.values[i], self.values[i + 1], self.slopes[i], self.slopes[i + 1]

    @staticmethod
    def _cubic(h: float, s: float, u0: float, u1: float, m0: float, m1: float) -> tuple[float, float]:
        """``u`` and ``du/dt`` on one interval (class docstring)."""
        s2, s3 = s * s, s * s * s
        value = (2 * s3 - 3 * s2 + 1) * u0 + (s3 - 2 * s2 + s) * h * m0 + (-2 * s3 + 3 * s2) * u1 + (s3 - s2) * h * m1
        rate = ((6 * s2 - 6 * s) * u0 + (-6 * s2 + 6 * s) * u1) / h + (3 * s2 - 4 * s + 1) * m0 + (3 * s2 - 2 * s) * m1
        return value, rate

    @staticmethod
    def _curvature(h: float, s: float, u0: float, u1: float, m0: float, m1: float) -> float:
        """``d2u/dt2`` on one interval."""
        return ((12 * s - 6) * (u0 - u1)) / h**2 + ((6 * s - 4) * m0 + (6 * s - 2) * m1) / h

    def _evaluate(self, t: float) -> tuple[float, float]:
        times = self.times
        if t <= times[0]:
            return self.values[0], 0.0
        if t >= times[-1]:
            return self.values[-1], 0.0
        return self._cubic(*self._segment(t))

    def second_derivative(self, t: float) -> float:
        """``d2u/dt2`` (piecewise linear; zero outside the knots)."""
        times = self.times
        if t <= times[0] or t >= times[-1]:
            return 0.0
        return self._curvature(*self._segment(t))

    def derivatives(self, t: float) -> tuple[float, float, float]:
        """``u, du/dt, d2u/dt2`` at a scalar t from one knot search (the values of
        :meth:`value`, :meth:`derivative` and :meth:`second_derivative`)."""
        times = self.times
        if t <= times[0]:
            return self.values[0], 0.0, 0.0
        if t >= times[-1]:
            return self.values[-1], 0.0, 0.0
        segment = self._segment(t)
        return (*self._cubic(*segment), self._curvature(*segment))

    def value(self, t: float | np.ndarray) -> float | np.ndarray:
        """``u(t)``."""
        if np.ndim(t) == 0:
            return self._evaluate(float(t))[0]
        return np.array([self._evaluate(float(x))[0] for x in np.ravel(t)]).reshape(np.shape(t))

    def derivative(self, t: float | np.ndarray) -> float | np.ndarray:
        """``du/dt``."""
        if np.ndim(t) == 0:
            return self._evaluate(float(t))[1]
        return np.array([self._evaluate(float(x))[1] for x in np.ravel(t)]).reshape(np.shape(t))

    @property
    def peak(self) -> float:
        """Largest absolute value (PCHIP never overshoots its knots)."""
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


_KEYS = ("name", "t_end_s", "rack_m", "rear_torque_N_m", "course")
_REQUIRED = ("name", "t_end_s", "rack_m", "rear_torque_N_m")
_PROFILE_KEYS = ("knots",)
_COURSE_KEYS = ("start_x_m",)


def _table(data: dict[str, Any], name: str, keys: tuple[str, ...]) -> dict[str, Any]:
    table = data[name]
    if not isinstance(table, dict):
        raise ManeuverError(f"'{name}' must be a table with the key(s) {', '.join(keys)}, got {table!r}")
    check_keys(table, name, keys, ManeuverError, required=keys)
    return table


def maneuver_from_dict(data: dict[str, Any], source: str = "") -> Maneuver:
    """Validate a parsed maneuver file.

    Raises
    ------
    ManeuverError
        Naming the key: an unknown one (with the closest known key), a missing one, a
        ``name`` that is not a string, a number that is not an int or a float (a bool or a
        string is none), a bad knot.
    """
    if not isinstance(data, dict):
        raise ManeuverError(f"a maneuver must be a table, got {data!r}")
    check_keys(data, "", _KEYS, ManeuverError, required=_REQUIRED)
    name = data["name"]
    if not isinstance(name, str):
        raise ManeuverError(f"'name' must be a string, got {name!r}")
    t_end = number(data["t_end_s"], "t_end_s", ManeuverError)
    if t_end <= 0.0:
        raise ManeuverError(f"'t_end_s' must be a positive number, got {t_end!r}")
    profiles = {}
    for key in ("rack_m", "rear_torque_N_m"):
        table = _table(data, key, _PROFILE_KEYS)
        profiles[key] = SmoothProfile.from_knots(table["knots"], key)
        if profiles[key].times[0] > 0.0 and profiles[key].values[0] != 0.0:
            raise ManeuverError(f"'{key}.knots' must start at t = 0 or with value 0")
    start = None
    if "course" in data:
        start = number(_table(data, "course", _COURSE_KEYS)["start_x_m"], "course.start_x_m", ManeuverError)
    return Maneuver(
        name=name,
        t_end_s=t_end,
        rack_m=profiles["rack_m"],
        rear_torque_N_m=profiles["rear_torque_N_m"],
        course_start_x_m=start,
        source=source,
    )


def load_maneuver(path: str | Path | None = None) -> Maneuver:
    """Load a maneuver file; default: acceleration plus ISO 3888-1 double lane change."""
    path = Path(path) if path is not None else DEFAULT_MANEUVER_FILE
    return maneuver_from_dict(read_toml(path, ManeuverError, "maneuver"), source=str(path))
