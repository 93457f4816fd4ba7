"""The EKF's refresh of A spread over updates: which columns each part takes, that the
car's observer assembles A from the columns at each part's own state, and that each part is
left for after its update's estimate without changing any estimate."""

import numpy as np
import pytest

from observer.car.simulate import car_observer
from observer.filters.refresh_in_parts import RefreshInParts
from vehicle.maneuver import load_maneuver
from vehicle.parameters import load_parameters


@pytest.mark.parametrize("n, parts", [(14, 1), (14, 2), (14, 8), (14, 14), (3, 8), (1, 3)])
def test_parts_cover_every_column_once_and_the_last_part_assembles(n, parts):
    work = RefreshInParts(n, parts)
    seen = []
    for i in range(parts):
        assert work.last == (i == parts - 1)
        j0, j1 = work.columns
        seen.extend(range(j0, j1))
        work.store(np.full((n, j1 - j0), float(i)), np.full((n, j1 - j0), -float(i)))
    assert seen == list(range(n))
    if parts > 1:      # the last part computes no columns: it assembles A and its P flow
        assert work.dz[:, -1][0] < parts - 1
    assert np.all(work.dz == -work.dw)


def test_parts_must_be_at_least_one():
    with pytest.raises(ValueError, match="parts = 0"):
        RefreshInParts(14, 0)


def test_refresh_spread_is_checked_against_refresh_every():
    params = load_parameters(variant="model")
    with pytest.raises(ValueError, match="refresh_spread = 30"):
        car_observer(params, load_maneuver(), 1e-3, refresh_every=20, refresh_spread=30)


@pytest.mark.parametrize("measurement, every, spread", [("continuous", 60, 15), ("discrete", 20, 4)])
def test_default_refresh_interval_and_spread_follow_the_measurement(measurement, every, spread):
    params = load_parameters(variant="model")
    _, obs = car_observer(params, load_maneuver(), 1e-3, measurement=measurement)
    assert (obs.refresh_every, obs.refresh_spread) == (every, spread)
    _, obs = car_observer(params, load_maneuver(), 1e-3, measurement=measurement, refresh_every=10)
    assert (obs.refresh_every, obs.refresh_spread) == (10, min(spread, 10))
    with pytest.raises(ValueError, match="refresh_every = 0"):
        car_observer(params, load_maneuver(), 1e-3, measurement=measurement, refresh_every=0)


@pytest.fixture(scope="module")
def car_run():
    """The car's observer over its first 47 steps with the refresh of step 20 spread over 8 updates,
    and the columns each of those updates should have computed, evaluated at its own state."""
    params = load_parameters(variant="model")
    maneuver = load_maneuver()
    _, obs = car_observer(params, maneuver, 1e-3, refresh_every=20, refresh_spread=8)
    y0 = obs.state.q[obs.kinematics.iz][:obs.layout.n_z]   # the paper's sensors read z: hold the start
    plan = RefreshInParts(obs.layout.n_z, 8)
    expected_dz, expected_dw = np.empty((14, 14)), np.empty((14, 14))
    blocks_before, mbar, evaluations, single = None, None, {}, {}
    for k in range(1, 48):
        obs.update(k * 1e-3, y0)
        obs.run_deferred()           # the update's refresh part, after its estimate (the online loop)
        evaluations[k] = obs.counters["tangent_evaluations"]
        if k == 19:
            blocks_before = obs._blocks
        if 20 <= k <= 27:
            assert (obs._blocks is blocks_before) == (k < 27)
            mbar, dz, dw = obs._jacobian_of_f(obs.state, plan.columns)
            plan.store(dz, dw)
        if k == 27:
            spread = obs._blocks
        if k in (27, 47):      # A at one state: the last part's, and a refresh interval later
            single[k] = obs._linearization(obs.state)
    return obs, spread, plan, mbar, evaluations, single


def test_a_spread_refresh_takes_each_column_at_its_own_update(car_run):
    obs, spread, plan, mbar, evaluations, _ = car_run
    lay = obs.layout
    a = spread.a
    np.testing.assert_array_equal(a[lay.w, lay.z], plan.dz)
    np.testing.assert_array_equal(a[lay.w, lay.w], plan.dw)
    np.testing.assert_array_equal(a[lay.z, lay.w], np.eye(lay.n_z))
    np.testing.assert_array_equal(spread.mbar, mbar)
    np.testing.assert_allclose(spread.rkr, -mbar @ plan.dz, rtol=1e-14, atol=0.0)
    # one linearization made, at the last part (step 27), none while the parts were under way
    assert evaluations[27] == evaluations[19] + 1 == evaluations[26] + 1


def test_a_spread_refresh_is_close_to_one_at_a_single_state(car_run):
    """The columns come from states at most 7 ms apart: A differs from A at the last part's
    state by less than A itself changes over one refresh interval (measured: 1.1 % and 6.4 %
    in norm on the car's start)."""
    obs, spread, _, _, _, single = car_run
    w = obs.layout.w
    change_over_interval = np.linalg.norm(single[47].a[w] - single[27].a[w])
    assert np.linalg.norm(spread.a[w] - single[27].a[w]) < 0.5 * change_over_interval


def test_each_refresh_part_is_left_for_after_the_estimate_and_changes_no_estimate():
    """A refresh every 10 steps in 4 parts: the update at which a part falls leaves it to
    ``run_deferred`` (so that the update's latency leaves it out), which makes it once; an
    observer whose loop never calls ``run_deferred`` makes each part at its next update
    instead. The estimates, P and the work counted are the same to the last bit."""
    params, maneuver = load_parameters(variant="model"), load_maneuver()
    _, online = car_observer(params, maneuver, 1e-3, refresh_every=10, refresh_spread=4)
    _, plain = car_observer(params, maneuver, 1e-3, refresh_every=10, refresh_spread=4)
    rng = np.random.default_rng(3)
    y0 = online.state.q[online.kinematics.iz]
    left = []
    for k in range(1, 34):      # the last update leaves the last part of the third refresh
        y = y0 + 1e-4 * rng.normal(size=y0.size)       # samples that move the estimate
        a, b = online.update(k * 1e-3, y), plain.update(k * 1e-3, y)
        left.append(online.run_deferred())
        assert online.run_deferred() is False          # made once
        for x, x_plain in ((a.z, b.z), (a.w, b.w), (a.p, b.p), (online.dw, plain.dw)):
            np.testing.assert_array_equal(x, x_plain)
    assert [k for k, made in enumerate(left, 1) if made] == [k + d for k in (10, 20, 30) for d in range(4)]
    assert plain.run_deferred()                        # the last part is still due where nobody asked
    assert online.counters == plain.counters
    assert online.counters["tangent_evaluations"] == plain.counters["tangent_evaluations"] == 1 + 3
