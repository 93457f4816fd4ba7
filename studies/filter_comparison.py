"""Two filters on one model: ``python -m studies.filter_comparison``.

The continuous EKF at position level (size n_i, :class:`observer.filters.ekf.EKFObserver`) and a
discrete unscented Kalman filter (:class:`observer.filters.unscented.UnscentedObserver`, filterpy)
run through the same online interface, ``update(t, y)``, with the same covariances
(converted for the UKF: ``Q_d = Theta dt``, ``R_d = Xi / dt``):

* four-bar (:func:`observer.natural.mechanisms.four_bar`): the "prototype" is the same model
  released at rest (exact model); both filters start 0.15 rad and 1 rad/s off, over
  ``--four-bar-t-end`` seconds, once with noise-free sensors and once with Gaussian
  sensor noise of the assumed variance ``Xi / dt`` (seeded ``numpy.random.Generator``,
  ``--seed``);
* car: the first ``--t-end`` seconds of the ISO maneuver, the model with 100 kg more on
  the chassis fed with the Exudyn prototype's 14 noise-free channels (the prototype run
  comes from :func:`studies.prototype_cache.prototype_run`, cached in ``--cache-dir``),
  both filters from the model's static equilibrium, the default
  :class:`~observer.car.covariances.ObserverCovariances`. The UKF uses ``alpha =
  --car-alpha`` (default 0.1) there: with alpha = 1 the default P0 puts sigma points
  0.53 rad/s of wheel spin from the car at rest, where the model's Newton-Raphson fails.

Reported per filter: RMS estimation errors (whole run and second half), CPU time per
step (one BLAS thread, as :func:`observer.car.simulate.simulate_observer`), the UKF/EKF cost
ratio. The CPU times are of one run on a shared machine: ratios are the figure to read.

Writes ``--out`` (default ``results/filter_comparison/``) when the study has finished:
``summary.json`` (all figures, command, revision, parameters, date), ``table.md`` and
``figure.png``. ``--out`` must be a new or empty folder, or one this study wrote
(:mod:`studies.outputs`; the default folder of the repository may be adopted while it
holds only files of these names); it is checked before the runs.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from threadpoolctl import threadpool_limits

from observer.car.model import build_car
from observer.car.covariances import ObserverCovariances
from observer.filters.ekf import EKFObserver
from observer.integrator import NewtonError, TrapezoidalIntegrator
from observer.metrics import error_metrics
from observer.natural.matrix_r import PositionProblemError
from observer.natural.mechanisms import four_bar
from observer.car.inputs import maneuver_inputs
from observer.car.simulate import car_inputs_setter, model_static_state
from observer.filters.unscented import UnscentedObserver
from studies.cli import nonnegative_int, positive_float, run_main
from studies.outputs import check_output_folder, study_output
from studies.prototype_cache import DEFAULT_CACHE, prototype_run
from studies.provenance import provenance, write_json
from vehicle.maneuver import load_maneuver
from vehicle.parameters import MODEL_EXTRA_MASS_KG, load_parameters
from vehicle.run import SimulationError

STUDY = "studies.filter_comparison"
DEFAULT_OUT = Path("results/filter_comparison")
#: every file the study may write into ``--out``
OUTPUTS = ("figure.png", "table.md", "summary.json")
FILTERS = ("ekf", "ukf")
FOUR_BAR_THETA0 = np.pi / 2 + 0.4          # release angle of the crank, rad
FOUR_BAR_START_ERROR = (0.15, 1.0)         # initial estimate minus truth: rad, rad/s
FOUR_BAR_THETA = np.diag([1e-8, 1e-2])
FOUR_BAR_XI = np.array([[1e-6]])
FOUR_BAR_P0 = np.diag([1e-2, 1.0])
OBSERVER_ACCELERATION_TOL = 1e-6   # Newton tolerance on the accelerations' leftover, rad/s^2


@dataclass(frozen=True)
class Track:
    """A filter's estimates at t_1, t_2, ... and what they cost."""

    time: np.ndarray
    z: np.ndarray
    w: np.ndarray
    cpu_s: float
    counters: dict

    @property
    def steps(self) -> int:
        return len(self.time)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m studies.filter_comparison", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--params", type=Path, default=None)
    ap.add_argument("--maneuver", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--t-end", type=positive_float, default=0.3, help="car window, s of the maneuver (default 0.3)")
    ap.add_argument("--four-bar-t-end", type=positive_float, default=1.5, help="four-bar horizon, s (default 1.5)")
    ap.add_argument("--dt", type=positive_float, default=1e-3, help="fixed time step, s (default 0.001)")
    ap.add_argument("--seed", type=nonnegative_int, default=20261213, help="seed of the four-bar's sensor noise")
    ap.add_argument("--alpha", type=positive_float, default=1.0, help="UKF sigma-point spread on the four-bar")
    ap.add_argument("--car-alpha", type=positive_float, default=0.1, help="UKF sigma-point spread on the car")
    ap.add_argument("--no-cache", action="store_true",
                    help="run the prototype even if a cached run matches, and refresh the cache entry")
    ap.add_argument("--cache-dir", type=Path, default=DEFAULT_CACHE, help="where the prototype run is cached")
    return ap.parse_args(argv)


# ------------------------------------------------------------------------------ running
def run_filter(name: str, observer, times: np.ndarray, samples: np.ndarray) -> Track:
    """Feed ``samples[k]`` at ``times[k]`` through ``observer.update``; CPU time of the loop."""
    steps, ni = len(times), observer.kinematics.n_independent
    z, w = np.empty((steps, ni)), np.empty((steps, ni))
    with threadpool_limits(limits=1, user_api="blas"):
        cpu0 = time.process_time()
        try:
            for k in range(steps):
                est = observer.update(float(times[k]), samples[k])
                observer.run_deferred()      # the update's deferred work, as an online loop makes it
                z[k], w[k] = est.z, est.w
        except (NewtonError, PositionProblemError, np.linalg.LinAlgError) as exc:
            raise SimulationError(f"{name} failed: {exc}") from exc
        cpu = time.process_time() - cpu0
    return Track(np.asarray(times, float), z, w, cpu, dict(observer.counters))


def _second_half_s(track: Track) -> float:
    """The first time of the second half of a track, ``t[steps // 2]``."""
    return float(track.time[track.steps // 2])


def _metrics(track: Track, z_true: np.ndarray, w_true: np.ndarray | None) -> dict:
    """RMS and max error of the track's z (and w), all columns pooled, whole run and second half.

    ``rms = sqrt(mean(d**2))``, ``max = max |d|`` of ``d = estimate - truth`` over every
    sample and column (:func:`observer.metrics.error_metrics`; a NaN raises).
    """
    est, ref = {"z": track.z}, {"z": z_true}
    if w_true is not None:
        est["w"], ref["w"] = track.w, w_true
    whole = error_metrics(est, ref, track.time)
    late = error_metrics(est, ref, track.time, since_s=_second_half_s(track))
    out = {"rms_z": whole["z"].rms, "rms_z_second_half": late["z"].rms, "max_z": whole["z"].max_abs}
    if w_true is not None:
        out |= {"rms_w": whole["w"].rms, "rms_w_second_half": late["w"].rms}
    out |= {"cpu_time_s": track.cpu_s, "cpu_per_step_s": track.cpu_s / track.steps, "steps": track.steps,
            "newton_iterations_per_step": track.counters["newton_iterations"] / track.steps}
    return out


def _comparison(tracks: dict[str, Track]) -> dict:
    """The UKF/EKF cost ratio and the RMS of ``ukf - ekf`` (z, w; columns pooled) over the second half."""
    ekf, ukf = tracks["ekf"], tracks["ukf"]
    late = error_metrics({"z": ukf.z, "w": ukf.w}, {"z": ekf.z, "w": ekf.w}, ekf.time, since_s=_second_half_s(ekf))
    return {"ukf_to_ekf_cpu": ukf.cpu_s / ekf.cpu_s,
            "rms_ukf_minus_ekf_z_second_half": late["z"].rms,
            "rms_ukf_minus_ekf_w_second_half": late["w"].rms}


# ------------------------------------------------------------------------------ four-bar
def four_bar_truth(dt: float, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The four-bar released at rest (the exact model): times, z and w at t_1 .. t_steps."""
    integ = TrapezoidalIntegrator(four_bar().kinematics, np.array([FOUR_BAR_THETA0]), np.zeros(1), dt,
                                  acceleration_tol=OBSERVER_ACCELERATION_TOL)
    out = np.empty((steps, 3))
    for k in range(steps):
        integ.step()
        out[k] = integ.t, integ.z[0], integ.zd[0]
    return out[:, 0], out[:, 1:2], out[:, 2:3]


def _four_bar_observer(name: str, dt: float, alpha: float):
    z0 = np.array([FOUR_BAR_THETA0 + FOUR_BAR_START_ERROR[0]])
    w0 = np.array([FOUR_BAR_START_ERROR[1]])
    common = {"theta": FOUR_BAR_THETA, "xi": FOUR_BAR_XI, "p0": FOUR_BAR_P0,
              "acceleration_tol": OBSERVER_ACCELERATION_TOL}
    if name == "ekf":
        return EKFObserver(four_bar().kinematics, z0, w0, dt, **common)
    return UnscentedObserver(four_bar().kinematics, z0, w0, dt, alpha=alpha, **common)


def four_bar_part(t_end: float, dt: float, alpha: float, rng: np.random.Generator) -> tuple[dict, dict]:
    """Both filters, noise-free and noisy sensors: (summary, tracks by case and filter)."""
    steps = round(t_end / dt)
    times, z_true, w_true = four_bar_truth(dt, steps)
    sigma = float(np.sqrt(FOUR_BAR_XI[0, 0] / dt))
    cases = {"noise_free": z_true, "noisy": z_true + sigma * rng.normal(size=z_true.shape)}
    summary: dict = {"t_end_s": float(times[-1]), "sensor_std_rad": sigma,
                     "initial_error": {"z_rad": FOUR_BAR_START_ERROR[0], "w_rad_s": FOUR_BAR_START_ERROR[1]},
                     "alpha": alpha, "theta": np.diag(FOUR_BAR_THETA).tolist(), "xi": FOUR_BAR_XI[0, 0],
                     "p0": np.diag(FOUR_BAR_P0).tolist(), "cases": {}}
    tracks: dict = {"truth": (times, z_true, w_true)}
    for case, samples in cases.items():
        tracks[case] = {name: run_filter(f"four-bar {name} ({case})", _four_bar_observer(name, dt, alpha),
                                         times, samples) for name in FILTERS}
        summary["cases"][case] = {name: _metrics(tracks[case][name], z_true, w_true) for name in FILTERS}
        summary["cases"][case]["comparison"] = _comparison(tracks[case])
        print(f"four-bar, {case}: " + ", ".join(
            f"{n} RMS z {summary['cases'][case][n]['rms_z_second_half']:.2e} rad, "
            f"{1e3 * summary['cases'][case][n]['cpu_per_step_s']:.2f} ms/step" for n in FILTERS), flush=True)
    return summary, tracks


# ------------------------------------------------------------------------------ car
def _car_observer(name: str, params, maneuver, cov: ObserverCovariances, t0: float, alpha: float):
    car = build_car(params)
    car.inputs.set(maneuver_inputs(maneuver, 0.0))
    z0 = model_static_state(car)
    car.inputs.set(maneuver_inputs(maneuver, t0))
    args = (car.kinematics, z0, np.zeros(len(z0)), cov.dt, cov.theta, cov.xi, cov.p0)
    set_inputs = car_inputs_setter(car, maneuver)     # the maneuver's exact inputs
    if name == "ekf":
        return EKFObserver(*args, t0=t0, set_inputs=set_inputs)
    return UnscentedObserver(*args, t0=t0, alpha=alpha, set_inputs=set_inputs)


def car_part(args: argparse.Namespace) -> tuple[dict, dict]:
    """Both filters on the car (+100 kg) with the prototype's noise-free channels."""
    params = load_parameters(args.params)
    model_params = params.with_extra_chassis_mass(MODEL_EXTRA_MASS_KG)
    maneuver = load_maneuver(args.maneuver)
    proto, cached = prototype_run(params, maneuver, args.dt, args.t_end, args.cache_dir, refresh=args.no_cache)
    print(f"car prototype: {'cached run reused' if cached else 'run'} ({proto.steps} steps)", flush=True)
    cov = ObserverCovariances(dt=args.dt)
    times, channels = proto.time[1:], proto.channels[1:]
    tracks = {name: run_filter(f"car {name}", _car_observer(name, model_params, maneuver, cov, float(proto.time[0]),
                                                             args.car_alpha), times, channels)
              for name in FILTERS}
    summary: dict = {"parameters_file": params.source, "maneuver_file": maneuver.source,
                     "model_extra_mass_kg": MODEL_EXTRA_MASS_KG, "t_end_s": float(proto.time[-1]),
                     "prototype_cached": cached, "alpha": args.car_alpha, "channels": list(proto.channel_names)}
    for name in FILTERS:
        m = _metrics(tracks[name], channels, None)
        names = list(proto.channel_names)
        whole = error_metrics(tracks[name].z, channels, times, names=names)
        late = error_metrics(tracks[name].z, channels, times, since_s=_second_half_s(tracks[name]), names=names)
        m["rms_per_channel"] = {c: whole[c].rms for c in names}
        m["rms_per_channel_second_half"] = {c: late[c].rms for c in names}
        summary[name] = m
    summary["comparison"] = _comparison(tracks)
    print("car: " + ", ".join(f"{n} RMS p1_z {1e3 * summary[n]['rms_per_channel']['p1_z']:.3f} mm, "
                              f"{1e3 * summary[n]['cpu_per_step_s']:.1f} ms/step" for n in FILTERS), flush=True)
    return summary, {"channels": (times, channels, list(proto.channel_names)), **tracks}


# ------------------------------------------------------------------------------ outputs
def _figure(fb_tracks: dict, car_tracks: dict, summary: dict):
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5))
    times, z_true, _ = fb_tracks["truth"]
    styles = {"ekf": {"color": "tab:blue", "label": "continuous EKF (n_i)"},
              "ukf": {"color": "tab:orange", "ls": "--", "label": "UKF (filterpy)"}}
    for name in FILTERS:
        axes[0, 0].semilogy(times, np.abs(fb_tracks["noise_free"][name].z[:, 0] - z_true[:, 0]) + 1e-16,
                            **styles[name])
        axes[0, 1].plot(times, 1e3 * (fb_tracks["noisy"][name].z[:, 0] - z_true[:, 0]), lw=0.8, **styles[name])
    sigma = summary["four_bar"]["sensor_std_rad"]
    axes[0, 1].axhspan(-1e3 * sigma, 1e3 * sigma, color="0.9", label="sensor noise, +-1 std")
    axes[0, 0].set_title("four-bar, noise-free sensors, from a wrong start")
    axes[0, 0].set_ylabel("|crank angle error| (rad)")
    axes[0, 1].set_title("four-bar, noisy sensors")
    axes[0, 1].set_ylabel("crank angle error (mrad)")
    car_t, channels, names = car_tracks["channels"]
    k = names.index("p1_z")
    for name in FILTERS:
        axes[1, 0].plot(car_t, 1e3 * (car_tracks[name].z[:, k] - channels[:, k]), **styles[name])
    axes[1, 0].set_title("car (+100 kg) against the prototype")
    axes[1, 0].set_ylabel("p1_z error (mm)")
    for ax in (axes[0, 0], axes[0, 1], axes[1, 0]):
        ax.set_xlabel("t (s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    labels, values, colors = [], [], []
    for system, cpu in (("four-bar", summary["four_bar"]["cases"]["noise_free"]), ("car", summary["car"])):
        for name in FILTERS:
            labels.append(f"{system}\n{name}")
            values.append(1e3 * cpu[name]["cpu_per_step_s"])
            colors.append(styles[name]["color"])
    axes[1, 1].bar(labels, values, color=colors)
    axes[1, 1].set_yscale("log")
    axes[1, 1].set_ylabel("CPU time per step (ms)")
    axes[1, 1].set_title("cost (one run, shared machine)")
    axes[1, 1].grid(alpha=0.3, axis="y")
    fig.tight_layout()
    return fig


def _table(summary: dict) -> str:
    fb, car = summary["four_bar"], summary["car"]
    lines = [("| system, sensors | filter | RMS z error, 2nd half | RMS w error, 2nd half | CPU per step (ms) "
              "| UKF / EKF CPU |"), "|---|---|---|---|---|---|"]
    for case in ("noise_free", "noisy"):
        c = fb["cases"][case]
        for name in FILTERS:
            ratio = f"{c['comparison']['ukf_to_ekf_cpu']:.1f}" if name == "ukf" else ""
            lines.append(f"| four-bar, {case.replace('_', '-')} | {name} | {c[name]['rms_z_second_half']:.2e} rad | "
                         f"{c[name]['rms_w_second_half']:.2e} rad/s | {1e3 * c[name]['cpu_per_step_s']:.2f} | {ratio} |")
    for name in FILTERS:
        ratio = f"{car['comparison']['ukf_to_ekf_cpu']:.1f}" if name == "ukf" else ""
        lines.append(f"| car, noise-free (p1_z) | {name} | "
                     f"{1e3 * car[name]['rms_per_channel_second_half']['p1_z']:.4f} mm "
                     f"(whole window {1e3 * car[name]['rms_per_channel']['p1_z']:.3f} mm) | - | "
                     f"{1e3 * car[name]['cpu_per_step_s']:.1f} | {ratio} |")
    lines += ["", (f"Four-bar: {fb['t_end_s']:g} s, both filters start {fb['initial_error']['z_rad']} rad and "
                   f"{fb['initial_error']['w_rad_s']} rad/s off; sensor noise std {fb['sensor_std_rad']:.3g} rad "
                   f"(seed {summary['parameters']['seed']}). Car: first {car['t_end_s']:g} s of the maneuver, "
                   f"model +{car['model_extra_mass_kg']:g} kg, prototype's noise-free channels (the whole window includes "
                   "each filter's start from the model's static equilibrium). UKF: Q_d = Theta dt, R_d = Xi / dt; "
                   f"alpha = {fb['alpha']:g} (four-bar), {car['alpha']:g} (car), beta = 2, kappa = 0."),
              "CPU times of one run on a shared 2-core machine, one BLAS thread."]
    return "\n".join(lines) + "\n"


def run_study(args: argparse.Namespace, argv: list[str] | None) -> dict:
    check_output_folder(args.out, STUDY, OUTPUTS)
    prov = provenance(STUDY, argv)
    for label, value in (("--t-end", args.t_end), ("--four-bar-t-end", args.four_bar_t_end)):
        if not (np.isfinite(value) and value >= 2 * args.dt):
            raise ValueError(f"{label} = {value!r} s must cover at least two steps of {args.dt} s")
    if not (np.isfinite(args.dt) and 0.0 < args.dt <= 0.01):
        raise ValueError(f"--dt = {args.dt!r} s must be in (0, 0.01]")
    rng = np.random.default_rng(args.seed)
    fb_summary, fb_tracks = four_bar_part(args.four_bar_t_end, args.dt, args.alpha, rng)
    car_summary, car_tracks = car_part(args)
    summary = {
        "provenance": prov,
        "parameters": {"dt": args.dt, "seed": args.seed, "t_end_s": args.t_end, "four_bar_t_end_s": args.four_bar_t_end,
                       "ukf": {"alpha_four_bar": args.alpha, "alpha_car": args.car_alpha, "beta": 2.0, "kappa": 0.0,
                               "process_noise": "Q_d = Theta dt", "measurement_noise": "R_d = Xi / dt"}},
        "four_bar": fb_summary,
        "car": car_summary,
        "cost_ratio_ukf_to_ekf": {"four_bar": fb_summary["cases"]["noise_free"]["comparison"]["ukf_to_ekf_cpu"],
                                  "four_bar_noisy": fb_summary["cases"]["noisy"]["comparison"]["ukf_to_ekf_cpu"],
                                  "car": car_summary["comparison"]["ukf_to_ekf_cpu"]},
    }
    fig = _figure(fb_tracks, car_tracks, summary)
    table = _table(summary)
    try:
        with study_output(args.out, STUDY, OUTPUTS) as tmp:
            fig.savefig(tmp / "figure.png", dpi=120)
            (tmp / "table.md").write_text(f"<!-- {prov['command']} @ {prov['git_revision']} -->\n" + table)
            write_json(tmp / "summary.json", summary)
    finally:
        plt.close(fig)
    print(table)
    return summary


def report(summary: dict, args: argparse.Namespace) -> None:
    """What the study prints when it has written its results."""
    print(f"wrote {args.out}/")


def main(argv: list[str] | None = None) -> int:
    return run_main(STUDY, argv, parse_args, run_study, report)


if __name__ == "__main__":
    raise SystemExit(main())
