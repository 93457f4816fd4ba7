"""An observer that survives bad data: ``python -m studies.sensor_faults``.

The paper's observer (the in-house model with 100 kg more on the chassis, corrected by
the EKF of :mod:`observer.filters.ekf` with the Exudyn prototype's 14 position channels, one
sample per ``--dt``) on the default maneuver, fed sample by sample through
``observer.update(t, y)`` with faults put into a copy of the prototype's channels
(noise-free by default; ``--noise-seed N`` adds Gaussian noise of the sensor standard
deviations ``ObserverCovariances().sensor_std``, seeded ``numpy.random.Generator``).
The faults start at the sample nearest ``--fault-time`` (default 3 s):

* ``clean``: no fault; the reference. Always run (the other cases are compared with it).
  Reported: the largest |standardized innovation| per channel and the gate's rejections
  (the default gate is meant never to trip here);
* ``outlier_1m``, ``outlier_5cm``: +1 m, +5 cm on ``p1_z`` at one sample;
  ``outlier_1m_d_fl``: +1 m on ``d_fl`` at one sample;
* ``bias_5cm``: +5 cm on ``p1_z`` for 2 s;
* ``drift``: ``p1_z`` drifting at 1 cm/s for 4 s, then removed;
* ``stuck``: ``d_fl`` frozen at its value at the fault time for 2 s;
* ``dropouts``: every channel of every sample missing (NaN) with probability 0.1 over
  the whole run (``--seed``);
* ``blackout``: no sample at all (``y=None``) for 100 ms;
* ``wrong_start``: clean sensors, the observer started 5 cm high, rolled 2 deg and at
  1 m/s (:func:`observer.perturbed_start.perturbed_start`) with P0 that covers it
  (position std 0.05, velocity std 1).

Measured per case, against the prototype (the truth, noise-free):

* ``ran_to_end``; an exception out of ``update`` ends the case's run, is recorded (time,
  type, message) and reported, and the study goes on;
* ``detected``: the faulty channel rejected by the gate at least once in the fault
  window, and ``first_detection_delay_s`` from the fault onset. ``dropouts``: every
  missing channel reported as rejected ("non-finite value"); ``blackout``: every missing
  sample a predict-only step; ``clean``, ``wrong_start``: null (nothing to detect);
* the error (estimate - truth) of the case's channel (the faulty one; ``p1_z`` where no
  single channel is faulty) and of the body quantities, the chassis CoM height and
  Cardan roll and pitch (computed from the estimate's kinematic state, as
  :mod:`observer.car.simulate` records them), from the fault onset to the end (``wrong_start``:
  from the first sample; ``dropouts``, which last the whole run, and ``clean``: from the
  fault time, after the start's transient): max and RMS, beside the clean run's over the
  same window;
* ``recovery_time_s``: from the first sample after the fault until the channel's error
  stays, to the end of the run, within ``max(2 x the clean run's error envelope, the
  channel's sensor std)``; the envelope is the clean run's |error| maximum over a
  centred 0.1 s window. 0: it never left the bound; null: it is outside the bound at
  the end of the run (or the fault lasts to the end, or the run failed).
  ``settling_time_within_sensor_std_s``: the same with the sensor std alone as the bound;
* the observer's counters: gate rejections, predict-only steps, Newton failures,
  limited corrections; the rejections of every channel (count, first and last time),
  the channels the gate still rejects at the last sample and the channels whose error
  there exceeds their own recovery bound (a good channel locked out by the gate, or
  dragged off by the fault, shows there).

The cases run in parallel (``--jobs``, :class:`concurrent.futures.ProcessPoolExecutor`,
each worker builds its own observer). The prototype run comes from
:func:`studies.prototype_cache.prototype_run` (``--cache-dir``, ``--no-cache``).

Writes ``--out`` (default ``results/sensor_faults/``): ``summary.json`` (provenance,
parameters, per-case results under ``cases.<case>``), ``table.md`` (one row per case)
and ``figure.png`` (per case, the channel's |error| against time, log scale, fault
window shaded, gate rejections marked). ``--out`` must be a new or empty folder, or one
this study wrote (:mod:`studies.outputs`); it is checked before the runs. Exit code 2 on
bad input, 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing
import signal
import threading
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.ndimage import maximum_filter1d  # noqa: E402

from observer.car.model import build_car  # noqa: E402
from observer.car.covariances import ObserverCovariances  # noqa: E402
from observer.filters.filter_interface import InnovationGate  # noqa: E402
from observer.car.perturbed_start import perturbed_start  # noqa: E402
from observer.car.simulate import car_observer, model_static_state  # noqa: E402
from observer.metrics import error_metrics  # noqa: E402
from studies.cli import nonnegative_int, positive_float, positive_int, run_main  # noqa: E402
from studies.outputs import check_output_folder, study_output  # noqa: E402
from studies.prototype_cache import DEFAULT_CACHE, prototype_run  # noqa: E402
from studies.provenance import provenance, write_json  # noqa: E402
from vehicle.maneuver import load_maneuver  # noqa: E402
from vehicle.measurements import CHANNEL_NAMES, cardan_angles  # noqa: E402
from vehicle.parameters import MODEL_EXTRA_MASS_KG, load_parameters  # noqa: E402

STUDY = "studies.sensor_faults"
DEFAULT_OUT = Path("results/sensor_faults")
#: every file the study may write into ``--out``
OUTPUTS = ("summary.json", "table.md", "figure.png")
#: probability that a channel of a sample is missing in the ``dropouts`` case
DROPOUT_PROBABILITY = 0.1
#: the ``wrong_start`` case: displacement of the start and the P0 that covers it
WRONG_START = {"height_m": 0.05, "roll_rad": float(np.radians(2.0)), "speed_m_s": 1.0}
WRONG_START_P0 = {"initial_position_std": 0.05, "initial_velocity_std": 1.0}
#: recovery bound: max(ENVELOPE_FACTOR x clean envelope, floor = the channel's sensor std)
ENVELOPE_FACTOR = 2.0
#: width of the centred window of the clean run's error envelope, s
ENVELOPE_WINDOW_S = 0.1
#: the body quantities: name, unit, floor of their recovery bound (as the sensors' std: 1 mm, 1 mrad)
BODY = (("com_z", "m", 1e-3), ("roll", "rad", 1e-3), ("pitch", "rad", 1e-3))
#: what the ``update`` of a case may raise to end its run; anything it raises is a finding
#: of this study (recorded and reported), while KeyboardInterrupt still stops the study
RUN_ENDING = Exception


@dataclass(frozen=True)
class Fault:
    """A case: what is done to the sensors (or to the start).

    ``kind``: ``none``, ``outlier`` (``size`` added at one sample), ``bias`` (``size``
    added over ``duration_s``), ``drift`` (``size`` per second from the onset, over
    ``duration_s``), ``stuck`` (held at the onset value over ``duration_s``),
    ``dropouts`` (channels missing at random, the whole run), ``blackout`` (no sample over
    ``duration_s``), ``wrong_start``.
    """

    name: str
    kind: str
    channel: str | None = None
    size: float = 0.0
    duration_s: float = 0.0
    description: str = ""

    @property
    def watched(self) -> str:
        """The channel whose error is reported: the faulty one, else ``p1_z``."""
        return self.channel or "p1_z"


FAULTS: dict[str, Fault] = {f.name: f for f in (
    Fault("clean", "none", description="no fault (the reference)"),
    Fault("outlier_1m", "outlier", "p1_z", 1.0, description="+1 m on p1_z at one sample"),
    Fault("outlier_5cm", "outlier", "p1_z", 0.05, description="+5 cm on p1_z at one sample"),
    Fault("outlier_1m_d_fl", "outlier", "d_fl", 1.0, description="+1 m on d_fl at one sample"),
    Fault("bias_5cm", "bias", "p1_z", 0.05, 2.0, "+5 cm on p1_z for 2 s"),
    Fault("drift", "drift", "p1_z", 0.01, 4.0, "p1_z drifting at 1 cm/s for 4 s, then removed"),
    Fault("stuck", "stuck", "d_fl", 0.0, 2.0, "d_fl frozen at its value at the fault time for 2 s"),
    Fault("dropouts", "dropouts", description=f"each channel of each sample missing (NaN) with probability "
                                              f"{DROPOUT_PROBABILITY}, whole run"),
    Fault("blackout", "blackout", duration_s=0.1, description="no sample (y=None) for 100 ms"),
    Fault("wrong_start", "wrong_start", description="start 5 cm high, 2 deg roll, 1 m/s, P0 covering it; "
                                                    "clean sensors"),
)}
CASES = tuple(FAULTS)


@dataclass(frozen=True)
class CaseInput:
    """Everything a worker needs to run one case (picklable: files, arrays, numbers)."""

    fault: Fault
    params_file: str
    maneuver_file: str
    dt: float
    t0: float
    times: np.ndarray          # (N,) t_1 .. t_N
    samples: np.ndarray        # (N, 14) with the fault; NaN = missing channel
    sample_present: np.ndarray  # (N,) False: y=None


@dataclass(frozen=True)
class Failure:
    """An exception that ended a case's run."""

    time_s: float
    step: int
    type: str
    message: str


@dataclass(frozen=True)
class CaseTrack:
    """One case's run, per step t_1 .. t_N (NaN / False after a failure)."""

    name: str
    z: np.ndarray              # (N, 14) the estimate's channels
    body: np.ndarray           # (N, 3) com_z, roll, pitch of the estimate
    gate_rejected: np.ndarray  # (N, 14) rejected by the gate
    missing_reported: np.ndarray  # (N, 14) reported rejected as "non-finite value"
    predict_only: np.ndarray   # (N,)
    no_innovation: np.ndarray  # (N,) the estimate has no innovation (y=None)
    correction_scale: np.ndarray  # (N,)
    nis: np.ndarray            # (N,) NaN where there is no innovation
    standardized: np.ndarray   # (N, 14) |standardized innovation|, NaN where absent
    steps_done: int
    failure: Failure | None
    counters: dict
    cpu_s: float


@dataclass(frozen=True)
class Window:
    """Sample indices of a case's fault: onset ``start``, first sample after it ``end``."""

    start: int
    end: int

    @property
    def samples(self) -> int:
        return self.end - self.start


# ------------------------------------------------------------------------------ faults
def fault_window(fault: Fault, onset: int, n: int, dt: float) -> Window | None:
    """The fault's samples among ``n`` with the onset at index ``onset``; None for ``clean``.

    A fault longer than the run is cut at its end (the study refuses one, :func:`_check_args`).
    """
    if fault.kind == "none":
        return None
    if fault.kind in ("dropouts", "wrong_start"):
        return Window(0, n if fault.kind == "dropouts" else 0)
    length = 1 if fault.kind == "outlier" else int(round(fault.duration_s / dt))
    return Window(onset, min(onset + length, n))


def apply_fault(fault: Fault, measured: np.ndarray, window: Window | None, dt: float,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The samples fed to the observer: a copy of ``measured`` with the fault.

    Parameters
    ----------
    fault
        The case.
    measured
        ``(N, 14)`` channels at t_1 .. t_N (the prototype's, with noise if asked for).
    window
        The fault's samples (:func:`fault_window`).
    dt
        The step (the drift's time base).
    rng
        The random source of the dropouts.

    Returns
    -------
    samples, present
        ``(N, 14)`` values (NaN: missing channel) and ``(N,)`` False where no sample is fed.
    """
    samples = np.array(measured, dtype=float, copy=True)
    present = np.ones(len(samples), dtype=bool)
    if window is None or fault.kind == "wrong_start":
        return samples, present
    s = slice(window.start, window.end)
    k = CHANNEL_NAMES.index(fault.channel) if fault.channel else None
    if fault.kind in ("outlier", "bias"):
        samples[s, k] += fault.size
    elif fault.kind == "drift":
        samples[s, k] += fault.size * dt * np.arange(window.samples)
    elif fault.kind == "stuck":
        samples[s, k] = measured[window.start, k]
    elif fault.kind == "dropouts":
        samples[rng.random(samples.shape) < DROPOUT_PROBABILITY] = np.nan
    elif fault.kind == "blackout":
        present[s] = False
    else:
        raise ValueError(f"fault kind {fault.kind!r} of case {fault.name!r} is not known")
    return samples, present


# ------------------------------------------------------------------------------ running a case
def _chassis_body(car, state) -> np.ndarray:
    """CoM height and rotation matrix (flattened) of the chassis in a kinematic state."""
    q, chassis = state.q, car.chassis
    o = chassis.origin
    a = np.column_stack([q[s:s + 3] for s in chassis.axes])
    com = q[o:o + 3] + a @ np.asarray(chassis.com_local)
    return np.concatenate([[com[2]], a.ravel()])


def _observer_for(inp: CaseInput):
    """The case's car and observer: the model (+100 kg) at rest, or the wrong start."""
    params = load_parameters(inp.params_file, variant="model")
    maneuver = load_maneuver(inp.maneuver_file)
    if inp.fault.kind != "wrong_start":
        return car_observer(params, maneuver, inp.dt, inp.t0, ObserverCovariances(dt=inp.dt))
    car = build_car(params)
    z0, w0 = perturbed_start(car, model_static_state(car), **WRONG_START)
    cov = ObserverCovariances(dt=inp.dt, **WRONG_START_P0)
    return car_observer(params, maneuver, inp.dt, inp.t0, cov, z0=z0, w0=w0)


def run_case(inp: CaseInput) -> CaseTrack:
    """Feed the case's samples through ``observer.update`` and record every estimate.

    An exception out of ``update`` ends the run; it is recorded in the track
    (:class:`Failure`), and the arrays stay NaN / False from that step on.
    """
    car, obs = _observer_for(inp)
    n, ni = len(inp.times), len(CHANNEL_NAMES)
    z, body = np.full((n, ni), np.nan), np.full((n, 10), np.nan)
    gate, missing = np.zeros((n, ni), dtype=bool), np.zeros((n, ni), dtype=bool)
    predict_only, no_innovation = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    scale, nis, standardized = np.full(n, np.nan), np.full(n, np.nan), np.full((n, ni), np.nan)
    failure = None
    cpu0 = time.process_time()
    for k in range(n):
        t = float(inp.times[k])
        y = inp.samples[k] if inp.sample_present[k] else None
        try:
            est = obs.update(t, y)
        except RUN_ENDING as exc:
            failure = Failure(t, k + 1, type(exc).__name__, str(exc))
            break
        z[k] = est.z
        body[k] = _chassis_body(car, obs.state)
        for r in est.rejected:
            (missing if r.reason == "non-finite value" else gate)[k, r.channel] = True
        predict_only[k], no_innovation[k] = est.predict_only, est.innovation is None
        scale[k] = est.correction_scale
        if est.innovation is not None:
            nis[k] = est.innovation.nis
            standardized[k, est.innovation.channels] = np.abs(est.innovation.standardized)
    cpu = time.process_time() - cpu0
    steps_done = n if failure is None else failure.step - 1
    rot = body[:, 1:].reshape(n, 3, 3)
    angles = np.full((n, 2), np.nan)
    if steps_done:
        angles[:steps_done] = cardan_angles(rot[:steps_done])[:, :2]
    return CaseTrack(inp.fault.name, z, np.column_stack([body[:, 0], angles]), gate, missing, predict_only,
                     no_innovation, scale, nis, standardized, steps_done, failure, dict(obs.counters), cpu)


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """SIGINT ignored in the block (main thread only): processes started there inherit it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def run_cases(inputs: Sequence[CaseInput], jobs: int) -> dict[str, CaseTrack]:
    """Every case, ``jobs`` at a time in worker processes (in this process if ``jobs == 1``).

    The workers (spawned: fresh interpreters, no fork of a process that may hold BLAS
    threads) ignore SIGINT; a Ctrl-C reaches this process, which stops them and raises
    KeyboardInterrupt (:func:`studies.cli.run_main`: exit code 130).
    """
    tracks: dict[str, CaseTrack] = {}

    def done(track: CaseTrack) -> None:
        tracks[track.name] = track
        how = "ran to the end" if track.failure is None else f"FAILED at t = {track.failure.time_s:.3f} s"
        print(f"  {track.name}: {how}, CPU {track.cpu_s:.1f} s", flush=True)

    if jobs == 1 or len(inputs) == 1:
        for inp in inputs:
            done(run_case(inp))
        return {inp.fault.name: tracks[inp.fault.name] for inp in inputs}
    pool = ProcessPoolExecutor(max_workers=min(jobs, len(inputs)), mp_context=multiprocessing.get_context("spawn"))
    futures = []
    try:
        with _sigint_ignored():          # the workers are started by the submits
            futures = [pool.submit(run_case, inp) for inp in inputs]
        for future in as_completed(futures):
            done(future.result())
    except BaseException:
        for future in futures:
            future.cancel()
        for worker in multiprocessing.active_children():   # this study starts no other processes
            worker.terminate()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return {inp.fault.name: tracks[inp.fault.name] for inp in inputs}


# ------------------------------------------------------------------------------ metrics
def _stats(estimate: np.ndarray, truth: np.ndarray, times: np.ndarray, since_s: float,
           until_s: float | None = None) -> dict:
    """Max |d| and RMS of ``d = estimate - truth`` over ``since_s <= t <= until_s``.

    ``max = max |d|``, ``rms = sqrt(mean(d**2))`` over the samples where the estimate
    is finite (it is NaN after a failed run), ``samples`` of them; None where there are
    none (:func:`observer.metrics.error_metrics` with ``nan="omit"``).
    """
    m = error_metrics(estimate, truth, times, since_s=since_s, until_s=until_s, names="error", nan="omit")["error"]
    return {"max": m.max_abs, "rms": m.rms, "samples": m.n}


def _finite(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


def recovery_bound(clean_abs_err: np.ndarray, floor: float | np.ndarray, dt: float) -> np.ndarray:
    """``max(ENVELOPE_FACTOR x envelope, floor)``; the envelope: clean |error| max over a centred window.

    ``clean_abs_err`` is ``(N,)`` or ``(N, channels)`` (then ``floor`` has one value per channel).
    """
    size = max(1, int(round(ENVELOPE_WINDOW_S / dt)) | 1)
    finite = np.isfinite(clean_abs_err)
    envelope = maximum_filter1d(np.where(finite, clean_abs_err, 0.0), size=size, axis=0, mode="nearest")
    bound = np.maximum(ENVELOPE_FACTOR * envelope, np.asarray(floor, dtype=float))
    bound[~finite] = np.nan        # no bound where the clean run failed: never "within" it
    return bound


def recovery_time(times: np.ndarray, abs_err: np.ndarray, bound: np.ndarray, first_after: int) -> float | None:
    """Time from sample ``first_after`` until ``abs_err`` stays within ``bound`` to the end.

    0 if it is within the bound throughout; None if it is outside at the last sample (or
    there is no sample after the fault, or an error or bound is not finite at the end).
    """
    if first_after >= len(times):
        return None
    ok = abs_err[first_after:] <= bound[first_after:]      # NaN and inf compare False
    if not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    k = first_after if bad.size == 0 else first_after + int(bad[-1]) + 1
    return float(times[k] - times[first_after])


def _detection(fault: Fault, track: CaseTrack, window: Window | None, samples: np.ndarray, present: np.ndarray,
               times: np.ndarray) -> dict:
    """``detected``, the rule used, and the delay (module docstring)."""
    if fault.kind in ("none", "wrong_start"):
        return {"detected": None, "first_detection_delay_s": None,
                "rule": "nothing to detect (clean sensors)"}
    done = track.steps_done
    if fault.kind != "dropouts" and done <= window.start:
        return {"detected": None, "first_detection_delay_s": None, "rule": "the run ended before the fault"}
    if fault.kind == "dropouts":
        nan = ~np.isfinite(samples[:done]) & present[:done, None]
        reported = track.missing_reported[:done]
        return {"detected": bool(np.array_equal(nan, reported)), "first_detection_delay_s": None,
                "missing_channels": int(nan.sum()), "missing_reported": int((nan & reported).sum()),
                "rule": "every missing (NaN) channel reported as rejected, 'non-finite value', and no other"}
    if fault.kind == "blackout":
        s = slice(window.start, min(window.end, done))
        ok = bool(np.all(track.predict_only[s] & track.no_innovation[s]))
        return {"detected": ok, "first_detection_delay_s": 0.0 if ok else None,
                "rule": "every missing sample (y=None) gave a predict-only estimate without innovation"}
    k = CHANNEL_NAMES.index(fault.channel)
    hits = np.flatnonzero(track.gate_rejected[window.start:min(window.end, done), k])
    delay = float(times[window.start + hits[0]] - times[window.start]) if hits.size else None
    return {"detected": bool(hits.size), "first_detection_delay_s": delay,
            "rule": f"{fault.channel} rejected by the gate at least once in the fault window"}


def case_metrics(fault: Fault, track: CaseTrack, clean: CaseTrack, window: Window | None, onset: int,
                 truth: np.ndarray, truth_body: np.ndarray, inp: CaseInput, bounds: np.ndarray,
                 sensor_std: Sequence[float]) -> dict:
    """Everything the summary says about one case (module docstring).

    Parameters
    ----------
    fault, track, window
        The case, its run and its fault's samples.
    clean
        The clean run (the comparison).
    onset
        Index of the fault-time sample (the clean case's window starts there).
    truth, truth_body
        The prototype's channels and body quantities at t_1 .. t_N.
    inp
        The case's input (times, samples fed).
    bounds
        ``(N, 14)`` the recovery bound of every channel (:func:`recovery_bound`).
    sensor_std
        The sensors' standard deviations (the floor of the bounds).
    """
    times = inp.times
    k = CHANNEL_NAMES.index(fault.watched)
    bound = bounds[:, k]
    # dropouts last the whole run: their errors, like the clean run's, from the fault time (after the start)
    start = onset if window is None or fault.kind == "dropouts" else window.start
    err = track.z[:, k] - truth[:, k]
    out: dict = {
        "description": fault.description,
        "channel": fault.watched,
        "faulty_channel": fault.channel,
        "ran_to_end": track.failure is None,
        "failure": None if track.failure is None else asdict(track.failure),
        "steps_done": track.steps_done,
        "cpu_time_s": track.cpu_s,
        "window": None if window is None else {
            "onset_s": float(times[window.start]) if window.samples else float(inp.t0),
            "last_faulty_sample_s": float(times[window.end - 1]) if window.samples else None,
            "samples": window.samples},
        "errors_from_onset_s": float(times[start]),
    }
    out |= _detection(fault, track, window, inp.samples, inp.sample_present, times)
    since = float(times[start])
    errors = {fault.watched: {**_stats(track.z[:, k], truth[:, k], times, since),
                              "clean": _stats(clean.z[:, k], truth[:, k], times, since)}}
    first_after = start if window is None or fault.kind == "wrong_start" else window.end
    applicable = window is not None and fault.kind != "dropouts" and track.failure is None
    for j, (name, unit, floor) in enumerate(BODY):
        body_err = track.body[:, j] - truth_body[:, j]
        clean_body_err = clean.body[:, j] - truth_body[:, j]
        errors[name] = {**_stats(track.body[:, j], truth_body[:, j], times, since),
                        "clean": _stats(clean.body[:, j], truth_body[:, j], times, since), "unit": unit}
        body_bound = recovery_bound(np.abs(clean_body_err), floor, inp.dt)
        errors[name]["recovery_time_s"] = (recovery_time(times, np.abs(body_err), body_bound, first_after)
                                           if applicable else None)
    errors[fault.watched]["unit"] = "m"
    out["errors"] = errors
    if window is not None and window.samples:
        out["max_error_in_window"] = _stats(track.z[:, k], truth[:, k], times, float(times[window.start]),
                                            float(times[window.end - 1]))["max"]
        out["error_at_last_faulty_sample"] = _finite(abs(err[window.end - 1]))
    if not applicable:
        out["recovery_time_s"] = out["settling_time_within_sensor_std_s"] = None
        out["recovery_note"] = ("no fault" if window is None else "the fault lasts the whole run"
                                if fault.kind == "dropouts" else "the run failed")
    else:
        out["recovery_time_s"] = recovery_time(times, np.abs(err), bound, first_after)
        out["settling_time_within_sensor_std_s"] = recovery_time(
            times, np.abs(err), np.full(len(times), float(sensor_std[k])), first_after)
        out["recovery_note"] = ("measured from the first sample after the fault, "
                                f"t = {times[min(first_after, len(times) - 1)]:.3f} s"
                                + ("" if out["recovery_time_s"] is not None else
                                   f"; outside the bound at the end (|error| {abs(err[-1]):.3g} m, "
                                   f"bound {bound[-1]:.3g} m)"))
    done = track.steps_done
    within = np.abs(err[start:done]) <= bound[start:done]
    out["within_bound_fraction_from_onset"] = float(within.mean()) if within.size else None
    after = slice(first_after, done)
    gate_k = track.gate_rejected[:, k]
    out["gate_rejections_of_channel"] = {
        "in_window": int(gate_k[window.start:window.end].sum()) if window is not None else 0,
        "window_samples": window.samples if window is not None else 0,
        "after_window": int(gate_k[after].sum()) if window is not None else int(gate_k.sum()),
        "last_s": _finite(times[np.flatnonzero(gate_k)[-1]]) if gate_k.any() else None,
    }
    out["gate_rejections_by_channel"] = _rejections_by_channel(track.gate_rejected[:done], times)
    out |= _state_at_end(track, truth, bounds)
    if window is not None and window.samples:
        limited = track.correction_scale[window.start:min(window.end, done)]
        out["limited_corrections_in_window"] = int(np.count_nonzero(limited < 1.0))
    out["max_abs_standardized_innovation"] = _max_standardized(track.standardized[:done])
    out["max_abs_standardized_innovation_from_onset"] = _max_standardized(track.standardized[start:done])
    nis = track.nis[np.isfinite(track.nis)]
    out["nis"] = {"max": _finite(nis.max()) if nis.size else None, "mean": _finite(nis.mean()) if nis.size else None}
    scale = track.correction_scale[:done]
    out["min_correction_scale"] = _finite(scale.min()) if scale.size else None
    out["predict_only_steps"] = int(track.predict_only.sum())
    out["counters"] = track.counters
    return out


def _max_standardized(standardized: np.ndarray) -> dict:
    """Largest |standardized innovation| per channel (None where the channel never had one)."""
    return {name: _finite(np.nanmax(standardized[:, j])) if np.isfinite(standardized[:, j]).any() else None
            for j, name in enumerate(CHANNEL_NAMES)}


def _rejections_by_channel(gate_rejected: np.ndarray, times: np.ndarray) -> dict:
    """Per channel the gate rejected: how often, first and last time."""
    out = {}
    for j, name in enumerate(CHANNEL_NAMES):
        hits = np.flatnonzero(gate_rejected[:, j])
        if hits.size:
            out[name] = {"count": int(hits.size), "first_s": float(times[hits[0]]), "last_s": float(times[hits[-1]])}
    return out


def _state_at_end(track: CaseTrack, truth: np.ndarray, bounds: np.ndarray) -> dict:
    """Channels locked out by the gate at the last sample, and channels off their bound there."""
    if track.failure is not None or track.steps_done == 0:
        return {"rejected_at_end": None, "channels_off_at_end": None}
    last = track.steps_done - 1
    err = np.abs(track.z[last] - truth[last])
    off = {name: {"abs_error": float(err[j]), "bound": float(bounds[last, j])}
           for j, name in enumerate(CHANNEL_NAMES) if not err[j] <= bounds[last, j]}
    return {"rejected_at_end": [CHANNEL_NAMES[j] for j in np.flatnonzero(track.gate_rejected[last])],
            "channels_off_at_end": off}


# ------------------------------------------------------------------------------ outputs
def _mm(value: float | None, scale: float = 1e3, fmt: str = ".3g") -> str:
    return "-" if value is None else format(scale * value, fmt)


def _yes_no(value: bool | None) -> str:
    return "n/a" if value is None else ("yes" if value else "**no**")


def _other_channels(c: dict) -> str:
    """The table's note on channels other than the case's: locked out or off at the end."""
    if c["rejected_at_end"] is None:
        return "-"
    parts = []
    locked = [n for n in c["rejected_at_end"] if n != c["faulty_channel"]]
    if locked:
        parts.append("**rejected at the end: " + ", ".join(locked) + "**")
    off = {n: v for n, v in c["channels_off_at_end"].items() if n != c["faulty_channel"]}
    if off:
        parts.append("**off at the end: " + ", ".join(f"{n} {v['abs_error']:.3g}" for n, v in off.items()) + "**")
    return "; ".join(parts) or "none"


def table(summary: dict) -> str:
    """``table.md``: one row per case."""
    lines = ["| case | channel | detected | first detection delay (ms) | max error from onset (mm) "
             "| RMS error from onset (mm) | clean, same window: max / RMS (mm) | recovery time (s) "
             "| within sensor std after (s) | max CoM z error (mm) | max roll / pitch error (mrad) "
             "| CoM z / roll / pitch recovery (s) | ran to end "
             "| gate rejections: channel in window / after / all channels | predict-only steps | Newton failures "
             "| other channels at the end |",
             "|---" * 17 + "|"]
    for name, c in summary["cases"].items():
        e, ce = c["errors"][c["channel"]], c["errors"][c["channel"]]["clean"]
        g = c["gate_rejections_of_channel"]
        applicable = c["window"] is not None and name != "dropouts" and c["ran_to_end"]
        rec = [("n/a" if not applicable else "**never**") if v is None else f"{v:.3f}"
               for v in (c["recovery_time_s"], c["settling_time_within_sensor_std_s"])]
        ran = "yes" if c["ran_to_end"] else f"**no** (t = {c['failure']['time_s']:.3f} s)"
        b = c["errors"]
        body_rec = " / ".join(("n/a" if not applicable else "**never**") if b[q]["recovery_time_s"] is None
                              else f"{b[q]['recovery_time_s']:.3f}" for q in ("com_z", "roll", "pitch"))
        lines.append(
            f"| {name} | {c['channel']} | {_yes_no(c['detected'])} | {_mm(c['first_detection_delay_s'], fmt='.0f')} "
            f"| {_mm(e['max'])} | {_mm(e['rms'])} | {_mm(ce['max'])} / {_mm(ce['rms'])} | {rec[0]} | {rec[1]} "
            f"| {_mm(b['com_z']['max'])} | {_mm(b['roll']['max'])} / {_mm(b['pitch']['max'])} | {body_rec} | {ran} "
            f"| {g['in_window']} / {g['after_window']} / {c['counters'].get('rejected_channels', 0)} "
            f"| {c['predict_only_steps']} | {c['counters'].get('newton_failures', 0)} | {_other_channels(c)} |")
    p = summary["parameters"]
    lines += ["", (f"Model +{p['model_extra_mass_kg']:g} kg, EKF with the prototype's 14 channels "
                   f"({'noise-free' if p['noise_seed'] is None else 'noise seed ' + str(p['noise_seed'])}), "
                   f"dt = {p['dt']:g} s, {p['t_end_s']:g} s of the maneuver, faults at t = {p['fault_onset_s']:g} s; "
                   f"gate +-{p['gate']['sigmas']:.3g} sigma (false alarm {p['gate']['false_alarm']:g})."),
              ("Errors are estimate - prototype from the fault onset (wrong start: from the first sample; clean and "
               "dropouts: from the fault time) to the end. Recovery: from the first sample after the fault until the "
               f"error stays within max({ENVELOPE_FACTOR:g} x the clean run's error envelope ({ENVELOPE_WINDOW_S:g} s "
               "window), the channel's sensor std); 'within sensor std after': until it stays within the sensor std "
               "alone. 'detected': the faulty channel rejected by the gate in the fault window; dropouts: every "
               "missing channel reported; blackout: every missing sample predict-only. Gate rejections 'all "
               "channels': the observer's counter, every channel, every step. 'Other channels at the end': channels "
               "other than the faulty one that the gate rejects at the last sample, or whose error there (m or "
               "the channel's unit) exceeds their own recovery bound. Body quantities (chassis CoM height, "
               "Cardan roll and pitch) from the estimate's kinematic state; their recovery bound has a floor of "
               "1 mm / 1 mrad.")]
    return "\n".join(lines) + "\n"


def figure(summary: dict, tracks: dict[str, CaseTrack], times: np.ndarray, truth: np.ndarray, bounds: np.ndarray):
    """Per case: |error| of its channel (log scale) against the clean run's, fault window shaded.

    Channels other than the faulty one that end off their bound are drawn too.
    """
    names = list(tracks)
    ncols = 2
    nrows = (len(names) + ncols - 1) // ncols
    fig, axes = plt.subplots(nrows, ncols, figsize=(13, 2.6 * nrows + 0.6), sharex=True, squeeze=False)
    floor = 1e-7   # mm, for the log scale
    for ax, name in zip(axes.ravel(), names):
        c, track = summary["cases"][name], tracks[name]
        k = CHANNEL_NAMES.index(c["channel"])
        err = np.abs(track.z[:, k] - truth[:, k]) * 1e3
        if name != "clean":
            clean_err = np.abs(tracks["clean"].z[:, k] - truth[:, k]) * 1e3
            ax.semilogy(times, np.maximum(clean_err, floor), color="0.6", lw=0.8, label="clean")
        ax.semilogy(times, np.maximum(err, floor), color="tab:blue", lw=0.9, label=f"{name}: {c['channel']}")
        ax.semilogy(times, bounds[:, k] * 1e3, color="k", lw=0.6, ls="--", label="recovery bound")
        for other in (c["channels_off_at_end"] or {}):
            if other != c["channel"]:
                j = CHANNEL_NAMES.index(other)
                ax.semilogy(times, np.maximum(np.abs(track.z[:, j] - truth[:, j]) * 1e3, floor), lw=0.9,
                            color="tab:green", label=f"{other} (off at the end)")
        w = c["window"]
        if w is not None and w["samples"] and name != "dropouts":
            if w["samples"] == 1:
                ax.axvline(w["onset_s"], color="tab:orange", lw=2, alpha=0.5, label="fault")
            else:
                ax.axvspan(w["onset_s"], w["last_faulty_sample_s"], color="tab:orange", alpha=0.2, label="fault")
        for j, y, color in ((k, 0.04, "tab:red"), *((CHANNEL_NAMES.index(o), 0.09, "tab:green")
                                                      for o in c["gate_rejections_by_channel"] if o != c["channel"])):
            rejected = np.flatnonzero(track.gate_rejected[:, j])
            if rejected.size:
                ax.plot(times[rejected], np.full(rejected.size, y), "|", color=color, ms=6,
                        transform=ax.get_xaxis_transform(), label=f"{CHANNEL_NAMES[j]} rejected by the gate")
        po = np.flatnonzero(track.predict_only)
        if po.size:
            ax.plot(times[po], np.full(po.size, 0.14), "|", color="tab:purple", ms=6,
                    transform=ax.get_xaxis_transform(), label="predict-only step")
        if track.failure is not None:
            ax.axvline(track.failure.time_s, color="k", lw=1.5, label="run failed")
        rec = c["recovery_time_s"]
        title = f"{name}: |{c['channel']} error|"
        if rec is not None:
            title += f", recovery {rec:.3f} s"
        elif c["window"] is not None and name != "dropouts":
            title += ", not recovered"
        ax.set_title(title, fontsize=9)
        ax.set_ylabel("mm (angles: mrad)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=6, loc="upper right", ncols=2)
    for ax in axes.ravel()[len(names):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.suptitle("Observer (model +100 kg, EKF) against the prototype, faulty sensors", fontsize=11)
    fig.tight_layout()
    return fig


# ------------------------------------------------------------------------------ the study
def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m studies.sensor_faults", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--params", type=Path, default=None, help="parameter file of the prototype (the model: +100 kg)")
    ap.add_argument("--maneuver", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--t-end", type=positive_float, default=8.0, help="end time, s (default 8)")
    ap.add_argument("--dt", type=positive_float, default=1e-3, help="fixed time step, s (default 0.001)")
    ap.add_argument("--fault-time", type=positive_float, default=3.0, help="onset of the faults, s (default 3)")
    ap.add_argument("--cases", nargs="+", choices=CASES, default=list(CASES), metavar="CASE",
                    help=f"cases to run (default all: {', '.join(CASES)}); clean is always run, as the reference")
    ap.add_argument("--jobs", type=positive_int, default=2, help="cases run in parallel (default 2)")
    ap.add_argument("--seed", type=nonnegative_int, default=1, help="seed of the dropouts (default 1)")
    ap.add_argument("--noise-seed", type=nonnegative_int, default=None,
                    help="add Gaussian sensor noise of the sensor standard deviations, with this seed "
                         "(default: noise-free sensors)")
    ap.add_argument("--no-cache", action="store_true",
                    help="run the prototype even if a cached run matches, and refresh the cache entry")
    ap.add_argument("--cache-dir", type=Path, default=DEFAULT_CACHE, help="where the prototype run is cached")
    return ap.parse_args(argv)


def _check_args(args: argparse.Namespace, cases: Sequence[str]) -> None:
    """Refuse a step, horizon or fault time that the cases cannot use; the message names the option."""
    if not (0.0 < args.dt <= 0.01):
        raise ValueError(f"--dt = {args.dt!r} s must be in (0, 0.01]")
    if args.t_end < 2 * args.dt:
        raise ValueError(f"--t-end = {args.t_end!r} s must cover at least two steps of {args.dt} s")
    if args.fault_time < args.dt:
        raise ValueError(f"--fault-time = {args.fault_time!r} s must be at least one step ({args.dt} s)")
    for name in cases:
        f = FAULTS[name]
        if f.kind in ("none", "dropouts", "wrong_start"):
            continue
        length = args.dt if f.kind == "outlier" else f.duration_s
        if args.fault_time + length > args.t_end - 0.5 * args.dt:
            raise ValueError(f"--fault-time = {args.fault_time!r} s: the {name} fault ({length:g} s) must end "
                             f"before --t-end = {args.t_end!r} s")


def run_study(args: argparse.Namespace, argv: list[str] | None) -> dict:
    check_output_folder(args.out, STUDY, OUTPUTS)
    prov = provenance(STUDY, argv)
    cases = ["clean", *(c for c in dict.fromkeys(args.cases) if c != "clean")]
    _check_args(args, cases)
    params = load_parameters(args.params)
    maneuver = load_maneuver(args.maneuver)
    proto, cached = prototype_run(params, maneuver, args.dt, args.t_end, args.cache_dir, refresh=args.no_cache)
    print(f"prototype: {'cached run reused' if cached else 'run'} ({proto.steps} steps)", flush=True)
    times, truth = np.asarray(proto.time[1:], float), np.asarray(proto.channels[1:], float)
    truth_body = np.column_stack([proto.com[1:, 2], proto.cardan[1:, 0], proto.cardan[1:, 1]])
    sensor_std = ObserverCovariances().sensor_std
    measured = truth.copy()
    if args.noise_seed is not None:
        measured += np.random.default_rng(args.noise_seed).normal(size=truth.shape) * np.asarray(sensor_std)
    onset = int(np.argmin(np.abs(times - args.fault_time)))
    inputs, windows = [], {}
    for name in cases:
        fault = FAULTS[name]
        windows[name] = fault_window(fault, onset, len(times), args.dt)
        samples, present = apply_fault(fault, measured, windows[name], args.dt, np.random.default_rng(args.seed))
        inputs.append(CaseInput(fault, params.source, maneuver.source, args.dt, float(proto.time[0]), times,
                                samples, present))
    print(f"running {len(inputs)} cases, {args.jobs} at a time: {', '.join(cases)}", flush=True)
    tracks = run_cases(inputs, args.jobs)
    gate = InnovationGate()
    summary: dict = {
        "provenance": prov,
        "parameters": {
            "params_file": params.source, "maneuver_file": maneuver.source, "maneuver": maneuver.name,
            "model_extra_mass_kg": MODEL_EXTRA_MASS_KG, "dt": args.dt, "t_end_s": float(times[-1]),
            "fault_time_s": args.fault_time, "fault_onset_s": float(times[onset]), "seed": args.seed,
            "noise_seed": args.noise_seed, "sensor_std": sensor_std, "dropout_probability": DROPOUT_PROBABILITY,
            "wrong_start": WRONG_START, "wrong_start_covariances": WRONG_START_P0,
            "gate": {"false_alarm": gate.false_alarm, "sigmas": gate.sigmas},
            "recovery_bound": {"envelope_factor": ENVELOPE_FACTOR, "envelope_window_s": ENVELOPE_WINDOW_S,
                               "floor": "the channel's sensor std",
                               "body_floor": {name: floor for name, _, floor in BODY}},
            "body_quantities": "chassis CoM height and Cardan (Z-Y-X) roll and pitch from the estimate's "
                               "kinematic state, against the prototype's",
            "cases": cases, "jobs": args.jobs,
        },
        "prototype_cached": cached,
        "cases": {},
    }
    bounds = recovery_bound(np.abs(tracks["clean"].z - truth), sensor_std, args.dt)
    for inp in inputs:
        name = inp.fault.name
        summary["cases"][name] = case_metrics(inp.fault, tracks[name], tracks["clean"], windows[name], onset, truth,
                                              truth_body, inp, bounds, sensor_std)
    text = table(summary)
    fig = figure(summary, tracks, times, truth, bounds)
    try:
        with study_output(args.out, STUDY, OUTPUTS) as tmp:
            fig.savefig(tmp / "figure.png", dpi=110)
            (tmp / "table.md").write_text(f"<!-- {prov['command']} @ {prov['git_revision']} -->\n" + text)
            write_json(tmp / "summary.json", summary)
    finally:
        plt.close(fig)
    return summary


def report(summary: dict, args: argparse.Namespace) -> None:
    """What the study prints when it has written its results."""
    print(table(summary))
    clean = summary["cases"]["clean"]
    worst = max((v, k) for k, v in clean["max_abs_standardized_innovation"].items() if v is not None)
    print(f"clean: largest |standardized innovation| {worst[0]:.3g} ({worst[1]}), gate at "
          f"{summary['parameters']['gate']['sigmas']:.3g}; gate rejections {clean['counters']['rejected_channels']}")
    for name, c in summary["cases"].items():
        other = _other_channels(c)
        if other not in ("none", "-"):
            print(f"{name}: {other.replace('**', '')}")
        if not c["ran_to_end"]:
            print(f"{name}: the run ended at t = {c['failure']['time_s']:.4f} s: {c['failure']['type']}: "
                  f"{c['failure']['message']}")
    print(f"wrote {args.out}/")


def main(argv: list[str] | None = None) -> int:
    return run_main(STUDY, argv, parse_args, run_study, report)


if __name__ == "__main__":
    raise SystemExit(main())
