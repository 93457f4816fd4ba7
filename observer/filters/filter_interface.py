"""The online interface every state observer of this package offers.

One sample in, one estimate out::

    estimate = observer.update(t, y, u)    # y: {sensor: values} present at t; u: the model's inputs

so that the same object serves a recorded run (:func:`observer.observer_run.run_observer`,
the studies) and a live sensor stream. ``y`` maps the names of the observer's sensors
(:mod:`observer.sensors`) to their values at ``t``; a sensor that did not sample at ``t``
is absent (multirate sensors), a missing channel is NaN, ``None`` or ``{}`` is a
predict-only step, and an observer with a single sensor also takes a bare array (the
paper's 14 channels). The time step is fixed: ``t`` must be one ``dt`` after the last
estimate. ``u`` goes to the model's ``set_inputs(t, u)`` (the car's rack and torque,
:mod:`observer.car.inputs`).

What an update guarantees (:class:`observer.filters.ekf.EKFObserver`,
:class:`observer.filters.ekf.TwoSizeObserver`, :class:`observer.filters.unscented.UnscentedObserver`):

* a malformed sample (an unknown sensor, a value of the wrong size, a time stamp off the
  grid) raises :class:`MeasurementError` naming it and changes nothing;
* a channel that is not finite, or whose innovation fails the chi-square gate
  (:class:`InnovationGate`), is not used for that step; the :class:`Estimate` names it
  and says why (:class:`Rejection`);
* every :class:`Estimate` carries the innovation of the channels present, its
  covariance, the standardized innovations and the normalized innovation squared (NIS);
* an update is atomic: if it raises, the time, the estimate and P are exactly as before.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cache
from typing import Protocol

import numpy as np
from scipy.stats import chi2

from observer.natural.matrix_r import KinematicState, MatrixR
from observer.sensors.measurement import MeasurementError  # noqa: F401  (the interface's error)


@dataclass(frozen=True)
class InnovationGate:
    """Per-channel chi-square gate on the standardized innovation.

    Channel ``i`` is rejected for a step when ``nu_i^2 / S_ii`` exceeds the chi-square
    (one degree of freedom) quantile of ``1 - false_alarm``: a correct filter with
    Gaussian errors rejects a good sample with probability ``false_alarm``. The default,
    1e-7, is a 5.3-sigma gate: it never trips on the clean default run of the car
    (``studies.sensor_faults`` measures the largest standardized innovation there).
    ``enabled=False`` uses every finite channel.
    """

    false_alarm: float = 1e-7
    enabled: bool = True

    def __post_init__(self) -> None:
        if not (0.0 < self.false_alarm < 1.0):
            raise ValueError(f"false_alarm = {self.false_alarm!r} must be in (0, 1)")

    @property
    def sigmas(self) -> float:
        """The gate as a bound on ``|nu_i| / sqrt(S_ii)``."""
        return _gate_sigmas(self.false_alarm)


@cache
def _gate_sigmas(false_alarm: float) -> float:
    """``sqrt`` of the chi-square (1 dof) quantile of ``1 - false_alarm`` (scipy takes 0.1 ms: once)."""
    return float(np.sqrt(chi2.isf(false_alarm, 1)))


@dataclass(frozen=True)
class Rejection:
    """A channel left out of one update, and why."""

    channel: int
    name: str
    reason: str


@dataclass(frozen=True)
class Innovation:
    """The innovation of one update, over the channels present (finite) in the sample.

    ``value = y - h(x-)`` against the model's prediction ``x-`` for this instant,
    ``covariance = S = C P- C^T + R_d`` with ``R_d`` the per-sample measurement covariance,
    ``standardized = value / sqrt(diag S)``; ``accepted`` marks the channels that passed
    the gate, and ``nis = nu_A^T S_AA^{-1} nu_A`` over them (chi-square with
    ``accepted.sum()`` degrees of freedom for a consistent filter).
    """

    channels: np.ndarray
    value: np.ndarray
    covariance: np.ndarray
    standardized: np.ndarray
    accepted: np.ndarray
    nis: float
    names: tuple[str, ...] = ()     # of every channel of the sample (``channels`` index them)

    @property
    def dof(self) -> int:
        """Degrees of freedom of :attr:`nis`: the number of accepted channels."""
        return int(np.count_nonzero(self.accepted))


@dataclass(frozen=True)
class Estimate:
    """One observer output: time, independent positions and velocities, covariance,
    and what the update did with the sample.

    ``innovation`` is None for a predict-only step asked for by ``y=None``; ``rejected``
    names the channels left out; ``predict_only`` is True when no channel corrected the
    model (no sample, all rejected, or a measurement step whose Newton-Raphson failed and
    was retried without the measurement); ``notes`` says in words what happened beyond a
    plain update; ``correction_scale`` < 1 when the correction of this step was limited
    (the measurement covariance was inflated by its inverse).
    """

    t: float
    z: np.ndarray
    w: np.ndarray
    p: np.ndarray
    newton_iterations: int
    innovation: Innovation | None = None
    rejected: tuple[Rejection, ...] = ()
    predict_only: bool = False
    notes: tuple[str, ...] = ()
    correction_scale: float = 1.0
    parameters: np.ndarray = field(default_factory=lambda: np.zeros(0))   # estimated parameters (sensor biases)


class StateObserver(Protocol):
    """What a recording loop or a live stream needs of an observer.

    ``state`` is the full kinematic state of the current estimate (for the measured and
    recorded quantities), ``dw`` its independent accelerations, ``counters`` the work done
    (at least ``steps`` and ``newton_iterations``).
    """

    kinematics: MatrixR
    t: float
    z: np.ndarray
    w: np.ndarray
    dw: np.ndarray
    state: KinematicState
    counters: dict[str, int]

    def update(self, t: float, y: np.ndarray | None) -> Estimate: ...

    def run_deferred(self) -> bool:
        """Make the work the last update left for after its estimate; whether there was any."""
        ...


def check_time(t: float, t_last: float, dt: float) -> None:
    """A sample's time stamp must be ``t_last + dt`` (relative tolerance 1e-9); raises
    :class:`MeasurementError` naming it."""
    expected = t_last + dt
    if not math.isfinite(t) or abs(t - expected) > 1e-9 * max(1.0, abs(t)):
        raise MeasurementError(
            f"measurement at t = {t!r} s: expected the next sample at t = {expected:.9g} s "
            f"(fixed step {dt} s, time stamps must increase by it)"
        )


def check_measurement(t: float, y: np.ndarray | None, t_last: float, dt: float, size: int) -> np.ndarray | None:
    """Validate one sample before it reaches a filter.

    Parameters
    ----------
    t
        Time stamp of the sample; must be ``t_last + dt`` (relative tolerance 1e-9).
    y
        The sample: None (missing, a predict-only step) or ``size`` values, NaN for a
        missing channel (a non-finite channel is left out of the update and reported).
    t_last, dt
        Time of the last estimate and the fixed step.
    size
        Number of channels, n_i.

    Returns
    -------
    ``y`` as a float array, or None.

    Raises
    ------
    MeasurementError
        Naming the offending time stamp or shape.
    """
    check_time(t, t_last, dt)
    if y is None:
        return None
    try:
        y = np.asarray(y, dtype=float)
    except (TypeError, ValueError) as exc:
        raise MeasurementError(f"measurement at t = {t:.6f} s is not numeric: {exc}") from None
    if y.shape != (size,):
        raise MeasurementError(f"measurement at t = {t:.6f} s has shape {y.shape}, expected ({size},)")
    return y


def channel_names(names: Sequence[str] | None, size: int) -> tuple[str, ...]:
    """Names of the sensor channels, ``z[i]`` by default; their number must be ``size``."""
    if names is None:
        return tuple(f"z[{i}]" for i in range(size))
    names = tuple(str(n) for n in names)
    if len(names) != size:
        raise ValueError(f"{len(names)} channel names given for {size} channels")
    return names


def innovation(y: np.ndarray, predicted: np.ndarray, s_full: np.ndarray, gate: InnovationGate,
               names: Sequence[str]) -> tuple[Innovation, tuple[Rejection, ...]]:
    """Innovation of the finite channels of ``y`` against ``predicted``, gated per channel.

    Parameters
    ----------
    y
        The sample (NaN or Inf where a channel is missing).
    predicted
        ``h(x-)``, the model's prediction of every channel.
    s_full
        ``C P- C^T + R_d`` over every channel.
    gate
        The per-channel chi-square gate.
    names
        Channel names, for the rejections.
    """
    finite = np.isfinite(y)
    if finite.all():       # the usual case, without the copies of a subset
        present = np.arange(y.size)
        nu, s = y - predicted, s_full
    else:
        present = np.flatnonzero(finite)
        nu = y[present] - predicted[present]
        s = s_full[np.ix_(present, present)]
    standardized = nu / np.sqrt(np.diag(s))
    bound = gate.sigmas if gate.enabled else np.inf
    accepted = np.abs(standardized) <= bound
    acc = np.flatnonzero(accepted)
    if acc.size == present.size:
        nis = float(nu @ np.linalg.solve(s, nu)) if acc.size else 0.0
    else:
        nis = float(nu[acc] @ np.linalg.solve(s[np.ix_(acc, acc)], nu[acc])) if acc.size else 0.0
    innov = Innovation(present, nu, s, standardized, accepted, nis, tuple(names))
    return innov, gate_rejections(innov, bound)


def gate_rejections(innov: Innovation, bound: float) -> tuple[Rejection, ...]:
    """The channels of ``innov``'s sample left out, in channel order: those not present
    (a non-finite value) and those its gate ``bound`` (on ``|nu_i| / sqrt(S_ii)``) rejected."""
    if innov.channels.size == len(innov.names) and innov.accepted.all():
        return ()
    missing = np.setdiff1d(np.arange(len(innov.names)), innov.channels)
    rejected = [Rejection(int(i), innov.names[i], "non-finite value") for i in missing]
    for k in np.flatnonzero(~innov.accepted):
        i = int(innov.channels[k])
        rejected.append(Rejection(i, innov.names[i], f"gate: standardized innovation {innov.standardized[k]:+.3g} "
                                                     f"beyond +-{bound:.3g} (innovation {innov.value[k]:+.4g})"))
    rejected.sort(key=lambda r: r.channel)
    return tuple(rejected)


@cache
def _blas_libraries() -> tuple:
    """The BLAS libraries loaded in this process (threadpoolctl's controllers, found once)."""
    from threadpoolctl import ThreadpoolController
    return tuple(ThreadpoolController().select(user_api="blas").lib_controllers)


def find_blas_libraries() -> None:
    """Find the BLAS libraries of :func:`one_blas_thread` now: the search reads every loaded
    library (about 3 ms), so an observer makes it when it is built, not in its first update."""
    _blas_libraries()


class _OneBlasThread:
    """The context of :func:`one_blas_thread`: one per process, counting how deep it is entered.

    Only the outermost entry reads and sets the libraries' threads (and the outermost exit
    restores them); an entry inside another is a counter's step. A class rather than a
    generator: the context is entered once or twice per update.
    """

    def __init__(self) -> None:
        self._depth = 0
        self._changed: list[tuple] = []

    def __enter__(self) -> None:
        if self._depth == 0:
            changed = []
            try:
                for lib in _blas_libraries():
                    threads = lib.num_threads
                    if threads != 1:
                        lib.set_num_threads(1)
                        changed.append((lib, threads))
            except BaseException:
                for lib, threads in changed:
                    lib.set_num_threads(threads)
                raise
            self._changed = changed
        self._depth += 1

    def __exit__(self, *exc_info) -> bool:
        self._depth -= 1
        if self._depth == 0:
            changed, self._changed = self._changed, []
            for lib, threads in changed:
                lib.set_num_threads(threads)
        return False


_ONE_BLAS_THREAD = _OneBlasThread()


def one_blas_thread() -> _OneBlasThread:
    """Run the block with one BLAS thread (``with one_blas_thread(): ...``).

    The observers' matrices are small (at most a few hundred rows): a multithreaded BLAS
    only adds synchronization, and on a loaded machine a 36 x 36 solve took 2.3 ms
    instead of 4 us with two threads. Every ``update`` enters this itself, so a caller need
    not; the libraries are found once and only those not at one thread already are set
    and restored (threadpoolctl's ``limit`` context cost 50 us per update). Entered inside
    itself (a loop over the updates in one block, as :func:`observer.car.observe.observe_car`
    runs them) it costs nothing more: reading the libraries' threads took about 4 us per
    update and per deferred part.
    """
    return _ONE_BLAS_THREAD
