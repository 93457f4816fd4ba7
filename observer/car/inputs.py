"""The car's inputs, given at call time: rack displacement (with its rates) and drive torque.

The model reads its inputs while it steps: the rack's rheonomic constraint needs
``s, ds/dt, d2s/dt2`` (Eqs. 4-5 with ``Phi_t``, ``Phi_tt``) and the rear axle the torque
``T`` on each wheel. :class:`InputSignals` is the slot the car's constraint and force
element read from, set by whoever steps the model (:meth:`InputSignals.set`) for each
instant: the model run and the paper's observer from the maneuver's exact functions
(:func:`maneuver_inputs`), an online observer from the measured signals
(:class:`InputConditioner`). A time between the last two instants set (the substeps of an
observer's fallback) is interpolated: the rack by the cubic Hermite through both instants'
values and rates, the torque linearly. Asked for another time, it raises: a model never
steps on inputs nobody gave.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from vehicle.maneuver import Maneuver


class InputError(ValueError):
    """Inputs asked for at a time nobody set, or malformed inputs."""


@dataclass(frozen=True)
class InputSample:
    """The car's inputs at one instant (rack to the left positive, torque on each rear wheel)."""

    t: float
    rack_m: float
    rack_rate_m_per_s: float
    rack_acceleration_m_per_s2: float
    rear_torque_N_m: float

    def __post_init__(self) -> None:
        isfinite = math.isfinite     # math's: a fifth of numpy's cost on a float, once per update
        if (isfinite(self.t) and isfinite(self.rack_m) and isfinite(self.rack_rate_m_per_s)
                and isfinite(self.rack_acceleration_m_per_s2) and isfinite(self.rear_torque_N_m)):
            return
        for name in ("t", "rack_m", "rack_rate_m_per_s", "rack_acceleration_m_per_s2", "rear_torque_N_m"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise InputError(f"input {name} = {value!r} at t = {self.t!r} s must be finite")


def maneuver_inputs(maneuver: Maneuver, t: float) -> InputSample:
    """The maneuver's exact inputs at ``t`` (the paper's study: the inputs are known)."""
    t = float(t)
    rack, rate, acceleration = maneuver.rack_m.derivatives(t)
    return InputSample(t, float(rack), float(rate), float(acceleration),
                       float(maneuver.rear_torque_N_m.derivatives(t)[0]))


class InputSignals:
    """The inputs the model reads at time t; see the module docstring."""

    def __init__(self, initial: InputSample) -> None:
        self._previous: InputSample | None = None
        self._current = initial
        self._source: Callable[[float], InputSample] | None = None

    def follow(self, source: Callable[[float], InputSample] | None) -> None:
        """Take the inputs at any t from ``source(t)`` (a known function of time, e.g. the
        maneuver's: ``lambda t: maneuver_inputs(m, t)``) until ``follow(None)``; meanwhile
        :meth:`set` is not used."""
        self._source = source

    @property
    def current(self) -> InputSample:
        return self._current

    def set(self, sample: InputSample) -> None:
        """Inputs at a new instant ``sample.t`` (after the current one), or the current one anew."""
        if sample.t < self._current.t:
            raise InputError(f"inputs at t = {sample.t!r} s come before the current t = {self._current.t!r} s")
        if sample.t > self._current.t:
            self._previous = self._current
        self._current = sample

    def at(self, t: float) -> InputSample:
        """The inputs at ``t``: the current instant, the previous one, or interpolated between."""
        if self._source is not None:
            return self._source(t)
        cur, prev = self._current, self._previous
        if t == cur.t:           # the usual case, at once
            return cur
        span = 1e-9 * max(1.0, abs(t))
        if abs(t - cur.t) <= span:
            return cur
        if prev is None or not (prev.t - span <= t <= cur.t):
            known = f"[{prev.t!r}, {cur.t!r}]" if prev is not None else f"{cur.t!r}"
            raise InputError(f"the model asked for its inputs at t = {t!r} s; they are set for {known} s only")
        if abs(t - prev.t) <= span:
            return prev
        h = cur.t - prev.t
        x = (t - prev.t) / h
        # cubic Hermite on the rack (value and rate at both ends) and its time derivatives:
        # s = h00 s0 + h h10 v0 + h01 s1 + h h11 v1 with x = (t - t0) / h, d/dt = (1/h) d/dx
        h00, h10, h01, h11 = 2 * x**3 - 3 * x**2 + 1, x**3 - 2 * x**2 + x, -2 * x**3 + 3 * x**2, x**3 - x**2
        d00, d10, d01, d11 = (6 * x**2 - 6 * x) / h, 3 * x**2 - 4 * x + 1, (-6 * x**2 + 6 * x) / h, 3 * x**2 - 2 * x
        e00, e10, e01, e11 = (12 * x - 6) / h**2, (6 * x - 4) / h, (-12 * x + 6) / h**2, (6 * x - 2) / h
        s0, v0, s1, v1 = prev.rack_m, prev.rack_rate_m_per_s, cur.rack_m, cur.rack_rate_m_per_s
        return InputSample(
            float(t),
            h00 * s0 + h * h10 * v0 + h01 * s1 + h * h11 * v1,
            d00 * s0 + d10 * v0 + d01 * s1 + d11 * v1,
            e00 * s0 + e10 * v0 + e01 * s1 + e11 * v1,
            (1.0 - x) * prev.rear_torque_N_m + x * cur.rear_torque_N_m,
        )

    # what the car's rack driver and axle torque read
    def rack(self, t: float) -> tuple[float, float, float]:
        """``s, ds/dt, d2s/dt2`` at t (the rack driver's time function)."""
        u = self.at(t)
        return u.rack_m, u.rack_rate_m_per_s, u.rack_acceleration_m_per_s2

    def torque(self, t: float) -> float:
        """Torque on each rear wheel at t."""
        return self.at(t).rear_torque_N_m


@dataclass
class InputConditioner:
    """Inputs from the measured signals: the steering sensor's rack travel and the ECU's torque.

    The rack travel arrives every few filter steps, quantized; the rheonomic constraint
    needs its first two rates. A critically damped tracking filter of natural frequency
    ``omega = 2 pi cutoff_hz``, driven by the last sample held::

        d2s_f/dt2 = omega^2 (s_meas - s_f) - 2 omega ds_f/dt

    (integrated exactly over each step for the held sample) gives ``s_f, ds_f/dt,
    d2s_f/dt2``: smooth, at the price of a lag of about ``2 / omega`` (16 ms at 20 Hz)
    behind the true rack. The torque is the last estimate held. A missing (NaN) or absent
    signal keeps the last one; before the first, the initial values hold.
    """

    t0: float
    rack_m: float = 0.0
    rear_torque_N_m: float = 0.0
    cutoff_hz: float = 20.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.cutoff_hz) and self.cutoff_hz > 0.0):
            raise InputError(f"cutoff_hz = {self.cutoff_hz!r} must be positive")
        self._t = float(self.t0)
        self._held_rack, self._held_torque = float(self.rack_m), float(self.rear_torque_N_m)
        self._s, self._v = float(self.rack_m), 0.0

    def sample(self) -> InputSample:
        """The inputs at the current time."""
        omega = 2.0 * math.pi * self.cutoff_hz
        acc = omega**2 * (self._held_rack - self._s) - 2.0 * omega * self._v
        return InputSample(self._t, self._s, self._v, acc, self._held_torque)

    def update(self, t: float, rack_m: float | None = None, rear_torque_N_m: float | None = None) -> InputSample:
        """Advance to ``t`` with the held samples, then take the new ones (None or NaN: none)."""
        h = float(t) - self._t
        if h < 0.0:
            raise InputError(f"measured inputs at t = {t!r} s come before t = {self._t!r} s")
        if h > 0.0:
            self._advance(h)
        self._t = float(t)
        if rack_m is not None and math.isfinite(rack_m):
            self._held_rack = float(rack_m)
        if rear_torque_N_m is not None and math.isfinite(rear_torque_N_m):
            self._held_torque = float(rear_torque_N_m)
        return self.sample()

    def _advance(self, h: float) -> None:
        """Exact solution of the tracking filter over ``h`` with the held sample ``u``:
        ``e = s_f - u``, ``e(h) = (e0 + (v0 + omega e0) h) exp(-omega h)``."""
        omega = 2.0 * math.pi * self.cutoff_hz
        e0, v0 = self._s - self._held_rack, self._v
        decay = math.exp(-omega * h)
        b = v0 + omega * e0
        self._s = self._held_rack + (e0 + b * h) * decay
        self._v = (b - omega * (e0 + b * h)) * decay
