"""Maneuver inputs: derivatives, no overshoot, validation."""

import re

import numpy as np
import pytest
from table_edits import renamed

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


def test_derivatives_are_value_rate_and_curvature_from_one_search():
    m = load_maneuver()
    times = np.concatenate([np.linspace(-1.0, m.t_end_s + 1.0, 4001), m.rack_m.times, m.rear_torque_N_m.times])
    for profile in (m.rack_m, m.rear_torque_N_m):
        for t in times:
            t = float(t)
            assert profile.derivatives(t) == (profile.value(t), profile.derivative(t), profile.second_derivative(t))
    # the curvature is the rate's derivative inside a knot interval
    t, h = 14.456, 1e-6
    fd = (m.rack_m.derivative(t + h) - m.rack_m.derivative(t - h)) / (2 * h)
    assert m.rack_m.derivatives(t)[2] == pytest.approx(fd, rel=1e-5)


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
        (lambda d: d["rear_torque_N_m"].update(knots=[[0, 0], [1, float("nan")]]),
         r"'rear_torque_N_m.knots\[1\]\[1\]' must be finite, got nan"),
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


@pytest.mark.parametrize(
    "change, message",
    [
        # numpy would load True as 1 N m and "1" as 1 s
        (lambda d: d["rear_torque_N_m"].update(knots=[[0, 0], [1, True]]),
         "'rear_torque_N_m.knots[1][1]' must be a number, got True"),
        (lambda d: d["rack_m"].update(knots=[[0, 0], ["1", 0.001]]), "'rack_m.knots[1][0]' must be a number, got '1'"),
        (lambda d: d["rack_m"].update(knots=[[0, 0], [1]]),
         "'rack_m.knots' must be a list of [t, value] pairs: 'rack_m.knots[1]' has 1 entry: [1]"),
        (lambda d: d["rack_m"].update(knots=[]), "'rack_m.knots' must be a list of [t, value] pairs, got 0 entries"),
        (lambda d: d.update(t_end_s=True), "'t_end_s' must be a number, got True"),
        (lambda d: d.update(t_end_s="2.0"), "'t_end_s' must be a number, got '2.0'"),
        (lambda d: d.update(course={"start_x_m": True}), "'course.start_x_m' must be a number, got True"),
        (lambda d: d.update(course={"start_x_m": "150"}), "'course.start_x_m' must be a number, got '150'"),
        (lambda d: d.update(course={"start_x_m": float("inf")}), "'course.start_x_m' must be finite, got inf"),
        (lambda d: d.update(name=3), "'name' must be a string, got 3"),
        (lambda d: d.update(rack_m=[[0, 0]]), "'rack_m' must be a table with the key(s) knots, got [[0, 0]]"),
        (lambda d: d["rack_m"].update(knots=[[0, 0], [1, 0.001], [1, 0]]),
         "'rack_m.knots' times must increase strictly: 'rack_m.knots[2]' at t = 1.0 s follows t = 1.0 s"),
    ],
)
def test_every_number_is_an_int_or_a_float(change, message):
    data = _base()
    change(data)
    with pytest.raises(ManeuverError, match=re.escape(message)):
        maneuver_from_dict(data)


@pytest.mark.parametrize(
    "path, new, message",
    [
        # the correct key is then missing: the misspelt one is reported, not the missing one
        ("t_end_s", "t_end", "unknown key 't_end' (did you mean 't_end_s'?)"),
        ("rear_torque_N_m", "rear_torque_Nm", "unknown key 'rear_torque_Nm' (did you mean 'rear_torque_N_m'?)"),
        ("rack_m.knots", "knot", "unknown key 'rack_m.knot' (did you mean 'rack_m.knots'?)"),
        ("course.start_x_m", "start_x", "unknown key 'course.start_x' (did you mean 'course.start_x_m'?)"),
        ("course", "cours", "unknown key 'cours' (did you mean 'course'?)"),
    ],
)
def test_unknown_key_is_named_with_the_closest_known_key(path, new, message):
    data = _base()
    data["course"] = {"start_x_m": 150.0}
    with pytest.raises(ManeuverError, match=re.escape(message)):
        maneuver_from_dict(renamed(data, path, new))


def test_unknown_key_without_a_close_one_lists_the_known_keys():
    data = _base()
    data["steering"] = {"knots": []}
    with pytest.raises(ManeuverError, match=re.escape(
        "unknown key 'steering' (wrong unit suffix or misspelt?); the keys of the file's top level are: "
        "name, t_end_s, rack_m, rear_torque_N_m, course"
    )):
        maneuver_from_dict(data)


def test_course_needs_its_start():
    data = _base()
    data["course"] = {}
    with pytest.raises(ManeuverError, match=re.escape("missing key 'course.start_x_m'")):
        maneuver_from_dict(data)
    data["course"] = {"start_x_m": 150}
    m = maneuver_from_dict(data)
    assert m.course_start_x_m == 150.0 and isinstance(m.course_start_x_m, float)
    assert m.t_end_s == 2.0 and m.name == "x"
