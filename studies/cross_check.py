"""Cross-check: ``python -m studies.cross_check``.

The in-house model (natural coordinates, matrix-R, trapezoidal rule at position level)
against the Exudyn prototype, identical parameters and inputs, over the whole maneuver,
at several time steps (default 2, 1 and 0.5 ms) so that the differences are seen to
shrink with the step. The model starts from the prototype's static equilibrium (an
equilibrium of both: the road-plane position and yaw are neutral at rest).

Writes ``--out`` (default ``results/cross_check/``): ``channels.png`` and ``body.png``
(overlays at 1 ms, or the middle step), ``differences.png``, ``summary.json`` (max and
RMS difference per channel, CoM and Cardan differences per step, cost and counts, with
the command, revision, parameters and date). ``--out`` must be a new or empty folder, or
one this study wrote (:mod:`studies.outputs`; the default folder of the repository may be
adopted while it holds only files of these names); it is checked before the runs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from observer.car.model import build_car
from observer.car.simulate import simulate_model
from studies.cli import positive_float, run_main
from studies.outputs import check_output_folder, study_output
from studies.provenance import provenance, write_json
from vehicle.maneuver import load_maneuver
from vehicle.parameters import load_parameters
from vehicle.prototype import Prototype
from vehicle.run import SimulationError, VehicleRun
from vehicle.run_plots import plot_body_overlay, plot_channel_overlay, plot_differences

STUDY = "studies.cross_check"
DEFAULT_OUT = Path("results/cross_check")
#: every file the study may write into ``--out``
OUTPUTS = ("channels.png", "body.png", "differences.png", "summary.json")


def differences(prototype: VehicleRun, model: VehicleRun) -> dict:
    """Max and RMS differences: channels, CoM (Euclidean, m), Cardan angles (deg)."""
    if prototype.channels.shape != model.channels.shape:
        raise SimulationError("runs of different lengths cannot be compared")
    diff = model.channels - prototype.channels
    channels = {
        name: {"max": float(np.abs(diff[:, k]).max()), "rms": float(np.sqrt(np.mean(diff[:, k] ** 2)))}
        for k, name in enumerate(prototype.channel_names)
    }
    com = np.linalg.norm(model.com - prototype.com, axis=1)
    cardan = np.degrees(np.abs(model.cardan - prototype.cardan))
    return {
        "com_max_diff_m": float(com.max()),
        "com_rms_diff_m": float(np.sqrt(np.mean(com**2))),
        "cardan_max_diff_deg": float(cardan.max()),
        "cardan_max_diff_deg_each": dict(zip(("roll", "pitch", "yaw"), map(float, cardan.max(axis=0)))),
        "channels": channels,
    }


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m studies.cross_check", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--params", type=Path, default=None, help="parameter file")
    ap.add_argument("--maneuver", type=Path, default=None, help="maneuver file")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder")
    ap.add_argument("--t-end", type=positive_float, default=None, help="end time, s (default: the maneuver's)")
    ap.add_argument("--dts", type=positive_float, nargs="+", default=[0.002, 0.001, 0.0005],
                    help="time steps, s (default 0.002 0.001 0.0005)")
    return ap.parse_args(argv)


def run_study(args: argparse.Namespace, argv: list[str] | None) -> dict:
    check_output_folder(args.out, STUDY, OUTPUTS)
    prov = provenance(STUDY, argv)  # the code as it is when the run starts
    params = load_parameters(args.params)
    maneuver = load_maneuver(args.maneuver)
    for dt in args.dts:
        if not (np.isfinite(dt) and 0.0 < dt <= 0.01):
            raise ValueError(f"--dts: time step dt = {dt!r} s must be in (0, 0.01]")
    car = build_car(params, maneuver)
    by_dt, runs = [], {}
    for dt in sorted(args.dts, reverse=True):
        proto = Prototype(params, maneuver, dt).simulate(args.t_end)
        model = simulate_model(params, maneuver, dt, args.t_end, z0=proto.channels[0])
        d = differences(proto, model)
        by_dt.append({
            "dt": dt, "com_max_diff_m": d["com_max_diff_m"], "cardan_max_diff_deg": d["cardan_max_diff_deg"],
            "prototype_cpu_time_s": proto.cpu_time_s, "model_cpu_time_s": model.cpu_time_s,
            "prototype_newton_iterations": proto.newton_iterations, "model_newton_iterations": model.newton_iterations,
            "steps": model.steps, "details": d,
        })
        runs[dt] = (proto, model)
        print(f"dt = {dt * 1e3:g} ms: CoM {d['com_max_diff_m'] * 1e3:.3f} mm, Cardan {d['cardan_max_diff_deg']:.4f} deg, "
              f"CPU prototype {proto.cpu_time_s:.1f} s, model {model.cpu_time_s:.1f} s", flush=True)
    main_dt = 0.001 if 0.001 in runs else sorted(runs)[len(runs) // 2]
    main = next(x for x in by_dt if x["dt"] == main_dt)
    summary = {
        "provenance": prov,
        "parameters": {"file": params.source, "name": params.name},
        "maneuver": {"file": maneuver.source, "name": maneuver.name},
        "reference_dt": main_dt,
        "com_max_diff_m": main["com_max_diff_m"],
        "cardan_max_diff_deg": main["cardan_max_diff_deg"],
        "targets": {"com_max_diff_m": 0.01, "cardan_max_diff_deg": 0.05},
        "channels": main["details"]["channels"],
        "cardan_max_diff_deg_each": main["details"]["cardan_max_diff_deg_each"],
        "by_dt": [{k: v for k, v in x.items() if k != "details"} for x in by_dt],
        "model_size": {
            "variables": car.system.n, "constraints": car.system.constraint_count,
            "redundant_constraints": car.kinematics.redundant, "independent_coordinates": car.kinematics.n_independent,
            "paper": {"variables": 215, "constraints": 208},
        },
    }
    proto, model = runs[main_dt]
    with study_output(args.out, STUDY, OUTPUTS) as tmp:
        labels = {"prototype (Exudyn)": proto, "model (in-house)": model}
        plot_channel_overlay(labels, tmp / "channels.png")
        plot_body_overlay(labels, tmp / "body.png", title=f"prototype vs in-house model, dt = {main_dt * 1e3:g} ms")
        plot_differences(proto, model, tmp / "differences.png",
                         title=f"in-house model minus prototype, dt = {main_dt * 1e3:g} ms")
        write_json(tmp / "summary.json", summary)
    return summary


def report(summary: dict, args: argparse.Namespace) -> None:
    """What the study prints when it has written its results."""
    print(f"at {summary['reference_dt'] * 1e3:g} ms: CoM max diff {summary['com_max_diff_m'] * 1e3:.3f} mm, "
          f"Cardan max diff {summary['cardan_max_diff_deg']:.4f} deg; wrote {args.out}/")


def main(argv: list[str] | None = None) -> int:
    return run_main(STUDY, argv, parse_args, run_study, report)


if __name__ == "__main__":
    raise SystemExit(main())
