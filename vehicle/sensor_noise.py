"""Measured data from a run's true sensor channels: multirate samples, bias, noise, quantization.

A run records the true values of the car's sensors (``VehicleRun.sensors``: group of
:data:`vehicle.measurements.SENSOR_CHANNELS` -> ``(N, k)`` array on the run's time grid).
:func:`measured_samples` turns them into what the sensors would report, with the error
models of the parameter file (``[sensors.<group>]``, :class:`vehicle.parameters.SensorNoise`);
:func:`measured_inputs` gives the two inputs a model can be driven with on a real car: the
rack travel from the steering sensor and the drive torque from the engine map
(:class:`vehicle.parameters.DriveTorqueEstimate`).

Sampling. The time grid ``t_i`` must be uniform, ``t_i = t_0 + i dt``, and each sample
period ``T`` a whole multiple of it, ``T = m dt``. A sensor samples at the run's first
instant and every ``T`` after it: rows ``i = 0, m, 2 m, ...``; every other row is NaN
(GNSS at 10 Hz on a 1 ms grid: one row in 100, rows 0, 100, 200, ...).

Measured samples, channel ``j`` of a group at a sampled row ``i``::

    y_ij = r round((x_ij + b_j + n_ij) / r)        (r = 0: y_ij = x_ij + b_j + n_ij)
    b_j  ~ N(0, sigma_b_j^2)   drawn once per run  (bias_std)
    n_ij ~ N(0, sigma_n_j^2)   drawn per sample    (noise_std)

with ``r`` the resolution; a wheel speed with ``|x_ij| < omega_c`` (the cut-off) is NaN: the
sensor has no signal then.

Measured inputs, held between samples (zero-order hold, so that a model has one at every
step; the hold delays by up to one sample period)::

    s_meas(t_i) = y_steering at the last sampled row <= i    (the steering model above)
    T_est(t_i)  = r_T round(((1 + g) T(t_{i'}) + c) / r_T),  i' the last sampled row <= i
    g ~ N(0, sigma_g^2), c ~ N(0, sigma_c^2)   drawn once per run

Random numbers. Every draw comes from the ``numpy.random.Generator`` passed: it spawns one
independent child stream per sensor group (:data:`NOISE_GROUPS`, always all of them, in
that order), so a group's data depend on the seed only, not on which other groups are
asked for; within a group the bias is drawn first, then the noise row by row. The same
seed gives the same data, on any run length for the bias.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from vehicle.measurements import SENSOR_CHANNELS
from vehicle.parameters import SensorData, SensorNoise

#: The sensor groups with an error model: every group of SENSOR_CHANNELS but 'paper'.
NOISE_GROUPS: tuple[str, ...] = tuple(g for g in SENSOR_CHANNELS if g != "paper")

#: Relative tolerance of the uniform-grid and whole-multiple checks.
_GRID_RTOL = 1e-6


class SensorNoiseError(ValueError):
    """Bad input to the sensor-noise functions; the message names the bad value."""


@dataclass(frozen=True)
class MeasuredSamples:
    """What the sensors report over a run (:func:`measured_samples`).

    Attributes
    ----------
    time
        ``(N,)`` the run's time grid (s).
    values
        Group -> ``(N, k)`` measured values in the group's unit, channels in the order of
        :data:`vehicle.measurements.SENSOR_CHANNELS`; NaN at rows the sensor does not
        sample, and for a wheel speed below its cut-off. Read-only arrays.
    bias
        Group -> ``(k,)`` the offset drawn for this run (the truth an estimator of the
        bias is judged against).
    sampled
        Group -> ``(N,)`` bool, the rows the sensor samples (also those a cut-off
        leaves NaN).
    """

    time: np.ndarray
    values: Mapping[str, np.ndarray]
    bias: Mapping[str, np.ndarray]
    sampled: Mapping[str, np.ndarray]

    def __getitem__(self, group: str) -> np.ndarray:
        """The measured values of ``group``."""
        return self.values[group]


@dataclass(frozen=True)
class MeasuredInputs:
    """The inputs as a real car gives them (:func:`measured_inputs`), held between samples.

    Unpacks as ``rack_m, torque_N_m = measured_inputs(...)``.

    Attributes
    ----------
    time
        ``(N,)`` the run's time grid (s).
    rack_m
        ``(N,)`` rack travel from the steering sensor, held from its last sample (m).
    torque_N_m
        ``(N,)`` the engine-map estimate of the torque on each rear wheel, held from its
        last sample (N m).
    rack_bias_m
        The steering sensor's offset drawn for this run (NaN when the rack came from
        ``rack_samples``, whose bias :class:`MeasuredSamples` holds).
    torque_gain_error, torque_offset_N_m
        ``g`` and ``c`` of the torque estimate, drawn for this run.
    """

    time: np.ndarray
    rack_m: np.ndarray
    torque_N_m: np.ndarray
    rack_bias_m: float
    torque_gain_error: float
    torque_offset_N_m: float

    def __iter__(self) -> Iterator[np.ndarray]:
        return iter((self.rack_m, self.torque_N_m))


# --------------------------------------------------------------------------------------
# Checks
# --------------------------------------------------------------------------------------
def _check_rng(rng: object) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise TypeError(
            f"rng must be a numpy.random.Generator (numpy.random.default_rng(seed)), got "
            f"{type(rng).__name__} {rng!r}"
        )
    return rng


def _check_time(time: object) -> tuple[np.ndarray, float]:
    """The grid ``(N,)``, uniform and increasing; returns it and its step."""
    t = np.asarray(time, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise SensorNoiseError(
            f"time must be a 1-D grid of at least 2 instants, got shape {t.shape}"
        )
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise SensorNoiseError(f"time[{bad[0]}] = {float(t[bad[0]])!r} is not finite")
    steps = np.diff(t)
    dt = float(steps[0])
    if dt <= 0.0:
        raise SensorNoiseError(f"time must increase: time[1] - time[0] = {dt!r}")
    off = np.flatnonzero(np.abs(steps - dt) > _GRID_RTOL * dt)
    if off.size:
        i = off[0]
        raise SensorNoiseError(
            f"time must be a uniform grid: time[{i + 1}] - time[{i}] = {float(steps[i])!r}, "
            f"time[1] - time[0] = {dt!r}"
        )
    return t, dt


def _rows(period_s: float, dt: float, n: int, what: str) -> np.ndarray:
    """Rows sampled every ``period_s`` from row 0; ``period_s`` a whole multiple of ``dt``."""
    m = period_s / dt
    whole = round(m)
    if whole < 1 or abs(m - whole) > _GRID_RTOL * max(1.0, m):
        raise SensorNoiseError(
            f"{what} sample period {period_s!r} s is not a whole multiple of the time "
            f"step {dt!r} s"
        )
    mask = np.zeros(n, dtype=bool)
    mask[::whole] = True
    return mask


def _truth(value: object, shape: tuple[int, ...], what: str) -> np.ndarray:
    """A finite float array of ``shape``; the message names ``what`` and the bad element."""
    try:
        x = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise SensorNoiseError(f"{what} must be a numeric array of shape {shape}: {exc}") from exc
    if x.shape != shape:
        raise SensorNoiseError(f"{what} must have shape {shape}, got {x.shape}")
    bad = np.argwhere(~np.isfinite(x))
    if bad.size:
        index = tuple(int(i) for i in bad[0])
        raise SensorNoiseError(f"{what}{list(index)} = {float(x[index])!r} is not finite")
    return x


def _quantize(v: np.ndarray, resolution: float) -> np.ndarray:
    return resolution * np.round(v / resolution) if resolution > 0.0 else v


def _hold(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Each row the value of the last sampled row at or before it (row 0 is sampled)."""
    last = np.maximum.accumulate(np.where(mask, np.arange(mask.size), 0))
    return values[last]


def _streams(rng: np.random.Generator, n: int) -> list[np.random.Generator]:
    return list(rng.spawn(n))


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


# --------------------------------------------------------------------------------------
# Measured samples
# --------------------------------------------------------------------------------------
def measured_samples(
    time: np.ndarray,
    true_channels: Mapping[str, np.ndarray],
    specs: Mapping[str, SensorNoise],
    rng: np.random.Generator,
    groups: Sequence[str] | None = None,
) -> MeasuredSamples:
    """Measured data of the sensor groups from their true channels.

    The model is the module's (sampling from the first instant, ``y = r round((x + b + n)
    / r)``, NaN between samples and below a wheel speed's cut-off).

    Parameters
    ----------
    time
        ``(N,)`` uniform time grid of the run (s).
    true_channels
        Group -> ``(N, k)`` true values, as ``VehicleRun.sensors`` (groups without an error
        model, such as 'paper', are ignored unless asked for in ``groups``).
    specs
        Group -> error model, ``params.sensors.noise("standard")`` or ``("rtk")``.
    rng
        The seeded generator every draw comes from.
    groups
        The groups to measure; default every group of :data:`NOISE_GROUPS` in
        ``true_channels``.

    Returns
    -------
    MeasuredSamples

    Raises
    ------
    SensorNoiseError
        An unknown group, one without an error model or without truth, a spec of another
        group, a wrong shape, a non-finite true value, a time grid that is not uniform, a
        sample period that is not a whole multiple of its step.
    TypeError
        ``rng`` not a ``numpy.random.Generator``; ``specs`` not a mapping.
    """
    rng = _check_rng(rng)
    t, dt = _check_time(time)
    if isinstance(specs, SensorData):
        raise TypeError(
            "specs must map groups to error models: pass sensors.noise('standard') or "
            "sensors.noise('rtk'), not the SensorData itself"
        )
    if not isinstance(specs, Mapping):
        raise TypeError(
            f"specs must be a mapping group -> SensorNoise, got {type(specs).__name__}"
        )
    if not isinstance(true_channels, Mapping):
        raise TypeError(
            "true_channels must be a mapping group -> (N, k) array, got "
            f"{type(true_channels).__name__}"
        )
    if groups is None:
        chosen = [g for g in NOISE_GROUPS if g in true_channels]
    else:
        if isinstance(groups, str):
            raise SensorNoiseError(
                f"groups must be a sequence of group names, got the string {groups!r}"
            )
        chosen = list(groups)
    names = ", ".join(NOISE_GROUPS)
    for g in chosen:
        if g not in SENSOR_CHANNELS:
            raise SensorNoiseError(f"unknown sensor group {g!r}: the groups are {names}")
        if g not in NOISE_GROUPS:
            raise SensorNoiseError(f"sensor group {g!r} has no error model: the groups are {names}")
        if g not in true_channels:
            raise SensorNoiseError(f"sensor group {g!r} has no true channels in true_channels")
        if g not in specs:
            raise SensorNoiseError(f"sensor group {g!r} has no error model in specs")
        spec = specs[g]
        if not isinstance(spec, SensorNoise) or spec.group != g:
            raise SensorNoiseError(
                f"specs[{g!r}] must be the SensorNoise of {g!r}, got {spec!r}"
            )
    streams = dict(zip(NOISE_GROUPS, _streams(rng, len(NOISE_GROUPS))))
    n = t.size
    values: dict[str, np.ndarray] = {}
    biases: dict[str, np.ndarray] = {}
    masks: dict[str, np.ndarray] = {}
    for g in chosen:
        spec = specs[g]
        k = len(SENSOR_CHANNELS[g])
        x = _truth(true_channels[g], (n, k), f"true_channels[{g!r}]")
        mask = _rows(spec.sample_period_s, dt, n, f"{g!r}")
        stream = streams[g]
        bias = stream.standard_normal(k) * np.asarray(spec.bias_std)
        noise = stream.standard_normal((int(mask.sum()), k)) * np.asarray(spec.noise_std)
        sampled = _quantize(x[mask] + bias + noise, spec.resolution)
        if spec.cutoff > 0.0:
            sampled = np.where(np.abs(x[mask]) < spec.cutoff, np.nan, sampled)
        y = np.full((n, k), np.nan)
        y[mask] = sampled
        values[g], biases[g], masks[g] = _frozen(y), _frozen(bias), _frozen(mask)
    return MeasuredSamples(
        time=_frozen(t.copy()),
        values=MappingProxyType(values),
        bias=MappingProxyType(biases),
        sampled=MappingProxyType(masks),
    )


# --------------------------------------------------------------------------------------
# Measured inputs
# --------------------------------------------------------------------------------------
def measured_inputs(
    time: np.ndarray,
    rack_true: np.ndarray,
    torque_true: np.ndarray,
    specs: SensorData,
    rng: np.random.Generator,
    rack_samples: np.ndarray | None = None,
) -> MeasuredInputs:
    """The rack travel from the steering sensor and the engine-map drive torque.

    The model is the module's: the steering sensor's model on the true rack, and
    ``T_est = r_T round(((1 + g) T + c) / r_T)``, both held between their samples.

    Parameters
    ----------
    time
        ``(N,)`` uniform time grid of the run (s).
    rack_true
        ``(N,)`` the rack travel achieved (m), ``VehicleRun.rack``.
    torque_true
        ``(N,)`` the torque on each rear wheel (N m), ``VehicleRun.torque_input``.
    specs
        ``params.sensors``: its ``steering`` and ``drive_torque`` error models.
    rng
        The seeded generator every draw comes from (two child streams: rack, torque).
    rack_samples
        Optional ``(N,)`` or ``(N, 1)`` steering samples already made by
        :func:`measured_samples` (NaN between samples): held instead of drawing a second
        realization of the same sensor, so that the input and the measurement agree.

    Returns
    -------
    MeasuredInputs
        Unpacks as ``(rack_measured, torque_estimate)``.

    Raises
    ------
    SensorNoiseError
        Wrong shapes, non-finite truth, a bad time grid or sample period, ``rack_samples``
        without a value at row 0.
    TypeError
        ``rng`` not a ``numpy.random.Generator``; ``specs`` not a SensorData.
    """
    rng = _check_rng(rng)
    if not isinstance(specs, SensorData):
        raise TypeError(
            f"specs must be the SensorData (params.sensors), got {type(specs).__name__}"
        )
    t, dt = _check_time(time)
    n = t.size
    rack = _truth(rack_true, (n,), "rack_true")
    torque = _truth(torque_true, (n,), "torque_true")
    rack_stream, torque_stream = _streams(rng, 2)

    steering = specs.steering
    rack_mask = _rows(steering.sample_period_s, dt, n, "'steering'")
    if rack_samples is None:
        bias = float(rack_stream.standard_normal() * steering.bias_std[0])
        noise = rack_stream.standard_normal(int(rack_mask.sum())) * steering.noise_std[0]
        samples = np.full(n, np.nan)
        samples[rack_mask] = _quantize(rack[rack_mask] + bias + noise, steering.resolution)
    else:
        bias = float("nan")
        given = np.asarray(rack_samples, dtype=float)
        if given.shape == (n, 1):
            given = given[:, 0]
        if given.shape != (n,):
            raise SensorNoiseError(
                f"rack_samples must have shape ({n},) or ({n}, 1), got {given.shape}"
            )
        rack_mask = np.isfinite(given)
        if not rack_mask[0]:
            raise SensorNoiseError(
                f"rack_samples[0] = {float(given[0])!r}: the held input needs a sample at "
                "the first instant"
            )
        samples = given
    rack_measured = _hold(samples, rack_mask)

    estimate = specs.drive_torque
    torque_mask = _rows(estimate.sample_period_s, dt, n, "'drive_torque'")
    gain = float(torque_stream.standard_normal() * estimate.gain_std)
    offset = float(torque_stream.standard_normal() * estimate.offset_std_N_m)
    torque_samples = _quantize((1.0 + gain) * torque + offset, estimate.resolution_N_m)
    torque_estimate = _hold(torque_samples, torque_mask)
    return MeasuredInputs(
        time=_frozen(t.copy()),
        rack_m=_frozen(rack_measured),
        torque_N_m=_frozen(torque_estimate),
        rack_bias_m=bias,
        torque_gain_error=gain,
        torque_offset_N_m=offset,
    )
