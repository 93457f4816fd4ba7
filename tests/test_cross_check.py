"""The in-house model against the Exudyn prototype on identical parameters and inputs."""

import numpy as np
import pytest

from observer.car.model import build_car
from observer.car.simulate import model_static_state, simulate_model
from studies.cross_check import differences
from vehicle.maneuver import maneuver_from_dict
from vehicle.parameters import load_parameters
from vehicle.prototype import Prototype

PARAMS = load_parameters()


def _maneuver(t_end: float):
    """Traction from rest with a steering pulse: every channel moves."""
    return maneuver_from_dict({
        "name": "short", "t_end_s": t_end,
        "rack_m": {"knots": [[0.0, 0.0], [0.2, 0.0], [0.5, 0.008], [0.8, 0.0]]},
        "rear_torque_N_m": {"knots": [[0.0, 0.0], [0.2, 500.0]]},
    })


def test_counts_of_variables_and_constraints():
    car = build_car(PARAMS)
    assert car.kinematics.n_independent == 14
    assert car.system.n - car.system.constraint_count == 14
    assert car.kinematics.redundant == 0


def test_static_equilibrium_equals_the_prototypes():
    m = _maneuver(1.0)
    proto = Prototype(PARAMS, m)
    proto.solve_static()
    z_proto = Prototype(PARAMS, m).simulate(1e-3).channels[0]
    car = build_car(PARAMS)
    z_model = model_static_state(car, z_guess=z_proto)
    free = [2, 4, 5, 6, 7, 8, 9]   # p1_z, v1_z, v2_z, suspension distances
    np.testing.assert_allclose(z_model[free], z_proto[free], atol=1e-8)


@pytest.fixture(scope="module")
def short_runs():
    """Both engines on the short maneuver at 2 and 1 ms."""
    m = _maneuver(1.0)
    out = {}
    for dt in (2e-3, 1e-3):
        proto = Prototype(PARAMS, m, dt).simulate()
        out[dt] = (proto, simulate_model(PARAMS, m, dt, z0=proto.channels[0]))
    return out


def test_short_maneuver_agrees_with_exudyn(short_runs):
    proto, model = short_runs[1e-3]
    d = differences(proto, model)
    assert d["com_max_diff_m"] < 1e-5
    assert d["cardan_max_diff_deg"] < 1e-3
    for name in ("p1_x", "p1_y", "p1_z", "d_fl", "d_rr"):
        assert d["channels"][name]["max"] < 1e-5, name
    # the inputs really moved the car: yaw and roll are not trivially zero
    assert np.abs(proto.cardan[:, 2]).max() > 1e-3
    assert np.abs(proto.channels[:, 5]).max() > 1e-4


def test_differences_shrink_with_the_step(short_runs):
    """Same model on both sides: what is left is the integrators' error."""
    coarse = differences(*short_runs[2e-3])
    fine = differences(*short_runs[1e-3])
    assert fine["cardan_max_diff_deg"] < 0.6 * coarse["cardan_max_diff_deg"]
    assert max(fine["com_max_diff_m"], coarse["com_max_diff_m"]) < 1e-5
