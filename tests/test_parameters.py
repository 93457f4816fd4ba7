"""Parameter file: loading, the model variant, and every validation error."""

import copy
import re
import tomllib

import numpy as np
import pytest
from table_edits import renamed

from vehicle.corner_kinematics import solve_corner
from vehicle.parameters import (
    DEFAULT_PARAMETER_FILE,
    MODEL_EXTRA_MASS_KG,
    ParameterError,
    load_parameters,
    parameters_from_dict,
)


@pytest.fixture(scope="module")
def raw() -> dict:
    return tomllib.loads(DEFAULT_PARAMETER_FILE.read_text())


def test_default_file_loads_with_published_figures():
    p = load_parameters()
    assert p.wheelbase_m == pytest.approx(2.709)
    assert p.overall_width_m == pytest.approx(1.82)
    assert 1450.0 < p.total_mass_kg < 1560.0


def test_model_variant_adds_100_kg_to_the_chassis():
    proto = load_parameters()
    model = load_parameters(variant="model")
    assert model.chassis.mass_kg - proto.chassis.mass_kg == pytest.approx(MODEL_EXTRA_MASS_KG)
    assert model.total_mass_kg - proto.total_mass_kg == pytest.approx(100.0)
    # same radii of gyration
    ratio = np.asarray(model.chassis.inertia_kg_m2) / np.asarray(proto.chassis.inertia_kg_m2)[0, 0]
    assert ratio[0, 0] == pytest.approx(model.chassis.mass_kg / proto.chassis.mass_kg)
    assert model.front == proto.front


def test_unknown_variant():
    with pytest.raises(ParameterError, match="variant 'heavy'"):
        load_parameters(variant="heavy")


def _with(raw: dict, path: str, value=None, delete: bool = False) -> dict:
    data = copy.deepcopy(raw)
    *parents, leaf = path.split(".")
    node = data
    for key in parents:
        node = node[key]
    if delete:
        del node[leaf]
    else:
        node[leaf] = value
    return data


@pytest.mark.parametrize(
    "path, value, delete, message",
    [
        ("chassis.mass_kg", None, True, "missing key 'chassis.mass_kg'"),
        ("front.spring.stiffness_N_per_m", None, True, "missing key 'front.spring.stiffness_N_per_m'"),
        ("chassis.mass_g", 1340000.0, False, "unknown key.*'chassis.mass_g'"),
        ("tire.vertical_stiffness_kN_per_m", 230.0, False, "unknown key.*'tire.vertical_stiffness_kN_per_m'"),
        ("chassis.mass_kg", -5.0, False, "'chassis.mass_kg' must be > 0"),
        ("front.knuckle.mass_kg", 0.0, False, "'front.knuckle.mass_kg' must be > 0"),
        ("front.spring.damping_N_s_per_m", -1.0, False, "'front.spring.damping_N_s_per_m' must be >= 0"),
        ("tire.unloaded_radius_m", "0.32 m", False, "'tire.unloaded_radius_m' must be a number"),
        ("chassis.inertia_kg_m2", [[500.0, 0, 0], [0, -1.0, 0], [0, 0, 2500.0]], False,
         "'chassis.inertia_kg_m2' must be positive definite"),
        ("chassis.inertia_kg_m2", [[500.0, 10.0, 0], [0, 2300.0, 0], [0, 0, 2500.0]], False,
         "'chassis.inertia_kg_m2' must be symmetric"),
        ("rear.knuckle.inertia_kg_m2", [[0.1, 0, 0], [0, 0.1, 0], [0, 0, 5.0]], False,
         "'rear.knuckle.inertia_kg_m2' violates the triangle inequality"),
        ("chassis.com_m", [1.0, 2.0], False, r"'chassis.com_m' must be an array of shape \(3,\), got 2 entries"),
        ("front.spin_axis", [0.0, 2.0, 0.0], False, "'front.spin_axis' must be a unit vector"),
        ("front.ball_joint_m", [0.03, -0.69, -0.10], False, "'front.ball_joint_m' must be a left-side point"),
        ("rear.wheel.spin_inertia_kg_m2", 5.0, False, "'rear.wheel.spin_inertia_kg_m2' = 5.0 exceeds twice"),
        ("vehicle.wheelbase_m", 2.5, False, "'rear.wheel_centre_m' = 2.7090 m disagrees"),
        ("tire.friction_lateral", float("nan"), False, "'tire.friction_lateral' must be finite"),
    ],
)
def test_validation_names_the_bad_key(raw, path, value, delete, message):
    with pytest.raises(ParameterError, match=message):
        parameters_from_dict(_with(raw, path, value, delete))


def test_missing_file(tmp_path):
    with pytest.raises(ParameterError, match="not found"):
        load_parameters(tmp_path / "nope.toml")


def test_invalid_toml(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[chassis\nmass_kg = 1")
    with pytest.raises(ParameterError, match="not valid TOML"):
        load_parameters(bad)


def test_extra_mass_must_keep_mass_positive():
    with pytest.raises(ParameterError, match="chassis.mass_kg would become"):
        load_parameters().with_extra_chassis_mass(-2000.0)


# --------------------------------------------------------------------------------------
# Numbers: a bool or a string is no number, also inside an array
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "path, value, message",
    [
        # numpy would load these as 1.0 and 0.0
        ("chassis.com_m", [True, 0.0, 0.2775], "'chassis.com_m[0]' must be a number, got True"),
        ("front.spin_axis", [0.0, True, 0.0], "'front.spin_axis[1]' must be a number, got True"),
        ("chassis.inertia_kg_m2", [[532.0, 0.0, 0.0], [0.0, 2311.0, False], [0.0, 0.0, 2572.0]],
         "'chassis.inertia_kg_m2[1][2]' must be a number, got False"),
        ("chassis.mass_kg", True, "'chassis.mass_kg' must be a number, got True"),
        # numpy would convert these strings
        ("chassis.com_m", [-1.08, "0.0", 0.2775], "'chassis.com_m[1]' must be a number, got '0.0'"),
        ("rear.lower_link_m", [[-2.759, 0.3, -0.12], ["-2.729", 0.7, -0.12]],
         "'rear.lower_link_m[1][0]' must be a number, got '-2.729'"),
        ("rack.centre_m", [-0.2, 0.0, float("nan")], "'rack.centre_m[2]' must be finite, got nan"),
        ("rear.lower_link_m", [[-2.759, 0.3, -0.12], [-2.729, 0.7]],
         "'rear.lower_link_m' must be an array of shape (2, 3): 'rear.lower_link_m[1]' has 2 entries"),
        ("rear.lower_link_m", [[-2.759, 0.3, -0.12], 0.7],
         "'rear.lower_link_m' must be an array of shape (2, 3): 'rear.lower_link_m[1]' is 0.7"),
        ("chassis.p1_m", 0.4686, "'chassis.p1_m' must be an array of shape (3,), got 0.4686"),
        ("vehicle.name", 3, "'vehicle.name' must be a string, got 3"),
        ("front", 1.0, "'front' must be a table, got 1.0"),
    ],
)
def test_every_number_is_an_int_or_a_float(raw, path, value, message):
    with pytest.raises(ParameterError, match=re.escape(message)):
        parameters_from_dict(_with(raw, path, value))


def test_numbers_may_be_toml_integers(raw):
    data = _with(raw, "chassis.com_m", [-1, 0, 0.2775])
    assert load_parameters().chassis.com_m[1] == parameters_from_dict(data).chassis.com_m[1] == 0.0
    assert parameters_from_dict(data).chassis.com_m[0] == -1.0


# --------------------------------------------------------------------------------------
# Unknown keys: named, with the closest known key
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "path, new, message",
    [
        # the correct key is then missing: the misspelt one is reported, not the missing one
        ("chassis.mass_kg", "mas_kg", "unknown key 'chassis.mas_kg' (did you mean 'chassis.mass_kg'?)"),
        ("front.strut_top_m", "strut_top_mm", "unknown key 'front.strut_top_mm' (did you mean 'front.strut_top_m'?)"),
        ("front.spring.stiffness_N_per_m", "stiffnes_N_per_m",
         "unknown key 'front.spring.stiffnes_N_per_m' (did you mean 'front.spring.stiffness_N_per_m'?)"),
        ("rear.toe_link_m", "toe_links_m", "unknown key 'rear.toe_links_m' (did you mean 'rear.toe_link_m'?)"),
        ("tire", "tyre", "unknown key 'tyre' (did you mean 'tire'?)"),
        ("tire.vertical_stiffness_N_per_m", "vertical_stiffness_kN_per_m",
         "unknown key 'tire.vertical_stiffness_kN_per_m' (did you mean 'tire.vertical_stiffness_N_per_m'?)"),
    ],
)
def test_unknown_key_is_named_with_the_closest_known_key(raw, path, new, message):
    with pytest.raises(ParameterError, match=re.escape(message)):
        parameters_from_dict(renamed(raw, path, new))


def test_unknown_key_beside_the_right_one_is_named_with_it(raw):
    with pytest.raises(ParameterError, match=re.escape(
        "unknown key 'chassis.mass_g' (did you mean 'chassis.mass_kg'?)"
    )):
        parameters_from_dict(_with(raw, "chassis.mass_g", 1340000.0))


def test_unknown_key_without_a_close_one_lists_the_known_keys(raw):
    with pytest.raises(ParameterError, match=re.escape(
        "unknown key 'chassis.colour' (wrong unit suffix or misspelt?); the keys of 'chassis' "
        "are: mass_kg, com_m, inertia_kg_m2, p1_m"
    )):
        parameters_from_dict(_with(raw, "chassis.colour", "red"))


def test_several_unknown_keys_are_named_together(raw):
    data = renamed(renamed(raw, "rack.mass_kg", "mass_g"), "rack.travel_m", "travel_mm")
    with pytest.raises(ParameterError, match=re.escape(
        "unknown keys 'rack.mass_g' (did you mean 'rack.mass_kg'?), "
        "'rack.travel_mm' (did you mean 'rack.travel_m'?)"
    )):
        parameters_from_dict(data)


# --------------------------------------------------------------------------------------
# Degenerate geometry: caught at load time, naming the hard points
# --------------------------------------------------------------------------------------
def _copy_point(table: str, key: str, source: str):
    return lambda d: d[table].__setitem__(key, list(d[table][source]))


def _rear_link(key: str, link):
    return lambda d: d["rear"].__setitem__(key, [list(map(float, p)) for p in link])


def _along(raw: dict, table: str, start: str, end: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a, b = np.asarray(raw[table][start], float), np.asarray(raw[table][end], float)
    return a, b, (b - a) / np.linalg.norm(b - a)


def _collinear_rear_links(d):
    # the upper rear link on the line of the upper front link, beyond its ends: same constraint
    a, b = (np.asarray(p, float) for p in d["rear"]["upper_front_link_m"])
    u = (b - a) / np.linalg.norm(b - a)
    d["rear"]["upper_rear_link_m"] = [list(a - 0.05 * u), list(b + 0.05 * u)]


def _tie_rod_on_the_lower_arm_line(d):
    pivot, ball = (np.asarray(d["front"][k], float) for k in ("lower_arm_front_pivot_m", "ball_joint_m"))
    u = (ball - pivot) / np.linalg.norm(ball - pivot)
    d["front"]["tie_rod_inner_m"] = list(pivot + 0.1 * u)
    d["front"]["tie_rod_outer_m"] = list(ball + 0.03 * u)


def _rear_links_normal_to_x(d):
    # every link in a plane x = const: the knuckle can slide along x, not rise
    for key in ("upper_front_link_m", "upper_rear_link_m", "lower_link_m", "trailing_link_m", "toe_link_m"):
        chassis_end, knuckle_end = d["rear"][key]
        d["rear"][key] = [chassis_end, [chassis_end[0], *knuckle_end[1:]]]


def _rear_spring_normal_to_travel(tilt: float):
    """The spring's chassis end moved so that the spring line is normal to the knuckle
    end's velocity in wheel travel (``tilt = 0``: its length does not change), or tilted by
    ``tilt`` against that velocity (it lengthens as the wheel rises)."""
    def change(d):
        lower = np.asarray(d["rear"]["spring_lower_m"], float)
        params = load_parameters()
        h = 1e-6
        v = (solve_corner(params.rear, h).point(lower) - solve_corner(params.rear, -h).point(lower)) / (2 * h)
        v /= np.linalg.norm(v)
        up = np.array([0.0, 0.0, 1.0])
        normal = up - (up @ v) * v
        direction = normal / np.linalg.norm(normal) - tilt * v
        d["rear"]["spring_top_m"] = list(lower + 0.4 * direction / np.linalg.norm(direction))
    return change


@pytest.mark.parametrize(
    "change, message",
    [
        # coincident hard points of one corner (within 1 mm)
        (_copy_point("front", "strut_top_m", "strut_lower_m"),
         "'front.strut_top_m' and 'front.strut_lower_m' coincide (0.000 mm apart, at (-0.0051, 0.6415, "
         "-0.0013)): the strut would have no axis and its spring no length"),
        (_copy_point("front", "tie_rod_inner_m", "tie_rod_outer_m"),
         "'front.tie_rod_inner_m' and 'front.tie_rod_outer_m' coincide (0.000 mm apart, at (-0.2, 0.5949, "
         "-0.0013)): the tie rod would have zero length"),
        (_copy_point("front", "ball_joint_m", "lower_arm_front_pivot_m"),
         "'front.lower_arm_front_pivot_m' and 'front.ball_joint_m' coincide"),
        (_copy_point("front", "ball_joint_m", "lower_arm_rear_pivot_m"),
         "'front.lower_arm_rear_pivot_m' and 'front.ball_joint_m' coincide (0.000 mm apart, at (-0.0432, "
         "0.3865, -0.1257)): the lower arm's rear link would have zero length"),
        (_copy_point("front", "lower_arm_rear_pivot_m", "lower_arm_front_pivot_m"),
         "'front.lower_arm_front_pivot_m' and 'front.lower_arm_rear_pivot_m' coincide (0.000 mm apart, at "
         "(0.2705, 0.3575, -0.0597)): the lower arm would have no pivot axis"),
        (lambda d: d["front"].__setitem__("ball_joint_m", [-0.0051, 0.6415, -0.0008]),
         "'front.ball_joint_m' and 'front.strut_lower_m' coincide (0.500 mm apart"),
        (_copy_point("rear", "spring_top_m", "spring_lower_m"),
         "'rear.spring_top_m' and 'rear.spring_lower_m' coincide (0.000 mm apart, at (-2.729, 0.66, -0.05)): "
         "the spring would have no length"),
        (_rear_link("lower_link_m", [[-2.759, 0.3, -0.12], [-2.759, 0.3, -0.12]]),
         "'rear.lower_link_m[0]' and 'rear.lower_link_m[1]' coincide (0.000 mm apart, at (-2.759, 0.3, -0.12)): "
         "the link would have zero length"),
        (_rear_link("upper_rear_link_m", [[-2.609, 0.42, 0.2], [-2.639, 0.68, 0.17]]),
         "'rear.upper_front_link_m[0]' and 'rear.upper_rear_link_m[0]' coincide"),
        # the spring's chassis end above its knuckle end
        (lambda d: d["front"].update(strut_top_m=d["front"]["strut_lower_m"], strut_lower_m=d["front"]["strut_top_m"]),
         "'front.strut_top_m' (z = -0.0013 m) must lie above 'front.strut_lower_m' (z = 0.4686 m)"),
        (lambda d: d["rear"].__setitem__("spring_top_m", [-2.729, 0.60, -0.06]),
         "'rear.spring_top_m' (z = -0.06 m) must lie above 'rear.spring_lower_m' (z = -0.05 m)"),
        # the left wheel's spin axis points to the left
        (lambda d: d["front"].__setitem__("spin_axis", [0.0, -1.0, 0.0]),
         "'front.spin_axis' must point to the left (y > 0)"),
        (lambda d: d["rear"].__setitem__("spin_axis", [1.0, 0.0, 0.0]),
         "'rear.spin_axis' must point to the left (y > 0)"),
        (_rear_link("lower_link_m", [[-2.759, 0.3, -0.12], [-2.729, -0.7, -0.12]]),
         "'rear.lower_link_m[1]' must be a left-side point (y > 0)"),
        # dependent constraints, no vertical travel, a spring that does not compress
        (_collinear_rear_links,
         "'rear': the constraints of 'rear.upper_front_link_m', 'rear.upper_rear_link_m' are linearly "
         "dependent at design"),
        (_tie_rod_on_the_lower_arm_line,
         "'front': the constraints of 'front.lower_arm_front_pivot_m', 'front.ball_joint_m', "
         "'front.tie_rod_inner_m', 'front.tie_rod_outer_m' are linearly dependent at design"),
        (_rear_links_normal_to_x,
         "'rear': the knuckle's one motion does not move the wheel centre 'rear.wheel_centre_m' up or down"),
        (_rear_spring_normal_to_travel(0.0),
         "'rear': the spring between 'rear.spring_top_m' and 'rear.spring_lower_m' must be compressed as "
         "the wheel rises; its motion ratio -dL/dz is "),
        (_rear_spring_normal_to_travel(0.05), "its motion ratio -dL/dz is -0.0"),
        # wheel centres
        (lambda d: d["rear"].__setitem__("wheel_centre_m", [-2.709, 0.7755, -0.4]),
         "'rear.wheel_centre_m' is -0.0975 m above the road at design"),
        (lambda d: d["rear"].__setitem__("wheel_centre_m", [-2.709, 0.7755, 0.03]),
         "'rear.wheel_centre_m' is 0.3325 m above the road at design"),
        (lambda d: d["front"].__setitem__("wheel_centre_m", [0.01, 0.7764, 0.0]),
         "'front.wheel_centre_m' = (0.01, 0.7764, 0.0) must have x = 0 and z = 0"),
    ],
)
def test_degenerate_geometry_is_named(raw, change, message):
    data = copy.deepcopy(raw)
    change(data)
    with pytest.raises(ParameterError, match=re.escape(message)):
        parameters_from_dict(data)


def test_a_little_off_degenerate_is_accepted(raw):
    # 2 mm from the strut's lower point: distinct; the rear spring a little tilted: still compresses
    data = _with(raw, "front.ball_joint_m", [-0.0051, 0.6415, 0.0007])
    assert parameters_from_dict(data).front.ball_joint_m[2] == 0.0007
    data = copy.deepcopy(raw)
    _rear_spring_normal_to_travel(-0.05)(data)
    assert parameters_from_dict(data).rear.spring_top_m != load_parameters().rear.spring_top_m


# --------------------------------------------------------------------------------------
# Sensors: mounting points (issue 9)
# --------------------------------------------------------------------------------------
def test_sensor_points_load_and_sit_where_the_file_says():
    s = load_parameters().sensors
    com = load_parameters().chassis.com_m
    # the IMU on the tunnel near the CoM: within 0.1 m in x, on the symmetry plane, below it
    assert abs(s.imu_m[0] - com[0]) < 0.1 and s.imu_m[1] == 0.0 and s.imu_m[2] < com[2]
    # the antenna on the roof: 1.42 m above the road at design (ride height 0.3025 m)
    assert s.gnss_antenna_m[2] + load_parameters().ride_height_m == pytest.approx(1.42)


def test_model_variant_and_extra_mass_keep_the_sensors():
    proto = load_parameters()
    assert load_parameters(variant="model").sensors == proto.sensors
    assert proto.with_extra_chassis_mass(50.0).sensors == proto.sensors


@pytest.mark.parametrize(
    "path, value, delete, message",
    [
        ("sensors", None, True, "missing key 'sensors'"),
        ("sensors.imu_m", None, True, "missing key 'sensors.imu_m'"),
        ("sensors.imu_m", [-1.05, 0.0], False, "'sensors.imu_m' must be an array of shape (3,), got 2 entries"),
        ("sensors.gnss_antenna_m", [-2.2, True, 1.1], False, "'sensors.gnss_antenna_m[1]' must be a number, got True"),
        ("sensors.imu_m", [-1.05, 0.0, float("inf")], False, "'sensors.imu_m[2]' must be finite"),
        ("sensors", 1.0, False, "'sensors' must be a table, got 1.0"),
        # outside the outline: given in mm, on the road's other side, above the roof, beyond a bumper
        ("sensors.imu_m", [-1050.0, 0.0, 97.5], False,
         "'sensors.imu_m' = (-1050.0, 0.0, 97.5) lies outside the car: x = -1050.0 m is not between "
         "-3.8100 and 0.9550 m"),
        ("sensors.imu_m", [-1.05, 0.95, 0.0975], False, "y = 0.95 m is not between -0.9100 and 0.9100 m"),
        ("sensors.gnss_antenna_m", [-2.2, 0.0, 1.47], False,
         "'sensors.gnss_antenna_m' = (-2.2, 0.0, 1.47) lies outside the car: z = 1.47 m is not between "
         "-0.3025 and 1.1675 m"),
        ("sensors.imu_m", [-1.05, 0.0, -0.31], False, "z = -0.31 m is not between -0.3025"),
        ("sensors.gnss_antenna_m", [0.96, 0.0, 0.5], False, "x = 0.96 m is not between -3.8100 and 0.9550 m"),
        ("vehicle.overall_height_m", None, True, "missing key 'vehicle.overall_height_m'"),
    ],
)
def test_sensor_errors_name_the_dotted_key(raw, path, value, delete, message):
    with pytest.raises(ParameterError, match=re.escape(message)):
        parameters_from_dict(_with(raw, path, value, delete))


@pytest.mark.parametrize(
    "path, new, message",
    [
        ("sensors.imu_m", "imu_mm", "unknown key 'sensors.imu_mm' (did you mean 'sensors.imu_m'?)"),
        ("sensors.gnss_antenna_m", "gps_antenna_m",
         "unknown key 'sensors.gps_antenna_m' (did you mean 'sensors.gnss_antenna_m'?)"),
        ("sensors", "sensor", "unknown key 'sensor' (did you mean 'sensors'?)"),
    ],
)
def test_unknown_sensor_key_is_named_with_the_closest(raw, path, new, message):
    with pytest.raises(ParameterError, match=re.escape(message)):
        parameters_from_dict(renamed(raw, path, new))


def test_a_sensor_point_on_the_outline_is_accepted(raw):
    p = load_parameters()
    roof = p.overall_height_m - p.ride_height_m
    data = _with(raw, "sensors.gnss_antenna_m", [p.front_overhang_m, -0.5 * p.overall_width_m, roof])
    assert parameters_from_dict(data).sensors.gnss_antenna_m[2] == pytest.approx(roof)


# --------------------------------------------------------------------------------------
# Sensors: error models (issue 9, item 3)
# --------------------------------------------------------------------------------------
def test_sensor_error_models_load_per_group_and_grade():
    s = load_parameters().sensors
    std, rtk = s.noise("standard"), s.noise("rtk")
    assert set(std) == {"accelerometer", "gyro", "wheel_speed", "steering", "suspension",
                        "gnss_position", "gnss_velocity"}
    assert std["accelerometer"].noise_std == pytest.approx((6e-3 * 9.80665,) * 3, rel=1e-3)   # SMI700 6 mg
    assert std["gyro"].noise_std == pytest.approx((np.radians(0.1),) * 3, rel=1e-3)          # 0.1 deg/s
    assert std["gnss_position"].sample_period_s == rtk["gnss_position"].sample_period_s == 0.1
    assert len(std["gnss_position"].bias_std) == 3 and rtk["gnss_position"].noise_std[0] < 0.01
    assert std["wheel_speed"].cutoff == pytest.approx(0.556 / 0.3215)
    assert std["accelerometer"].cutoff == 0.0
    assert s.drive_torque.gain_std == 0.05
    assert load_parameters(variant="model").sensors == s
    with pytest.raises(ParameterError, match="unknown GNSS grade 'ppp'"):
        s.noise("ppp")


@pytest.mark.parametrize(
    "path, value, delete, message",
    [
        ("sensors.gyro.noise_std_rad_per_s", -1e-3, False, "'sensors.gyro.noise_std_rad_per_s' must be >= 0, got -0.001"),
        ("sensors.gnss.rtk.position.bias_std_m", [0.01, 0.01, -0.02], False,
         "'sensors.gnss.rtk.position.bias_std_m[2]' must be >= 0, got -0.02"),
        ("sensors.gnss.rtk.position.bias_std_m", [0.01, 0.01], False,
         "'sensors.gnss.rtk.position.bias_std_m' must be a number or an array of 3 numbers (one per channel), "
         "got 2 entries"),
        ("sensors.suspension.noise_std_m", "0.5 mm", False, "'sensors.suspension.noise_std_m' must be a number, got '0.5 mm'"),
        ("sensors.accelerometer.sample_period_s", 0.0, False, "'sensors.accelerometer.sample_period_s' must be > 0"),
        ("sensors.wheel_speed.cutoff_speed_m_per_s", -0.5, False,
         "'sensors.wheel_speed.cutoff_speed_m_per_s' must be >= 0"),
        ("sensors.steering.resolution_m", float("nan"), False, "'sensors.steering.resolution_m' must be finite"),
        ("sensors.gnss.rtk", None, True, "missing key 'sensors.gnss.rtk'"),
        ("sensors.gnss.standard.velocity", None, True, "missing key 'sensors.gnss.standard.velocity'"),
        ("sensors.drive_torque.gain_std", 0.5, False, "'sensors.drive_torque.gain_std' = 0.5 must be < 0.5"),
        ("sensors.drive_torque.offset_std_N_m", None, True, "missing key 'sensors.drive_torque.offset_std_N_m'"),
        # a cut-off only where it applies
        ("sensors.gyro.cutoff_speed_m_per_s", 0.5, False, "unknown key 'sensors.gyro.cutoff_speed_m_per_s'"),
    ],
)
def test_sensor_error_model_errors_name_the_dotted_key(raw, path, value, delete, message):
    with pytest.raises(ParameterError, match=re.escape(message)):
        parameters_from_dict(_with(raw, path, value, delete))


@pytest.mark.parametrize(
    "path, new, message",
    [
        # another unit: the key with the group's unit suggested
        ("sensors.gyro.noise_std_rad_per_s", "noise_std_deg_per_s",
         "unknown key 'sensors.gyro.noise_std_deg_per_s' (did you mean 'sensors.gyro.noise_std_rad_per_s'?)"),
        ("sensors.accelerometer.bias_std_m_per_s2", "bias_std_mg",
         "unknown key 'sensors.accelerometer.bias_std_mg' (did you mean 'sensors.accelerometer.bias_std_m_per_s2'?)"),
        ("sensors.wheel_speed.cutoff_speed_m_per_s", "cutoff_speed_km_per_h",
         "unknown key 'sensors.wheel_speed.cutoff_speed_km_per_h' (did you mean "
         "'sensors.wheel_speed.cutoff_speed_m_per_s'?)"),
        ("sensors.gnss.rtk", "rtx", "unknown key 'sensors.gnss.rtx' (did you mean 'sensors.gnss.rtk'?)"),
        ("sensors.gnss.standard.velocity.noise_std_m_per_s", "noise_std_m",
         "unknown key 'sensors.gnss.standard.velocity.noise_std_m' (did you mean "
         "'sensors.gnss.standard.velocity.noise_std_m_per_s'?)"),
        ("sensors.drive_torque.offset_std_N_m", "offset_std_Nm",
         "unknown key 'sensors.drive_torque.offset_std_Nm' (did you mean 'sensors.drive_torque.offset_std_N_m'?)"),
    ],
)
def test_unknown_sensor_error_key_is_named_with_the_closest(raw, path, new, message):
    with pytest.raises(ParameterError, match=re.escape(message)):
        parameters_from_dict(renamed(raw, path, new))


def test_a_per_channel_figure_may_be_one_number(raw):
    data = _with(raw, "sensors.gnss.rtk.position.noise_std_m", 0.01)
    assert parameters_from_dict(data).sensors.gnss_rtk.position.noise_std == (0.01, 0.01, 0.01)
