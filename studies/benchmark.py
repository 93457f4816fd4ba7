"""Benchmark: ``python -m studies.benchmark``.

CPU time and Newton iterations of the in-house model against the Exudyn prototype on the
same maneuver, measured side by side: the runs alternate (prototype, model, prototype,
model, ...) in one process, ``--repeats`` times, and the study reports medians and the
median of the per-pair ratios, so that a noisy, shared machine affects both alike. A
profile of the model (cProfile, ``--profile-t-end`` seconds of maneuver) shows where its
time goes.

Writes ``--out`` (default ``results/benchmark/``): ``summary.json``, ``table.md`` and
``profile_model.txt``, with the command, revision and date.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import statistics
from pathlib import Path

from observer.simulate import simulate_model
from studies.cli import run_main
from studies.provenance import atomic_output, provenance, write_json
from vehicle.maneuver import load_maneuver
from vehicle.parameters import load_parameters
from vehicle.prototype import Prototype

DEFAULT_OUT = Path("results/benchmark")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m studies.benchmark", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--params", type=Path, default=None)
    ap.add_argument("--maneuver", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--t-end", type=float, default=None, help="end time, s (default: the maneuver's)")
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--profile-t-end", type=float, default=2.0)
    return ap.parse_args(argv)


def _profile(params, maneuver, dt: float, t_end: float) -> str:
    profiler = cProfile.Profile()
    profiler.enable()
    simulate_model(params, maneuver, dt, t_end)
    profiler.disable()
    out = io.StringIO()
    stats = pstats.Stats(profiler, stream=out)
    stats.sort_stats("tottime").print_stats(25)
    return out.getvalue()


def run_study(args: argparse.Namespace, argv: list[str] | None) -> dict:
    prov = provenance("studies.benchmark", argv)  # the code as it is when the run starts
    if args.repeats < 1:
        raise ValueError(f"--repeats = {args.repeats} must be at least 1")
    params = load_parameters(args.params)
    maneuver = load_maneuver(args.maneuver)
    rows = []
    for k in range(args.repeats):
        proto = Prototype(params, maneuver, args.dt).simulate(args.t_end)
        model = simulate_model(params, maneuver, args.dt, args.t_end, z0=proto.channels[0])
        rows.append({
            "prototype_cpu_time_s": proto.cpu_time_s, "model_cpu_time_s": model.cpu_time_s,
            "prototype_newton_iterations": proto.newton_iterations, "model_newton_iterations": model.newton_iterations,
            "ratio_model_to_prototype": model.cpu_time_s / proto.cpu_time_s, "steps": model.steps,
            "simulated_time_s": float(model.time[-1]),
        })
        print(f"run {k + 1}: prototype {proto.cpu_time_s:.2f} s, model {model.cpu_time_s:.2f} s", flush=True)
    med = {key: statistics.median(r[key] for r in rows) for key in rows[0]}
    steps, sim_t = rows[0]["steps"], rows[0]["simulated_time_s"]
    summary = {
        "provenance": prov,
        "parameters": {"file": params.source}, "maneuver": {"file": maneuver.source},
        "dt": args.dt, "repeats": args.repeats, "steps": steps, "simulated_time_s": sim_t,
        "runs": rows,
        "median": med,
        "real_time_factor": {"prototype": med["prototype_cpu_time_s"] / sim_t, "model": med["model_cpu_time_s"] / sim_t},
        "newton_iterations_per_step": {
            "prototype": med["prototype_newton_iterations"] / steps, "model": med["model_newton_iterations"] / steps,
            "paper_model": 22935 / 22900,
        },
    }
    table = "\n".join([
        f"| run | CPU time (s), median of {args.repeats} | Newton iterations | per step | CPU / simulated time |",
        "|---|---|---|---|---|",
        f"| prototype (Exudyn) | {med['prototype_cpu_time_s']:.2f} | {med['prototype_newton_iterations']:.0f} | "
        f"{med['prototype_newton_iterations'] / steps:.2f} | {med['prototype_cpu_time_s'] / sim_t:.2f} |",
        f"| model (in-house) | {med['model_cpu_time_s']:.2f} | {med['model_newton_iterations']:.0f} | "
        f"{med['model_newton_iterations'] / steps:.2f} | {med['model_cpu_time_s'] / sim_t:.2f} |",
        "| paper's model | 48.06 | 22935 | 1.00 | 2.10 |",
        "",
        f"Median model/prototype CPU ratio, pairs run side by side: {med['ratio_model_to_prototype']:.2f}.",
        "",
    ])
    profile = _profile(params, maneuver, args.dt, args.profile_t_end)
    with atomic_output(args.out) as tmp:
        write_json(tmp / "summary.json", summary)
        (tmp / "table.md").write_text(f"<!-- {summary['provenance']['command']} @ "
                                      f"{summary['provenance']['git_revision']} -->\n" + table)
        (tmp / "profile_model.txt").write_text(profile)
    print(table)
    return summary


def report(summary: dict, args: argparse.Namespace) -> None:
    """What the study prints when it has written its results."""
    print(f"wrote {args.out}/")


def main(argv: list[str] | None = None) -> int:
    return run_main("studies.benchmark", argv, parse_args, run_study, report)


if __name__ == "__main__":
    raise SystemExit(main())
