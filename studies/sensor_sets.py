"""Which sensors does a car need? ``python -m studies.sensor_sets``.

The multibody observer (the in-house model with 100 kg more on the chassis, the paper's
model error, corrected by the EKF) with each sensor set of
:data:`observer.car.sensors.SENSOR_SETS`, against the Exudyn prototype (the real car), and
beside it the single-track (bicycle) EKF of :mod:`observer.car.single_track` on the very
same measured data:

* ``paper``: the 14 position-level channels of the paper, every step, exact inputs; with
  noise, Gaussian of the paper observer's ``ObserverCovariances().sensor_std``;
* ``esc``: accelerometer, gyro, wheel speeds (10 ms); steering and the engine-map drive
  torque as measured inputs;
* ``esc_gnss``: + GNSS position and velocity (RTK, 100 ms);
* ``esc_suspension``: + the four spring lengths.

Noise, biases, quantization, wheel-speed cut-off and sample periods of the ESC and GNSS
sensors are the parameter file's (``[sensors.*]``, :func:`observer.car.observe.car_measurements`).

The observer's options per set (:data:`studies.sensor_sets_runs.OBSERVER_OPTIONS`, one
table; every run goes through :func:`studies.sensor_sets_runs.observe`, so a new option
is one line there)::

    paper           {}                          continuous EKF, Eq. (2), a sample every step
    esc, esc_gnss,  {"measurement": "discrete",  the model's step, then each sample as a
    esc_suspension   "estimate_bias":            discrete update (10 ms / 100 ms sensors);
                     ("accelerometer", "gyro")}  the IMU's offsets are filter states

and the defaults of :func:`observer.car.observe.observe_car` otherwise (GNSS grade
``rtk``, virtual-sensor stds every 20 steps).

Per (maneuver, set, seed), the errors against the prototype of
:data:`vehicle.measurements.VEHICLE_QUANTITIES` (sideslip, speed, longitudinal and
lateral velocity, roll, pitch, yaw rate, wheel loads and longitudinal and lateral tire
forces per tire; wheel loads also in % of the prototype's static load of the tire) and of
the Fig. 4 quantities (chassis CoM x, y, z, Cardan roll, pitch, yaw): RMS and max |error|
over every sample of the run, from rest (:func:`observer.metrics.error_metrics`), and
their mean and sample std over the seeds (:func:`observer.metrics.over_seeds`). Also the
fraction of the samples whose error lies within 2 of the estimator's own standard
deviations (``coverage_2sigma_mean``; 0.95 for a consistent estimate: lower, over-
confident). Caveats:

* sideslip ``atan2(v_y, v_x)`` has no meaning at standstill: its errors only where the
  prototype's speed exceeds 1 m/s (the other quantities are defined at rest);
* without GNSS (``esc``, ``esc_suspension``) CoM x, y and yaw are not observable (dead
  reckoning): the summary says ``observable: false`` and gives their error at the end,
  not an error figure;
* the single-track EKF runs on the esc-family sets only (it reads the accelerometer, the
  gyro, the wheel speeds and the steering sensor). It estimates the velocity and the yaw
  rate (carried to the chassis CoM, where the prototype's quantities are) and the axle
  lateral forces, compared with the sum of the axle's two tires' lateral forces
  (``lateral_force_N.front_axle``, ``.rear_axle``; the multibody observer's too). It has
  no roll, pitch, wheel loads, longitudinal forces nor position: ``estimated: false``.

Writes ``--out`` (default ``results/sensor_sets/``):

* ``summary.json``: ``sets.<set>.<estimator>.<quantity>.{rms_mean, rms_spread, max_mean,
  max_spread, n, samples, coverage_2sigma_mean}`` for the default maneuver (the lane
  change, else the first maneuver run: ``sets_maneuver``); per-tire quantities as one
  entry per tire, ``wheel_load_N.fl`` ... ``.rr`` (and ``.front_axle``, ``.rear_axle`` for
  the lateral forces); Fig. 4 quantities under ``fig4``; ``maneuvers.<maneuver>.sets``
  the same for every maneuver and ``maneuvers.<maneuver>.runs.<set>``, per seed, the
  CPU time, Newton iterations per step, consistency (mean NIS per dof, rejected samples:
  gate and missing signal, gate rejections, predict-only steps, limited corrections,
  standardized-innovation variance per channel) and the counters; ``aims``: for the esc
  set on the lane change with noise, sideslip RMS <= 0.1 deg, speed <= 0.05 m/s, roll
  <= 0.1 deg, wheel loads <= 2 % of static (the worst tire), single-track / multibody
  sideslip RMS >= 3, each with its value and ``reached`` (``conditions_met`` false with
  ``--no-noise`` or a shortened run); ``provenance`` and ``parameters``;
* ``table.md``: the errors per maneuver, set and estimator, the run statistics, the aims;
* ``traces_<maneuver>.png``: sideslip and the lateral tire forces (per tire and per axle)
  through the steering part of the maneuver: prototype, model (inputs only, from the
  prototype's first state), multibody observer with its 2-sigma band, single-track EKF;
  the esc set (else the first set run), seed 0;
* ``errors_<maneuver>.png``: RMS error per quantity and set, multibody against
  single-track, error bars the spread over the seeds.

Runs in parallel: each (maneuver, set, seed) is a task (:func:`studies.sensor_sets_runs.run_task`,
a picklable top-level function of a small spec) for a :class:`concurrent.futures.Executor`:
a local :class:`~concurrent.futures.ProcessPoolExecutor` of ``--workers`` processes
(spawned; ``--workers 1`` runs in this process), or any executor given to
:func:`run_study` (``executor=``), e.g. dask.distributed's ``Client.get_executor()``
for a cluster (the workers need this repository and the cache folder). The prototype's
run is prepared in the cache first (:mod:`studies.prototype_cache`; the full maneuver's
entry is reused and cut when ``--t-end`` is shorter), so that the tasks only read it and
never run Exudyn; each task loads the parameters itself and runs with one BLAS thread.
Seeds: task (maneuver, set, seed) draws its measured data from
``numpy.random.SeedSequence([seed, crc32(maneuver)])``; the multibody observer and the
single-track EKF of a task share the same data.

``--out`` must be a new or empty folder, or one this study wrote (:mod:`studies.outputs`),
checked before the runs. Exit code 2 on bad input, 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing
import os
import re
import signal
import threading
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from observer.car.sensors import SENSOR_SETS  # noqa: E402
from studies import sensor_sets_report as rep  # noqa: E402
from studies.cli import positive_float, positive_int, run_main  # noqa: E402
from studies.outputs import check_output_folder, study_output  # noqa: E402
from studies.prototype_cache import DEFAULT_CACHE, cache_key, load_entry, prototype_run  # noqa: E402
from studies.provenance import provenance, write_json  # noqa: E402
from studies.sensor_sets_runs import (  # noqa: E402
    GNSS, OBSERVER_OPTIONS, SIDESLIP_MIN_SPEED_M_S, STD_EVERY, ModelSpec, TaskSpec, TruthRef, run_model, run_task,
)
from vehicle.maneuver import DEFAULT_MANEUVER_FILE, load_maneuver  # noqa: E402
from vehicle.parameters import MODEL_EXTRA_MASS_KG, load_parameters  # noqa: E402

STUDY = "studies.sensor_sets"
DEFAULT_OUT = Path("results/sensor_sets")
#: the maneuvers known by name
MANEUVERS = {"iso3888": DEFAULT_MANEUVER_FILE, "sine_steer": DEFAULT_MANEUVER_FILE.parent / "maneuver_sine_steer.toml"}
#: the step of every run (the sensors sample every 10 ms, GNSS every 100 ms)
DT = 1e-3
#: the sets whose seed-0 run is drawn in the traces figure, in order of preference
TRACE_SETS = ("esc", "esc_gnss", "esc_suspension", "paper")


def output_names(labels: Sequence[str]) -> tuple[str, ...]:
    """Every file the study writes into ``--out`` for these maneuvers."""
    return ("summary.json", "table.md", *(f"{kind}_{m}.png" for m in labels for kind in ("traces", "errors")))


#: the files of a default run
OUTPUTS = output_names(tuple(MANEUVERS))


def maneuver_label(text: str) -> tuple[str, Path]:
    """``iso3888``, ``sine_steer`` or a TOML path -> (label, file); the label names the figures."""
    if text in MANEUVERS:
        return text, MANEUVERS[text]
    path = Path(text)
    if path.suffix != ".toml":
        raise ValueError(f"--maneuvers: {text!r} is neither {' nor '.join(MANEUVERS)} nor a .toml file")
    if not path.is_file():
        raise ValueError(f"--maneuvers: no such file {text!r}")
    label = re.sub(r"[^A-Za-z0-9_-]", "_", path.stem.removeprefix("maneuver_"))
    return label, path


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m studies.sensor_sets", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sets", nargs="+", choices=tuple(SENSOR_SETS), default=list(SENSOR_SETS), metavar="SET",
                    help=f"sensor sets (default all: {', '.join(SENSOR_SETS)})")
    ap.add_argument("--seeds", type=positive_int, default=5, help="seeds 0 .. N-1 per maneuver and set (default 5)")
    ap.add_argument("--maneuvers", nargs="+", default=list(MANEUVERS), metavar="MANEUVER",
                    help=f"{', '.join(MANEUVERS)} or maneuver TOML files (default: {' and '.join(MANEUVERS)})")
    ap.add_argument("--workers", type=positive_int, default=os.cpu_count() or 1,
                    help="worker processes (default: the CPU count; 1: in this process)")
    ap.add_argument("--t-end", type=positive_float, default=None,
                    help="end time of every maneuver, s (default: each maneuver's; shorter for a quick run)")
    ap.add_argument("--no-noise", action="store_true", help="the true channels at each sensor's period, exact inputs")
    ap.add_argument("--params", type=Path, default=None, help="parameter file of the prototype (the model: +100 kg)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--no-cache", action="store_true",
                    help="run the prototype even if a cached run matches, and refresh the cache entry")
    ap.add_argument("--cache-dir", type=Path, default=DEFAULT_CACHE, help="where the prototype run is cached")
    return ap.parse_args(argv)


def prepare_truth(params, maneuver, t_end: float | None, cache: Path, refresh: bool) -> tuple[TruthRef, bool, float]:
    """Put the prototype's run in the cache (in this process, before the tasks); its reference.

    The full maneuver's entry is used (and cut at ``t_end`` by the tasks) when it is in the
    cache; otherwise the run up to ``t_end`` is computed and stored. Returns the reference,
    whether it came from the cache, and the end time of the runs.
    """
    end = maneuver.t_end_s if t_end is None else min(float(t_end), maneuver.t_end_s)
    if t_end is not None and t_end > maneuver.t_end_s + 1e-9:
        raise ValueError(f"--t-end = {t_end!r} s is past the end of maneuver {maneuver.name!r} "
                         f"({maneuver.t_end_s:g} s)")
    full_key = cache_key(params.source, maneuver.source, DT, None)
    if not refresh and load_entry(cache, full_key) is not None:
        return TruthRef(str(cache), full_key, end), True, end
    run_end = None if t_end is None else end
    run, cached = prototype_run(params, maneuver, DT, run_end, cache, refresh=refresh)
    key = cache_key(params.source, maneuver.source, DT, run_end)
    if load_entry(cache, key) is None:
        raise ValueError(f"--cache-dir {str(cache)!r}: the prototype run could not be stored there, and the "
                         "tasks read it from there")
    return TruthRef(str(cache), key, float(run.time[-1])), cached, float(run.time[-1])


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


def run_tasks(calls: Sequence[tuple], executor: Executor | None, workers: int) -> list:
    """``fn(spec)`` for every ``(fn, spec)``, on ``executor`` (default: a local process pool of
    ``workers``; in this process if 1); results in the order of ``calls``.

    A local pool's workers ignore SIGINT; on Ctrl-C (or any error) this process cancels
    what has not started and terminates its own pool's workers, then re-raises.
    """
    start = time.perf_counter()

    def done(i: int, result) -> None:
        spec = calls[i][1]
        what = f"{spec.maneuver} {getattr(spec, 'set_name', 'model')}" + (
            f" seed {spec.seed}" if hasattr(spec, "seed") else "")
        print(f"  [{time.perf_counter() - start:7.1f} s] done: {what}", flush=True)

    if executor is None and workers == 1:
        results = []
        for i, (fn, spec) in enumerate(calls):
            results.append(fn(spec))
            done(i, results[-1])
        return results
    own = executor is None
    pool = ProcessPoolExecutor(max_workers=min(workers, len(calls)),
                               mp_context=multiprocessing.get_context("spawn")) if own else executor
    futures = {}
    results: list = [None] * len(calls)
    try:
        with _sigint_ignored() if own else contextlib.nullcontext():
            futures = {pool.submit(fn, spec): i for i, (fn, spec) in enumerate(calls)}
        for future in as_completed(futures):
            i = futures[future]
            results[i] = future.result()
            done(i, results[i])
    except BaseException:
        for future in futures:
            future.cancel()
        if own:
            for process in list((getattr(pool, "_processes", None) or {}).values()):
                process.terminate()          # this pool's workers only
        raise
    finally:
        if own:
            pool.shutdown(wait=True, cancel_futures=True)
    return results


def run_study(args: argparse.Namespace, argv: list[str] | None, executor: Executor | None = None) -> dict:
    """The study (see the module docstring); ``executor``: any :class:`concurrent.futures.Executor`
    for the tasks (default: a local process pool of ``args.workers``)."""
    maneuvers = dict(maneuver_label(m) for m in dict.fromkeys(args.maneuvers))
    if len(maneuvers) != len(dict.fromkeys(args.maneuvers)):
        raise ValueError(f"--maneuvers {args.maneuvers}: two maneuvers share the label of their figures")
    names = output_names(tuple(maneuvers))
    check_output_folder(args.out, STUDY, names)
    prov = provenance(STUDY, argv)
    sets = list(dict.fromkeys(args.sets))
    params = load_parameters(args.params)
    load_parameters(args.params, variant="model")
    noise = not args.no_noise
    truths, info = {}, {}
    for label, path in maneuvers.items():
        maneuver = load_maneuver(path)
        ref, cached, end = prepare_truth(params, maneuver, args.t_end, Path(args.cache_dir), args.no_cache)
        truths[label] = (str(path), ref)
        info[label] = {"file": str(path), "name": maneuver.name, "t_end_s": end, "maneuver_t_end_s": maneuver.t_end_s,
                       "prototype_cached": cached, "prototype_key": ref.key[:16]}
        print(f"prototype {label}: {'cached run reused' if cached else 'run'}, {end:g} s", flush=True)
    trace_set = next((s for s in TRACE_SETS if s in sets), sets[0])
    calls: list[tuple] = []
    for label, (path, ref) in truths.items():
        calls.append((run_model, ModelSpec(label, path, params.source, ref)))
        for s in sets:
            for seed in range(args.seeds):
                calls.append((run_task, TaskSpec(label, path, params.source, ref, s, seed, noise,
                                                 traces=(s == trace_set and seed == 0))))
    print(f"running {len(calls)} tasks ({len(maneuvers)} maneuvers x {len(sets)} sets x {args.seeds} seeds, "
          f"and the model per maneuver), {'on the given executor' if executor else f'{args.workers} workers'}",
          flush=True)
    wall0 = time.perf_counter()
    results = run_tasks(calls, executor, args.workers)
    wall = time.perf_counter() - wall0
    models = {r["maneuver"]: r for (fn, _), r in zip(calls, results) if fn is run_model}
    runs = [r for (fn, _), r in zip(calls, results) if fn is run_task]
    summary: dict = {
        "provenance": prov,
        "parameters": {
            "params_file": params.source, "model_extra_mass_kg": MODEL_EXTRA_MASS_KG, "dt": DT,
            "sets": sets, "seeds": args.seeds, "noise": noise, "gnss": GNSS, "observer_options": OBSERVER_OPTIONS,
            "std_every": STD_EVERY, "sideslip_min_speed_m_s": SIDESLIP_MIN_SPEED_M_S,
            "sensor_sets": {s: {"measured": SENSOR_SETS[s].measured, "inputs": SENSOR_SETS[s].inputs} for s in sets},
            "workers": None if executor else args.workers, "executor": type(executor).__name__ if executor else
            "ProcessPoolExecutor" if args.workers > 1 else "in process",
            "tire_order": ["fl", "fr", "rl", "rr"],
            "notes": {
                "errors": "estimate - prototype over every sample from rest; RMS and max |error| per seed, "
                          "mean and sample std (ddof 1) over seeds",
                "sideslip": f"only where the prototype's speed > {SIDESLIP_MIN_SPEED_M_S:g} m/s",
                "single_track": "velocities carried to the chassis CoM; lateral forces per axle (front in wheel "
                                "axes) against the sum of the axle's two tires; no roll, pitch, wheel loads, "
                                "longitudinal forces nor position",
                "paper_noise": "Gaussian of ObserverCovariances().sensor_std on the 14 channels",
                "coverage_2sigma_mean": "fraction of samples with |error| <= 2 std of the estimator (0.95 if "
                                        "consistent), mean over seeds",
            },
        },
        "units": rep.UNITS,
        "wall_time_s": wall,
        "maneuvers": {},
    }
    for label in maneuvers:
        m_runs = {s: sorted((r for r in runs if r["maneuver"] == label and r["set"] == s), key=lambda r: r["seed"])
                  for s in sets}
        summary["maneuvers"][label] = {
            **info[label], "model_cpu_time_s": models[label]["cpu_time_s"],
            "static_wheel_load_N": m_runs[sets[0]][0]["static_wheel_load_N"],
            "sets": {s: rep.set_summary(m_runs[s], s) for s in sets},
            "runs": {s: [{"seed": r["seed"], **r["statistics"]} for r in m_runs[s]] for s in sets},
        }
    sets_maneuver = rep.AIM_MANEUVER if rep.AIM_MANEUVER in maneuvers else next(iter(maneuvers))
    summary["sets_maneuver"] = sets_maneuver
    summary["sets"] = summary["maneuvers"][sets_maneuver]["sets"]
    m_info = summary["maneuvers"][sets_maneuver]
    summary["aims"] = rep.aims(summary["sets"], sets_maneuver, m_info["t_end_s"],
                               abs(m_info["t_end_s"] - m_info["maneuver_t_end_s"]) < 1e-6, noise, args.seeds)
    text = rep.table(summary)
    figures = {}
    try:
        for label in maneuvers:
            tr = next(r["traces"] for r in runs if r["maneuver"] == label and "traces" in r)
            figures[f"traces_{label}.png"] = rep.traces_figure(tr, models[label], label, trace_set)
            figures[f"errors_{label}.png"] = rep.errors_figure(summary["maneuvers"][label]["sets"], label)
        with study_output(args.out, STUDY, names) as tmp:
            for name, fig in figures.items():
                fig.savefig(tmp / name, dpi=110)
            (tmp / "table.md").write_text(f"<!-- {prov['command']} @ {prov['git_revision']} -->\n" + text)
            write_json(tmp / "summary.json", summary)
    finally:
        for fig in figures.values():
            plt.close(fig)
    return summary


def report(summary: dict, args: argparse.Namespace) -> None:
    """What the study prints when it has written its results."""
    print(rep.table(summary))
    print(f"wall time of the tasks {summary['wall_time_s']:.1f} s; wrote {args.out}/")


def main(argv: list[str] | None = None) -> int:
    return run_main(STUDY, argv, parse_args, run_study, report)


if __name__ == "__main__":
    raise SystemExit(main())
