"""A discrete update's sample in one compiled call (observer/filters/sample_update_kernel.py)
against the observer's general compiled path, and the leading-block sensitivities it reads.

What must agree: the estimates, P, the offsets, the innovations, rejections, notes and
counters of the ESC set (IMU and wheel speeds every 10 ms, estimated offsets, noisy samples
with a missing channel and an outlier the gate rejects), with every sample taken by the one
call; and where the kernel hands a sample to the general path, nothing it did may show.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import observer.filters.ekf as ekf
from observer.car.observe import car_measurements, observe_car
from observer.car.simulate import simulate_model
from observer.filters.sample_update_kernel import GENERAL_PATH
from observer.natural.compiled import sensitivity_kernels as sk
from observer.sensors.product_terms import QD, QDD, read_coordinates
from vehicle.maneuver import load_maneuver
from vehicle.parameters import load_parameters

T_END = 0.3
OPTIONS = {"measurement": "discrete", "estimate_bias": ("accelerometer", "gyro")}


@pytest.fixture(scope="module")
def esc_data():
    """The model's run and noisy ESC samples, with a missing gyro channel at 0.1 s and a
    yaw-rate outlier far beyond the gate at 0.2 s."""
    params = load_parameters(variant="model")
    truth = simulate_model(load_parameters(), load_maneuver(), 1e-3, t_end=T_END)
    meas = car_measurements(params, truth, ("accelerometer", "gyro", "wheel_speed"), np.random.default_rng(7))
    gyro = meas.values["gyro"].copy()
    rows = np.flatnonzero(meas.sampled["gyro"])
    gyro[rows[np.searchsorted(truth.time[rows], 0.1)], 0] = np.nan
    gyro[rows[np.searchsorted(truth.time[rows], 0.2)], 2] += 1.0      # rad/s
    return params, truth, dataclasses.replace(meas, values={**meas.values, "gyro": gyro})


def _run(esc_data, monkeypatch, mode: str):
    """The ESC observer with every sample in one call (``"one call"``), on the general path
    (``"general"``), or in one call whose result is then thrown away (``"discarded"``)."""
    params, truth, meas = esc_data
    calls = {"taken": 0}
    original = ekf.EKFObserver._one_call_sample
    kernel = ekf.sample_update

    def counted(self, t, step, p_minus, sample):
        done = original(self, t, step, p_minus, sample)
        calls["taken"] += done is not None and t > 0.0      # not the warm-up at t0 (every channel missing)
        return done

    with monkeypatch.context() as m:
        m.setattr(ekf.EKFObserver, "_one_call_sample", counted)
        if mode == "general":
            m.setattr(ekf.EKFObserver, "_sample_form", lambda self, present: None)
        if mode == "discarded":
            m.setattr(ekf, "sample_update", lambda *args: (GENERAL_PATH, *kernel(*args)[1:]))
        run = observe_car(params, load_maneuver(), truth, "esc", meas, std_every=10, **OPTIONS)
    return run, calls["taken"]


def _assert_same(a, b, tol: float):
    """The same counters; z, w and the standard deviations within ``tol`` of the largest entry."""
    assert a.counters == b.counters
    assert np.max(np.abs(a.z - b.z)) <= tol * max(1.0, np.max(np.abs(b.z)))
    assert np.max(np.abs(a.w - b.w)) <= tol * max(1.0, np.max(np.abs(b.w)))
    assert np.max(np.abs(a.state_std - b.state_std)) <= tol * np.max(np.abs(b.state_std))


def test_the_one_call_sample_update_equals_the_general_path(esc_data, monkeypatch):
    (fast, taken), (general, general_taken) = (_run(esc_data, monkeypatch, "one call"),
                                               _run(esc_data, monkeypatch, "general"))
    sampled = esc_data[2].sampled
    samples = int(np.sum(np.any([sampled[g][1:] for g in ("accelerometer", "gyro", "wheel_speed")], axis=0)))
    assert taken == samples and general_taken == 0       # every sample in one call; none in the other
    assert fast.counters["rejected_channels"] >= 1       # the outlier was gated out
    # C by its sparse chain rule instead of dense products: rounding (1e-16 at the first
    # sample), which the start transient's large gains carry up to about 2e-10 by 0.05 s
    _assert_same(fast, general, 1e-8)


def test_the_first_one_call_sample_update_equals_the_general_path(esc_data):
    """One sampled update from the same state (the first sample, at 10 ms): the estimate,
    P, the offsets and the innovation to rounding."""
    params, truth, meas = esc_data
    samples = meas.samples(("accelerometer", "gyro", "wheel_speed"))
    (_, fast), (_, general) = ekf_observer(params, truth, meas), ekf_observer(params, truth, meas)
    general._sample_form = lambda present: None     # the general path for this observer's samples
    for k in range(1, len(truth.time)):
        y = samples(k)
        a, b = fast.update(float(truth.time[k]), y), general.update(float(truth.time[k]), y)
        if y:
            break
    assert not a.predict_only and a.innovation.accepted.all()
    for x, ref in ((a.z, b.z), (a.w, b.w), (a.p, b.p), (a.parameters, b.parameters),
                   (a.innovation.value, b.innovation.value), (a.innovation.covariance, b.innovation.covariance)):
        assert np.max(np.abs(x - ref)) <= 1e-13 * max(1.0, np.max(np.abs(ref)))
    assert a.innovation.nis == pytest.approx(b.innovation.nis, rel=1e-12)
    assert fast.kinematics.counters == general.kinematics.counters


def test_a_sample_handed_to_the_general_path_leaves_no_trace(esc_data, monkeypatch):
    """The kernel ran (and solved the corrected state's kinematics) but its status sent the
    sample to the general path: the kinematics' counters and last factorization, the offsets
    and the estimates are those of the general path alone."""
    (discarded, taken), (general, _) = (_run(esc_data, monkeypatch, "discarded"),
                                        _run(esc_data, monkeypatch, "general"))
    assert taken == 0
    _assert_same(discarded, general, 0.0)


def test_one_call_updates_report_missing_and_gated_channels(esc_data, monkeypatch):
    params, truth, meas = esc_data
    _, obs = ekf_observer(params, truth, meas)
    rows = np.flatnonzero(meas.sampled["gyro"])
    k_missing = rows[np.searchsorted(truth.time[rows], 0.1)]
    k_outlier = rows[np.searchsorted(truth.time[rows], 0.2)]
    samples = meas.samples(("accelerometer", "gyro", "wheel_speed"))
    estimates = {}
    for k in range(1, len(truth.time)):
        estimates[k] = obs.update(float(truth.time[k]), samples(k), None)
        obs.run_deferred()
    names = estimates[k_missing].innovation.names
    gyro = [i for i, n in enumerate(names) if n.startswith("gyro")]
    for k in (k_missing, k_outlier):      # the missing: the gyro channel, and wheel speeds near standstill
        y = np.concatenate(list(samples(k).values()))
        missing = [(int(i), "non-finite value") for i in np.flatnonzero(~np.isfinite(y))]
        assert [(r.channel, r.reason) for r in estimates[k].rejected if r.reason == "non-finite value"] == missing
    assert (gyro[0], "non-finite value") in [(r.channel, r.reason) for r in estimates[k_missing].rejected]
    gated = [r for r in estimates[k_outlier].rejected if r.reason != "non-finite value"]
    assert [r.channel for r in gated] == [gyro[2]] and gated[0].reason.startswith("gate")
    assert not estimates[k_outlier].predict_only


def ekf_observer(params, truth, meas):
    from observer.car.simulate import car_observer
    return car_observer(params, load_maneuver(), truth.dt, sensors=("accelerometer", "gyro", "wheel_speed"),
                        **OPTIONS)


def test_leading_sensitivities_are_the_whole_ones_on_their_rows():
    """V, W_z, W_w on the leading blocks that hold the coordinates the ESC sensors read in
    qd and qdd: equal to the last bit to the whole ones there, zero elsewhere, and the same
    chain-rule products."""
    from observer.car.simulate import car_observer

    _, obs = car_observer(load_parameters(variant="model"), load_maneuver(), 1e-3,
                          sensors=("accelerometer", "gyro", "wheel_speed"), **OPTIONS)
    k, rng = obs.kinematics, np.random.default_rng(3)
    q0 = obs.state.q
    state = k.kinematics(q0, q0[k.iz] + 0.01 * rng.standard_normal(k.n_independent),
                         rng.standard_normal(k.n_independent), 0.0)
    table = obs._products_of(dict.fromkeys(obs.sensors))
    read = read_coordinates(table, (QD, QDD))
    blocks, rows = k.leading_blocks(read)
    assert 0 < blocks < k.arrays.block_offsets.size - 1     # the car's ESC sensors need only the first blocks
    f, zdd = state.factor, rng.standard_normal(k.n_independent)
    qdd = state.r @ zdd + state.c
    v = sk.velocity_sensitivity(k.compiled, state.q, state.qd, state.r, f.lu, f.piv, f.lower)
    w_z, w_w = sk.acceleration_sensitivities(k.compiled, state.q, state.qd, qdd, state.r, v, f.lu, f.piv, f.lower)
    v_lead = sk.leading_velocity_sensitivity(k.compiled, state.q, state.qd, state.r, f.lu, f.piv, f.lower,
                                             blocks, rows)
    w_z_lead, w_w_lead = sk.leading_acceleration_sensitivities(k.compiled, state.q, state.qd, qdd, state.r, v_lead,
                                                               f.lu, f.piv, f.lower, blocks, rows)
    a = k.arrays
    lead = a.id[a.col_order[:a.block_offsets[blocks]]]
    rest = np.setdiff1d(np.arange(a.n), lead)
    assert set(read) & set(a.id) <= set(lead)
    for whole, part in ((v, v_lead), (w_z, w_z_lead), (w_w, w_w_lead)):
        np.testing.assert_array_equal(part[lead], whole[lead])
        assert not np.any(part[rest])
    _, partials = ekf.evaluate_products(*table[:7], table.channels, state.q, state.qd, qdd)
    np.testing.assert_array_equal(partials[1] @ v_lead, partials[1] @ v)
    np.testing.assert_array_equal(partials[2] @ w_z_lead, partials[2] @ w_z)
