"""The one-call update of coordinate sensors (observer/filters/coordinate_update_kernel.py)
against the observer's general compiled path: the same estimates, covariance, innovations,
rejections, notes and counters, also with missing channels, an outlier the gate rejects and
a sample it rejects whole (which the one-call update hands to the general path)."""

import numpy as np
import pytest

import observer.filters.ekf as ekf
from observer.car.simulate import car_observer, simulate_model
from vehicle.maneuver import load_maneuver
from vehicle.parameters import load_parameters

STEPS = 120


@pytest.fixture(scope="module")
def samples():
    """The model's channels with a missing channel at step 30, an outlier at 60 and a
    sample far off in every channel at 90."""
    truth = simulate_model(load_parameters(), load_maneuver(), 1e-3, t_end=STEPS * 1e-3)
    y = truth.channels[1:STEPS + 1].copy()
    y[30, 3] = np.nan
    y[60, 5] += 0.5          # rad or m: far beyond the gate
    y[90] += 1.0
    return truth.time[1:STEPS + 1], y


def _run(samples, one_call: bool):
    _, obs = car_observer(load_parameters(variant="model"), load_maneuver(), 1e-3)
    assert obs._coordinates is not None      # the paper's sensors read coordinates
    if not one_call:
        obs._coordinates = None              # every update on the general path
    calls = {"one call": 0}
    original = ekf.EKFObserver._coordinate_update

    def counted(self, t, sample):
        estimate = original(self, t, sample)
        calls["one call"] += estimate is not None
        return estimate

    ekf.EKFObserver._coordinate_update = counted
    try:
        estimates = [obs.update(float(t), y) for t, y in zip(*samples)]
    finally:
        ekf.EKFObserver._coordinate_update = original
    return obs, estimates, calls["one call"]


def test_the_one_call_update_equals_the_general_path(samples):
    (fast, fast_est, n_fast), (general, general_est, n_general) = _run(samples, True), _run(samples, False)
    assert n_general == 0 and n_fast == STEPS - 1        # all but the sample rejected whole
    assert fast.counters == general.counters
    assert fast.kinematics.counters == general.kinematics.counters
    for a, b in zip(fast_est, general_est):
        assert np.max(np.abs(a.z - b.z)) <= 1e-12 * max(1.0, np.max(np.abs(b.z)))
        assert np.max(np.abs(a.w - b.w)) <= 1e-10 * max(1.0, np.max(np.abs(b.w)))
        assert np.max(np.abs(a.p - b.p)) <= 1e-12 * np.max(np.abs(b.p))
        assert a.rejected == b.rejected and a.notes == b.notes and a.predict_only == b.predict_only
        assert a.newton_iterations == b.newton_iterations and a.correction_scale == b.correction_scale
        np.testing.assert_array_equal(a.innovation.channels, b.innovation.channels)
        np.testing.assert_array_equal(a.innovation.accepted, b.innovation.accepted)
        np.testing.assert_allclose(a.innovation.value, b.innovation.value, rtol=1e-9, atol=1e-15)
        assert a.innovation.nis == pytest.approx(b.innovation.nis, rel=1e-8)


def test_missing_outlying_and_rejected_samples_are_reported(samples):
    _, estimates, _ = _run(samples, True)
    names = estimates[0].innovation.names
    assert [r.name for r in estimates[30].rejected] == [names[3]]
    assert estimates[30].rejected[0].reason == "non-finite value"
    assert [r.name for r in estimates[60].rejected] == [names[5]]
    assert estimates[60].rejected[0].reason.startswith("gate")
    assert estimates[90].predict_only and len(estimates[90].rejected) == 14
    assert "every channel rejected: predict-only step" in estimates[90].notes


def test_the_one_call_model_step_of_discrete_updates_equals_the_general_path(monkeypatch):
    """The ESC set (discrete updates of IMU and wheel speeds every few steps, estimated
    offsets): the model's step and P- in one call (model_step_update) against the general
    compiled path, over 0.2 s with the start transient."""
    from observer.car.observe import car_measurements, observe_car

    params = load_parameters(variant="model")
    truth = simulate_model(load_parameters(), load_maneuver(), 1e-3, t_end=0.2)
    meas = car_measurements(params, truth, ("accelerometer", "gyro", "wheel_speed"), None, noise=False)

    def run():
        return observe_car(params, load_maneuver(), truth, "esc", meas, measurement="discrete",
                           estimate_bias=("accelerometer", "gyro"))

    fast = run()
    monkeypatch.setattr(ekf.EKFObserver, "_one_call_update", False)
    general = run()
    assert fast.counters == general.counters
    # P- by the kernel's products instead of numpy's: rounding, which the updates' gains carry
    # into z (measured 3e-12 m)
    assert np.max(np.abs(fast.z - general.z)) <= 1e-10 * max(1.0, np.max(np.abs(general.z)))
    assert np.max(np.abs(fast.w - general.w)) <= 1e-8 * max(1.0, np.max(np.abs(general.w)))
    assert np.max(np.abs(fast.state_std - general.state_std)) <= 1e-10 * np.max(np.abs(general.state_std))
