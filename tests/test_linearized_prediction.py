"""The linearized prediction of a step (observer.natural.step_prediction): exact on a
linear model with inputs linear in time, and what it saves a discrete observer.
"""

import numpy as np
import pytest

from observer.natural.compiled.step_kernel import linearized_dw_step_from
from observer.natural.step_prediction import (
    linearized_dw_step, linearized_model, predicted_positions, unexplained_dw_change,
)

DT = 1e-3


def _stiff_system() -> tuple[np.ndarray, np.ndarray]:
    """``z'' = A_wz z + A_ww z' + f(t)`` on three coordinates: a slow oscillator coupled to a
    mode that relaxes at about -700 1/s (the car's wheel spins, tau 1.4 ms)."""
    a_wz = np.array([[-40.0, 5.0, 0.0], [5.0, -90.0, 10.0], [0.0, 10.0, -300.0]])
    a_ww = np.array([[-2.0, 0.5, 0.0], [0.5, -4.0, 1.0], [0.0, 1.0, -700.0]])
    return a_wz, a_ww


def _trapezoidal_run(a_wz, a_ww, force, z0, w0, steps):
    """z, w, dw of the trapezoidal rule (Eqs. 14-17) on the linear model, each step solved exactly."""
    n = z0.size
    eye = np.eye(n)
    z, w = [z0], [w0]
    dw = [a_wz @ z0 + a_ww @ w0 + force(0.0)]
    for k in range(steps):
        t1 = (k + 1) * DT
        # unknown dw1: w1 = w + dt/2 (dw + dw1), z1 = z + dt/2 (w + w1), dw1 = A_wz z1 + A_ww w1 + f(t1)
        w_part = w[-1] + 0.5 * DT * dw[-1]
        z_part = z[-1] + 0.5 * DT * (w[-1] + w_part)
        lhs = eye - 0.25 * DT**2 * a_wz - 0.5 * DT * a_ww
        dw1 = np.linalg.solve(lhs, a_wz @ z_part + a_ww @ w_part + force(t1))
        w1 = w_part + 0.5 * DT * dw1
        z.append(z[-1] + 0.5 * DT * (w[-1] + w1))
        w.append(w1)
        dw.append(dw1)
    return np.array(z), np.array(w), np.array(dw)


def test_linearized_prediction_is_the_trapezoidal_step_of_a_linear_model():
    """With inputs linear in t and the fast mode excited (a discrete update's kick), the
    prediction with the drift b of the last step is the rule's z_{n+1} to rounding; the
    extrapolation of dw misses it by far more than a Newton tolerance (1e-4 dt^2 / 4)."""
    a_wz, a_ww = _stiff_system()
    force = lambda t: np.array([1.0, -2.0, 3.0]) + t * np.array([40.0, 10.0, -25.0])  # noqa: E731
    z, w, dw = _trapezoidal_run(a_wz, a_ww, force, np.array([0.01, -0.02, 0.0]), np.array([0.0, 0.0, 5.0]), 12)
    model = linearized_model(a_wz, a_ww, DT)
    for n in range(1, 11):
        drift = unexplained_dw_change(z[n - 1], w[n - 1], dw[n - 1], z[n], w[n], dw[n], a_wz, a_ww)
        assert drift == pytest.approx(DT * np.array([40.0, 10.0, -25.0]), abs=1e-9)
        step = linearized_dw_step(w[n], w[n], dw[n], DT, *model, drift)
        predicted = predicted_positions(z[n], w[n], dw[n], step, DT)
        assert np.abs(predicted - z[n + 1]).max() < 1e-15
        compiled = linearized_dw_step_from(z[n], w[n], w[n], dw[n], z[n - 1], w[n - 1], dw[n - 1], True, DT, *model)
        assert np.abs(compiled - step).max() <= 1e-12 * np.abs(step).max()
        extrapolated = predicted_positions(z[n], w[n], dw[n], dw[n] - dw[n - 1], DT)
        if n < 6:       # while the fast mode is still there
            assert np.abs(extrapolated - z[n + 1]).max() > 100.0 * 0.25e-4 * DT**2


def test_linearized_prediction_without_drift_is_exact_for_constant_inputs():
    """b = 0 (after a discrete update, where the last step is not the model's): exact for
    constant inputs, and the extrapolation's A = 0 case is dw_step = 0."""
    a_wz, a_ww = _stiff_system()
    z, w, dw = _trapezoidal_run(a_wz, a_ww, lambda t: np.array([1.0, 0.0, -4.0]), np.zeros(3),
                                np.array([0.3, 0.0, -8.0]), 2)
    step = linearized_dw_step(w[0], w[0], dw[0], DT, *linearized_model(a_wz, a_ww, DT), np.zeros(3))
    assert np.abs(predicted_positions(z[0], w[0], dw[0], step, DT) - z[1]).max() < 1e-15
    zero = np.zeros((3, 3))
    assert np.all(linearized_dw_step(w[0], w[0], dw[0], DT, *linearized_model(zero, zero, DT), np.zeros(3)) == 0.0)


def test_an_unknown_prediction_is_refused():
    from observer.car.simulate import car_observer
    from vehicle.parameters import load_parameters

    with pytest.raises(ValueError, match="prediction = 'taylor'"):
        car_observer(load_parameters(variant="model"), None, 1e-3, prediction="taylor")


def test_the_esc_observer_steps_in_fewer_newton_iterations_with_the_linearized_prediction():
    """The esc set's discrete updates (every 10 ms) kick the wheel spins' fast modes; on the
    model's own trajectory over 1 s of the maneuver, the steps from 0.3 s on take under
    1.5 Newton iterations each with the linearized prediction (the default for discrete
    measurements) and over 1.8 with the extrapolated one (measured: 1.41 and 2.25), both
    solved to the model's Newton tolerance, 1e-4 (the discrete observer's default; at
    9.5e-3, the continuous one's from Theta, fewer corrections reach it: 1.05 and 1.44)."""
    from observer.car.observe import car_measurements, observe_car
    from observer.car.simulate import simulate_model
    from observer.trapezoidal import DEFAULT_ACCELERATION_TOL
    from studies.sensor_sets_runs import OBSERVER_OPTIONS
    from vehicle.maneuver import load_maneuver
    from vehicle.parameters import load_parameters

    maneuver = load_maneuver()
    truth = simulate_model(load_parameters(), maneuver, 1e-3, t_end=1.0)
    params = load_parameters(variant="model")
    meas = car_measurements(params, truth, ("accelerometer", "gyro", "wheel_speed"), np.random.default_rng(3))
    per_step = {}
    for prediction in ("linearized", "extrapolated"):
        run = observe_car(params, maneuver, truth, "esc", meas, std_every=10**9, prediction=prediction,
                          acceleration_tol=DEFAULT_ACCELERATION_TOL, **OBSERVER_OPTIONS["esc"])
        per_step[prediction] = run.newton_iterations[300:].mean()
    assert per_step["linearized"] < 1.5 < 1.8 < per_step["extrapolated"], per_step
