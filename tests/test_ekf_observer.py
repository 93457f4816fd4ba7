"""The EKF observer on the four-bar: tracking, convergence, n_i against 2 n_i, bad input."""

import numpy as np
import pytest

from observer.filters.ekf import EKFObserver, MeasurementError, TwoSizeObserver
from observer.integrator import TrapezoidalIntegrator
from observer.natural.mechanisms import four_bar
from observer.filters.riccati import CovarianceError
from observer.natural.statics import static_equilibrium

DT = 1e-3
THETA0 = np.pi / 2 + 0.4


def _truth(steps: int):
    """The four-bar released at THETA0: the 'prototype' (same model, exact sensors)."""
    mech = four_bar()
    integ = TrapezoidalIntegrator(mech.kinematics, np.array([THETA0]), np.array([0.0]), DT, acceleration_tol=1e-6)
    out = [(integ.t, integ.z.copy(), integ.zd.copy())]
    for _ in range(steps):
        integ.step()
        out.append((integ.t, integ.z.copy(), integ.zd.copy()))
    return out


def _observer(cls=EKFObserver, z0=THETA0, w0=0.0, xi=1e-6):
    mech = four_bar()
    return cls(mech.kinematics, np.array([z0]), np.array([w0]), DT,
               theta=np.diag([1e-8, 1e-2]), xi=np.array([[xi]]), p0=np.diag([1e-2, 1.0]),
               acceleration_tol=1e-6)


@pytest.fixture(scope="module")
def truth():
    return _truth(1500)


def test_perfect_model_and_sensors_stay_on_the_prototype(truth):
    """The same model, exact initial state and sensors: the estimate stays on the truth to
    the level at which the truth itself depends on its Newton tolerance (1e-10 against
    1e-12 moves this swing by 1e-6 rad over 0.8 s)."""
    obs = _observer()
    errors = [abs(obs.update(t, z).z[0] - z[0]) for t, z, _ in truth[1:]]
    assert max(errors) < 2e-6
    assert np.ptp([z[0] for _, z, _ in truth]) > 0.3      # it really moved


def test_converges_from_a_wrong_initial_state(truth):
    obs = _observer(z0=THETA0 + 0.15, w0=1.0)
    est = [obs.update(t, z) for t, z, _ in truth[1:]]
    err = np.array([abs(e.z[0] - z[0]) for e, (_, z, _) in zip(est, truth[1:])])
    err_w = np.array([abs(e.w[0] - w[0]) for e, (_, _, w) in zip(est, truth[1:])])
    assert err[0] > 0.1
    assert err[-200:].max() < 1e-4 and err_w[-200:].max() < 1e-2
    # the covariance of the position shrinks towards the measurement's
    assert est[-1].p[0, 0] < 1e-2 * obs.p0[0, 0]


def test_ni_and_2ni_formulations_give_the_same_estimates(truth):
    a, b = _observer(z0=THETA0 + 0.05), _observer(TwoSizeObserver, z0=THETA0 + 0.05)
    for t, z, _ in truth[1:400]:
        ea, eb = a.update(t, z), b.update(t, z)
        assert abs(ea.z[0] - eb.z[0]) < 1e-8 and abs(ea.w[0] - eb.w[0]) < 1e-6
    np.testing.assert_allclose(ea.p, eb.p, rtol=1e-6)


def test_missing_sample_is_a_predict_only_step(truth):
    obs = _observer()
    (t1, z1, _), (t2, _, _) = truth[1], truth[2]
    p1 = obs.update(t1, z1).p
    p2 = obs.update(t2, None).p
    assert p2[0, 0] > p1[0, 0]          # no measurement: the uncertainty grows
    assert obs.counters["predict_only_steps"] == 1


@pytest.mark.parametrize("t_offset, y, message", [
    (0.0, np.array([1.0, 2.0]), "shape"),
    (0.0, np.array([[1.0]]), "shape"),
    (0.0, np.array(["x"]), "not numeric"),
    (-2e-3, np.array([1.0]), "time stamps must increase"),
    (5e-3, np.array([1.0]), "expected the next sample"),
])
def test_bad_measurements_are_refused(t_offset, y, message):
    obs = _observer()
    with pytest.raises(MeasurementError, match=message):
        obs.update(DT + t_offset, y)


def test_covariances_are_checked():
    with pytest.raises(CovarianceError, match="Xi is not positive definite"):
        _observer(xi=-1.0)


def _f(kinematics, z, w, t=0.0):
    """The state equation f(x) = (w, Mbar^{-1} Qbar) of Eq. (8)."""
    state = kinematics.kinematics(kinematics.system.coordinates.initial_vector(), z, w, t)
    return np.concatenate([w, kinematics.accelerations(state)])


def _fd_jacobian(kinematics, z, w, h=1e-6):
    n = len(z)
    jac = np.empty((2 * n, 2 * n))
    for j in range(2 * n):
        dx = np.zeros(2 * n)
        dx[j] = h
        plus = _f(kinematics, z + dx[:n], w + dx[n:])
        minus = _f(kinematics, z - dx[:n], w - dx[n:])
        jac[:, j] = (plus - minus) / (2 * h)
    return jac


def test_state_matrix_against_finite_differences():
    """The observer's A is the Jacobian of f; the paper's Eq. (10) misses the geometric
    stiffness of the forces the constraints carry, even at rest (its damping block and
    the kinematic rows agree there)."""
    obs = _observer()
    k = obs.kinematics
    state, _ = static_equilibrium(k, np.array([THETA0]), (0,))
    z_eq = state.q[k.iz]
    assert abs(k.accelerations(state)[0]) < 1e-8
    fd = _fd_jacobian(k, z_eq, np.zeros(1))
    np.testing.assert_allclose(obs._linearization(state)[3], fd, rtol=1e-4, atol=1e-6)
    obs_eq10 = _observer()
    obs_eq10.jacobian = "eq10"
    a10 = obs_eq10._linearization(state)[3]
    np.testing.assert_allclose(a10[:, 1], fd[:, 1], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(a10[0], fd[0])
    assert abs(a10[1, 0] - fd[1, 0]) > 0.1 * abs(fd[1, 0])
    # in motion too
    z, w = np.array([THETA0]), np.array([2.0])
    state = k.kinematics(k.system.coordinates.initial_vector(), z, w, 0.0)
    np.testing.assert_allclose(obs._linearization(state)[3], _fd_jacobian(k, z, w), rtol=1e-3, atol=1e-4)


def test_car_observer_survives_a_yaw_outlier_at_standstill():
    """A 1 mrad jump of the yaw channel (10 sensor standard deviations) at rest, then
    missing samples: the tires saturate at zero speed, and the observer must carry on."""
    from observer.car.simulate import car_observer
    from vehicle.maneuver import load_maneuver
    from vehicle.parameters import load_parameters

    _, obs = car_observer(load_parameters(variant="model"), load_maneuver(), dt=DT)
    y = obs.z.copy()
    y[3] += 1e-3                                      # v1_y: the yaw channel
    for k in range(1, 61):
        est = obs.update(k * DT, y if k <= 30 else None)
    assert np.all(np.isfinite(est.z)) and np.all(np.isfinite(est.p))
    assert abs(est.z[3] - y[3]) < 5e-4               # pulled most of the way to the outlier
    assert obs.counters["predict_only_steps"] == 30


def test_both_formulations_agree_on_the_car_through_the_start_transient():
    """The paper's car observer from rest, where the correction limit acts in the first
    steps (large P0, precise sensors): n_i and 2 n_i give the same estimates. Regression:
    a 2 n_i Newton started from the trapezoidal w (which carries the last step's K1 Delta)
    failed there, 18 steps in the first 0.3 s went predict-only and the estimates parted by
    7.6e-3. Both solve their steps to the model's Newton tolerance (1e-4), so that the gap
    measures the formulations; at the observer's default (9.5e-3, from Theta) it is 2e-7."""
    from observer.car.simulate import simulate_model, simulate_observer
    from observer.trapezoidal import DEFAULT_ACCELERATION_TOL
    from vehicle.maneuver import load_maneuver
    from vehicle.parameters import load_parameters

    maneuver = load_maneuver()
    truth = simulate_model(load_parameters(), maneuver, DT, 0.1)          # the +100 kg gap below
    runs = {f: simulate_observer(load_parameters(variant="model"), maneuver, truth, formulation=f,
                                 acceleration_tol=DEFAULT_ACCELERATION_TOL)
            for f in ("n_i", "2n_i")}
    (a, ca), (b, cb) = runs["n_i"], runs["2n_i"]
    assert ca["limited_corrections"] > 0 and cb["limited_corrections"] == ca["limited_corrections"]
    assert cb["newton_failures"] == 0 and cb["predict_only_steps"] == 0
    assert np.abs(a.channels - b.channels).max() < 1e-8        # measured 6e-10 over 0.3 s on the prototype's data
