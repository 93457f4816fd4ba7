"""The paper's study: ``python -m studies.passat_observer``.

Three runs on the maneuver (paper Section 7):

* prototype: the Exudyn car with the nominal parameters (the "real car");
* model: the in-house matrix-R model with 100 kg more on the chassis, inputs only;
* observer: the same model corrected by the continuous EKF with the prototype's 14
  noise-free position measurements (Section 5), one sample per step.

Writes ``--out`` (default ``results/passat_observer/``): ``figure3.png`` (inputs),
``figure4.png`` (chassis CoM x, y, z and Cardan angles of the three runs), ``table1.md``
(CPU time and Newton iterations beside the paper's), ``summary.json`` (all of it, plus the
RMS and maximum error of the model and of the observer against the prototype for each
Fig. 4 quantity and each channel), with the command, revision, parameters and date.

While the prototype runs, a second process compiles the model's and the observer's kernels
(:mod:`studies.kernel_warm_up`; on a machine with an empty numba cache that takes longer
than the prototype's run). The prototype run is cached in ``--cache-dir`` (default ``.cache/prototype/``,
:mod:`studies.prototype_cache`) and reused when the parameter file, the maneuver file, the
step, the end time and the code of ``vehicle/`` are unchanged; the study says when it
does. ``--no-cache`` runs the prototype anew and refreshes the cache entry.

``--out`` must be a new or empty folder, or one this study wrote (:mod:`studies.outputs`;
the default folder of the repository may be adopted while it holds only files of the
names above); it is checked before the runs. Exit code 2 on bad input or a failed run,
130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from observer.car.covariances import ObserverCovariances
from observer.car.simulate import simulate_model, simulate_observer
from observer.metrics import error_metrics
from studies.cli import positive_float, run_main
from studies.kernel_warm_up import KernelWarmUp
from studies.outputs import check_output_folder, study_output
from studies.prototype_cache import DEFAULT_CACHE, prototype_run
from studies.provenance import provenance, write_json
from vehicle.maneuver import load_maneuver
from vehicle.parameters import load_parameters
from vehicle.run import VehicleRun
from vehicle.run_plots import BODY_QUANTITIES, body_quantities, plot_body_overlay, plot_inputs

STUDY = "studies.passat_observer"
DEFAULT_OUT = Path("results/passat_observer")
#: every file the study may write into ``--out``
OUTPUTS = ("figure3.png", "figure4.png", "table1.md", "summary.json")
PAPER_TABLE1 = {"prototype": (48.09, 22938), "model": (48.06, 22935), "observer": (228.37, 113817)}


def errors(reference: VehicleRun, run: VehicleRun) -> dict:
    """RMS and max error of ``run`` against ``reference``: Fig. 4 quantities and channels.

    With ``d = run - reference`` at every sample: ``rms = sqrt(mean(d**2))``,
    ``max = max |d|`` (:func:`observer.metrics.error_metrics`; a NaN raises).
    """
    keys = [key for key, _ in BODY_QUANTITIES]
    body = error_metrics(body_quantities(run), body_quantities(reference), reference.time, names=keys)
    channels = error_metrics(run.channels, reference.channels, reference.time, names=list(reference.channel_names))
    out: dict = {key: {"rms": m.rms, "max": m.max_abs} for key, m in body.items()}
    out["channels"] = {name: {"rms": m.rms, "max": m.max_abs} for name, m in channels.items()}
    return out


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m studies.passat_observer", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--params", type=Path, default=None)
    ap.add_argument("--maneuver", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--t-end", type=positive_float, default=None, help="end time, s (default: the maneuver's)")
    ap.add_argument("--dt", type=positive_float, default=1e-3, help="fixed time step, s (default 0.001)")
    ap.add_argument("--xi-scale", type=positive_float, default=1.0, help="factor on the measurement covariance Xi")
    ap.add_argument("--no-cache", action="store_true",
                    help="run the prototype even if a cached run matches, and refresh the cache entry")
    ap.add_argument("--cache-dir", type=Path, default=DEFAULT_CACHE, help="where the prototype run is cached")
    return ap.parse_args(argv)


def _table(runs: dict[str, VehicleRun], cached: bool) -> str:
    lines = [
        "| run | CPU time (s) | Newton iterations | iterations per step | CPU / simulated time "
        "| paper: CPU time (s) | paper: iterations |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, run in runs.items():
        sim_t = float(run.time[-1] - run.time[0])
        cpu, its = PAPER_TABLE1[name]
        lines.append(f"| {name} | {run.cpu_time_s:.2f} | {run.newton_iterations} | "
                     f"{run.newton_iterations / run.steps:.2f} | {run.cpu_time_s / sim_t:.2f} | {cpu:.2f} | {its} |")
    lines.append("")
    lines.append("Paper: Intel Core 2 Duo E6550 at 2.33 GHz. Here: CPU times on this project's shared "
                 "2-core machine, one run at a time (the benchmark study measures ratios side by side).")
    if cached:
        lines.append("The prototype's row is from a cached run with the same inputs, parameters and code.")
    return "\n".join(lines) + "\n"


def run_study(args: argparse.Namespace, argv: list[str] | None) -> dict:
    check_output_folder(args.out, STUDY, OUTPUTS)
    prov = provenance(STUDY, argv)
    params = load_parameters(args.params)
    model_params = params.with_extra_chassis_mass(100.0)
    maneuver = load_maneuver(args.maneuver)
    covariances = ObserverCovariances(dt=args.dt, xi_scale=args.xi_scale)
    # the kernels compile in a second process while the prototype runs (studies.kernel_warm_up)
    warm_up = KernelWarmUp(args.params, args.maneuver, args.dt,
                           maneuver.t_end_s if args.t_end is None else args.t_end)
    proto, cached = prototype_run(params, maneuver, args.dt, args.t_end, args.cache_dir, refresh=args.no_cache,
                                  on_run=warm_up.start)
    print(f"prototype: {'cached run reused' if cached else 'run'}, CPU {proto.cpu_time_s:.1f} s", flush=True)
    message = warm_up.wait()
    if message:
        print(message, flush=True)
    model = simulate_model(model_params, maneuver, args.dt, args.t_end)
    print(f"model: CPU {model.cpu_time_s:.1f} s", flush=True)
    observer, counters = simulate_observer(model_params, maneuver, proto, covariances)
    print(f"observer: CPU {observer.cpu_time_s:.1f} s", flush=True)
    runs = {"prototype": proto, "model": model, "observer": observer}
    summary = {
        "provenance": prov,
        "parameters": {"file": params.source, "prototype_total_mass_kg": params.total_mass_kg,
                       "model_total_mass_kg": model_params.total_mass_kg},
        "maneuver": {"file": maneuver.source, "name": maneuver.name},
        "dt": args.dt,
        "prototype_cached": cached,
        "covariances": {"sensor_std": covariances.sensor_std, "position_process_std": covariances.position_process_std,
                        "velocity_process_std": covariances.velocity_process_std,
                        "initial_position_std": covariances.initial_position_std,
                        "initial_velocity_std": covariances.initial_velocity_std, "xi_scale": covariances.xi_scale},
        "runs": {name: {"cpu_time_s": r.cpu_time_s, "newton_iterations": r.newton_iterations, "steps": r.steps,
                        "iterations_per_step": r.newton_iterations / r.steps,
                        "real_time_factor": r.cpu_time_s / float(r.time[-1] - r.time[0])}
                 for name, r in runs.items()},
        "paper_table1": {k: {"cpu_time_s": v[0], "newton_iterations": v[1]} for k, v in PAPER_TABLE1.items()},
        "observer_to_model_cpu_ratio": observer.cpu_time_s / model.cpu_time_s,
        "observer_counters": counters,
        "errors": {"model": errors(proto, model), "observer": errors(proto, observer)},
    }
    with study_output(args.out, STUDY, OUTPUTS) as tmp:
        plot_inputs(maneuver, tmp / "figure3.png")
        plot_body_overlay(runs, tmp / "figure4.png",
                          title="prototype (Exudyn), model (+100 kg) and observer (EKF, 14 position sensors)")
        (tmp / "table1.md").write_text(f"<!-- {prov['command']} @ {prov['git_revision']} -->\n" + _table(runs, cached))
        write_json(tmp / "summary.json", summary)
    return summary


def report(summary: dict, args: argparse.Namespace) -> None:
    """What the study prints when it has written its results."""
    e = summary["errors"]
    for key in ("com_z", "pitch"):
        print(f"{key}: max error model {e['model'][key]['max']:.4g}, observer {e['observer'][key]['max']:.4g}")
    print(json.dumps(summary["runs"], indent=1))
    print(f"wrote {args.out}/")


def main(argv: list[str] | None = None) -> int:
    return run_main(STUDY, argv, parse_args, run_study, report)


if __name__ == "__main__":
    raise SystemExit(main())
