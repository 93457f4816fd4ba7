"""The measurement-covariance trade-off: ``python -m studies.covariance_sweep``.

The paper (Section 7): the extra 100 kg leaves a gap in the observer's vertical position
and pitch; a larger measurement-noise covariance Xi trusts the model more. This study runs
the observer (model +100 kg) for Xi scaled by ``--scales`` over the first ``--t-end``
seconds of the maneuver, twice per scale: with the prototype's noise-free sensors (the
gap: RMS error over the second half of the run) and with Gaussian sensor noise of the
default standard deviations (seeded ``numpy.random.Generator``; the noise that reaches
the estimate). A scale at which the observer fails (too small a Xi makes the corrected
equations too stiff for the step) is recorded as such, with the time it failed.

Writes ``--out`` (default ``results/covariance_sweep/``): ``sweep.png``, ``table.md``,
``summary.json`` with the command, revision, parameters and date. ``--out`` must be a new
or empty folder, or one this study wrote (:mod:`studies.outputs`; the default folder of
the repository may be adopted while it holds only files of these names); it is checked
before the runs. The prototype run comes from :mod:`studies.prototype_cache`
(``--cache-dir``; ``--no-cache`` runs it anew and refreshes the entry).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from observer.car.covariances import ObserverCovariances  # noqa: E402
from observer.car.simulate import simulate_observer  # noqa: E402
from observer.metrics import error_metrics  # noqa: E402
from studies.cli import nonnegative_int, positive_float, run_main  # noqa: E402
from studies.outputs import check_output_folder, study_output  # noqa: E402
from studies.prototype_cache import DEFAULT_CACHE, prototype_run  # noqa: E402
from studies.provenance import provenance, write_json  # noqa: E402
from vehicle.maneuver import load_maneuver  # noqa: E402
from vehicle.parameters import MODEL_EXTRA_MASS_KG, load_parameters  # noqa: E402
from vehicle.run import SimulationError, VehicleRun  # noqa: E402
from vehicle.run_plots import body_quantities  # noqa: E402

STUDY = "studies.covariance_sweep"
DEFAULT_OUT = Path("results/covariance_sweep")
#: every file the study may write into ``--out``
OUTPUTS = ("sweep.png", "table.md", "summary.json")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m studies.covariance_sweep", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--params", type=Path, default=None)
    ap.add_argument("--maneuver", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--t-end", type=positive_float, default=6.0, help="end time, s (default 6)")
    ap.add_argument("--dt", type=positive_float, default=1e-3, help="fixed time step, s (default 0.001)")
    ap.add_argument("--scales", type=positive_float, nargs="+", default=[1e-2, 1.0, 1e2, 1e4, 1e6],
                    help="factors on the measurement covariance Xi")
    ap.add_argument("--seed", type=nonnegative_int, default=20261213, help="seed of the sensor noise")
    ap.add_argument("--no-cache", action="store_true",
                    help="run the prototype even if a cached run matches, and refresh the cache entry")
    ap.add_argument("--cache-dir", type=Path, default=DEFAULT_CACHE, help="where the prototype run is cached")
    return ap.parse_args(argv)


def _noisy(run: VehicleRun, std: np.ndarray, rng: np.random.Generator) -> VehicleRun:
    noise = rng.normal(size=run.channels.shape) * std
    noise[0] = 0.0
    return dataclasses.replace(run, channels=run.channels + noise)


def _second_half_rms(reference: VehicleRun, run: VehicleRun, key: str) -> float:
    """RMS error of body quantity ``key`` over the second half of the run.

    ``sqrt(mean(d**2))`` of ``d = run - reference`` over the samples from
    ``t[len(t) // 2]`` on (:func:`observer.metrics.error_metrics`; a NaN raises).
    """
    t = reference.time
    return error_metrics(body_quantities(run), body_quantities(reference), t, since_s=t[len(t) // 2],
                         names=key)[key].rms


def run_study(args: argparse.Namespace, argv: list[str] | None) -> dict:
    check_output_folder(args.out, STUDY, OUTPUTS)
    prov = provenance(STUDY, argv)
    if any(not (np.isfinite(s) and s > 0) for s in args.scales):   # run_study called without parse_args
        raise ValueError(f"--scales must be positive, got {args.scales}")
    params = load_parameters(args.params)
    model_params = params.with_extra_chassis_mass(MODEL_EXTRA_MASS_KG)
    maneuver = load_maneuver(args.maneuver)
    proto, cached = prototype_run(params, maneuver, args.dt, args.t_end, args.cache_dir, refresh=args.no_cache)
    rng = np.random.default_rng(args.seed)
    std = np.asarray(ObserverCovariances().sensor_std)
    noisy = _noisy(proto, std, rng)
    rows = []
    for scale in args.scales:
        cov = ObserverCovariances(dt=args.dt, xi_scale=scale)
        row: dict = {"xi_scale": scale, "failure": None}
        for label, measurements in (("gap", proto), ("noisy", noisy)):
            try:
                estimate, _ = simulate_observer(model_params, maneuver, measurements, cov)
            except SimulationError as exc:   # a result of the sweep: too small a Xi is too stiff
                row["failure"] = f"{label}: {exc}"
                for key in ("com_z", "pitch"):
                    row[f"{label}_{key}"] = None
                continue
            for key in ("com_z", "pitch"):
                row[f"{label}_{key}"] = _second_half_rms(proto, estimate, key)
        rows.append(row)
        print(f"Xi x {scale:g}: {row}", flush=True)
    summary = {"provenance": prov, "parameters": {"file": params.source}, "maneuver": {"file": maneuver.source},
               "t_end_s": float(proto.time[-1]), "prototype_cached": cached, "seed": args.seed,
               "sensor_std": std.tolist(), "rows": rows}
    scales = np.array(args.scales)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    def series(key: str, factor: float) -> np.ndarray:
        return np.array([np.nan if r[key] is None else factor * r[key] for r in rows])

    for ax, key, unit, factor in ((axes[0], "com_z", "mm", 1e3), (axes[1], "pitch", "deg", 1.0)):
        ax.loglog(scales, series(f"gap_{key}", factor), "o-", label="noise-free sensors: the gap")
        ax.loglog(scales, series(f"noisy_{key}", factor), "s--", label="noisy sensors")
        for r in rows:
            if r["failure"]:
                ax.axvline(r["xi_scale"], color="tab:red", ls=":", lw=1)
        ax.set_xlabel("Xi / default Xi")
        ax.set_ylabel(f"RMS error of {key}, second half ({unit})")
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=8, title="red: observer failed")
    fig.suptitle(f"observer (model +100 kg) against the prototype, first {proto.time[-1]:g} s")
    fig.tight_layout()
    def cell(value, factor: float, digits: int) -> str:
        return "failed" if value is None else f"{factor * value:.{digits}f}"

    table = ["| Xi scale | gap com_z (mm) | gap pitch (deg) | noisy com_z (mm) | noisy pitch (deg) |",
             "|---|---|---|---|---|"]
    table += [f"| {r['xi_scale']:g} | {cell(r['gap_com_z'], 1e3, 4)} | {cell(r['gap_pitch'], 1, 5)} | "
              f"{cell(r['noisy_com_z'], 1e3, 4)} | {cell(r['noisy_pitch'], 1, 5)} |" for r in rows]
    table += [""] + [f"Xi x {r['xi_scale']:g}: {r['failure']}" for r in rows if r["failure"]]
    try:
        with study_output(args.out, STUDY, OUTPUTS) as tmp:
            fig.savefig(tmp / "sweep.png", dpi=120)
            (tmp / "table.md").write_text(f"<!-- {prov['command']} @ {prov['git_revision']} -->\n"
                                          + "\n".join(table) + "\n")
            write_json(tmp / "summary.json", summary)
    finally:
        plt.close(fig)
    return summary


def report(summary: dict, args: argparse.Namespace) -> None:
    """What the study prints when it has written its results."""
    print(f"wrote {args.out}/")


def main(argv: list[str] | None = None) -> int:
    return run_main(STUDY, argv, parse_args, run_study, report)


if __name__ == "__main__":
    raise SystemExit(main())
