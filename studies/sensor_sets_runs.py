"""The tasks of :mod:`studies.sensor_sets`: one (maneuver, sensor set, seed) run, and the model's run.

Every task is a top-level function of a small, picklable spec (file paths, names, a seed,
the prototype run's cache key), so that any :class:`concurrent.futures.Executor` can run it
(a local process pool, or dask.distributed's ``Client.get_executor()``). A task loads the
parameters and the maneuver itself, reads the prototype's run from the cache (it never
runs Exudyn: the parent put the run there) and runs with one BLAS thread.

What a run computes (:func:`run_task`):

* the measured data, :func:`measurements` (one seeded Generator: ``SeedSequence([seed,
  maneuver_id])``), shared by the multibody observer and the single-track EKF;
* the multibody observer, :func:`observe` (:func:`observer.car.observe.observe_car` with
  the set's options :data:`OBSERVER_OPTIONS`);
* the single-track EKF on the same data, :func:`single_track` (esc-family sets only);
* their errors against the prototype, :func:`run_errors`.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from observer.car.covariances import ObserverCovariances
from observer.car.observe import CarMeasurements, car_measurements, observe_car
from observer.car.sensors import SENSOR_SETS
from observer.car.single_track import SingleTrackEKF, car_centre_of_mass
from observer.car.simulate import simulate_model
from observer.metrics import ErrorMetric, error_metrics
from studies.prototype_cache import load_entry
from vehicle.maneuver import load_maneuver
from vehicle.measurements import CORNERS, VEHICLE_QUANTITIES, vehicle_quantities
from vehicle.parameters import load_parameters
from vehicle.run import VehicleRun
from vehicle.run_plots import BODY_QUANTITIES, body_quantities

#: the EKF's options per sensor set (keyword arguments of ``observe_car``, hence of
#: ``car_observer`` and the EKF). ``measurement="discrete"``: each sample is a discrete
#: update after the model's step (the ESC signals sample every 10 ms, GNSS every 100 ms);
#: ``estimate_bias``: the IMU's residual offsets are states of the filter (the model tells
#: a roll or a yaw rate from an offset: on the lane change, without them, roll and yaw-rate
#: errors were 0.17 deg and 0.25 deg/s RMS, with them 0.06 deg and 0.10 deg/s, one seed);
#: the paper's set keeps the continuous EKF of Eq. (2) with a sample every step.
_ESC = {"measurement": "discrete", "estimate_bias": ("accelerometer", "gyro")}
OBSERVER_OPTIONS: dict[str, dict] = {
    "paper": {},
    "esc": dict(_ESC),
    "esc_gnss": dict(_ESC),
    "esc_suspension": dict(_ESC),
}
#: GNSS grade of the sets with GNSS (the data and the noise the filter assumes)
GNSS = "rtk"
#: steps between the multibody observer's virtual-sensor standard deviations
STD_EVERY = 20
#: the sensor groups the single-track EKF reads
SINGLE_TRACK_GROUPS = ("accelerometer", "gyro", "wheel_speed", "steering")
#: sideslip errors only where the prototype's CoM speed exceeds this (m/s): atan2(v_y, v_x)
#: has no meaning at standstill
SIDESLIP_MIN_SPEED_M_S = 1.0
#: Fig. 4 quantities that a set without GNSS (or the paper's position channels) cannot
#: observe: the position on the road and the heading are dead reckoning
UNOBSERVABLE_WITHOUT_POSITION = ("com_x", "com_y", "yaw")
#: sample spacing of the traces returned for the figures (steps)
TRACE_EVERY = 10


def has_single_track(set_name: str) -> bool:
    """The single-track EKF runs on the sets with the ESC sensors (not on ``paper``)."""
    return set_name.startswith("esc")


def unobservable(set_name: str) -> tuple[str, ...]:
    """Fig. 4 quantities the set leaves unobservable."""
    measured = SENSOR_SETS[set_name].measured
    return () if ("paper" in measured or "gnss_position" in measured) else UNOBSERVABLE_WITHOUT_POSITION


@dataclass(frozen=True)
class TruthRef:
    """Where a task finds the prototype's run: the cache entry and the end time to keep."""

    cache_dir: str
    key: str
    t_end_s: float


@dataclass(frozen=True)
class TaskSpec:
    """One (maneuver, set, seed) run."""

    maneuver: str            # label
    maneuver_file: str
    params_file: str
    truth: TruthRef
    set_name: str
    seed: int
    noise: bool
    traces: bool = False     # return the traces of the figures


@dataclass(frozen=True)
class ModelSpec:
    """The model's run (inputs only, +100 kg) for the figures."""

    maneuver: str
    maneuver_file: str
    params_file: str
    truth: TruthRef


def load_truth(ref: TruthRef) -> VehicleRun:
    """The prototype's run from the cache, cut at ``ref.t_end_s``; never runs the prototype."""
    run = load_entry(Path(ref.cache_dir), ref.key)
    if run is None:
        raise RuntimeError(f"the prototype run {ref.key[:16]} is not in the cache {ref.cache_dir}: "
                           "the study prepares it before the tasks")
    return run if run.time[-1] <= ref.t_end_s + 1e-9 else run.until(ref.t_end_s)


def seed_sequence(maneuver: str, seed: int) -> np.random.SeedSequence:
    """``SeedSequence([seed, crc32(maneuver label)])``: one stream per (maneuver, seed)."""
    return np.random.SeedSequence([int(seed), zlib.crc32(maneuver.encode())])


def measurements(params, truth: VehicleRun, set_name: str, rng: np.random.Generator, noise: bool) -> CarMeasurements:
    """The measured data of a run: the set's groups, plus the single-track's for the esc sets.

    The paper's channels have no error model in the parameter file: with ``noise`` they get
    Gaussian noise of the paper observer's ``ObserverCovariances().sensor_std`` (what its
    filter assumes), from the same ``rng``, at every step.
    """
    groups = SENSOR_SETS[set_name].measured
    if has_single_track(set_name):
        groups = tuple(dict.fromkeys((*groups, *SINGLE_TRACK_GROUPS)))
    paper = "paper" in groups
    other = tuple(g for g in groups if g != "paper")
    meas = car_measurements(params, truth, other, rng, noise=noise and bool(other), gnss=GNSS) if other else None
    if not paper:
        return meas
    exact = car_measurements(params, truth, ("paper",), None, noise=False, gnss=GNSS)
    values, sampled = dict(exact.values), dict(exact.sampled)
    if noise:
        std = np.asarray(ObserverCovariances().sensor_std, float)
        values["paper"] = values["paper"] + rng.normal(size=values["paper"].shape) * std
    if meas is not None:
        values, sampled = {**meas.values, **values}, {**meas.sampled, **sampled}
    return dataclasses.replace(exact, values=values, sampled=sampled, noise=noise)


def observe(set_name: str, model_params, maneuver, truth: VehicleRun, meas: CarMeasurements):
    """The multibody observer of a set on ``meas``: the one call of ``observe_car`` (options
    :data:`OBSERVER_OPTIONS`)."""
    return observe_car(model_params, maneuver, truth, set_name, meas, gnss=GNSS, std_every=STD_EVERY,
                       **OBSERVER_OPTIONS[set_name])


def single_track(model_params, meas: CarMeasurements) -> dict[str, np.ndarray]:
    """The single-track EKF on the same data; its estimates carried to the chassis CoM.

    The filter's state is the velocity of the CoM of all bodies; the prototype's quantities
    (:func:`vehicle.measurements.vehicle_quantities`) are at the chassis CoM, so
    ``v_ch = v + r e_z x (G_ch - G)`` (design offsets of the model's parameters), then
    sideslip ``atan2(v_y, v_x)`` and speed ``hypot(v_x, v_y)``. Its yaw rate is the chassis
    z rate (the prototype's: the ground z component; they differ by the roll and pitch,
    ``1 - cos`` of a few degrees). Lateral forces: per axle, in wheel axes.
    """
    t = meas.time
    ekf = SingleTrackEKF.from_sensor_parameters(model_params, dt=float(t[1] - t[0]), t0=float(t[0]))
    samples = meas.samples(SINGLE_TRACK_GROUPS)
    rows = [ekf.update(float(t[k]), samples(k)) for k in range(len(t))]
    offset = car_centre_of_mass(model_params) - np.asarray(model_params.chassis.com_m)
    v_x = np.array([e.v_x for e in rows])
    v_y = np.array([e.v_y for e in rows])
    r = np.array([e.r for e in rows])
    vx_ch, vy_ch = v_x + r * offset[1], v_y - r * offset[0]
    return {
        "sideslip_deg": np.degrees(np.arctan2(vy_ch, vx_ch)), "speed_m_s": np.hypot(vx_ch, vy_ch),
        "longitudinal_velocity_m_s": vx_ch, "lateral_velocity_m_s": vy_ch, "yaw_rate_deg_s": np.degrees(r),
        "lateral_force_front_axle_N": np.array([e.lateral_force_front_N for e in rows]),
        "lateral_force_rear_axle_N": np.array([e.lateral_force_rear_N for e in rows]),
        "std": {"sideslip_deg": np.degrees([e.sideslip_std_rad for e in rows]),
                "speed_m_s": np.array([e.speed_std_m_s for e in rows]),
                "longitudinal_velocity_m_s": np.array([e.v_x_std for e in rows]),
                "lateral_velocity_m_s": np.array([e.v_y_std for e in rows]),
                "yaw_rate_deg_s": np.degrees([e.r_std for e in rows]),
                "lateral_force_front_axle_N": np.array([e.lateral_force_front_std_N for e in rows]),
                "lateral_force_rear_axle_N": np.array([e.lateral_force_rear_std_N for e in rows])},
    }


#: the single-track's per-axle estimates and the tires they are compared with (their sum)
AXLES = {"front_axle": ("lateral_force_front_axle_N", (0, 1)), "rear_axle": ("lateral_force_rear_axle_N", (2, 3))}
#: quantities the single-track EKF does not estimate
#: (and the lateral forces per tire: only per axle)
SINGLE_TRACK_NOT_ESTIMATED = ("roll_deg", "pitch_deg", "wheel_load_N", "wheel_load_pct_static",
                              "longitudinal_force_N", "fig4")


def _coverage(err: np.ndarray, std: np.ndarray) -> float:
    """Fraction of |err| <= 2 std (0.954 for a consistent Gaussian estimate)."""
    ok = np.isfinite(err) & np.isfinite(std)
    return float(np.mean(np.abs(err[ok]) <= 2.0 * std[ok])) if ok.any() else float("nan")


def _metric(est, ref, time, name: str, keep: np.ndarray | None = None) -> ErrorMetric:
    if keep is not None:
        est, ref, time = est[keep], ref[keep], time[keep]
    if len(time) == 0:
        return ErrorMetric(name, None, None, None, 0)
    return error_metrics(est, ref, time, names=name)[name]


def run_errors(truth: VehicleRun, obs, st: dict | None, set_name: str) -> dict:
    """The errors of one run: ``{estimator: {quantity: ErrorMetric or {tire: ErrorMetric}}}``
    and the 2-sigma coverages ``{estimator: {quantity: fraction}}``.

    Every sample of the run (the start at rest included), but sideslip only where the
    prototype's speed exceeds :data:`SIDESLIP_MIN_SPEED_M_S`. Wheel loads also in % of the
    prototype's static load per tire (at t = 0, at rest): ``wheel_load_pct_static``.
    """
    t = truth.time
    ref = vehicle_quantities(truth)
    moving = ref["speed_m_s"] > SIDESLIP_MIN_SPEED_M_S
    static = ref["wheel_load_N"][0]
    std_rows = np.arange(0, len(t), STD_EVERY)[:len(obs.virtual_std_time)]
    errors: dict = {"multibody": {}}
    cover: dict = {"multibody": {}}
    for q, (_, k) in VEHICLE_QUANTITIES.items():
        est, r = obs.virtual[q], ref[q]
        keep = moving if q == "sideslip_deg" else None
        if k == 1:
            errors["multibody"][q] = _metric(est, r, t, q, keep)
        else:
            errors["multibody"][q] = {c: _metric(est[:, j], r[:, j], t, f"{q}.{c}") for j, c in enumerate(CORNERS)}
        if q in obs.virtual_std:
            e = (est - r)[std_rows]
            if keep is not None:
                e = np.where(keep[std_rows], e, np.nan)
            cover["multibody"][q] = _coverage(e, obs.virtual_std[q])
    mb = errors["multibody"]
    mb["wheel_load_pct_static"] = {c: _scaled(m, 100.0 / static[j], f"wheel_load_pct_static.{c}")
                                   for j, (c, m) in enumerate(mb["wheel_load_N"].items())}
    for axle, (_, tires) in AXLES.items():
        mb["lateral_force_N"][axle] = _metric(obs.virtual["lateral_force_N"][:, list(tires)].sum(axis=1),
                                              ref["lateral_force_N"][:, list(tires)].sum(axis=1), t,
                                              f"lateral_force_N.{axle}")
    est_body, ref_body = body_quantities(obs.motion), body_quantities(truth)
    hidden = unobservable(set_name)
    mb["fig4"] = {k: _metric(est_body[k], ref_body[k], t, k) for k, _ in BODY_QUANTITIES if k not in hidden}
    mb["fig4_drift_at_end"] = {k: float(est_body[k][-1] - ref_body[k][-1]) for k in hidden}
    if st is not None:
        s, c = {}, {}
        for q in ("sideslip_deg", "speed_m_s", "longitudinal_velocity_m_s", "lateral_velocity_m_s", "yaw_rate_deg_s"):
            keep = moving if q == "sideslip_deg" else None
            s[q] = _metric(st[q], ref[q], t, q, keep)
            e = st[q] - ref[q]
            c[q] = _coverage(np.where(moving, e, np.nan) if keep is not None else e, st["std"][q])
        s["lateral_force_N"] = {}
        for axle, (key, tires) in AXLES.items():
            truth_axle = ref["lateral_force_N"][:, list(tires)].sum(axis=1)
            s["lateral_force_N"][axle] = _metric(st[key], truth_axle, t, f"lateral_force_N.{axle}")
            c[f"lateral_force_N.{axle}"] = _coverage(st[key] - truth_axle, st["std"][key])
        errors["single_track"], cover["single_track"] = s, c
    return {"errors": errors, "coverage_2sigma": cover}


def _scaled(m: ErrorMetric, factor: float, name: str) -> ErrorMetric:
    f = abs(factor)
    return ErrorMetric(name, None if m.rms is None else m.rms * f, None if m.max_abs is None else m.max_abs * f,
                       None if m.mean is None else m.mean * factor, m.n)


def _statistics(obs, st_cpu: float | None) -> dict:
    """Cost and consistency of a run."""
    c = obs.consistency()
    return {
        "cpu_time_s": obs.cpu_time_s, "wall_time_s": obs.wall_time_s,
        "newton_iterations_per_step": c["newton_iterations_per_step"],
        "mean_nis_per_dof": c["mean_nis_per_dof"],
        "rejected_samples": c["rejected_samples"],
        "gate_rejections": int(obs.counters.get("rejected_channels", 0)),
        "predict_only_steps": c["predict_only_steps"], "limited_corrections": c["limited_corrections"],
        "standardized_innovation_variance": c["standardized_innovation_variance"],
        "rejected_by_channel": obs.rejected_channels(),
        "notes": len(obs.notes), "first_notes": [f"t = {t:.3f} s: {n}" for t, n in obs.notes[:3]],
        "counters": dict(obs.counters),
        "single_track_cpu_time_s": st_cpu,
    }


def _traces(truth: VehicleRun, obs, st: dict | None) -> dict:
    """The figures' signals, every :data:`TRACE_EVERY` steps (the std on its own grid)."""
    ref = vehicle_quantities(truth)
    rows = slice(None, None, TRACE_EVERY)
    out = {"time": truth.time[rows], "rack_m": np.asarray(truth.rack)[rows],
           "truth": {q: ref[q][rows] for q in ("sideslip_deg", "lateral_force_N", "speed_m_s")},
           "multibody": {q: obs.virtual[q][rows] for q in ("sideslip_deg", "lateral_force_N")},
           "multibody_std_time": obs.virtual_std_time,
           "multibody_std": {q: obs.virtual_std[q] for q in ("sideslip_deg", "lateral_force_N")}}
    if st is not None:
        out["single_track"] = {q: st[q][rows] for q in ("sideslip_deg", "lateral_force_front_axle_N",
                                                        "lateral_force_rear_axle_N")}
        out["single_track_std"] = {"sideslip_deg": st["std"]["sideslip_deg"][rows]}
    return out


def run_task(spec: TaskSpec) -> dict:
    """One (maneuver, set, seed): measured data, both estimators, their errors and statistics."""
    import time as _time
    with threadpool_limits(limits=1, user_api="blas"):
        params = load_parameters(spec.params_file)
        model_params = load_parameters(spec.params_file, variant="model")
        maneuver = load_maneuver(spec.maneuver_file)
        truth = load_truth(spec.truth)
        rng = np.random.default_rng(seed_sequence(spec.maneuver, spec.seed))
        meas = measurements(params, truth, spec.set_name, rng, spec.noise)
        obs = observe(spec.set_name, model_params, maneuver, truth, meas)
        st, st_cpu = None, None
        if has_single_track(spec.set_name):
            cpu0 = _time.process_time()
            st = single_track(model_params, meas)
            st_cpu = _time.process_time() - cpu0
        out = run_errors(truth, obs, st, spec.set_name)
        out.update(maneuver=spec.maneuver, set=spec.set_name, seed=spec.seed,
                   statistics=_statistics(obs, st_cpu),
                   static_wheel_load_N=vehicle_quantities(truth)["wheel_load_N"][0].tolist())
        if spec.traces:
            out["traces"] = _traces(truth, obs, st)
        return out


def run_model(spec: ModelSpec) -> dict:
    """The model (+100 kg, the maneuver's inputs, no sensor) from the prototype's first state,
    for the figures: sideslip and lateral forces every :data:`TRACE_EVERY` steps."""
    with threadpool_limits(limits=1, user_api="blas"):
        model_params = load_parameters(spec.params_file, variant="model")
        maneuver = load_maneuver(spec.maneuver_file)
        truth = load_truth(spec.truth)
        run = simulate_model(model_params, maneuver, float(truth.dt), float(truth.time[-1]),
                             z0=np.asarray(truth.channels[0], float))
        q = vehicle_quantities(run)
        rows = slice(None, None, TRACE_EVERY)
        return {"maneuver": spec.maneuver, "time": run.time[rows], "cpu_time_s": run.cpu_time_s,
                "sideslip_deg": q["sideslip_deg"][rows], "lateral_force_N": q["lateral_force_N"][rows]}


def finite(x) -> bool:
    """Whether ``x`` is a finite number."""
    return isinstance(x, (int, float)) and math.isfinite(x)
