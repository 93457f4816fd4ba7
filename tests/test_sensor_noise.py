"""Measured data and measured inputs from true sensor channels (vehicle/sensor_noise.py).

Statistical checks compare a sample standard deviation ``s`` of ``n`` independent normal
draws with the spec ``sigma``: ``s / sigma`` has a standard error of ``1 / sqrt(2 n)``, and
every tolerance below is 5 of those standard errors (a false failure about once in 1.7
million runs per check; the seeds are fixed, so a pass is a pass for good), which still
catches a spec used as a variance, or a factor of sqrt(2) or of 2 once ``n`` is in the
hundreds.
"""

import re

import numpy as np
import pytest

from vehicle.measurements import SENSOR_CHANNELS
from vehicle.parameters import load_parameters
from vehicle.sensor_noise import (
    NOISE_GROUPS,
    MeasuredInputs,
    MeasuredSamples,
    SensorNoiseError,
    measured_inputs,
    measured_samples,
)

SENSORS = load_parameters().sensors
SPECS = SENSORS.noise("standard")
DT = 1e-3


def _tolerance(n: int) -> float:
    """Five standard errors of a sample std's ratio to the true std, from n draws."""
    return 5.0 / np.sqrt(2.0 * n)


def _grid(n: int) -> np.ndarray:
    return np.arange(n) * DT


def _truth(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Smooth, nonzero true channels of every group; wheel speeds from 0 up to 40 rad/s."""
    t = _grid(n)
    out = {}
    for i, g in enumerate(SENSOR_CHANNELS):
        k = len(SENSOR_CHANNELS[g])
        out[g] = np.column_stack([np.sin(2.0 * t + i + j) + 0.1 * i for j in range(k)])
    out["wheel_speed"] = np.column_stack([40.0 * t / t[-1] * (1.0 + 0.01 * j) for j in range(4)])
    return out


N = 2001
TIME = _grid(N)
TRUTH = _truth(N)


def test_same_seed_same_data_other_seed_other_data():
    a = measured_samples(TIME, TRUTH, SPECS, np.random.default_rng(7))
    b = measured_samples(TIME, TRUTH, SPECS, np.random.default_rng(7))
    c = measured_samples(TIME, TRUTH, SPECS, np.random.default_rng(8))
    assert isinstance(a, MeasuredSamples)
    assert set(a.values) == set(NOISE_GROUPS)          # 'paper' has no error model: left out
    for g in NOISE_GROUPS:
        np.testing.assert_array_equal(a[g], b[g])
        np.testing.assert_array_equal(a.bias[g], b.bias[g])
    assert not np.array_equal(a["gyro"], c["gyro"], equal_nan=True)
    assert not np.array_equal(a.bias["gnss_position"], c.bias["gnss_position"])
    with pytest.raises(ValueError):
        a["gyro"][0, 0] = 0.0                           # read-only


def test_a_group_does_not_depend_on_the_other_groups_asked_for():
    alone = measured_samples(TIME, TRUTH, SPECS, np.random.default_rng(3), groups=["gyro"])
    every = measured_samples(TIME, TRUTH, SPECS, np.random.default_rng(3))
    np.testing.assert_array_equal(alone["gyro"], every["gyro"])
    assert set(alone.values) == {"gyro"}


def test_bias_does_not_depend_on_the_run_length():
    short = measured_samples(TIME[:501], {g: v[:501] for g, v in TRUTH.items()}, SPECS, np.random.default_rng(5))
    long = measured_samples(TIME, TRUTH, SPECS, np.random.default_rng(5))
    for g in NOISE_GROUPS:
        np.testing.assert_array_equal(short.bias[g], long.bias[g])


@pytest.mark.parametrize("group", ["accelerometer", "gyro", "suspension", "gnss_position", "gnss_velocity"])
def test_white_noise_std_and_bias_in_the_data_match_the_spec(group):
    spec = SPECS[group]
    n = 20001
    time = _grid(n)
    truth = {group: _truth(n)[group]}
    m = measured_samples(time, truth, SPECS, np.random.default_rng(11))
    error = m[group][m.sampled[group]] - truth[group][m.sampled[group]]
    samples = error.shape[0]
    # the bias: the run's mean error, within 5 standard errors of the mean of the noise
    np.testing.assert_allclose(error.mean(axis=0), m.bias[group],
                               atol=5.0 * max(spec.noise_std) / np.sqrt(samples))
    # the noise: the std about that mean (resolution 0 for these groups: no rounding)
    assert spec.resolution == 0.0
    ratio = error.std(axis=0, ddof=1) / np.asarray(spec.noise_std)
    np.testing.assert_allclose(ratio, 1.0, atol=_tolerance(samples))


@pytest.mark.parametrize("group", ["accelerometer", "gyro", "suspension", "gnss_position", "steering"])
def test_bias_spread_over_seeds_matches_the_spec(group):
    seeds = 600
    n = 11
    truth = {group: _truth(n)[group]}
    biases = np.array([
        measured_samples(_grid(n), truth, SPECS, np.random.default_rng(seed), groups=[group]).bias[group]
        for seed in range(seeds)
    ])
    ratio = np.sqrt((biases ** 2).mean(axis=0)) / np.asarray(SPECS[group].bias_std)   # mean 0 known
    np.testing.assert_allclose(ratio, 1.0, atol=_tolerance(seeds))
    # independent across channels
    if biases.shape[1] > 1:
        corr = np.corrcoef(biases.T)[np.triu_indices(biases.shape[1], 1)]
        assert np.all(np.abs(corr) < 5.0 / np.sqrt(seeds))


def test_wheel_speed_and_gnss_velocity_have_no_bias():
    m = measured_samples(TIME, TRUTH, SPECS, np.random.default_rng(1))
    assert np.all(m.bias["wheel_speed"] == 0.0)
    assert np.all(m.bias["gnss_velocity"] == 0.0)


@pytest.mark.parametrize("grade", ["standard", "rtk"])
def test_gnss_samples_at_exactly_10_hz_from_the_first_instant(grade):
    m = measured_samples(TIME, TRUTH, SENSORS.noise(grade), np.random.default_rng(2))
    for g in ("gnss_position", "gnss_velocity"):
        rows = np.flatnonzero(np.isfinite(m[g]).all(axis=1))
        np.testing.assert_array_equal(rows, np.arange(0, N, 100))    # 0, 100, ..., 2000
        assert np.isnan(m[g][~m.sampled[g]]).all()
    # the IMU at 100 Hz: one row in ten
    np.testing.assert_array_equal(np.flatnonzero(m.sampled["gyro"]), np.arange(0, N, 10))


def test_rtk_is_far_better_than_standard_gnss():
    std = measured_samples(TIME, TRUTH, SENSORS.noise("standard"), np.random.default_rng(4), groups=["gnss_position"])
    rtk = measured_samples(TIME, TRUTH, SENSORS.noise("rtk"), np.random.default_rng(4), groups=["gnss_position"])
    err = [np.nanmax(np.abs(m["gnss_position"] - TRUTH["gnss_position"])) for m in (std, rtk)]
    assert err[1] < 0.1 < err[0]


def test_wheel_speed_nan_below_the_cut_off_finite_above():
    spec = SPECS["wheel_speed"]
    assert spec.cutoff == pytest.approx(0.556 / 0.3215)      # 2 km/h on the 0.3215 m tire
    m = measured_samples(TIME, TRUTH, SPECS, np.random.default_rng(6), groups=["wheel_speed"])
    y, x, rows = m["wheel_speed"], TRUTH["wheel_speed"], m.sampled["wheel_speed"]
    below = np.abs(x) < spec.cutoff
    assert (below & rows[:, None]).sum() > 10 and (~below & rows[:, None]).sum() > 100
    assert np.isnan(y[below]).all()
    assert np.isfinite(y[~below & rows[:, None]]).all()
    assert np.isnan(y[~rows]).all()
    # negative speeds (reversing): the magnitude decides
    back = {"wheel_speed": -x}
    yb = measured_samples(TIME, back, SPECS, np.random.default_rng(6), groups=["wheel_speed"])["wheel_speed"]
    np.testing.assert_array_equal(np.isnan(yb), np.isnan(y))


@pytest.mark.parametrize("group", ["steering", "wheel_speed"])
def test_quantization_step_is_respected(group):
    r = SPECS[group].resolution
    assert r > 0.0
    n = 20001
    time = _grid(n)
    # slow truth, so that the samples visit neighbouring levels: the rack over 848 steps,
    # the wheel speeds at 10 rad/s with a noise of 6.4 steps
    slow = {"steering": 1e-3 * time[:, None], "wheel_speed": np.full((n, 4), 10.0)}
    m = measured_samples(time, slow, SPECS, np.random.default_rng(9), groups=[group])
    y = m[group][np.isfinite(m[group])]
    steps = y / r
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)
    # and the values do move in steps of r, not coarser: several distinct levels one step apart
    levels = np.unique(np.round(steps))
    assert levels.size > 5 and np.min(np.diff(levels)) == 1.0


def test_steering_error_is_the_bias_and_the_rounding():
    # no white noise: the error of a sample is the bias plus a rounding within half a step
    spec = SPECS["steering"]
    assert spec.noise_std == (0.0,)
    m = measured_samples(TIME, TRUTH, SPECS, np.random.default_rng(10), groups=["steering"])
    rows = m.sampled["steering"]
    error = m["steering"][rows, 0] - TRUTH["steering"][rows, 0] - m.bias["steering"][0]
    assert np.max(np.abs(error)) <= 0.5 * spec.resolution * (1 + 1e-9)


def test_steering_resolution_is_0_1_deg_at_the_steering_wheel():
    """The file's derived figure: 0.1 deg / (steering ratio 15.5 x rack-to-steer rate)."""
    from vehicle.corner_kinematics import solve_corner

    front = load_parameters().front

    def steer(rack: float) -> float:
        a = solve_corner(front, 0.0, rack).axis(np.asarray(front.spin_axis))
        return float(np.arctan2(-a[0], a[1]))

    rate = abs(steer(1e-3) - steer(-1e-3)) / 2e-3            # rad of road wheel per m of rack
    assert rate == pytest.approx(4.775, rel=1e-3)
    assert SPECS["steering"].resolution == pytest.approx(np.radians(0.1) / (15.5 * rate), rel=1e-3)
    assert SPECS["steering"].bias_std[0] == pytest.approx(np.radians(1.0) / (15.5 * rate), rel=1e-3)


# --------------------------------------------------------------------------------------
# Measured inputs
# --------------------------------------------------------------------------------------
RACK = 0.02 * np.sin(TIME)
TORQUE = 300.0 + 100.0 * np.cos(3.0 * TIME)


def test_inputs_are_reproducible_and_unpack():
    a = measured_inputs(TIME, RACK, TORQUE, SENSORS, np.random.default_rng(1))
    rack, torque = measured_inputs(TIME, RACK, TORQUE, SENSORS, np.random.default_rng(1))
    assert isinstance(a, MeasuredInputs)
    np.testing.assert_array_equal(a.rack_m, rack)
    np.testing.assert_array_equal(a.torque_N_m, torque)
    b = measured_inputs(TIME, RACK, TORQUE, SENSORS, np.random.default_rng(2))
    assert a.torque_gain_error != b.torque_gain_error and a.rack_bias_m != b.rack_bias_m
    assert np.isfinite(a.rack_m).all() and np.isfinite(a.torque_N_m).all()


def test_torque_estimate_is_gain_and_offset_held_between_samples():
    m = measured_inputs(TIME, RACK, TORQUE, SENSORS, np.random.default_rng(3))
    period = round(SENSORS.drive_torque.sample_period_s / DT)
    expected = (1.0 + m.torque_gain_error) * TORQUE + m.torque_offset_N_m
    rows = np.arange(N)
    np.testing.assert_allclose(m.torque_N_m, expected[rows // period * period], rtol=1e-12)
    # the rack: held from the steering sensor's samples, within bias + half a step of the truth
    steer_period = round(SENSORS.steering.sample_period_s / DT)
    held_truth = RACK[rows // steer_period * steer_period]
    assert np.max(np.abs(m.rack_m - held_truth - m.rack_bias_m)) <= 0.5 * SENSORS.steering.resolution * (1 + 1e-9)


def test_torque_error_model_statistics_over_seeds():
    seeds = 600
    draws = np.array([
        (m.torque_gain_error, m.torque_offset_N_m, m.rack_bias_m)
        for m in (measured_inputs(TIME[:11], RACK[:11], TORQUE[:11], SENSORS, np.random.default_rng(s))
                  for s in range(seeds))
    ])
    specs = [SENSORS.drive_torque.gain_std, SENSORS.drive_torque.offset_std_N_m, SENSORS.steering.bias_std[0]]
    ratio = np.sqrt((draws ** 2).mean(axis=0)) / np.asarray(specs)
    np.testing.assert_allclose(ratio, 1.0, atol=_tolerance(seeds))
    assert abs(np.corrcoef(draws[:, 0], draws[:, 1])[0, 1]) < 5.0 / np.sqrt(seeds)


def test_inputs_can_hold_the_steering_samples_already_made():
    m = measured_samples(TIME, TRUTH, SPECS, np.random.default_rng(4), groups=["steering"])
    inputs = measured_inputs(TIME, TRUTH["steering"][:, 0], TORQUE, SENSORS, np.random.default_rng(4),
                             rack_samples=m["steering"])
    rows = m.sampled["steering"]
    np.testing.assert_array_equal(inputs.rack_m[rows], m["steering"][rows, 0])
    np.testing.assert_array_equal(inputs.rack_m[1:10], np.full(9, m["steering"][0, 0]))
    assert np.isnan(inputs.rack_bias_m)


# --------------------------------------------------------------------------------------
# Bad input: named
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "change, error, message",
    [
        (dict(groups=["lidar"]), SensorNoiseError, "unknown sensor group 'lidar'"),
        (dict(groups=["paper"]), SensorNoiseError, "sensor group 'paper' has no error model"),
        (dict(groups="gyro"), SensorNoiseError, "the string 'gyro'"),
        (dict(true_channels={"gyro": np.zeros((N, 2))}), SensorNoiseError,
         "true_channels['gyro'] must have shape (2001, 3), got (2001, 2)"),
        (dict(true_channels={"gyro": np.zeros((N - 1, 3))}), SensorNoiseError,
         "true_channels['gyro'] must have shape (2001, 3), got (2000, 3)"),
        (dict(true_channels={"gyro": np.where(np.arange(3 * N).reshape(N, 3) == 16, np.nan, 0.0)}),
         SensorNoiseError, "true_channels['gyro'][5, 1] = nan is not finite"),
        (dict(true_channels={"accelerometer": np.zeros((N, 3))}, groups=["gyro"]), SensorNoiseError,
         "sensor group 'gyro' has no true channels"),
        (dict(specs={}), SensorNoiseError, "sensor group 'accelerometer' has no error model in specs"),
        (dict(specs={**SPECS, "gyro": SPECS["accelerometer"]}), SensorNoiseError,
         "specs['gyro'] must be the SensorNoise of 'gyro'"),
        (dict(specs=SENSORS), TypeError, "pass sensors.noise('standard')"),
        (dict(rng=np.random.RandomState(0)), TypeError, "rng must be a numpy.random.Generator"),
        (dict(rng=0), TypeError, "rng must be a numpy.random.Generator (numpy.random.default_rng(seed)), got int 0"),
        (dict(time=TIME * np.r_[1.0, 1.0, 1.01, np.ones(N - 3)]), SensorNoiseError,
         "time must be a uniform grid: time[2] - time[1] = 0.00102, time[1] - time[0] = 0.001"),
        (dict(time=_grid(N) * 3.0), SensorNoiseError,
         "'accelerometer' sample period 0.01 s is not a whole multiple of the time step 0.003 s"),
        (dict(time=TIME[::-1]), SensorNoiseError, "time must increase"),
        (dict(time=np.r_[TIME[:-1], np.inf]), SensorNoiseError, "time[2000] = inf is not finite"),
    ],
)
def test_bad_input_is_named(change, error, message):
    args = dict(time=TIME, true_channels=TRUTH, specs=SPECS, rng=np.random.default_rng(0))
    args.update(change)
    with pytest.raises(error, match=re.escape(message)):
        measured_samples(**args)


@pytest.mark.parametrize(
    "change, error, message",
    [
        (dict(rack_true=RACK[:-1]), SensorNoiseError, "rack_true must have shape (2001,), got (2000,)"),
        (dict(torque_true=np.r_[TORQUE[:-1], np.nan]), SensorNoiseError, "torque_true[2000] = nan is not finite"),
        (dict(torque_true=np.c_[TORQUE, TORQUE]), SensorNoiseError, "torque_true must have shape (2001,)"),
        (dict(rng=np.random.RandomState(0)), TypeError, "rng must be a numpy.random.Generator"),
        (dict(specs=SPECS), TypeError, "specs must be the SensorData (params.sensors), got dict"),
        (dict(rack_samples=np.full(N, np.nan)), SensorNoiseError, "rack_samples[0] = nan"),
        (dict(rack_samples=np.zeros(5)), SensorNoiseError, "rack_samples must have shape (2001,) or (2001, 1)"),
    ],
)
def test_bad_inputs_are_named(change, error, message):
    args = dict(time=TIME, rack_true=RACK, torque_true=TORQUE, specs=SENSORS, rng=np.random.default_rng(0))
    args.update(change)
    with pytest.raises(error, match=re.escape(message)):
        measured_inputs(**args)
