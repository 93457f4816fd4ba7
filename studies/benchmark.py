"""Benchmark: ``python -m studies.benchmark``.

CPU time and Newton iterations of the in-house model and of the observer (model +100 kg
with the EKF) against the Exudyn prototype on the same maneuver, measured side by side:
the runs alternate (prototype, model, observer with the paper's sensors, the same on noisy
samples, observer with the ``esc`` sensor set, ...) in one process, ``--repeats`` times, and the study reports medians
and the medians of the per-repeat ratios, so that a noisy, shared machine affects all
alike. The model and the observers run on the compiled path (:mod:`observer.natural.compiled`);
an observer's CPU time is that of its ``update(t, y, u)`` calls with their samples and
inputs (what an online user pays), the model's that of its steps with their inputs, not the
recording of the runs. The n_i and 2 n_i observer formulations are compared the same way
over ``--formulation-t-end`` seconds. Profiles of the model and of the observer (cProfile,
``--profile-t-end`` seconds) show where their time goes.

The paper's channels are fed twice: as the prototype gives them (the paper's study) and with
Gaussian noise of the standard deviations its filter assumes
(:class:`~observer.car.covariances.ObserverCovariances`, drawn from ``--seed``, as in
``studies.sensor_sets``): with noise each sample kicks the estimate, so that every step's
Newton-Raphson starts farther from its solution.

Online latency: each observer fed one sample at a time, as from a live sensor stream, over
the whole maneuver (``--observer-t-end`` to shorten both observers' runs); the wall-clock time of each update
(sample in, estimate out) gives its median, 90th and 99th percentiles and maximum, the share of updates that miss
the ``dt`` deadline, each run's largest updates with their instants and Newton iterations
(``largest_updates``: what a maximum was), and the cost of the updates that complete a refresh of the
linearization (A, Eq. 9, and its P flow; its forward differences are spread over the
updates before, ``EKFObserver.refresh_spread``). After each update the loop makes the work
the update left for after its estimate (``EKFObserver.run_deferred``: the refresh's part)
and the garbage collection that is due (Python's collector is off in the updates:
:func:`observer.garbage_collection.collection_between_updates`), as an online loop does
before the next sample; the ``period_*`` figures are those of an update with its deferred
work, the load of one sample period. CPU times include both.

Start-up: the time of a fresh process that builds the car and runs a few model steps and
observer updates, with an empty compilation cache (cold: numba compiles every kernel) and
with the cache that run left (warm), and on the numpy reference path.

Writes ``--out`` (default ``results/benchmark/``): ``summary.json``, ``table.md``,
``latency.png`` and ``profile_model.txt``, ``profile_observer.txt``, with the command,
revision and date. ``--out`` must be a new or empty folder, or one this study wrote
(:mod:`studies.outputs`; the default folder of the repository may be adopted while it
holds only files of these names); it is checked before the runs.
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import io
import pstats
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from threadpoolctl import threadpool_limits

from observer.car.covariances import ObserverCovariances
from observer.car.observe import car_measurements, observe_car
from observer.car.simulate import car_observer, simulate_model, simulate_observer
from observer.garbage_collection import collection_between_updates
from studies.cli import positive_float, positive_int, run_main
from studies.outputs import check_output_folder, study_output
from studies.provenance import provenance, write_json
from vehicle.maneuver import load_maneuver
from vehicle.parameters import MODEL_EXTRA_MASS_KG, load_parameters
from vehicle.prototype import Prototype
from vehicle.run import VehicleRun

STUDY = "studies.benchmark"
DEFAULT_OUT = Path("results/benchmark")
#: every file the study may write into ``--out``
OUTPUTS = ("summary.json", "table.md", "profile_model.txt", "profile_observer.txt", "latency.png")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m studies.benchmark", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--params", type=Path, default=None)
    ap.add_argument("--maneuver", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--t-end", type=positive_float, default=None, help="end time, s (default: the maneuver's)")
    ap.add_argument("--dt", type=positive_float, default=1e-3, help="fixed time step, s (default 0.001)")
    ap.add_argument("--repeats", type=positive_int, default=3, help="runs of each engine, side by side (default 3)")
    ap.add_argument("--profile-t-end", type=positive_float, default=2.0, help="horizon of the profiles, s")
    ap.add_argument("--formulation-t-end", type=positive_float, default=1.0,
                    help="horizon of the n_i against 2 n_i observer comparison, s")
    ap.add_argument("--observer-t-end", type=positive_float, default=None,
                    help="horizon of the observers' runs (CPU time and latency), s (default: the whole run)")
    ap.add_argument("--seed", type=int, default=20261215, help="seed of the sensor noise (esc set, noisy paper channels)")
    ap.add_argument("--no-startup", action="store_true", help="skip the start-up measurement")
    return ap.parse_args(argv)


def _profile(run) -> str:
    """Where the time of ``run()`` goes: cumulative and own time, top 25 each."""
    profiler = cProfile.Profile()
    profiler.enable()
    run()
    profiler.disable()
    out = io.StringIO()
    stats = pstats.Stats(profiler, stream=out)
    stats.sort_stats("cumulative").print_stats(25)
    stats.sort_stats("tottime").print_stats(25)
    return out.getvalue()


def latency_stats(latency: np.ndarray, refreshed: np.ndarray | None, dt: float,
                  deferred: np.ndarray | None = None) -> dict:
    """Median, percentiles, maximum and the share over the deadline ``dt`` of per-update
    latencies (s); with ``refreshed``, the same for the updates that refreshed the linearization;
    with ``deferred`` (each update's deferred work, ``run_deferred``), the ``period_*`` figures
    of an update and its deferred work together: the load of one sample period."""
    out = {
        "updates": int(latency.size), "dt_s": dt,
        "median_s": float(np.median(latency)), "p90_s": float(np.percentile(latency, 90)),
        "p99_s": float(np.percentile(latency, 99)), "max_s": float(latency.max()),
        "mean_s": float(latency.mean()), "fraction_over_dt": float(np.mean(latency > dt)),
    }
    if deferred is not None:
        period = latency + deferred
        out.update({
            "deferred_median_s": float(np.median(deferred)), "deferred_max_s": float(deferred.max()),
            "period_median_s": float(np.median(period)), "period_p99_s": float(np.percentile(period, 99)),
            "period_max_s": float(period.max()), "period_fraction_over_dt": float(np.mean(period > dt)),
        })
    if refreshed is not None:
        out.update({
            "refreshing_updates": int(refreshed.sum()),
            "median_refreshing_s": float(np.median(latency[refreshed])) if refreshed.any() else None,
            "median_other_s": float(np.median(latency[~refreshed])),
            "share_of_time_in_refreshing_updates": float(latency[refreshed].sum() / latency.sum()),
        })
        if deferred is not None and refreshed.any():
            out["median_refreshing_period_s"] = float(np.median((latency + deferred)[refreshed]))
    return out


#: how many of each run's largest updates the summary names
LARGEST_UPDATES = 5


def largest_updates(latency: np.ndarray, times: np.ndarray, iterations: np.ndarray,
                    notes: Sequence[tuple[float, str]] = (), count: int = LARGEST_UPDATES) -> list[dict]:
    """The ``count`` updates of the largest latency, largest first (of equal ones, the later):
    each one's instant ``t_s``, its latency, the Newton iterations of its estimate's step
    (``Estimate.newton_iterations``: 0 for a step made in substeps) and its notes (from
    ``notes``, ``(t, note)`` of every update that had one): what the maximum of a run was."""
    if not (latency.shape == times.shape == iterations.shape):
        raise ValueError(f"latency {latency.shape}, times {times.shape} and iterations {iterations.shape} "
                         "must have one entry per update")
    order = np.argsort(latency, kind="stable")[::-1][:count]
    return [{"t_s": float(times[i]), "latency_s": float(latency[i]), "newton_iterations": int(iterations[i]),
             "notes": [note for t, note in notes if abs(t - times[i]) <= 1e-9 * max(1.0, abs(t))]}
            for i in order]


def paper_observer_run(params, maneuver, measurements: VehicleRun) -> dict:
    """The paper's observer fed one sample at a time (the online use): each update's CPU and
    wall-clock time, which updates refreshed the linearization, and the Newton iterations."""
    steps = len(measurements.time) - 1
    latency, deferred, cpu = np.zeros(steps), np.zeros(steps), np.zeros(steps)
    refreshed = np.zeros(steps, dtype=bool)
    iterations = np.zeros(steps, dtype=int)
    notes: list[tuple[float, str]] = []
    clock, cpu_clock = time.perf_counter, time.process_time
    with threadpool_limits(limits=1, user_api="blas"):
        _, obs = car_observer(params, maneuver, measurements.dt, float(measurements.time[0]))
        with collection_between_updates() as garbage:
            for k in range(steps):
                before = obs.counters["tangent_evaluations"]
                start, start_cpu = clock(), cpu_clock()
                estimate = obs.update(float(measurements.time[k + 1]), measurements.channels[k + 1])
                latency[k], cpu[k] = clock() - start, cpu_clock() - start_cpu
                iterations[k] = estimate.newton_iterations
                notes.extend((estimate.t, note) for note in estimate.notes)
                # the estimate is out: the update's deferred work and the garbage collection
                # that is due, in the time before the next sample
                start, start_cpu = clock(), cpu_clock()
                obs.run_deferred()
                garbage.collect_due()
                deferred[k], cpu[k] = clock() - start, cpu[k] + cpu_clock() - start_cpu
                refreshed[k] = obs.counters["tangent_evaluations"] > before
    return {"latency_s": latency, "deferred_s": deferred, "refreshed": refreshed, "cpu_time_s": float(cpu.sum()),
            "newton_iterations": obs.counters["newton_iterations"],
            "stats": latency_stats(latency, refreshed, measurements.dt, deferred),
            "largest_updates": largest_updates(latency, np.asarray(measurements.time[1:], dtype=float), iterations,
                                               notes)}


def noisy_paper_channels(measurements: VehicleRun, seed: int) -> VehicleRun:
    """``measurements`` with Gaussian noise on the paper's 14 channels, of the standard
    deviations the observer's filter assumes (``ObserverCovariances().sensor_std``), drawn
    from ``numpy.random.default_rng([seed, 1])`` (a stream apart from the esc set's)."""
    std = np.asarray(ObserverCovariances().sensor_std, dtype=float)
    rng = np.random.default_rng([seed, 1])
    return dataclasses.replace(measurements, channels=measurements.channels
                               + rng.normal(size=measurements.channels.shape) * std)


def esc_observer_run(params, maneuver, truth: VehicleRun, seed: int) -> dict:
    """The observer with the ``esc`` sensor set on measured data (noise, bias, quantization
    drawn from ``seed``; the inputs from the steering sensor and the engine map), as in
    ``studies.sensor_sets``; CPU time of the updates and each update's latency."""
    from studies.sensor_sets_runs import OBSERVER_OPTIONS

    meas = car_measurements(params, truth, ("accelerometer", "gyro", "wheel_speed"), np.random.default_rng(seed))
    run = observe_car(params, maneuver, truth, "esc", meas, std_every=10**9, **OBSERVER_OPTIONS["esc"])
    latency, deferred = run.update_wall_time_s[1:], run.deferred_wall_time_s[1:]
    return {"latency_s": latency, "deferred_s": deferred, "cpu_time_s": run.cpu_time_s,
            "newton_iterations": run.counters["newton_iterations"],
            "stats": latency_stats(latency, None, truth.dt, deferred),
            "largest_updates": largest_updates(latency, run.time[1:], run.newton_iterations[1:], run.notes)}


#: what the start-up measurement runs in a fresh process (the warm-up process's work,
#: studies.kernel_warm_up.start_up_run): build the car, 20 model steps, 20 observer updates
_STARTUP_SCRIPT = """
import time
t0 = time.perf_counter()
from studies.kernel_warm_up import start_up_run
start_up_run(None, None, 1e-3, compiled={compiled})
print(time.perf_counter() - t0)
"""


def startup_times() -> dict:
    """Wall-clock time of :data:`_STARTUP_SCRIPT` in fresh processes: the compiled path with an
    empty numba cache (cold), again with the cache it left (warm), and the reference path."""
    def run(compiled: bool, cache: str) -> float:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        out = subprocess.run([sys.executable, "-c", _STARTUP_SCRIPT.format(compiled=compiled)], env=env,
                             capture_output=True, text=True, check=True, cwd=Path(__file__).resolve().parents[1])
        return float(out.stdout.strip().splitlines()[-1])

    with tempfile.TemporaryDirectory(prefix="benchmark-numba-cache-") as cache:
        cold = run(True, cache)
        warm = run(True, cache)
    with tempfile.TemporaryDirectory(prefix="benchmark-numba-cache-") as cache:
        reference = run(False, cache)
    return {"cold_s": cold, "warm_s": warm, "reference_path_s": reference,
            "what": "fresh process: imports, build the car, its static equilibrium, 20 model steps, "
                    "the observer's set-up and 20 updates"}


def _latency_figure(paper: dict, noisy: dict, esc: dict, dt: float, path: Path) -> None:
    """Histograms of the per-update latencies of the observers over the whole run (sample in,
    estimate out), and of the periods' loads (each update with its deferred work) as lines."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    fig, axes = plt.subplots(3, 1, figsize=(7, 8.5), sharex=True)
    runs = (paper, noisy, esc)
    every = np.concatenate([r["latency_s"] for r in runs] + [r["latency_s"] + r["deferred_s"] for r in runs]) * 1e3
    bins = np.geomspace(max(every.min(), 1e-3), every.max() * 1.01, 70)
    titles = ("paper's 14 sensors", "paper's 14 sensors, noisy samples", "esc set")
    for ax, run, title in zip(axes, runs, titles):
        lat = 1e3 * run["latency_s"]
        if "refreshed" in run:
            refreshed = run["refreshed"]
            ax.hist([lat[~refreshed], lat[refreshed]], bins=bins, stacked=True,
                    label=["updates", "updates whose deferred work completes a refresh (A, Eq. 9)"])
        else:
            ax.hist(lat, bins=bins, label="updates")
        ax.hist(lat + 1e3 * run["deferred_s"], bins=bins, histtype="step", color="k", lw=0.8,
                label="periods: the update with its deferred work")
        ax.set_title(f"{title}: {lat.size} updates", fontsize=9)
    for ax in axes:
        ax.axvline(1e3 * dt, color="k", ls="--", label=f"deadline dt = {1e3 * dt:g} ms")
        ax.axvline(0.5e3 * dt, color="r", ls=":", label="p99 target (0.5 ms)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.xaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x:g}"))
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_ylabel("updates")
        ax.legend(fontsize=7)
    axes[2].set_xlabel("wall-clock time of one update(t, y, u), sample in to estimate out (ms, shared machine)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_study(args: argparse.Namespace, argv: list[str] | None) -> dict:
    check_output_folder(args.out, STUDY, OUTPUTS)
    prov = provenance(STUDY, argv)  # the code as it is when the run starts
    if args.repeats < 1:
        raise ValueError(f"--repeats = {args.repeats} must be at least 1")
    params = load_parameters(args.params)
    maneuver = load_maneuver(args.maneuver)
    model_params = params.with_extra_chassis_mass(MODEL_EXTRA_MASS_KG)
    if args.observer_t_end is not None and not (np.isfinite(args.observer_t_end) and args.observer_t_end >= 10 * args.dt):
        raise ValueError(f"--observer-t-end = {args.observer_t_end!r} s must cover at least 10 steps")
    rows, formulations, latencies, esc_rows, noisy_rows = [], [], [], [], []
    for k in range(args.repeats):
        proto = Prototype(params, maneuver, args.dt).simulate(args.t_end)
        model = simulate_model(params, maneuver, args.dt, args.t_end, z0=proto.channels[0])
        observed = proto if args.observer_t_end is None else proto.until(args.observer_t_end)
        observer = paper_observer_run(model_params, maneuver, observed)
        noisy = paper_observer_run(model_params, maneuver, noisy_paper_channels(observed, args.seed))
        esc = esc_observer_run(model_params, maneuver, observed, args.seed)
        # per simulated second, so that a shorter observer horizon compares too
        proto_rate = proto.cpu_time_s / float(proto.time[-1] - proto.time[0])
        obs_t = float(observed.time[-1] - observed.time[0])
        rows.append({
            "prototype_cpu_time_s": proto.cpu_time_s, "model_cpu_time_s": model.cpu_time_s,
            "observer_cpu_time_s": observer["cpu_time_s"],
            "prototype_newton_iterations": proto.newton_iterations, "model_newton_iterations": model.newton_iterations,
            "observer_newton_iterations": observer["newton_iterations"],
            "ratio_model_to_prototype": model.cpu_time_s / proto.cpu_time_s,
            "ratio_observer_to_model": observer["cpu_time_s"] / obs_t / (model.cpu_time_s / float(model.time[-1])),
            "ratio_observer_to_prototype": observer["cpu_time_s"] / obs_t / proto_rate, "steps": model.steps,
            "simulated_time_s": float(model.time[-1]), "observer_simulated_time_s": obs_t,
        })
        esc_latency, noisy_latency = esc, noisy
        noisy_rows.append({"observer_cpu_time_s": noisy["cpu_time_s"],
                           "observer_newton_iterations": noisy["newton_iterations"],
                           "ratio_observer_to_prototype": noisy["cpu_time_s"] / obs_t / proto_rate,
                           "latency": noisy["stats"], "largest_updates": noisy["largest_updates"]})
        esc_rows.append({"observer_cpu_time_s": esc["cpu_time_s"], "observer_newton_iterations": esc["newton_iterations"],
                         "ratio_observer_to_prototype": esc["cpu_time_s"] / obs_t / proto_rate,
                         "latency": esc["stats"], "largest_updates": esc["largest_updates"]})
        short = proto.until(args.formulation_t_end)
        n_i, _ = simulate_observer(model_params, maneuver, short, formulation="n_i")
        two, _ = simulate_observer(model_params, maneuver, short, formulation="2n_i")
        formulations.append({
            "n_i_cpu_time_s": n_i.cpu_time_s, "two_n_i_cpu_time_s": two.cpu_time_s,
            "n_i_newton_iterations": n_i.newton_iterations, "two_n_i_newton_iterations": two.newton_iterations,
            "ratio_two_n_i_to_n_i": two.cpu_time_s / n_i.cpu_time_s,
            "max_estimate_difference": float(np.abs(two.channels - n_i.channels).max()),
        })
        latencies.append(observer)
        print(f"run {k + 1}: prototype {proto.cpu_time_s:.2f} s, model {model.cpu_time_s:.2f} s, "
              f"observer {observer['cpu_time_s']:.2f} s (noisy samples {noisy['cpu_time_s']:.2f} s), "
              f"esc observer {esc['cpu_time_s']:.2f} s; "
              f"2n_i/n_i {formulations[-1]['ratio_two_n_i_to_n_i']:.2f}", flush=True)
    startup = None if args.no_startup else startup_times()
    med = {key: statistics.median(r[key] for r in rows) for key in rows[0]}
    fmed = {key: statistics.median(r[key] for r in formulations) for key in formulations[0]}
    lmed = {key: statistics.median(x["stats"][key] for x in latencies)
            for key in latencies[0]["stats"] if latencies[0]["stats"][key] is not None}
    obs_t = rows[0]["observer_simulated_time_s"]
    emed = {key: statistics.median(r[key] for r in esc_rows) for key in esc_rows[0]
            if key not in ("latency", "largest_updates")}
    elmed = {key: statistics.median(r["latency"][key] for r in esc_rows) for key in esc_rows[0]["latency"]}
    nmed = {key: statistics.median(r[key] for r in noisy_rows) for key in noisy_rows[0]
            if key not in ("latency", "largest_updates")}
    nlmed = {key: statistics.median(r["latency"][key] for r in noisy_rows)
             for key in noisy_rows[0]["latency"] if noisy_rows[0]["latency"][key] is not None}
    steps, sim_t = rows[0]["steps"], rows[0]["simulated_time_s"]
    summary = {
        "provenance": prov,
        "parameters": {"file": params.source}, "maneuver": {"file": maneuver.source},
        "dt": args.dt, "repeats": args.repeats, "steps": steps, "simulated_time_s": sim_t,
        "runs": rows,
        "median": med,
        "formulations": {"t_end_s": args.formulation_t_end, "runs": formulations, "median": fmed},
        "latency": {"t_end_s": obs_t, "runs": [x["stats"] for x in latencies], "median": lmed,
                    "largest_updates": [x["largest_updates"] for x in latencies]},
        "esc": {"sensor_set": "esc", "seed": args.seed, "runs": esc_rows, "median": emed,
                "latency": {"t_end_s": obs_t, "median": elmed},
                "real_time_factor": emed["observer_cpu_time_s"] / obs_t},
        "paper_noisy": {"sensor_std": list(ObserverCovariances().sensor_std), "seed": [args.seed, 1],
                        "runs": noisy_rows, "median": nmed, "latency": {"t_end_s": obs_t, "median": nlmed},
                        "real_time_factor": nmed["observer_cpu_time_s"] / obs_t},
        "startup": startup,
        "real_time_factor": {"prototype": med["prototype_cpu_time_s"] / sim_t, "model": med["model_cpu_time_s"] / sim_t,
                             "observer": med["observer_cpu_time_s"] / obs_t},
        "targets": {"observer_cpu_per_simulated_time": 0.1, "model_cpu_per_simulated_time": 0.05,
                    "latency_p99_s": 5e-4, "latency_max_s": 1e-3, "newton_iterations_per_step": 1.5},
        "newton_iterations_per_step": {
            "prototype": med["prototype_newton_iterations"] / steps, "model": med["model_newton_iterations"] / steps,
            "observer": med["observer_newton_iterations"] / round(obs_t / args.dt),
            "esc_observer": emed["observer_newton_iterations"] / round(obs_t / args.dt),
            "observer_noisy_samples": nmed["observer_newton_iterations"] / round(obs_t / args.dt),
            "paper_model": 22935 / 22900, "paper_observer": 113817 / 22900,
        },
    }
    def row(name: str, cpu: float, iterations: float, horizon: float) -> str:
        return (f"| {name} | {cpu:.2f} | {iterations:.0f} | {iterations / round(horizon / args.dt):.2f} | "
                f"{cpu / horizon:.3f} |")

    def latency_line(name: str, lat: dict) -> str:
        return (f"| {name} | {1e3 * lat['median_s']:.3f} | {1e3 * lat['p90_s']:.3f} | {1e3 * lat['p99_s']:.3f} | "
                f"{1e3 * lat['max_s']:.2f} | {100 * lat['fraction_over_dt']:.2f} % | {1e3 * lat['period_p99_s']:.3f} | "
                f"{1e3 * lat['period_max_s']:.2f} | {100 * lat['period_fraction_over_dt']:.2f} % |")

    def largest_line(name: str, runs: list[list[dict]], shown: int = 3) -> str:
        def update(u: dict) -> str:
            said = " (notes)" if u["notes"] else ""
            return f"{u['t_s']:.3f} s {1e3 * u['latency_s']:.2f} ms {u['newton_iterations']} it.{said}"
        return f"- {name}: " + " | ".join(", ".join(update(u) for u in run[:shown]) for run in runs)

    table_lines = [
        f"| run | CPU time (s), median of {args.repeats} | Newton iterations | per step | CPU / simulated time |",
        "|---|---|---|---|---|",
        row("prototype (Exudyn)", med["prototype_cpu_time_s"], med["prototype_newton_iterations"], sim_t),
        row("model (in-house, compiled)", med["model_cpu_time_s"], med["model_newton_iterations"], sim_t),
        row("observer, paper's 14 sensors", med["observer_cpu_time_s"], med["observer_newton_iterations"], obs_t),
        row("observer, paper's 14 sensors, noisy samples", nmed["observer_cpu_time_s"],
            nmed["observer_newton_iterations"], obs_t),
        row("observer, esc set", emed["observer_cpu_time_s"], emed["observer_newton_iterations"], obs_t),
        "| paper's model | 48.06 | 22935 | 1.00 | 2.10 |",
        "| paper's observer | 228.37 | 113817 | 4.97 | 9.97 |",
        "",
        f"Medians of the ratios of runs made side by side (per simulated second): model/prototype "
        f"{med['ratio_model_to_prototype']:.3f}, observer/prototype {med['ratio_observer_to_prototype']:.3f}, "
        f"noisy samples {nmed['ratio_observer_to_prototype']:.3f}, "
        f"esc observer/prototype {emed['ratio_observer_to_prototype']:.3f}, observer/model "
        f"{med['ratio_observer_to_model']:.2f} (paper: 4.75).",
        "",
        f"Online latency, one sample at a time over {obs_t:g} s (wall clock, ms, medians of {args.repeats} runs; "
        f"deadline dt = {1e3 * args.dt:g} ms): an update's, sample in to estimate out, and a period's, the update "
        "with the work it leaves for after its estimate (`run_deferred`: a part of the refresh of the linearization):",
        "",
        "| observer | median | 90 % | 99 % | max | updates over dt | period 99 % | period max | periods over dt |",
        "|---|---|---|---|---|---|---|---|---|",
        latency_line("paper's 14 sensors", lmed),
        latency_line("paper's 14 sensors, noisy samples", nlmed),
        latency_line("esc set", elmed),
        "",
        f"Paper observer: the {lmed['refreshing_updates']:.0f} updates whose deferred work completes a refresh of the "
        f"linearization take {1e3 * lmed.get('median_refreshing_s', float('nan')):.2f} ms (others "
        f"{1e3 * lmed['median_other_s']:.3f} ms), {100 * lmed['share_of_time_in_refreshing_updates']:.0f} % of the "
        f"updates' time; with that work their periods take {1e3 * lmed['median_refreshing_period_s']:.2f} ms, and "
        f"the deferred work of any update {1e3 * lmed['deferred_max_s']:.2f} ms at most.",
        "",
        "The largest updates of each run (t, latency, the Newton iterations of the estimate's step; "
        "\"notes\": the update said more, in `summary.json`), run by run:",
        "",
        largest_line("paper's 14 sensors", [x["largest_updates"] for x in latencies]),
        largest_line("paper's 14 sensors, noisy samples", [r["largest_updates"] for r in noisy_rows]),
        largest_line("esc set", [r["largest_updates"] for r in esc_rows]),
        "",
        f"Observer formulations over the first {args.formulation_t_end:g} s: 2 n_i / n_i CPU time "
        f"{fmed['ratio_two_n_i_to_n_i']:.2f} (median), Newton iterations {fmed['two_n_i_newton_iterations']:.0f} "
        f"against {fmed['n_i_newton_iterations']:.0f}, largest estimate difference "
        f"{fmed['max_estimate_difference']:.1e}.",
        "",
    ]
    if startup is not None:
        table_lines += [
            f"Start-up ({startup['what']}): {startup['cold_s']:.1f} s with an empty compilation cache, "
            f"{startup['warm_s']:.1f} s with the cache, {startup['reference_path_s']:.1f} s on the numpy "
            "reference path.", ""]
    table = "\n".join(table_lines)
    profile_model = _profile(lambda: simulate_model(params, maneuver, args.dt, args.profile_t_end))
    short = Prototype(params, maneuver, args.dt).simulate(args.profile_t_end)
    profile_observer = _profile(lambda: simulate_observer(model_params, maneuver, short))
    with study_output(args.out, STUDY, OUTPUTS) as tmp:
        write_json(tmp / "summary.json", summary)
        (tmp / "table.md").write_text(f"<!-- {summary['provenance']['command']} @ "
                                      f"{summary['provenance']['git_revision']} -->\n" + table)
        (tmp / "profile_model.txt").write_text(profile_model)
        (tmp / "profile_observer.txt").write_text(profile_observer)
        _latency_figure(latencies[-1], noisy_latency, esc_latency, args.dt, tmp / "latency.png")
    print(table)
    return summary


def report(summary: dict, args: argparse.Namespace) -> None:
    """What the study prints when it has written its results."""
    print(f"wrote {args.out}/")


def main(argv: list[str] | None = None) -> int:
    return run_main(STUDY, argv, parse_args, run_study, report)


if __name__ == "__main__":
    raise SystemExit(main())
