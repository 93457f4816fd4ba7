"""The unscented observer: linear equivalence, the four-bar, agreement with the EKF, bad input."""

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from observer.natural.coordinates import block, constant
from observer.car.covariances import ObserverCovariances
from observer.filters.ekf import EKFObserver, MeasurementError
from observer.natural.forces import PointSpringDamper
from observer.integrator import NewtonError, TrapezoidalIntegrator
from observer.natural.matrix_r import MatrixR, PositionProblemError
from observer.natural.mechanisms import four_bar
from observer.natural.multibody import MultibodySystem
from observer.filters.riccati import CovarianceError
from observer.filters.unscented import SigmaPointError, UnscentedObserver, discrete_covariances

DT = 1e-3
THETA0 = np.pi / 2 + 0.4
THETA, XI, P0 = np.diag([1e-8, 1e-2]), np.array([[1e-6]]), np.diag([1e-2, 1.0])
EX, EY, EZ = np.eye(3)


def _truth(steps: int):
    """The four-bar released at THETA0 (same model, exact sensors), as in test_ekf_observer."""
    integ = TrapezoidalIntegrator(four_bar().kinematics, np.array([THETA0]), np.array([0.0]), DT, acceleration_tol=1e-6)
    out = [(integ.t, integ.z.copy(), integ.zd.copy())]
    for _ in range(steps):
        integ.step()
        out.append((integ.t, integ.z.copy(), integ.zd.copy()))
    return out


def _observer(cls=UnscentedObserver, z0=THETA0, w0=0.0, **kw):
    return cls(four_bar().kinematics, np.array([z0]), np.array([w0]), DT, theta=THETA, xi=XI, p0=P0,
               acceleration_tol=1e-6, **kw)


@pytest.fixture(scope="module")
def truth():
    return _truth(600)


def _errors(estimates, truth):
    z = np.array([abs(e.z[0] - s[1][0]) for e, s in zip(estimates, truth[1:])])
    w = np.array([abs(e.w[0] - s[2][0]) for e, s in zip(estimates, truth[1:])])
    return z, w


# ---------------------------------------------------------------------------- conversion
def test_discrete_covariances_of_the_car_are_the_sample_variances():
    """R_d = Xi / dt undoes Xi = sigma^2 dt of ObserverCovariances; Q_d = Theta dt."""
    cov = ObserverCovariances(dt=2e-3)
    q_d, r_d = discrete_covariances(cov.theta, cov.xi, cov.dt)
    np.testing.assert_allclose(np.diag(r_d), np.square(cov.sensor_std), rtol=1e-12)
    np.testing.assert_allclose(q_d, cov.theta * 2e-3, rtol=1e-12)


# ---------------------------------------------------------------------------- (a) linear
MASS, STIFFNESS, DAMPING = 2.0, 50.0, 1.0


def _slider() -> MatrixR:
    """A body sliding along x with its axes held to the ground's, a spring-damper to a
    ground point on the x axis: ``m xdd = -k x - d xd`` exactly (the spring stays along
    x), so the trapezoidal step is the linear map ``F = (I - dt/2 A)^{-1} (I + dt/2 A)``."""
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


def test_on_a_linear_model_the_ukf_is_the_discrete_kalman_filter():
    """The unscented transform is exact for a linear f_d and h: the observer must give the
    linear Kalman filter's means and covariances with F, H = [1 0], Q_d = Theta dt and
    R_d = Xi / dt, step by step, missing samples included. A wrong discretization of the
    model (e.g. explicit Euler: O(dt^2) per step) or of the covariances, or a misplaced
    predict/update, fails by orders of magnitude more than the tolerances."""
    a = np.array([[0.0, 1.0], [-STIFFNESS / MASS, -DAMPING / MASS]])
    f = np.linalg.solve(np.eye(2) - 0.5 * DT * a, np.eye(2) + 0.5 * DT * a)
    x0 = np.array([0.1, 0.0])
    obs = UnscentedObserver(_slider(), x0[:1], x0[1:], DT, THETA, XI, P0, acceleration_tol=1e-8)
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.F, kf.H, kf.Q, kf.R, kf.x, kf.P = f, np.array([[1.0, 0.0]]), THETA * DT, XI / DT, x0.copy(), P0.copy()
    rng = np.random.default_rng(7)
    x_true = np.array([0.12, 0.3])
    worst_x = worst_p = 0.0
    for k in range(1, 151):
        x_true = f @ x_true
        y = None if k in (60, 61) else x_true[:1] + 0.03 * rng.normal(size=1)
        p_before = obs.p.copy()
        est = obs.update(k * DT, y)
        kf.predict()
        if y is not None:
            kf.update(y)
        else:
            assert est.p[0, 0] > p_before[0, 0]
        worst_x = max(worst_x, float(np.abs(np.concatenate([est.z, est.w]) - np.ravel(kf.x)).max()))
        worst_p = max(worst_p, float(np.abs(est.p - kf.P).max() / np.abs(kf.P).max()))
    assert worst_x < 1e-10 and worst_p < 1e-9
    assert np.ptp(np.ravel(kf.x)) > 0.1 and kf.P[0, 0] < 0.01 * P0[0, 0]   # it did move and learn
    assert obs.counters["predict_only_steps"] == 2 and obs.counters["sigma_point_steps"] == 150 * 5


# ---------------------------------------------------------------------------- (b) four-bar
def test_converges_from_a_wrong_initial_state(truth):
    obs = _observer(z0=THETA0 + 0.15, w0=1.0)
    est = [obs.update(t, z) for t, z, _ in truth[1:]]
    err, err_w = _errors(est, truth)
    assert err[0] > 0.01 and err_w[0] > 0.5
    assert err[-100:].max() < 5e-5 and err_w[-100:].max() < 1e-3
    assert est[-1].p[0, 0] < 1e-2 * P0[0, 0]
    assert obs.counters["steps"] == 600 and obs.counters["sigma_point_steps"] == 600 * 5
    assert obs.counters["newton_iterations"] >= obs.counters["sigma_point_steps"]


def test_perfect_model_and_sensors_stay_on_the_prototype(truth):
    """Exact start, model and sensors: the UKF stays within 5e-6 rad of the truth (measured
    2.6e-6 over 1.5 s). Not to the EKF's Newton level (3e-7): the unscented mean is
    ``E[f_d(x)] = f_d(x) + 1/2 f_d'' : P + ...``, a bias of order 1e-6 at the steady P;
    the swing it follows spans more than 0.1 rad."""
    obs = _observer()
    est = [obs.update(t, z) for t, z, _ in truth[1:251]]
    err, _ = _errors(est, truth[:251])
    assert err.max() < 5e-6
    assert np.ptp([z[0] for _, z, _ in truth[:251]]) > 0.1
    np.testing.assert_allclose(obs.state.q[obs.kinematics.iz], obs.z)
    assert abs(obs.dw[0] - obs.kinematics.accelerations(obs.state)[0]) < 1e-12


# ---------------------------------------------------------------------------- (c) UKF vs EKF
def test_ukf_and_continuous_ekf_agree_with_the_same_covariances(truth):
    """Noisy sensors of the assumed variance Xi / dt (seeded), both filters from the truth.

    Tolerances: the steady covariances agree within 2 % (measured 1 %): with
    Q_d = Theta dt and R_d = Xi / dt both solve the same Riccati problem to O(dt). The
    estimates are two discretizations of one filter fed with white noise: the EKF's
    trapezoidal rule averages the innovation at both ends of a step, the discrete filter
    takes the sample at its end, so they filter the noise a little differently; their RMS
    difference is asked to be under a third of the EKF's own RMS error for the angle, a
    half for the angular velocity (measured 0.2 and 0.34), and their RMS errors to agree
    within 15 % (measured 2 % and 9 %). A factor of dt in either conversion moves the
    gain by 1000 and fails all of them."""
    rng = np.random.default_rng(20261213)
    sigma = np.sqrt(XI[0, 0] / DT)
    samples = [(t, z + sigma * rng.normal(size=1)) for t, z, _ in truth[1:401]]
    ukf, ekf = _observer(), _observer(EKFObserver)
    eu = [ukf.update(t, y) for t, y in samples]
    ee = [ekf.update(t, y) for t, y in samples]

    def rms(a):
        return float(np.sqrt(np.mean(np.square(a))))

    zt = np.array([z[0] for _, z, _ in truth[1:401]])
    wt = np.array([w[0] for _, _, w in truth[1:401]])
    zu, ze = np.array([e.z[0] for e in eu]), np.array([e.z[0] for e in ee])
    wu, we = np.array([e.w[0] for e in eu]), np.array([e.w[0] for e in ee])
    np.testing.assert_allclose(eu[-1].p, ee[-1].p, rtol=2e-2)
    assert rms(ze - zt) < 0.3 * sigma                       # the filter does filter
    assert rms(zu - ze) < rms(ze - zt) / 3 and rms(wu - we) < rms(we - wt) / 2
    assert abs(rms(zu - zt) / rms(ze - zt) - 1.0) < 0.15 and abs(rms(wu - wt) / rms(we - wt) - 1.0) < 0.15


# ---------------------------------------------------------------------------- (d) input
def test_missing_sample_is_a_predict_only_step(truth):
    obs = _observer()
    (t1, z1, _), (t2, _, _) = truth[1], truth[2]
    p1 = obs.update(t1, z1).p
    est = obs.update(t2, None)
    assert est.p[0, 0] > p1[0, 0]          # no measurement: the uncertainty grows
    np.testing.assert_array_equal(est.p, obs.filter.P_prior)   # the prediction, not updated
    assert obs.counters["predict_only_steps"] == 1 and obs.counters["steps"] == 2
    assert obs.t == t2 and np.all(np.isfinite(est.z))
    assert obs.run_deferred() is False     # the UKF leaves no work for after its estimate


@pytest.mark.parametrize("t_offset, y, message", [
    (0.0, np.array([1.0, 2.0]), r"shape \(2,\)"),
    (0.0, np.array([[1.0]]), r"shape \(1, 1\)"),
    (-2e-3, np.array([1.0]), "time stamps must increase"),
    (5e-3, np.array([1.0]), r"t = 0.006 s: expected the next sample"),
])
def test_bad_measurements_are_refused(t_offset, y, message):
    obs = _observer()
    with pytest.raises(MeasurementError, match=message):
        obs.update(DT + t_offset, y)
    assert obs.t == 0.0 and obs.counters["steps"] == 0


def test_covariances_and_sigma_parameters_are_checked():
    with pytest.raises(CovarianceError, match="Xi is not positive definite"):
        UnscentedObserver(four_bar().kinematics, np.array([THETA0]), np.array([0.0]), DT, THETA, -XI, P0)
    with pytest.raises(ValueError, match="alpha"):
        _observer(alpha=0.0)


def test_a_failing_sigma_point_names_the_time(monkeypatch):
    """A sigma point whose position problem fails raises, with the step's time; no NaN."""
    obs = _observer()
    solve = obs.kinematics.kinematics

    def kinematics(q_guess, z, zd, t):
        if z[0] > THETA0 + 0.1:     # the sigma points at +sqrt(2 P0) = +0.14 rad
            raise PositionProblemError(f"position problem did not converge at t = {t:.6f} s")
        return solve(q_guess, z, zd, t)

    monkeypatch.setattr(obs.kinematics, "kinematics", kinematics)
    with pytest.raises(SigmaPointError, match=r"sigma point 1 of 5 failed in the step t = 0.000000 -> 0.001000 s"):
        obs.update(DT, np.array([THETA0]))
    assert issubclass(SigmaPointError, NewtonError)
    assert obs.t == 0.0 and np.all(np.isfinite(obs.p))
    # atomic: the failed update left the estimate and P exactly as they were
    np.testing.assert_array_equal(obs.p, P0)
    np.testing.assert_array_equal(obs.filter.x, np.array([THETA0, 0.0]))
