"""Benchmark: ``python -m studies.benchmark``.

CPU time and Newton iterations of the in-house model and of the observer (model +100 kg
with the EKF) against the Exudyn prototype on the same maneuver, measured side by side:
the runs alternate (prototype, model, observer, ...) in one process, ``--repeats`` times,
and the study reports medians and the medians of the per-repeat ratios, so that a noisy,
shared machine affects all alike. The n_i and 2 n_i observer formulations are compared
the same way over ``--formulation-t-end`` seconds. Profiles of the model and of the
observer (cProfile, ``--profile-t-end`` seconds) show where their time goes.

Online latency: the observer fed one sample at a time, as from a live sensor stream, over
the first ``--latency-t-end`` seconds; the wall-clock time of each ``update(t, y)`` gives
its median, 90th and 99th percentiles and maximum, the share of updates that miss the
``dt`` deadline, and the cost of the steps that refresh the linearization (A, Eq. 9).

Writes ``--out`` (default ``results/benchmark/``): ``summary.json``, ``table.md``,
``latency.png`` and ``profile_model.txt``, ``profile_observer.txt``, with the command,
revision and date. ``--out`` must be a new or empty folder, or one this study wrote
(:mod:`studies.outputs`; the default folder of the repository may be adopted while it
holds only files of these names); it is checked before the runs.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import statistics
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from threadpoolctl import threadpool_limits

from observer.car.simulate import car_observer, simulate_model, simulate_observer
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
    ap.add_argument("--latency-t-end", type=positive_float, default=5.0,
                    help="horizon of the per-update latency measurement, s")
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


def update_latencies(params, maneuver, measurements: VehicleRun) -> dict:
    """Wall-clock time of each ``update(t, y)``, one sample at a time (the online use).

    Returns the latencies (s), which updates refreshed the linearization, and their
    statistics against the deadline ``dt``.
    """
    steps = len(measurements.time) - 1
    latency, refreshed = np.empty(steps), np.zeros(steps, dtype=bool)
    with threadpool_limits(limits=1, user_api="blas"):
        _, obs = car_observer(params, maneuver, measurements.dt, float(measurements.time[0]))
        for k in range(steps):
            before = obs.counters["tangent_evaluations"]
            start = time.perf_counter()
            obs.update(float(measurements.time[k + 1]), measurements.channels[k + 1])
            latency[k] = time.perf_counter() - start
            refreshed[k] = obs.counters["tangent_evaluations"] > before
    dt = measurements.dt
    return {
        "latency_s": latency, "refreshed": refreshed,
        "stats": {
            "updates": steps, "dt_s": dt,
            "median_s": float(np.median(latency)), "p90_s": float(np.percentile(latency, 90)),
            "p99_s": float(np.percentile(latency, 99)), "max_s": float(latency.max()),
            "mean_s": float(latency.mean()), "fraction_over_dt": float(np.mean(latency > dt)),
            "refreshing_updates": int(refreshed.sum()),
            "median_refreshing_s": float(np.median(latency[refreshed])) if refreshed.any() else None,
            "median_other_s": float(np.median(latency[~refreshed])),
            "share_of_time_in_refreshing_updates": float(latency[refreshed].sum() / latency.sum()),
        },
    }


def _latency_figure(latency: dict, path: Path) -> None:
    lat, refreshed, dt = 1e3 * latency["latency_s"], latency["refreshed"], latency["stats"]["dt_s"]
    fig, ax = plt.subplots(figsize=(7, 4))
    bins = np.geomspace(max(lat.min(), 1e-3), lat.max() * 1.01, 60)
    ax.hist([lat[~refreshed], lat[refreshed]], bins=bins, stacked=True,
            label=["updates", "updates that refresh the linearization (A, Eq. 9)"])
    ax.axvline(1e3 * dt, color="k", ls="--", label=f"deadline dt = {1e3 * dt:g} ms")
    ax.set_xscale("log")
    ax.set_xlabel("wall-clock time of one update(t, y) (ms)")
    ax.set_ylabel("updates")
    ax.set_title(f"observer, one sample at a time ({latency['stats']['updates']} updates, shared machine)")
    ax.legend(fontsize=8)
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
    if not (np.isfinite(args.latency_t_end) and args.latency_t_end >= 10 * args.dt):
        raise ValueError(f"--latency-t-end = {args.latency_t_end!r} s must cover at least 10 steps")
    rows, formulations, latencies = [], [], []
    for k in range(args.repeats):
        proto = Prototype(params, maneuver, args.dt).simulate(args.t_end)
        model = simulate_model(params, maneuver, args.dt, args.t_end, z0=proto.channels[0])
        observer, _ = simulate_observer(model_params, maneuver, proto)
        rows.append({
            "prototype_cpu_time_s": proto.cpu_time_s, "model_cpu_time_s": model.cpu_time_s,
            "observer_cpu_time_s": observer.cpu_time_s,
            "prototype_newton_iterations": proto.newton_iterations, "model_newton_iterations": model.newton_iterations,
            "observer_newton_iterations": observer.newton_iterations,
            "ratio_model_to_prototype": model.cpu_time_s / proto.cpu_time_s,
            "ratio_observer_to_model": observer.cpu_time_s / model.cpu_time_s, "steps": model.steps,
            "simulated_time_s": float(model.time[-1]),
        })
        short = proto.until(args.formulation_t_end)
        n_i, _ = simulate_observer(model_params, maneuver, short, formulation="n_i")
        two, _ = simulate_observer(model_params, maneuver, short, formulation="2n_i")
        formulations.append({
            "n_i_cpu_time_s": n_i.cpu_time_s, "two_n_i_cpu_time_s": two.cpu_time_s,
            "n_i_newton_iterations": n_i.newton_iterations, "two_n_i_newton_iterations": two.newton_iterations,
            "ratio_two_n_i_to_n_i": two.cpu_time_s / n_i.cpu_time_s,
            "max_estimate_difference": float(np.abs(two.channels - n_i.channels).max()),
        })
        latencies.append(update_latencies(model_params, maneuver, proto.until(args.latency_t_end)))
        print(f"run {k + 1}: prototype {proto.cpu_time_s:.2f} s, model {model.cpu_time_s:.2f} s, "
              f"observer {observer.cpu_time_s:.2f} s; 2n_i/n_i {formulations[-1]['ratio_two_n_i_to_n_i']:.2f}",
              flush=True)
    med = {key: statistics.median(r[key] for r in rows) for key in rows[0]}
    fmed = {key: statistics.median(r[key] for r in formulations) for key in formulations[0]}
    lmed = {key: statistics.median(x["stats"][key] for x in latencies)
            for key in latencies[0]["stats"] if latencies[0]["stats"][key] is not None}
    steps, sim_t = rows[0]["steps"], rows[0]["simulated_time_s"]
    summary = {
        "provenance": prov,
        "parameters": {"file": params.source}, "maneuver": {"file": maneuver.source},
        "dt": args.dt, "repeats": args.repeats, "steps": steps, "simulated_time_s": sim_t,
        "runs": rows,
        "median": med,
        "formulations": {"t_end_s": args.formulation_t_end, "runs": formulations, "median": fmed},
        "latency": {"t_end_s": args.latency_t_end, "runs": [x["stats"] for x in latencies], "median": lmed},
        "real_time_factor": {"prototype": med["prototype_cpu_time_s"] / sim_t, "model": med["model_cpu_time_s"] / sim_t,
                             "observer": med["observer_cpu_time_s"] / sim_t},
        "newton_iterations_per_step": {
            "prototype": med["prototype_newton_iterations"] / steps, "model": med["model_newton_iterations"] / steps,
            "observer": med["observer_newton_iterations"] / steps,
            "paper_model": 22935 / 22900, "paper_observer": 113817 / 22900,
        },
    }
    table = "\n".join([
        f"| run | CPU time (s), median of {args.repeats} | Newton iterations | per step | CPU / simulated time |",
        "|---|---|---|---|---|",
        f"| prototype (Exudyn) | {med['prototype_cpu_time_s']:.2f} | {med['prototype_newton_iterations']:.0f} | "
        f"{med['prototype_newton_iterations'] / steps:.2f} | {med['prototype_cpu_time_s'] / sim_t:.2f} |",
        f"| model (in-house) | {med['model_cpu_time_s']:.2f} | {med['model_newton_iterations']:.0f} | "
        f"{med['model_newton_iterations'] / steps:.2f} | {med['model_cpu_time_s'] / sim_t:.2f} |",
        f"| observer (in-house, EKF) | {med['observer_cpu_time_s']:.2f} | {med['observer_newton_iterations']:.0f} | "
        f"{med['observer_newton_iterations'] / steps:.2f} | {med['observer_cpu_time_s'] / sim_t:.2f} |",
        "| paper's model | 48.06 | 22935 | 1.00 | 2.10 |",
        "| paper's observer | 228.37 | 113817 | 4.97 | 9.97 |",
        "",
        f"Medians of the ratios of runs made side by side: model/prototype {med['ratio_model_to_prototype']:.2f}, "
        f"observer/model {med['ratio_observer_to_model']:.2f} (paper: 4.75).",
        "",
        f"Observer formulations over the first {args.formulation_t_end:g} s: 2 n_i / n_i CPU time "
        f"{fmed['ratio_two_n_i_to_n_i']:.2f} (median), Newton iterations {fmed['two_n_i_newton_iterations']:.0f} "
        f"against {fmed['n_i_newton_iterations']:.0f}, largest estimate difference "
        f"{fmed['max_estimate_difference']:.1e}.",
        "",
        f"Online latency, one sample at a time over the first {args.latency_t_end:g} s (wall clock, medians of "
        f"{args.repeats} runs): median {1e3 * lmed['median_s']:.2f} ms, 90 % {1e3 * lmed['p90_s']:.2f} ms, "
        f"99 % {1e3 * lmed['p99_s']:.2f} ms, max {1e3 * lmed['max_s']:.2f} ms against dt = {1e3 * args.dt:g} ms; "
        f"{100 * lmed['fraction_over_dt']:.1f} % of the updates miss it. The {lmed['refreshing_updates']:.0f} "
        f"updates that refresh the linearization take {1e3 * lmed.get('median_refreshing_s', float('nan')):.2f} ms "
        f"(others {1e3 * lmed['median_other_s']:.2f} ms), "
        f"{100 * lmed['share_of_time_in_refreshing_updates']:.0f} % of the time.",
        "",
    ])
    profile_model = _profile(lambda: simulate_model(params, maneuver, args.dt, args.profile_t_end))
    short = Prototype(params, maneuver, args.dt).simulate(args.profile_t_end)
    profile_observer = _profile(lambda: simulate_observer(model_params, maneuver, short))
    with study_output(args.out, STUDY, OUTPUTS) as tmp:
        write_json(tmp / "summary.json", summary)
        (tmp / "table.md").write_text(f"<!-- {summary['provenance']['command']} @ "
                                      f"{summary['provenance']['git_revision']} -->\n" + table)
        (tmp / "profile_model.txt").write_text(profile_model)
        (tmp / "profile_observer.txt").write_text(profile_observer)
        _latency_figure(latencies[-1], tmp / "latency.png")
    print(table)
    return summary


def report(summary: dict, args: argparse.Namespace) -> None:
    """What the study prints when it has written its results."""
    print(f"wrote {args.out}/")


def main(argv: list[str] | None = None) -> int:
    return run_main(STUDY, argv, parse_args, run_study, report)


if __name__ == "__main__":
    raise SystemExit(main())
