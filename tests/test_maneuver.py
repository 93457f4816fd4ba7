"""Maneuver inputs: derivatives, no overshoot, validation."""

import numpy as np
import pytest

from vehicle.maneuver import ManeuverError, SmoothProfile, load_maneuver, maneuver_from_dict
from vehicle.parameters import load_parameters


def test_default_maneuver_is_the_papers_length():
    m = load_maneuver()
    assert m.t_end_s == pytest.approx(22.9)
    assert m.rack(0.0) == 0.0 and m.torque(0.0) == 0.0
    m.check_rack_travel(load_parameters().rack.travel_m)


@pytest.mark.parametrize("t", [0.3, 5.0, 9.7, 13.21, 14.456, 16.01, 17.333])
def test_derivative_matches_finite_difference(t):
    m = load_maneuver()
    h = 1e-6
    for profile in (m.rack_m, m.rear_torque_N_m):
        fd = (profile.value(t + h) - profile.value(t - h)) / (2 * h)
        assert profile.derivative(t) == pytest.approx(fd, rel=1e-5, abs=1e-9)


def test_no_overshoot_and_flat_plateaus():
    p = SmoothProfile.from_knots([[0, 0], [1, 10], [3, 10], [4, -5], [5, -5]], "x")
    t = np.linspace(-1, 6, 7001)
    u = p.value(t)
    assert u.max() <= 10.0 + 1e-12 and u.min() >= -5.0 - 1e-12
    plateau = (t > 1.0) & (t < 3.0)
    np.testing.assert_allclose(u[plateau], 10.0)
    assert p.derivative(2.0) == 0.0 and p.derivative(7.0) == 0.0


def test_continuity_at_knots():
    p = SmoothProfile.from_knots([[0, 0], [1, 2], [2, 3], [3, 0]], "x")
    for tk in (1.0, 2.0):
        assert p.value(tk - 1e-9) == pytest.approx(p.value(tk + 1e-9), abs=1e-7)
        assert p.derivative(tk - 1e-9) == pytest.approx(p.derivative(tk + 1e-9), abs=1e-6)


def _base() -> dict:
    return {"name": "x", "t_end_s": 2.0, "rack_m": {"knots": [[0, 0], [1, 0.001]]},
            "rear_torque_N_m": {"knots": [[0, 0], [1, 100]]}}


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda d: d["rack_m"].update(knots=[[0, 0], [1, 0.001], [0.5, 0]]), "'rack_m.knots' times must increase"),
        (lambda d: d["rear_torque_N_m"].update(knots=[[0, 0], [1, float("nan")]]), "non-finite knot"),
        (lambda d: d.update(t_end_s=-1.0), "'t_end_s' must be a positive number"),
        (lambda d: d.pop("rack_m"), "missing key 'rack_m'"),
        (lambda d: d.update(steering={"knots": []}), "unknown key"),
        (lambda d: d["rack_m"].update(knots=[1, 2, 3]), "'rack_m.knots' must be a list of"),
    ],
)
def test_invalid_maneuver_names_the_value(change, message):
    data = _base()
    change(data)
    with pytest.raises(ManeuverError, match=message):
        maneuver_from_dict(data)


def test_rack_beyond_travel_is_rejected():
    data = _base()
    data["rack_m"]["knots"] = [[0, 0], [1, 0.2]]
    with pytest.raises(ManeuverError, match="exceeds the rack travel"):
        maneuver_from_dict(data).check_rack_travel(load_parameters().rack.travel_m)
