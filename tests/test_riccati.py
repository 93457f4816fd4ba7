"""The covariance of the continuous filter against the Kalman-Bucy solution."""

import numpy as np
import pytest
import scipy.linalg as la

from observer.filters.riccati import (
    CovarianceError, check_covariance, kalman_gain, lyapunov_flow, measurement_flow, riccati_step,
)


def _system():
    """A damped oscillator (a quarter car) with a position sensor: x = (z, w)."""
    k, c, m = 2.0e4, 1.5e3, 400.0
    a = np.array([[0.0, 1.0], [-k / m, -c / m]])
    cm = np.array([[1.0, 0.0]])
    theta = np.diag([1e-8, 1e-2])
    xi = np.array([[1e-6]])
    return a, cm, theta, xi


def _steady_state(dt: float, steps: int) -> np.ndarray:
    a, c, theta, xi = _system()
    p = np.eye(2) * 1e-2
    for _ in range(steps):
        p = riccati_step(p, a, c, theta, xi, dt)
    return p


def test_gain_converges_to_the_kalman_bucy_gain():
    a, c, theta, xi = _system()
    p_are = la.solve_continuous_are(a.T, c.T, theta, xi)
    k_are = kalman_gain(p_are, c, xi)
    p = _steady_state(1e-3, 5000)
    np.testing.assert_allclose(kalman_gain(p, c, xi), k_are, rtol=2e-3)
    # a steady state: one more step changes nothing
    np.testing.assert_allclose(riccati_step(p, a, c, theta, xi, 1e-3), p, rtol=1e-9)


def test_splitting_is_second_order():
    a, c, theta, xi = _system()
    k_are = kalman_gain(la.solve_continuous_are(a.T, c.T, theta, xi), c, xi)
    errors = [np.abs(kalman_gain(_steady_state(dt, int(5.0 / dt)), c, xi) - k_are).max() for dt in (4e-3, 2e-3, 1e-3)]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all((orders > 1.8) & (orders < 2.2)), orders


def test_flows_are_exact():
    a, c, theta, xi = _system()
    rng = np.random.default_rng(11)
    l = rng.normal(size=(2, 2))
    p = l @ l.T + np.eye(2)
    tau = 0.01
    # measurement flow: information form
    info = la.inv(p) + tau * c.T @ la.inv(xi) @ c
    np.testing.assert_allclose(measurement_flow(p, c, xi, tau), la.inv(info), rtol=1e-10)
    # Lyapunov flow against a fine Runge-Kutta integration of dP/dt = A P + P A^T + Theta
    def rhs(x):
        return a @ x + x @ a.T + theta
    x, h = p.copy(), tau / 2000
    for _ in range(2000):
        k1 = rhs(x); k2 = rhs(x + 0.5 * h * k1); k3 = rhs(x + 0.5 * h * k2); k4 = rhs(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(lyapunov_flow(p, a, theta, tau), x, rtol=1e-9)


def test_stable_and_positive_definite_for_a_stiff_system():
    """A mode of -5000 1/s at 1 ms (explicit Euler on the Riccati equation diverges there):
    the split step stays symmetric positive definite at every step and settles on the
    Kalman-Bucy covariance of the continuous algebraic Riccati equation."""
    a = np.diag([-5000.0, -1.0])
    c = np.eye(2)
    theta, xi = np.eye(2), np.eye(2) * 1e-3
    p = np.eye(2)
    for _ in range(2000):
        p = riccati_step(p, a, c, theta, xi, 1e-3)
        check_covariance("P", p)
    p_are = la.solve_continuous_are(a.T, c.T, theta, xi)
    # O(dt^2) splitting error on the stiff mode (a dt = 5): measured 1.4e-3 relative
    np.testing.assert_allclose(p, p_are, rtol=5e-3)


def test_semidefinite_process_noise_reaches_a_definite_p():
    """Theta = diag(0, q) (only the acceleration is uncertain), P0 singular: P is positive
    semi-definite at the start and definite after a step, and the steady state is the
    continuous ARE's."""
    a, c, _, xi = _system()
    theta = np.diag([0.0, 1e-2])
    assert check_covariance("Theta", theta, 2, semidefinite=True) is not None
    with pytest.raises(CovarianceError, match="^Theta is not positive definite"):
        check_covariance("Theta", theta, 2)
    with pytest.raises(CovarianceError, match="^Theta is not positive semi-definite"):
        check_covariance("Theta", np.diag([-1e-3, 1e-2]), 2, semidefinite=True)
    p = np.diag([1e-4, 0.0])
    p = riccati_step(p, a, c, theta, xi, 1e-3)
    assert np.linalg.eigvalsh(p).min() > 0.0
    for _ in range(5000):
        p = riccati_step(p, a, c, theta, xi, 1e-3)
    np.testing.assert_allclose(p, la.solve_continuous_are(a.T, c.T, theta, xi), rtol=5e-3)


@pytest.mark.parametrize("bad, message", [
    (np.array([[1.0, 2.0], [0.0, 1.0]]), "not symmetric"),
    (np.array([[1.0, 0.0], [0.0, -1.0]]), "not positive definite"),
    (np.array([[1.0, np.nan], [np.nan, 1.0]]), "non-finite"),
    (np.eye(3), "size 2"),
])
def test_bad_covariances_are_named(bad, message):
    with pytest.raises(CovarianceError, match=f"^Xi .*{message}"):
        check_covariance("Xi", bad, 2)


@pytest.mark.parametrize("seed, scale, shift, tau", [(0, 1.0, 0.0, 1e-3), (1, 300.0, 300.0, 1e-3),
                                                     (4, 3e3, 3e3, 1e-3), (3, 2.0, 0.0, 0.5)])
def test_the_compiled_doubling_flow_equals_van_loans_block_exponential(seed, scale, shift, tau):
    """observer/filters/van_loan_kernel.py: the pair (F, Q_d) by a Taylor start and doublings
    against LyapunovTransition.of (scipy's expm of Van Loan's block), from |A tau| small (no
    doubling) to |A tau| ~ 1e2 (the car's is 51 in the 1-norm at 1 ms), stable and mildly
    unstable A (eigenvalues up to ~1 / tau), a semi-definite Theta: within 1e-12 of the
    largest entry."""
    from observer.filters.riccati import LyapunovTransition
    from observer.filters.van_loan_kernel import lyapunov_transition

    a, theta = _random_flow(seed, scale, shift)
    ref = LyapunovTransition.of(a, theta, tau)
    f, q_d = lyapunov_transition(a, theta, tau)
    assert np.abs(f - ref.f).max() <= 1e-12 * np.abs(ref.f).max()
    assert np.abs(q_d - ref.q_d).max() <= 1e-12 * np.abs(ref.q_d).max()
    np.testing.assert_array_equal(q_d, q_d.T)


def test_the_doubling_flow_stays_exact_where_van_loans_block_loses_q_d():
    """A stiff stable A (eigenvalues to -70 / tau): Van Loan's block holds exp(-A tau) ~ 1e30
    and its Q_d = F E12 loses every digit; the doubling keeps Q_d, checked against the
    Lyapunov equation A Q_d + Q_d A^T = F Theta F^T - Theta, and F against expm(A tau)."""
    from observer.filters.riccati import LyapunovTransition
    from observer.filters.van_loan_kernel import lyapunov_transition

    a, theta = _random_flow(2, 5e4, 1e5)
    tau = 1e-3
    f, q_d = lyapunov_transition(a, theta, tau)
    f_exact = la.expm(a * tau)
    q_exact = la.solve_continuous_lyapunov(a, f_exact @ theta @ f_exact.T - theta)
    assert np.abs(f - f_exact).max() <= 1e-12 * np.abs(f_exact).max()
    assert np.abs(q_d - q_exact).max() <= 1e-10 * np.abs(q_exact).max()
    van_loan = LyapunovTransition.of(a, theta, tau)
    assert np.abs(van_loan.q_d - q_exact).max() > 1e3 * np.abs(q_exact).max()


def _random_flow(seed: int, scale: float, shift: float) -> tuple[np.ndarray, np.ndarray]:
    """A random 12 x 12 ``A = scale G / sqrt(12) - shift I`` and a rank-6 Theta."""
    rng = np.random.default_rng(seed)
    n = 12
    a = scale * rng.standard_normal((n, n)) / np.sqrt(n) - shift * np.eye(n)
    g = rng.standard_normal((n, n // 2))
    return a, g @ g.T
