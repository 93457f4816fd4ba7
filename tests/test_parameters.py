"""Parameter file: loading, the model variant, and every validation error."""

import copy
import tomllib

import numpy as np
import pytest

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
        ("chassis.com_m", [1.0, 2.0], False, "'chassis.com_m' must have shape"),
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
