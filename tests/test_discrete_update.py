"""The EKF's discrete measurement update, estimated sensor offsets, and the ObserverRun.

On a linear model (a slider on a spring-damper, ``m xdd = -k x - d xd``) the trapezoidal
step is the linear map ``F = (I - dt/2 A)^{-1} (I + dt/2 A)`` and the discrete update must
be the discrete Kalman filter with that F, ``Q_d`` the exact Lyapunov flow of Theta and
``R_d`` the sensors' per-sample covariance, step by step.
"""

import numpy as np
import pytest

from observer.filters.ekf import EKFObserver, TwoSizeObserver
from observer.filters.filter_interface import MeasurementError
from observer.filters.riccati import LyapunovTransition
from observer.natural.coordinates import block, constant
from observer.natural.forces import PointSpringDamper
from observer.natural.matrix_r import MatrixR
from observer.natural.multibody import MultibodySystem
from observer.observer_run import run_observer, samples_from_arrays
from observer.sensors.kinds import CoordinateRateSensor, CoordinateSensor
from observer.sensors.measurement import SensorInfo

DT = 1e-3
MASS, STIFFNESS, DAMPING = 2.0, 50.0, 1.0
EX, EY, EZ = np.eye(3)
THETA, P0 = np.diag([1e-8, 1e-2]), np.diag([1e-2, 1.0])
A = np.array([[0.0, 1.0], [-STIFFNESS / MASS, -DAMPING / MASS]])
F = np.linalg.solve(np.eye(2) - 0.5 * DT * A, np.eye(2) + 0.5 * DT * A)


def _slider() -> MatrixR:
    s = MultibodySystem(gravity=(0.0, 0.0, 0.0))
    body = s.add_body("slider", (0.0, 0.0, 0.0), np.eye(3), MASS)
    s.start_constraints()
    s.add_rigid_conditions(body)
    for k, others in enumerate(((EY, EZ), (EX, EZ), (EX, EY))):
        for e in others:
            s.quadratic.dot(f"v{k + 1} held", block(body.axes[k]), constant(e), 0.0)
    for e in (EY, EZ):
        s.quadratic.dot("on the x axis", block(body.origin), constant(e), 0.0)
    s.forces.append(PointSpringDamper(body.point((0, 0, 0)), constant(-EX), stiffness=STIFFNESS,
                                      damping=DAMPING, preload=0.0, length0=1.0))
    s.build()
    return MatrixR(s, (body.origin,))


def _sensors(k: MatrixR, pos_std=0.03, vel_std=0.05):
    i = int(k.iz[0])
    return [CoordinateSensor(SensorInfo("position", ("x",), ("m",), (pos_std,)), (i,), k.system.n),
            CoordinateRateSensor(SensorInfo("velocity", ("xd",), ("m/s",), (vel_std,)), (i,), k.system.n)]


def _observer(cls=EKFObserver, **kw):
    k = _slider()
    return cls(k, np.array([0.1]), np.array([0.0]), DT, THETA, None, P0, acceleration_tol=1e-10,
               sensors=_sensors(k), measurement="discrete", **{"refresh_every": 1, **kw})


@pytest.mark.parametrize("cls", [EKFObserver, TwoSizeObserver])
def test_discrete_update_is_the_kalman_filter_on_a_linear_model(cls):
    """Position every step, velocity every 10th, two missing samples: the observer's means
    and covariances equal a discrete Kalman filter whose mean moves by the trapezoidal map
    F and whose covariance by the Lyapunov flow of A (``exp(A dt)``, Q_d), as the
    observer's do, with the update on the channels present."""
    obs = _observer(cls)
    flow = LyapunovTransition.of(A, THETA, DT)
    rng = np.random.default_rng(3)
    x_true = np.array([0.12, 0.3])
    x, p = np.array([0.1, 0.0]), P0.copy()
    worst_x = worst_p = 0.0
    for k in range(1, 201):
        x_true = F @ x_true
        sample = {"position": x_true[:1] + 0.03 * rng.normal(size=1)}
        if k % 10 == 0:
            sample["velocity"] = x_true[1:] + 0.05 * rng.normal(size=1)
        if k in (50, 51):
            sample = {}
        est = obs.update(k * DT, sample)
        x, p = F @ x, flow.apply(p)
        if sample:
            rows = [0] + ([1] if "velocity" in sample else [])
            h = np.eye(2)[rows]
            r = np.diag([0.03**2, 0.05**2])[np.ix_(rows, rows)]
            y = np.concatenate([sample[g] for g in ("position", "velocity") if g in sample])
            gain = p @ h.T @ np.linalg.inv(h @ p @ h.T + r)
            x = x + gain @ (y - h @ x)
            ikh = np.eye(2) - gain @ h
            p = ikh @ p @ ikh.T + gain @ r @ gain.T
        worst_x = max(worst_x, float(np.abs(np.concatenate([est.z, est.w]) - x).max()))
        worst_p = max(worst_p, float(np.abs(est.p - p).max() / np.abs(p).max()))
    # the observer's A is a forward difference of f (relative error ~1e-7), its step
    # solved to the Newton tolerance; measured: see the assertion message
    assert worst_x < 1e-8 and worst_p < 1e-6, (worst_x, worst_p)
    assert obs.counters["predict_only_steps"] == 2


def test_an_estimated_offset_converges_to_the_sensors_bias():
    """A position sensor with a constant offset of 5 cm and an unbiased velocity sensor:
    the bias state converges to the offset and the position estimate is not biased."""
    k = _slider()
    obs = EKFObserver(k, np.array([0.1]), np.array([0.0]), DT, THETA, None, P0, acceleration_tol=1e-10,
                      sensors=_sensors(k), measurement="discrete", biases={"position": ((0.1,), (0.0,))})
    rng = np.random.default_rng(11)
    x_true, bias = np.array([0.12, 0.3]), 0.05
    for step in range(1, 4001):
        x_true = F @ x_true
        est = obs.update(step * DT, {"position": x_true[:1] + bias + 0.03 * rng.normal(size=1),
                                     "velocity": x_true[1:] + 0.05 * rng.normal(size=1)})
    b_std = np.sqrt(est.p[2, 2])
    assert abs(est.parameters[0] - bias) < 4 * b_std and b_std < 0.01       # measured: 0.3 std, std 2.5e-3
    assert abs(est.z[0] - x_true[0]) < 4 * np.sqrt(est.p[0, 0])


def test_biases_need_the_discrete_update_and_known_sensors():
    k = _slider()
    with pytest.raises(ValueError, match="measurement='discrete'"):
        EKFObserver(k, np.array([0.1]), np.array([0.0]), DT, THETA, None, P0, sensors=_sensors(k),
                    biases={"position": ((0.1,), (0.0,))})
    with pytest.raises(ValueError, match="unknown sensor 'gps'"):
        EKFObserver(k, np.array([0.1]), np.array([0.0]), DT, THETA, None, P0, sensors=_sensors(k),
                    measurement="discrete", biases={"gps": ((0.1,), (0.0,))})


def test_a_sample_of_an_unknown_sensor_or_the_wrong_size_raises_and_changes_nothing():
    obs = _observer()
    before = (obs.t, obs.z.copy(), obs.p.copy())
    with pytest.raises(MeasurementError, match="unknown sensor 'gyro'"):
        obs.update(DT, {"gyro": np.zeros(3)})
    with pytest.raises(MeasurementError, match="'velocity'.*shape \\(2,\\)"):
        obs.update(DT, {"velocity": np.zeros(2)})
    with pytest.raises(MeasurementError, match="array, but the observer has 2 sensors"):
        obs.update(DT, np.zeros(1))
    assert obs.t == before[0] and np.array_equal(obs.z, before[1]) and np.array_equal(obs.p, before[2])


def test_the_observer_run_keeps_innovations_and_nis_where_samples_came():
    obs = _observer()
    n = 101
    times = np.arange(n) * DT
    rng = np.random.default_rng(5)
    pos = 0.1 + 0.03 * rng.normal(size=(n, 1))
    vel = np.full((n, 1), np.nan)
    vel[::10] = 0.05 * rng.normal(size=(11, 1))
    run = run_observer(obs, times, samples_from_arrays({"position": pos, "velocity": vel}))
    assert run.channel_names == ("x", "xd")
    assert np.all(np.isfinite(run.standardized_innovation[1:, 0]))
    has_vel = np.isfinite(run.standardized_innovation[:, 1])
    assert np.array_equal(np.flatnonzero(has_vel), np.arange(10, n, 10))
    assert np.all(run.nis_dof[1:] == 1 + has_vel[1:]) and np.all(np.isfinite(run.nis[1:]))
    assert run.z.shape == (n, 1) and run.state_std.shape == (n, 2)
    # each update's latency and the time of the work it left for after its estimate
    for times_s in (run.update_wall_time_s, run.deferred_wall_time_s):
        assert np.isnan(times_s[0]) and np.all(times_s[1:] >= 0.0)
    assert run.wall_time_s == pytest.approx(np.sum(run.update_wall_time_s[1:]) + np.sum(run.deferred_wall_time_s[1:]))
    c = run.consistency()
    assert 0.2 < c["mean_nis_per_dof"] < 5.0 and c["rejected_samples"] == 0


@pytest.mark.parametrize("every", [4, 1])
def test_a_refresh_part_is_not_made_at_an_update_that_used_a_sample(every):
    """Samples every ``every`` steps, a refresh every 4 spread over 2 parts: a part that falls
    on an update that corrected the state goes to the next update (never two in a row)."""
    obs = _observer(refresh_every=4, refresh_spread=2)
    parts, used = [], []
    make_part = obs._refresh_part
    obs._refresh_part = lambda state: (parts.append(obs.counters["steps"]), make_part(state))
    for k in range(1, 41):
        estimate = obs.update(k * DT, {"position": np.array([0.1])} if k % every == 0 else None)
        used.append(not estimate.predict_only)
    parts_at = set(parts)
    sampled = {k for k in range(1, 41) if used[k - 1]}
    if every == 4:
        assert sampled == set(range(4, 41, 4))
        assert not parts_at & sampled                      # every refresh starts at a sample: deferred
        assert sorted(parts_at) == [k + d for k in range(4, 37, 4) for d in (1, 2)]
    else:                                                   # a sample at every update
        assert all(k - 1 not in parts_at for k in parts_at)        # never two parts in a row
        assert len(parts) >= 2 * 8
    assert obs.counters["tangent_evaluations"] == 1 + len(parts) // 2
