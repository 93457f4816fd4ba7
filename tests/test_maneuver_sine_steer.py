"""The second maneuver, vehicle/data/maneuver_sine_steer.toml: acceleration to 80 km/h and
an FMVSS 126 sine with dwell (issue 9, item 6). Its plan and its rack against the intended
sine; the figures are those stated in the file's comments."""

from pathlib import Path

import numpy as np
import pytest

from vehicle.maneuver import load_maneuver
from vehicle.parameters import load_parameters

FILE = Path(__file__).resolve().parents[1] / "vehicle" / "data" / "maneuver_sine_steer.toml"

# the plan, as documented in the file
T0 = 11.0                    # s, beginning of steer
FREQUENCY = 0.7              # Hz (FMVSS 126)
PERIOD = 1.0 / FREQUENCY
DWELL = 0.5                  # s, at the second peak (FMVSS 126)
AMPLITUDE = 0.006            # m of rack: 1.5 x the rack at 0.3 g (4.0 mm)
COS = T0 + PERIOD + DWELL    # completion of steer, 12.9286 s
KNOTS_PER_PERIOD = 32
TORQUE_KNOTS = [(0.0, 0.0), (0.5, 650.0), (8.2, 650.0), (9.2, 27.3)]
# PCHIP against the intended sine (measured on a 200 001-point grid): 8.36 um inside,
# 174 um in the first and last P/32, where the PCHIP starts and ends with zero rate
INTERIOR_ERROR_M = 9e-6
END_ERROR_M = 1.8e-4


def intended_rack(t: np.ndarray) -> np.ndarray:
    """The sine with dwell of the file's comment: first half-cycle to the left (negative)."""
    tau = np.asarray(t, dtype=float) - T0
    u = np.where(tau < 0.75 * PERIOD, -AMPLITUDE * np.sin(2 * np.pi * FREQUENCY * tau), AMPLITUDE)
    u = np.where(tau > 0.75 * PERIOD + DWELL, -AMPLITUDE * np.sin(2 * np.pi * FREQUENCY * (tau - DWELL)), u)
    return np.where((tau < 0.0) | (tau > PERIOD + DWELL), 0.0, u)


@pytest.fixture(scope="module")
def maneuver():
    return load_maneuver(FILE)


def test_loads_and_stays_within_rack_travel(maneuver):
    assert maneuver.t_end_s == pytest.approx(16.0)
    assert maneuver.course_start_x_m is None
    assert maneuver.rack(0.0) == 0.0 and maneuver.torque(0.0) == 0.0
    assert maneuver.rack_m.peak == pytest.approx(AMPLITUDE, abs=1e-12)
    travel = load_parameters().rack.travel_m
    maneuver.check_rack_travel(travel)
    assert maneuver.rack_m.peak < 0.1 * travel


def test_torque_plan(maneuver):
    knots = np.column_stack([maneuver.rear_torque_N_m.times, maneuver.rear_torque_N_m.values])
    np.testing.assert_allclose(knots, np.asarray(TORQUE_KNOTS, dtype=float), rtol=1e-12, atol=0.0)
    assert maneuver.torque(5.0) == pytest.approx(650.0)
    for t in (9.2, T0, COS, maneuver.t_end_s):  # the hold torque through the steer, to the end
        assert maneuver.torque(t) == pytest.approx(27.3)
    # straight ahead until the speed is held, the steer done 3 s before the end
    assert maneuver.rack_m.times[1] == pytest.approx(T0)
    assert maneuver.rack_m.times[1] > TORQUE_KNOTS[-1][0] + 1.5
    assert maneuver.rack_m.times[-1] == pytest.approx(COS, abs=1e-6)
    assert maneuver.t_end_s - COS > 3.0


def test_knots_sample_the_intended_sine(maneuver):
    times = np.array(maneuver.rack_m.times[1:])
    values = np.array(maneuver.rack_m.values[1:])
    expected = [T0 + k * PERIOD / KNOTS_PER_PERIOD for k in range(3 * KNOTS_PER_PERIOD // 4 + 1)]
    expected += [T0 + DWELL + k * PERIOD / KNOTS_PER_PERIOD for k in range(3 * KNOTS_PER_PERIOD // 4, KNOTS_PER_PERIOD + 1)]
    np.testing.assert_allclose(times, expected, atol=5e-7)
    np.testing.assert_allclose(values, intended_rack(times), atol=5e-7 + 1e-9)


def test_rack_follows_the_intended_sine(maneuver):
    t = np.linspace(T0 - 0.5, COS + 0.5, 20001)
    err = np.abs(np.asarray(maneuver.rack_m.value(t)) - intended_rack(t))
    h = PERIOD / KNOTS_PER_PERIOD
    ends = (t < T0 + h) | (t > COS - h)
    assert err[~ends].max() < INTERIOR_ERROR_M
    assert err[ends].max() < END_ERROR_M
    assert err[(t <= T0) | (t >= COS)].max() == 0.0        # straight ahead before and after
    dwell = (t >= T0 + 0.75 * PERIOD) & (t <= T0 + 0.75 * PERIOD + DWELL)
    np.testing.assert_allclose(maneuver.rack_m.value(t[dwell]), AMPLITUDE, atol=1e-12)
    # the rate is continuous and zero at both ends of the steer (C1 into straight ahead)
    assert maneuver.rack_rate(T0) == 0.0 and maneuver.rack_rate(COS) == 0.0


@pytest.mark.slow
def test_prototype_runs_the_maneuver(maneuver):
    """About 20 s of CPU: the figures of the file's comments and the report of issue 9, item 6."""
    from vehicle.prototype import Prototype

    params = load_parameters()
    run = Prototype(params, maneuver, 1e-3).simulate()
    run.check_finite()
    t, v = run.time, run.speed
    at = lambda x: int(np.searchsorted(t, x))  # noqa: E731
    assert v[at(T0)] == pytest.approx(22.19, abs=0.05)                     # 80 km/h
    assert abs(v[at(T0)] - v[at(9.5)]) < 0.01                              # held
    ay = np.abs(run.lateral_acceleration)
    assert 4.0 < ay.max() < 5.5                                            # measured 4.68
    fz = run.tire_force[:, :, 2]
    use = np.hypot(run.tire_force[:, :, 0], run.tire_force[:, :, 1]) / (params.tire.friction_lateral * fz)
    assert fz.min() > 1000.0 and use[t > 10.0].max() < 0.8                 # measured 0.63
