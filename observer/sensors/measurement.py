"""What a sensor is to the filters, and the chain rule that turns its partials into C1, C2.

A sensor reads the configuration, velocities and accelerations of the model,
``y = h(q, qd, qdd) + noise``, and gives its partial derivatives ``h_q``, ``h_qd``,
``h_qdd`` (None where h does not depend on them: its *level* is 0, 1 or 2). On the
constraint manifold (:mod:`observer.natural.sensitivities`)::

    C1 = dh/dz = h_q R + h_qd V + h_qdd (W_z + R A21)
    C2 = dh/dw =         h_qd R + h_qdd (W_w + R A22)

with ``A21 = dzdd/dz`` and ``A22 = dzdd/dw`` of the model (the lower blocks of A, Eq. 9):
an acceleration-level sensor is seen through the model's own dynamics, ``qdd = R f(z, w) +
c``. The kinematic parts are exact; A is the filter's linearization.

Noise: ``noise_std`` is the standard deviation of one sample of each channel (white,
independent channels), so that the per-sample covariance is ``R_d = diag(noise_std^2)``
and the continuous filter's intensity over a step dt is ``Xi = R_d dt``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Protocol

import numpy as np

from observer.natural.matrix_r import KinematicState, MatrixR
from observer.sensors.product_terms import ProductTable, evaluate_products


class MeasurementError(ValueError):
    """A measurement sample is malformed: an unknown sensor, a wrong size, out of time order."""


@dataclass(frozen=True)
class SensorInfo:
    """Name, channel names and units, noise and sample period of a sensor.

    ``period_s`` is the sensor's own sampling period (None: every filter step); the filters
    use whatever a sample carries, the period documents the sensor and drives the
    synthetic data (:mod:`vehicle.sensor_noise`).
    """

    name: str
    channels: tuple[str, ...]
    units: tuple[str, ...]
    noise_std: tuple[float, ...]
    period_s: float | None = None
    covariance: np.ndarray | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        k = len(self.channels)
        if k == 0:
            raise ValueError(f"sensor {self.name!r} has no channels")
        if len(self.units) != k or len(self.noise_std) != k:
            raise ValueError(f"sensor {self.name!r}: {k} channels but {len(self.units)} units and "
                             f"{len(self.noise_std)} noise values")
        bad = [s for s in self.noise_std if not (np.isfinite(s) and s > 0.0)]
        if bad:
            raise ValueError(f"sensor {self.name!r}: noise_std must be positive and finite, got {bad[0]!r}")
        if self.period_s is not None and not (np.isfinite(self.period_s) and self.period_s > 0.0):
            raise ValueError(f"sensor {self.name!r}: period_s = {self.period_s!r} must be positive")

    @property
    def size(self) -> int:
        return len(self.channels)

    @cached_property
    def sample_covariance(self) -> np.ndarray:
        """``R_d``, the covariance of one sample: ``diag(noise_std^2)`` unless given in full
        (built once, read-only)."""
        cov = np.array(self.covariance if self.covariance is not None else np.diag(np.square(self.noise_std)),
                       dtype=float)
        cov.setflags(write=False)
        return cov


class Sensor(Protocol):
    """A measurement model: ``info``, ``level`` and ``output``/``partials`` in q, qd, qdd."""

    info: SensorInfo
    level: int     # 0: h(q); 1: h(q, qd); 2: h(q, qd, qdd)

    def output(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray | None) -> np.ndarray: ...

    def partials(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray | None
                 ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]: ...


@dataclass
class MeasurementPoint:
    """A kinematic state, its accelerations and the model's A21, A22: where sensors are read.

    The kinematic sensitivities are computed once, when a sensor first needs them.
    """

    kinematics: MatrixR
    state: KinematicState
    zdd: np.ndarray | None = None
    a21: np.ndarray | None = None
    a22: np.ndarray | None = None
    _v: np.ndarray | None = field(default=None, repr=False)
    _w: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    @property
    def qdd(self) -> np.ndarray | None:
        return None if self.zdd is None else self.state.r @ self.zdd + self.state.c

    @property
    def velocity_sensitivity(self) -> np.ndarray:
        if self._v is None:
            self._v = self.kinematics.velocity_sensitivity(self.state)
        return self._v

    @property
    def acceleration_sensitivities(self) -> tuple[np.ndarray, np.ndarray]:
        if self._w is None:
            if self.zdd is None:
                raise ValueError("an acceleration-level sensor needs the accelerations zdd at its point")
            self._w = self.kinematics.acceleration_sensitivities(self.state, self.zdd, self.velocity_sensitivity)
        return self._w


def sensor_output(sensor: Sensor, point: MeasurementPoint) -> np.ndarray:
    """``h`` at the point."""
    if sensor.level >= 2 and point.zdd is None:
        raise ValueError(f"sensor {sensor.info.name!r} reads accelerations: the point needs zdd")
    return np.asarray(sensor.output(point.state.q, point.state.qd, point.qdd), dtype=float)


def sensor_jacobians(sensor: Sensor, point: MeasurementPoint) -> tuple[np.ndarray, np.ndarray | None]:
    """``C1 = dh/dz`` and ``C2 = dh/dw`` (None for a position-level sensor), module docstring."""
    s = point.state
    return chain_rule(*sensor.partials(s.q, s.qd, point.qdd), point, sensor.info.name)


def chain_rule(h_q: np.ndarray, h_qd: np.ndarray | None, h_qdd: np.ndarray | None, point: MeasurementPoint,
               name: str) -> tuple[np.ndarray, np.ndarray | None]:
    """``C1, C2`` from the partials in q, qd, qdd (None: h does not read them) at ``point``
    (module docstring); ``name`` names the sensors in an error."""
    s = point.state
    c1 = h_q @ s.r
    c2 = None
    if h_qd is not None:
        c1 = c1 + h_qd @ point.velocity_sensitivity
        c2 = h_qd @ s.r
    if h_qdd is not None:
        if point.a21 is None or point.a22 is None:
            raise ValueError(f"sensor {name!r} reads accelerations: C1, C2 need the model's "
                             "A21 = dzdd/dz and A22 = dzdd/dw at the point")
        w_z, w_w = point.acceleration_sensitivities
        c1 = c1 + h_qdd @ (w_z + s.r @ point.a21)
        c2 = (0.0 if c2 is None else c2) + h_qdd @ (w_w + s.r @ point.a22)
    return c1, c2


@dataclass(frozen=True)
class StackedMeasurement:
    """The sensors present in one sample, stacked: values, prediction, C1, C2, R_d, names."""

    sensors: tuple[str, ...]
    y: np.ndarray
    h: np.ndarray
    c1: np.ndarray
    c2: np.ndarray | None
    sample_covariance: np.ndarray
    names: tuple[str, ...]

    @property
    def size(self) -> int:
        return self.y.size

    def rows(self, used: np.ndarray) -> StackedMeasurement:
        """The channels ``used`` only."""
        cov = self.sample_covariance[np.ix_(used, used)]
        return StackedMeasurement(self.sensors, self.y[used], self.h[used], self.c1[used],
                                  None if self.c2 is None else self.c2[used], cov,
                                  tuple(self.names[i] for i in used))


def stack_measurement(sensors: Mapping[str, Sensor], sample: Mapping[str, np.ndarray], point: MeasurementPoint,
                      products: ProductTable | None = None) -> StackedMeasurement:
    """Evaluate the sensors named in ``sample`` at ``point`` and stack them in the sample's order.

    ``products``: the :func:`~observer.sensors.product_terms.product_table` of those sensors
    in that order (the compiled path): h and the partials of every channel in one compiled
    call, and the chain rule once for the stack. None: each sensor's ``output`` and ``partials``.
    """
    if not sample:
        empty = np.zeros(0)
        return StackedMeasurement((), empty, empty, np.zeros((0, point.kinematics.n_independent)), None,
                                  np.zeros((0, 0)), ())
    present = [sensors[name] for name in sample]
    h, c1, c2 = (_each_sensor(present, point) if products is None
                 else _from_products(present, tuple(sample), point, products))
    y = np.concatenate([np.asarray(value, dtype=float) for value in sample.values()])
    names = tuple(channel for sensor in present for channel in sensor.info.channels)
    return StackedMeasurement(tuple(sample), y, h, c1, c2,
                              _block_diagonal([sensor.info.sample_covariance for sensor in present]), names)


def _each_sensor(present: list[Sensor], point: MeasurementPoint) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """h, C1, C2 of the sensors ``present`` stacked, each from its own ``output`` and ``partials``."""
    hs, c1s, c2s = [], [], []
    any_c2 = False
    for sensor in present:
        hs.append(sensor_output(sensor, point))
        c1, c2 = sensor_jacobians(sensor, point)
        c1s.append(c1)
        c2s.append(np.zeros_like(c1) if c2 is None else c2)
        any_c2 |= c2 is not None
    return np.concatenate(hs), np.vstack(c1s), np.vstack(c2s) if any_c2 else None


def _from_products(present: list[Sensor], names: tuple[str, ...], point: MeasurementPoint,
                   products: ProductTable) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """h, C1, C2 of the sensors ``present`` (named ``names``) from their product table."""
    level = max(sensor.level for sensor in present)
    if level >= 2 and point.zdd is None:
        raise ValueError(f"sensors {list(names)} read accelerations: the point needs zdd")
    s = point.state
    qdd = point.qdd if level >= 2 else np.zeros_like(s.q)
    h, partials = evaluate_products(*products[:7], products.channels, s.q, s.qd, qdd)
    c1, c2 = chain_rule(partials[0], partials[1] if level >= 1 else None, partials[2] if level >= 2 else None,
                        point, ", ".join(names))
    return h, c1, c2


def _block_diagonal(blocks: list[np.ndarray]) -> np.ndarray:
    """``scipy.linalg.block_diag`` of square blocks (which costs 0.1 ms per call; this a few us)."""
    if len(blocks) == 1:
        return np.array(blocks[0], dtype=float)
    size = sum(b.shape[0] for b in blocks)
    out = np.zeros((size, size))
    start = 0
    for b in blocks:
        k = b.shape[0]
        out[start:start + k, start:start + k] = b
        start += k
    return out


def check_sample(sample: Mapping[str, np.ndarray] | np.ndarray | None, sensors: Mapping[str, Sensor],
                 t: float) -> dict[str, np.ndarray]:
    """A sample as ``{sensor: values}`` in the observer's sensor order, checked.

    ``None`` or ``{}``: no sample. An array is accepted where the observer has one sensor.
    Raises :class:`MeasurementError` naming an unknown
    sensor or a value of the wrong size; NaN values are kept (missing channels).
    """
    if sample is None:
        return {}
    if not isinstance(sample, Mapping):
        if len(sensors) != 1:
            raise MeasurementError(f"measurement at t = {t:.6f} s is an array, but the observer has "
                                   f"{len(sensors)} sensors {list(sensors)}: give {{sensor: values}}")
        name, sensor = next(iter(sensors.items()))
        return {name: _checked_values(name, sensor, sample, t)}
    unknown = [k for k in sample if k not in sensors]
    if unknown:
        raise MeasurementError(f"measurement at t = {t:.6f} s names unknown sensor {unknown[0]!r}; "
                               f"the observer has {list(sensors)}")
    return {name: _checked_values(name, sensor, sample[name], t) for name, sensor in sensors.items()
            if name in sample and sample[name] is not None}


def _checked_values(name: str, sensor: Sensor, values, t: float) -> np.ndarray:
    """One sensor's values of a sample as a float array of its size (:func:`check_sample`)."""
    try:
        value = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise MeasurementError(f"measurement of {name!r} at t = {t:.6f} s is not numeric: {exc}") from None
    if value.shape != (sensor.info.size,):
        raise MeasurementError(f"measurement of {name!r} at t = {t:.6f} s has shape {value.shape}, "
                               f"the sensor has {sensor.info.size} channels {sensor.info.channels}")
    return value


def sensor_table(sensors: Sequence[Sensor]) -> dict[str, Sensor]:
    """Sensors by name; two with one name raise."""
    out: dict[str, Sensor] = {}
    for s in sensors:
        if s.info.name in out:
            raise ValueError(f"two sensors are named {s.info.name!r}")
        out[s.info.name] = s
    return out
