"""The single-track (bicycle) EKF baseline, observer/car/single_track.py."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from observer.car.single_track import (
    MEASUREMENT_CHANNELS,
    SingleTrackEKF,
    SingleTrackParameters,
    cornering_stiffness,
    derivatives,
    front_steer_angle,
    measurement,
    static_axle_loads,
)
from vehicle.parameters import load_parameters

PARAMS = load_parameters()
MODEL = SingleTrackParameters.from_parameters(PARAMS)
#: an understeering variant (front cornering stiffness -20 %), the slip guard at 1 mm/s so
#: that D = v_x to 1e-9: the classic closed form applies with K != 0 (the file's car has
#: K = 0); IMU at the CoM, fixed wheel radii, no drive slip: the textbook bicycle model
UNDERSTEER = dataclasses.replace(
    MODEL,
    cornering_stiffness_front_N_per_rad=0.8 * MODEL.cornering_stiffness_front_N_per_rad,
    min_speed_m_s=1e-3,
    imu_offset_m=(0.0, 0.0),
    radius_load_compliance_m_per_N=0.0,
    rear_drive_slip=False,
)


def steady_turn(model: SingleTrackParameters, v: float, delta: float) -> tuple[float, float]:
    """Closed-form steady yaw rate and lateral velocity of the linear bicycle model at ``v_x = v``.

    ``r = delta v / (L (1 + K v^2))`` with ``K = m (b / C_f' - a / C_r) / L^2`` and
    ``C_f' = C_f cos(delta)`` (the model resolves F_yf on the chassis y axis);
    ``v_y = b r - m v^2 r a / (L C_r)`` from the rear axle's share ``F_yr = m v r a / L``.
    """
    m, a, b, length = model.mass_kg, model.a_m, model.b_m, model.wheelbase_m
    c_f = model.cornering_stiffness_front_N_per_rad * math.cos(delta)
    c_r = model.cornering_stiffness_rear_N_per_rad
    k = m * (b / c_f - a / c_r) / length ** 2
    r = delta * v / (length * (1.0 + k * v * v))
    v_y = b * r - m * v * v * r * a / (length * c_r)
    return r, v_y


def steady_sample(model: SingleTrackParameters, v: float, r: float, v_y: float, rack: float) -> dict:
    """Exact channels of the steady turn, written out here (not through the module's h)."""
    delta = model.steering_ratio_rad_per_m * rack
    half_f, half_r = 0.5 * model.track_front_m, 0.5 * model.track_rear_m
    front = [((v - s * r * half_f) * math.cos(delta) + (v_y + model.a_m * r) * math.sin(delta))
             / model.rolling_radius_front_m for s in (1.0, -1.0)]
    rear = [(v - s * r * half_r) / model.rolling_radius_rear_m for s in (1.0, -1.0)]
    return {
        # steady: v_x' = 0 = f_x + v_y r; the CoM's lateral acceleration is v_x r
        "accelerometer": np.array([-v_y * r, v * r, 9.81]),
        "gyro": np.array([0.0, 0.0, r]),
        "wheel_speed": np.array(front + rear),
        "steering": np.array([rack]),
    }


def test_model_parameters_from_the_parameter_file():
    m = MODEL
    assert m.mass_kg == PARAMS.total_mass_kg
    assert m.a_m + m.b_m == pytest.approx(PARAMS.wheelbase_m, abs=1e-12)
    load_f, load_r = static_axle_loads(PARAMS, m.a_m)
    assert load_f + load_r == pytest.approx(m.mass_kg * PARAMS.gravity_m_per_s2)
    # the law is C_alpha F_z alpha: the finite difference of the law gives C_alpha F_z
    per_load = PARAMS.tire.cornering_stiffness_per_unit_load_per_rad
    assert m.cornering_stiffness_front_N_per_rad == pytest.approx(per_load * load_f, rel=1e-6)
    assert m.cornering_stiffness_rear_N_per_rad == pytest.approx(per_load * load_r, rel=1e-6)
    assert cornering_stiffness(PARAMS.tire, 3000.0, slip=1e-3) == pytest.approx(
        cornering_stiffness(PARAMS.tire, 3000.0, slip=1e-5), rel=1e-6)
    assert m.yaw_inertia_kg_m2 > PARAMS.chassis.inertia_kg_m2[2][2]
    # rack to the left steers right; the linear ratio reproduces the kinematics at 10 mm
    assert m.steering_ratio_rad_per_m < 0.0
    assert m.steering_ratio_rad_per_m * 0.01 == pytest.approx(front_steer_angle(PARAMS, 0.01), rel=2e-3)
    assert 0.29 < m.rolling_radius_rear_m < m.rolling_radius_front_m + 0.01 < PARAMS.tire.unloaded_radius_m + 0.01


@pytest.mark.parametrize("speed", [20.0, 30.0])
def test_steady_turn_converges_to_the_closed_form(speed):
    rack = -0.004                                          # steers left
    delta = UNDERSTEER.steering_ratio_rad_per_m * rack
    r, v_y = steady_turn(UNDERSTEER, speed, delta)
    k = UNDERSTEER.understeer_gradient_s2_per_m2
    assert k > 0.0
    # the textbook gain with the model's K (cos(delta) = 0.9998 taken as 1: 2e-4 apart)
    assert r / delta == pytest.approx(speed / (UNDERSTEER.wheelbase_m * (1.0 + k * speed ** 2)), rel=1e-3)
    sample = steady_sample(UNDERSTEER, speed, r, v_y, rack)
    ekf = SingleTrackEKF(UNDERSTEER, x0=(speed - 1.0, 0.3, 0.0))
    for i in range(3001):
        est = ekf.update(i * 1e-3, sample)
    assert est.r == pytest.approx(r, rel=1e-5)
    assert est.v_x == pytest.approx(speed, rel=1e-5)
    assert est.v_y == pytest.approx(v_y, abs=1e-4 * speed)
    assert est.sideslip_rad == pytest.approx(math.atan2(v_y, speed), abs=1e-4)
    # forces: the axle shares of m v r
    assert est.lateral_force_rear_N == pytest.approx(
        UNDERSTEER.mass_kg * speed * r * UNDERSTEER.a_m / UNDERSTEER.wheelbase_m, rel=1e-3)
    assert est.channels_used == MEASUREMENT_CHANNELS


def _central_jacobian(fun, x, h=1e-6):
    cols = []
    for j in range(3):
        dx = np.zeros(3)
        dx[j] = h
        cols.append((fun(x + dx) - fun(x - dx)) / (2.0 * h))
    return np.column_stack(cols)


@pytest.mark.parametrize("v_x", [25.0, 4.0, 1.0, -3.0])   # above, near and below v_min, reverse
def test_jacobians_against_finite_differences(v_x):
    rng = np.random.default_rng(7)
    # every term on: lever arm, roll factor, load-transfer radii, drive slip
    model = dataclasses.replace(MODEL, imu_offset_m=(0.4, -0.1), roll_gravity_factor=1.07)
    assert model.radius_load_compliance_m_per_N > 0.0 and model.rear_drive_slip
    for _ in range(5):
        x = np.array([v_x, rng.normal(0.0, 0.5), rng.normal(0.0, 0.3)])
        delta, f_x = rng.normal(0.0, 0.05), rng.normal(0.0, 2.0)
        _, jac_f = derivatives(model, x, delta, f_x)
        fd_f = _central_jacobian(lambda y: derivatives(model, y, delta, f_x)[0], x)
        np.testing.assert_allclose(jac_f, fd_f, rtol=1e-6, atol=1e-6 * np.abs(fd_f).max())
        _, jac_h = measurement(model, x, delta, f_x)
        fd_h = _central_jacobian(lambda y: measurement(model, y, delta, f_x)[0], x)
        np.testing.assert_allclose(jac_h, fd_h, rtol=1e-6, atol=1e-6 * np.abs(fd_h).max())


def _steady_filter_and_sample():
    rack, speed = -0.004, 20.0
    r, v_y = steady_turn(UNDERSTEER, speed, UNDERSTEER.steering_ratio_rad_per_m * rack)
    return SingleTrackEKF(UNDERSTEER, x0=(speed, 0.0, 0.0)), steady_sample(UNDERSTEER, speed, r, v_y, rack)


def test_nan_channel_is_skipped():
    with_nan, sample = _steady_filter_and_sample()
    without, _ = _steady_filter_and_sample()
    full, _ = _steady_filter_and_sample()
    nan_sample = dict(sample, gyro=np.array([0.0, 0.0, np.nan]))
    no_gyro = {k: v for k, v in sample.items() if k != "gyro"}
    for i in range(1, 21):
        a = with_nan.update(i * 1e-3, nan_sample)
        b = without.update(i * 1e-3, no_gyro)
        c = full.update(i * 1e-3, sample)
    assert "gyro_z" not in a.channels_used and len(a.channels_used) == 5
    assert np.all(np.isfinite(with_nan.x)) and np.all(np.isfinite(with_nan.P))
    np.testing.assert_array_equal(with_nan.x, without.x)
    np.testing.assert_array_equal(with_nan.P, without.P)
    assert c.r_std < a.r_std                                # the gyro row did something
    # every channel missing: a predict-only step
    empty = with_nan.update(0.021, {g: np.full_like(v, np.nan) for g, v in sample.items()})
    assert empty.channels_used == ()


def test_wrong_size_sample_raises_and_changes_nothing():
    ekf, sample = _steady_filter_and_sample()
    ekf.update(0.001, sample)
    x, p, t = ekf.x, ekf.P, ekf.t
    with pytest.raises(ValueError, match=r"sample\['wheel_speed'\] has 3 values, the group has 4"):
        ekf.update(0.002, dict(sample, wheel_speed=np.ones(3)))
    with pytest.raises(ValueError, match="unknown sensor group 'imu'"):
        ekf.update(0.002, {"imu": np.ones(6)})
    with pytest.raises(ValueError, match="not on the grid"):
        ekf.update(0.0025, sample)
    with pytest.raises(ValueError, match="unknown input 'steer'|u\\['steer'\\]"):
        ekf.update(0.002, sample, u={"steer": 0.1})
    np.testing.assert_array_equal(ekf.x, x)
    np.testing.assert_array_equal(ekf.P, p)
    assert ekf.t == t


def test_sideslip_std_positive_and_shrinking():
    ekf, sample = _steady_filter_and_sample()
    stds = [ekf.update(i * 1e-3, sample).sideslip_std_rad for i in range(0, 501)]
    assert all(s > 0.0 for s in stds)
    assert stds[10] < stds[0] and stds[100] < stds[10] and stds[500] <= stds[100]
    # the sideslip std is the gradient of atan2 through P
    est = ekf.update(0.501, sample)
    grad = np.array([-est.v_y, est.v_x, 0.0]) / (est.v_x ** 2 + est.v_y ** 2)
    assert est.sideslip_std_rad == pytest.approx(math.sqrt(grad @ ekf.P @ grad), rel=1e-12)


def test_initial_state_from_the_first_sample():
    _, sample = _steady_filter_and_sample()
    ekf = SingleTrackEKF(UNDERSTEER)
    est = ekf.update(0.0, sample)
    assert est.v_x == pytest.approx(20.0, abs=0.5)


def test_measurement_stds_from_the_parameter_file():
    ekf = SingleTrackEKF.from_sensor_parameters(PARAMS)
    noise = PARAMS.sensors
    assert ekf._stds[0] == pytest.approx(noise.gyro.noise_std[2])
    assert ekf._stds[1] == pytest.approx(noise.accelerometer.noise_std[1])
    assert ekf._stds[2] >= noise.wheel_speed.noise_std[0]


def _cached_lane_change_run():
    """A cached prototype run of the default maneuver (the double lane change), if any."""
    from pathlib import Path

    from vehicle.run import VehicleRun

    cache = Path(__file__).resolve().parents[1] / ".cache" / "prototype"
    for path in sorted(cache.glob("prototype-*.npz")):
        try:
            run = VehicleRun.load_npz(path)
        except (OSError, KeyError, ValueError, TypeError):
            continue
        if run.time[-1] >= 19.0 and np.max(np.abs(run.rack)) > 1e-3 and run.dt == 1e-3:
            return run
    return None


def test_demonstration_on_the_prototype_double_lane_change():
    """The baseline on 11-19 s of the prototype's ISO 3888-1 run: true channels, no noise.

    Measured (from the cached run, IMU at the chassis CoM, sensors synthesised from the
    reference motion): RMS errors v_x 0.021 m/s, v_y 0.11 m/s (true peak 0.51), r 0.0019
    rad/s, sideslip 0.0046 rad (true peak 0.0205; the estimate overshoots the peaks by
    30-60 %: 12 % of accelerometer_y is g sin(roll), and the linear tires give about 10 %
    less force than the prototype at the true slips), axle forces 146 / 68 N (peaks 6.3 /
    4.7 kN); the filter's mean sideslip std, 0.00047 rad, is ten times too small: the
    default process noise does not cover these model errors. The bounds are 1.3 times the
    measured values.
    """
    from observer.car.single_track import demonstrate_on_run

    run = _cached_lane_change_run()
    if run is None:
        pytest.skip("no cached prototype run of the default maneuver (python -m studies.prototype)")
    s = demonstrate_on_run(run, PARAMS, 11.0, 19.0)
    assert s["v_x_rms"] < 0.03 and s["r_rms"] < 0.0026
    assert s["sideslip_rad_rms"] < 0.006 and s["sideslip_rad_max"] < 0.015
    assert s["lateral_force_front_N_rms"] < 200.0 and s["lateral_force_rear_N_rms"] < 90.0
