"""The trapezoidal rule's error falls at second order down to small steps at default settings.

The Newton-Raphson of each step stops on the leftover in the accelerations
(:func:`observer.integrator.position_tolerance`), not on a fixed correction in z: with a
fixed |dz| < 1e-9 the leftover in the accelerations is 4 |dz| / dt^2, and the four-bar's
error at 10 s grew from 4.5e-4 rad at 1 ms to 0.027 rad at 0.5 ms and 11.5 rad at
0.25 ms. A fixed tolerance on the accelerations is not enough either: leftovers of one
sign act as an acceleration error whose effect does not shrink with dt, and at 1e-4 the
error at 10 s fell at order 1.42 from 0.5 to 0.25 ms. The default tolerance therefore
shrinks with dt^2 below 1 ms (:func:`observer.trapezoidal.default_acceleration_tol`). The
reference is an independent integrator: scipy's DOP853 at rtol 1e-13 on Eq. (6),
``zdd = Mbar^{-1} Qbar``.
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from observer.integrator import (
    DEFAULT_ACCELERATION_TOL, ROUNDOFF, TrapezoidalIntegrator, default_acceleration_tol, newton, position_tolerance,
    predict_positions,
)
from observer.natural.mechanisms import four_bar

THETA0 = np.pi / 2
DTS = (5e-3, 1e-3, 5e-4, 2.5e-4)


def _reference(t_end: float) -> np.ndarray:
    kin = four_bar(spring=False).kinematics
    seed = [kin.system.coordinates.initial_vector()]

    def f(t, x):
        state = kin.kinematics(seed[0], x[:1], x[1:], t)
        seed[0] = state.q
        return np.concatenate([x[1:], kin.accelerations(state)])

    return solve_ivp(f, (0.0, t_end), [THETA0, 0.0], method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]


def _errors(t_end: float) -> np.ndarray:
    ref = _reference(t_end)
    errors = []
    for dt in DTS:
        integ = TrapezoidalIntegrator(four_bar(spring=False).kinematics, np.array([THETA0]), np.array([0.0]), dt)
        for _ in range(int(round(t_end / dt))):
            integ.step()
        assert integ.t == pytest.approx(t_end)
        errors.append(abs(integ.z[0] - ref[0]))
    return np.array(errors)


def _orders(errors: np.ndarray) -> np.ndarray:
    return np.log(errors[:-1] / errors[1:]) / np.log(np.array(DTS[:-1]) / np.array(DTS[1:]))


def test_four_bar_without_spring_converges_at_second_order_over_one_second():
    """Measured: errors 8.3e-5, 3.3e-6, 8.3e-7, 2.1e-7 rad; orders 2.000, 2.000, 2.001."""
    errors = _errors(1.0)
    orders = _orders(errors)
    assert np.all((orders > 1.8) & (orders < 2.2)), (errors, orders)


@pytest.mark.slow
def test_four_bar_without_spring_converges_at_second_order_over_ten_seconds():
    """The issue's case. Measured: 5.9e-3, 2.29e-4, 5.86e-5, 1.48e-5 rad; orders 2.02, 1.97,
    1.98 (at a fixed 1e-4: 5.0e-5 and 1.86e-5 at 0.5 and 0.25 ms, order 1.42; at 1e-8: 2.40e-4,
    6.0e-5, 1.50e-5)."""
    errors = _errors(10.0)
    orders = _orders(errors)
    assert np.all((orders > 1.8) & (orders < 2.2)), (errors, orders)


def test_default_tolerance_is_fixed_down_to_1_ms_and_shrinks_with_dt_squared_below():
    assert default_acceleration_tol(5e-3) == default_acceleration_tol(1e-3) == DEFAULT_ACCELERATION_TOL
    assert default_acceleration_tol(2.5e-4) == pytest.approx(DEFAULT_ACCELERATION_TOL / 16)
    dt = 5e-4
    mech = four_bar(spring=False)
    assert TrapezoidalIntegrator(mech.kinematics, np.array([THETA0]), np.zeros(1), dt).acceleration_tol == \
        pytest.approx(DEFAULT_ACCELERATION_TOL / 4)
    assert TrapezoidalIntegrator(mech.kinematics, np.array([THETA0]), np.zeros(1), dt,
                                 acceleration_tol=1e-3).acceleration_tol == 1e-3


def test_position_tolerance_is_the_acceleration_tolerance_over_4_dt2_with_a_roundoff_floor():
    z = np.array([0.0, 1.0, 1e6])
    tol = position_tolerance(1e-4, 1e-3, z)
    np.testing.assert_allclose(tol[:2], 0.25e-4 * 1e-6)
    assert tol[2] == pytest.approx(ROUNDOFF * 1e6)


def test_newton_stops_on_the_estimated_leftover_not_on_the_last_correction():
    """A linear problem solved with a tangent 10 % off: the iteration contracts by 0.1, and
    the error left after a correction dx is about 0.1/0.9 |dx|. The rule stops as soon as
    that estimate is within tol, one iteration before |dx| itself is, and the true error
    is then within tol."""
    a = np.array([[2.0, 0.3], [0.1, 1.0]])
    b = np.array([1.0, -2.0])
    exact = np.linalg.solve(a, b)
    tangent = np.linalg.inv(1.1 * a)          # e_{k+1} = (1 - 1/1.1) e_k: rate 0.0909
    tol = 1e-9
    converged, iterations, x, _ = newton(lambda x: a @ x - b, lambda r: tangent @ r, np.zeros(2), tol, 20)
    assert converged
    assert np.max(np.abs(x - exact)) < tol
    # the last correction was not yet within tol: the estimate allowed stopping earlier
    previous = np.zeros(2)
    for _ in range(iterations - 1):
        previous = previous + tangent @ -(a @ previous - b)
    last_correction = np.max(np.abs(x - previous))
    assert last_correction > tol


def test_newton_gives_up_on_a_diverging_tangent():
    a = np.eye(2)
    converged, iterations, _, _ = newton(lambda x: a @ x - 1.0, lambda r: -3.0 * r, np.zeros(2), 1e-9, 20)
    assert not converged and iterations == 2


def test_first_correction_from_the_last_steps_contraction_keeps_the_car_on_the_exact_solution():
    """Newton's first correction judged by the contraction the last step observed
    (first_contraction): on the car's first 2 s of the maneuver the model stays within
    2e-8 m of the trapezoidal solution at a 10^4 times smaller tolerance (measured 4.6e-9 m),
    in well under half its iterations."""
    from observer.car.simulate import simulate_model
    from vehicle.maneuver import load_maneuver
    from vehicle.parameters import load_parameters

    params, maneuver = load_parameters(), load_maneuver()
    default = simulate_model(params, maneuver, 1e-3, t_end=2.0)
    exact = simulate_model(params, maneuver, 1e-3, t_end=2.0, acceleration_tol=1e-8)
    assert np.abs(default.channels - exact.channels).max() < 2e-8
    assert default.newton_iterations < 0.5 * exact.newton_iterations


def test_an_observers_first_correction_at_its_observed_contraction_keeps_it_on_the_exact_estimate():
    """The observer's floor on the assumed contraction (OBSERVER_CONTRACTION_FLOOR, 0.001
    against the model's 0.1): over the car's first second its estimate stays within 5e-9 m
    (rad) in z and 5e-6 m/s (rad/s) in w of the observer's at a 10^4 times smaller tolerance
    (a one-off run over 3 s: 2.7e-9 and 1.2e-6, against 3.4e-9 and 1.2e-6 with the floor
    0.01 it had before), in fewer than 1.2 Newton iterations per step once the start is over
    (that run: 1.007 after 0.5 s, 1.293 with the floor 0.01; the model's floor takes 2.0
    there), all at the model's Newton tolerance, 1e-4. At the observer's default from Theta
    (9.5e-3, observer.filters.newton_tolerance) the gaps stay under 1e-6 and 1e-4
    (measured 1.9e-7 and 5.2e-5), a fiftieth of the filter's smallest standard deviations
    there (5.5e-5 and 0.017 after 0.1 s), in one iteration per step after the start."""
    from observer.car.simulate import car_observer, simulate_model
    from observer.trapezoidal import DEFAULT_ACCELERATION_TOL
    from vehicle.maneuver import load_maneuver
    from vehicle.parameters import load_parameters

    maneuver = load_maneuver()
    truth = simulate_model(load_parameters(), maneuver, 1e-3, t_end=1.0)

    def run(**options):
        _, obs = car_observer(load_parameters(variant="model"), maneuver, 1e-3, **options)
        estimates = [obs.update(float(t), y) for t, y in zip(truth.time[1:], truth.channels[1:])]
        return (np.array([e.z for e in estimates]), np.array([e.w for e in estimates]),
                np.array([e.newton_iterations for e in estimates]))

    z, w, iterations = run(acceleration_tol=DEFAULT_ACCELERATION_TOL)
    z_exact, w_exact, _ = run(acceleration_tol=1e-8)
    assert np.abs(z - z_exact).max() < 5e-9
    assert np.abs(w - w_exact).max() < 5e-6
    assert iterations[500:].mean() < 1.2
    z_theta, w_theta, iterations_theta = run()
    assert np.abs(z_theta - z_exact).max() < 1e-6
    assert np.abs(w_theta - w_exact).max() < 1e-4
    assert iterations_theta[500:].mean() < 1.05


def _trapezoidal_sequence(acceleration, dt: float, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """z, zd, zdd of the trapezoidal rule (Eqs. 14-17) on ``z'' = acceleration(t)``, from rest at 0."""
    t = dt * np.arange(steps + 1)
    zdd = acceleration(t)
    zd = np.concatenate([[0.0], np.cumsum(0.5 * dt * (zdd[:-1] + zdd[1:]))])
    z = np.concatenate([[0.0], np.cumsum(0.5 * dt * (zd[:-1] + zd[1:]))])
    return z, zd, zdd


def test_prediction_is_the_trapezoidal_step_where_the_accelerations_are_linear_in_time():
    """predict_positions aims at the trapezoidal z_{n+1} (observer.natural.step_prediction):
    for accelerations linear in t, the linear extrapolation of zdd is exact and so is the
    prediction; a Taylor step to third order of the exact solution would miss it by the
    rule's local error dt^3/12 z''' (here 1/12 of 2 dt^3)."""
    dt = 1e-2
    z, zd, zdd = _trapezoidal_sequence(lambda t: 0.5 + 2.0 * t, dt, 10)
    for n in range(1, 10):
        pred = predict_positions(z[n:n + 1], zd[n:n + 1], zdd[n:n + 1], zdd[n - 1:n], dt)
        assert pred[0] == pytest.approx(z[n + 1], abs=1e-15)
        taylor = z[n] + dt * zd[n] + 0.5 * dt**2 * zdd[n] + dt**2 / 6.0 * (zdd[n] - zdd[n - 1])
        assert abs(taylor - z[n + 1]) == pytest.approx(2.0 * dt**3 / 12.0, rel=1e-6)


def test_prediction_error_falls_at_fourth_order():
    """Against the trapezoidal z_{n+1} of z'' = sin(5 t): dt^4/4 z'''' at leading order."""
    errors = []
    for dt in (4e-3, 2e-3, 1e-3):
        z, zd, zdd = _trapezoidal_sequence(lambda t: np.sin(5.0 * t), dt, int(round(0.4 / dt)))
        n = len(z) - 2
        pred = predict_positions(z[n:n + 1], zd[n:n + 1], zdd[n:n + 1], zdd[n - 1:n], dt)[0]
        errors.append(abs(pred - z[n + 1]))
        assert errors[-1] == pytest.approx(dt**4 / 4.0 * 25.0 * abs(np.sin(5.0 * 0.4)), rel=0.05)
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(np.abs(orders - 4.0) < 0.1), orders


def test_the_cars_model_steps_in_one_newton_iteration():
    """With the trapezoidal prediction the car's model converges at its first correction on
    nearly every step of the maneuver's first 2 s (1.00 iterations per step over 3 s in a
    one-off run; 1.30 with a Taylor step to third order)."""
    from observer.car.simulate import simulate_model
    from vehicle.maneuver import load_maneuver
    from vehicle.parameters import load_parameters

    run = simulate_model(load_parameters(variant="model"), load_maneuver(), 1e-3, t_end=2.0)
    assert run.newton_iterations / run.steps < 1.05


def test_configuration_prediction_is_on_the_constraints_to_first_order():
    """predicted_configuration moves the Taylor step of q onto z- along R: where z- is the
    Taylor step of z off by ``dz`` (an observer's ``zd`` carries ``-K1 Delta``), the
    constraints' residual there falls as dz^2, while the Taylor step's own falls as dz."""
    from observer.natural.step_prediction import predicted_configuration

    kin = four_bar(spring=False).kinematics
    s = kin.kinematics(kin.system.coordinates.initial_vector(), np.array([0.7]), np.array([3.0]), 0.0)
    dt = 1e-6   # the Taylor step's own miss (order dt^3) far below dz^2
    qdd = s.r @ np.array([-20.0]) + s.c
    taylor = s.q + dt * s.qd + 0.5 * dt**2 * qdd
    moved, plain = [], []
    for dz in (1e-2, 5e-3, 2.5e-3):
        z_pred = taylor[kin.iz] + dz
        guess = predicted_configuration(s.q, s.qd, qdd, s.r, kin.iz, z_pred, dt)
        assert guess[kin.iz] == pytest.approx(z_pred, abs=1e-15)
        moved.append(np.abs(kin.system.phi(guess, 0.0)).max())
        shifted = taylor.copy()
        shifted[kin.iz] = z_pred
        plain.append(np.abs(kin.system.phi(shifted, 0.0)).max())
    assert np.all(np.abs(np.log2(np.array(moved[:-1]) / np.array(moved[1:])) - 2.0) < 0.1), moved
    assert np.all(np.abs(np.log2(np.array(plain[:-1]) / np.array(plain[1:])) - 1.0) < 0.1), plain
    assert moved[0] < 0.05 * plain[0]


def test_the_paper_observer_solves_its_predicted_positions_in_about_one_iteration():
    """The paper observer's position problems (at each prediction and Newton's trial points)
    start from predicted_configuration: about one iteration each from 0.5 to 1 s of the
    maneuver (1.0 in a one-off run; 2.8 with the Taylor step of q, which took 4 at 3 s,
    8.8e-6 off in Phi)."""
    from observer.car.simulate import car_observer, simulate_model
    from vehicle.maneuver import load_maneuver
    from vehicle.parameters import load_parameters

    truth = simulate_model(load_parameters(), load_maneuver(), 1e-3, t_end=1.0)
    _, obs = car_observer(load_parameters(variant="model"), load_maneuver(), 1e-3, 0.0)
    k = obs.kinematics
    for n in range(1, truth.steps + 1):
        if n == 500:
            before = dict(k.counters)
        obs.update(float(truth.time[n]), truth.channels[n])
    solves = k.counters["position_solves"] - before["position_solves"]
    iterations = k.counters["position_iterations"] - before["position_iterations"]
    assert solves > 500
    assert iterations / solves < 1.5
