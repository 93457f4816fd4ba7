"""The car's inputs given at call time, and its virtual sensors with their standard deviations."""

import numpy as np
import pytest

from observer.car.inputs import InputConditioner, InputError, InputSample, InputSignals, maneuver_inputs
from observer.car.simulate import _Recorder, model_static_state
from observer.integrator import TrapezoidalIntegrator
from observer.car.virtual_sensors import CarVirtualSensors
from observer.car.model import build_car
from vehicle.maneuver import load_maneuver
from vehicle.measurements import VEHICLE_QUANTITIES, vehicle_quantities
from vehicle.parameters import load_parameters


def _cubic(t):
    """A cubic rack and its exact rates: the Hermite interpolation must reproduce it."""
    return 1e-3 * (t**3 - 2 * t**2 + t), 1e-3 * (3 * t**2 - 4 * t + 1), 1e-3 * (6 * t - 4)


def test_inputs_between_two_instants_are_the_cubic_hermite_exact_for_a_cubic():
    signals = InputSignals(InputSample(0.0, *_cubic(0.0), 10.0))
    signals.set(InputSample(0.5, *_cubic(0.5), 20.0))
    for t in (0.0, 0.1, 0.25, 0.4, 0.5):
        s, v, a = signals.rack(t)
        np.testing.assert_allclose((s, v), _cubic(t)[:2], rtol=0, atol=1e-15)
        assert a == pytest.approx(_cubic(t)[2], abs=1e-12)
        assert signals.torque(t) == pytest.approx(10.0 + 20.0 * t)


def test_inputs_asked_outside_the_instants_set_raise_with_the_time():
    signals = InputSignals(InputSample(0.0, 0.0, 0.0, 0.0, 0.0))
    signals.set(InputSample(0.001, 1e-5, 0.0, 0.0, 0.0))
    with pytest.raises(InputError, match=r"t = 0.002 s; they are set for \[0.0, 0.001\]"):
        signals.rack(0.002)
    with pytest.raises(InputError, match="come before"):
        signals.set(InputSample(0.0005, 0.0, 0.0, 0.0, 0.0))
    with pytest.raises(InputError, match="rack_m = nan"):
        InputSample(0.0, float("nan"), 0.0, 0.0, 0.0)


def test_the_conditioner_tracks_a_ramp_with_the_lag_of_a_critically_damped_filter():
    """A ramp of rate r sampled every 10 ms and held: the tracking filter's steady lag is
    2 r / omega plus half the hold period, its rate r and its acceleration zero."""
    cond = InputConditioner(0.0, cutoff_hz=20.0)
    rate, dt = 0.02, 1e-3
    rates, accelerations = [], []
    for k in range(1, 2001):
        t = k * dt
        sample = rate * t if k % 10 == 0 else None
        u = cond.update(t, rack_m=sample, rear_torque_N_m=None if k % 10 else 100.0)
        rates.append(u.rack_rate_m_per_s)
        accelerations.append(u.rack_acceleration_m_per_s2)
    omega = 2 * np.pi * 20.0
    lag = rate * t - u.rack_m
    # the held sample is 0 to 9 ms old, on average (T - dt) / 2 = 4.5 ms: the hold adds that
    # delay to the filter's 2 / omega (measured 4.19e-4 m against 4.08e-4)
    assert lag == pytest.approx(rate * (2 / omega + 0.5 * (0.010 - dt)), rel=0.05)
    # the held staircase makes the rate ripple within a sample period; its mean is the ramp's
    assert np.mean(rates[-10:]) == pytest.approx(rate, rel=0.01)
    # each new sample steps the held input by r T: the acceleration ripples by about
    # omega^2 r T (3 m/s^2 here; times the 3 kg rack, 9 N)
    ripple = omega**2 * rate * 0.010
    assert np.ptp(accelerations[-10:]) < 1.5 * ripple
    assert u.rear_torque_N_m == 100.0
    with pytest.raises(InputError, match="come before"):
        cond.update(1.0)


def test_virtual_sensors_equal_the_shared_definitions_at_a_state_of_a_run():
    """At a state of the model half a second into the maneuver, the in-house virtual
    sensors are vehicle_quantities of that state recorded as a VehicleRun."""
    params, maneuver = load_parameters(), load_maneuver()
    car = build_car(params)
    car.inputs.follow(lambda t: maneuver_inputs(maneuver, t))
    integ = TrapezoidalIntegrator(car.kinematics, model_static_state(car), np.zeros(14), 1e-3)
    for _ in range(500):
        integ.step()
    rec = _Recorder(car, 0)
    rec.record(integ.state, integ.z, integ.zdd)
    truth = vehicle_quantities(rec.run(maneuver, 1e-3, 0.0, 0.0, 0, 0))
    values = CarVirtualSensors(car).values(integ.state.q, integ.state.qd)
    assert set(values) == set(VEHICLE_QUANTITIES)
    assert values["speed_m_s"] > 0.5 and abs(values["pitch_deg"]) > 0.1      # moving, squatting
    for name in VEHICLE_QUANTITIES:
        np.testing.assert_allclose(values[name], truth[name][0], rtol=1e-12, atol=1e-9)


def test_virtual_standard_deviations_follow_from_p():
    """Roll ~ v2_z, speed ~ dp1_x/dt on a car at rest level: their stds are those of the
    corresponding entries of P; a zero P gives zero stds."""
    car = build_car(load_parameters())
    k = car.kinematics
    z = model_static_state(car)
    w = np.zeros(14)
    w[0] = 10.0
    w[10:] = 10.0 / 0.3
    state = k.kinematics(car.system.coordinates.initial_vector(), z, w, 0.0)
    p = np.zeros((28, 28))
    p[5, 5] = 1e-6          # v2_z: roll of 1 mrad
    p[14, 14] = 0.04        # w of p1_x: 0.2 m/s
    est = CarVirtualSensors(car).evaluate(state, p)
    assert est.std["roll_deg"][0] == pytest.approx(np.degrees(1e-3), rel=0.01)
    assert est.std["speed_m_s"][0] == pytest.approx(0.2, rel=0.01)
    assert CarVirtualSensors(car).evaluate(state, np.zeros((28, 28))).std["sideslip_deg"][0] == 0.0
