"""The Exudyn prototype: DOF count, statics, bounce, straight-line acceleration, turning."""

import dataclasses
import tomllib

import exudyn as exu
import numpy as np
import pytest

from vehicle.corner_kinematics import solve_corner, wheel_rate
from vehicle.maneuver import maneuver_from_dict
from vehicle.parameters import DEFAULT_PARAMETER_FILE, ParameterError, load_parameters, parameters_from_dict
from vehicle.prototype import Prototype

PARAMS = load_parameters()
G = PARAMS.gravity_m_per_s2


def maneuver(rack=((0.0, 0.0),), torque=((0.0, 0.0),), t_end=1.0):
    return maneuver_from_dict({
        "name": "test", "t_end_s": t_end,
        "rack_m": {"knots": [list(k) for k in rack]},
        "rear_torque_N_m": {"knots": [list(k) for k in torque]},
    })


@pytest.fixture(scope="module")
def resting_run():
    proto = Prototype(PARAMS, maneuver(t_end=1.0))
    return proto, proto.simulate()


def test_dof_count_by_exudyn():
    proto = Prototype(PARAMS, maneuver())
    dof = proto.degrees_of_freedom()
    assert dof["dof"] == 14
    assert dof["redundant_constraints"] == 0
    # 10 bodies x 6 - 46 joint equations = 14
    assert dof["bodies"] * 6 - dof["constraints"] == 14
    # releasing the kinematic steering guidance frees exactly one more DOF: the paper's 15
    proto.mbs.SetObjectParameter(proto.rack_driver, "activeConnector", False)
    assert proto.degrees_of_freedom()["dof"] == 15


def test_static_equilibrium_carries_the_weight(resting_run):
    proto, run = resting_run
    weight = PARAMS.total_mass_kg * G
    assert run.tire_force[0, :, 2].sum() == pytest.approx(weight, rel=5e-3)
    # left/right symmetric
    assert run.tire_force[0, 0, 2] == pytest.approx(run.tire_force[0, 1, 2], rel=1e-9)
    # the static locks carried no load
    assert proto.static_lock_force_N < 1e-6


def test_ride_heights_steady_at_rest(resting_run):
    _, run = resting_run
    drift = np.abs(run.channels - run.channels[0]).max(axis=0)
    # p1 and suspension distances within 0.1 mm, unit-vector components within 1e-5
    assert drift[:3].max() < 1e-4
    assert drift[3:6].max() < 1e-5
    assert drift[6:10].max() < 1e-4
    assert np.abs(run.com_velocity).max() < 1e-3


def test_static_pose_is_close_to_design(resting_run):
    _, run = resting_run
    design_com_z = PARAMS.chassis.com_m[2] + PARAMS.ride_height_m
    assert run.com[0, 2] == pytest.approx(design_com_z, abs=0.01)


def _heave_pitch_frequencies(params):
    """Undamped heave/pitch frequencies of the sprung mass on its four ride rates (Hz)."""
    kt = params.tire.vertical_stiffness_N_per_m
    rates = []
    for corner in (params.front, params.rear):
        kw = wheel_rate(corner)
        rates.append(2.0 * kw * kt / (kw + kt))
    kf, kr = rates
    a = -params.chassis.com_m[0]                 # CoM behind the front axle
    b = params.wheelbase_m - a
    m, j = params.chassis.mass_kg, params.chassis.inertia_kg_m2[1][1]
    k = np.array([[kf + kr, -kf * a + kr * b], [-kf * a + kr * b, kf * a**2 + kr * b**2]])
    w2, modes = np.linalg.eig(np.linalg.solve(np.diag([m, j]), k))
    return np.sqrt(w2.real) / (2 * np.pi), modes


def test_bounce_frequency_matches_the_analytic_value():
    """Undamped heave and pitch of the sprung mass: frequencies from the file's rates."""
    undamped = dataclasses.replace(
        PARAMS,
        front=dataclasses.replace(PARAMS.front, spring=dataclasses.replace(PARAMS.front.spring, damping_N_s_per_m=0.0)),
        rear=dataclasses.replace(PARAMS.rear, spring=dataclasses.replace(PARAMS.rear.spring, damping_N_s_per_m=0.0)),
    )
    freqs, modes = _heave_pitch_frequencies(undamped)
    proto = Prototype(undamped, maneuver(t_end=6.0), dt=2e-3)
    proto.solve_static()
    # kick: vertical velocity of the chassis, which excites both sprung modes
    node = proto.mbs.GetObject(proto.chassis)["nodeNumber"]
    index = proto.mbs.GetNodeODE2Index(node)
    v = proto.mbs.systemData.GetODE2Coordinates_t(configuration=exu.ConfigurationType.Initial)
    v[index + 2] = 0.2
    proto.mbs.systemData.SetODE2Coordinates_t(v, configuration=exu.ConfigurationType.Initial)
    run = proto.simulate(6.0, static_start=False)
    # modal coordinates of the measured heave and pitch: each oscillates at its own frequency
    x = np.column_stack([run.com[:, 2] - run.com[0, 2], run.cardan[:, 1] - run.cardan[0, 1]])
    eta = np.linalg.solve(modes, x.T).T
    for k in range(2):
        f_measured = _zero_crossing_frequency(run.time, eta[:, k])
        assert f_measured == pytest.approx(freqs[k], rel=0.03)
    assert 1.1 < freqs.min() and freqs.max() < 1.45   # the parameter file's ride-frequency design


def _zero_crossing_frequency(t: np.ndarray, y: np.ndarray) -> float:
    y = y - 0.5 * (y.max() + y.min())
    up = np.flatnonzero((y[:-1] < 0.0) & (y[1:] >= 0.0))
    times = t[up] - y[up] / (y[up + 1] - y[up]) * (t[up + 1] - t[up])
    assert len(times) >= 4
    return (len(times) - 1) / (times[-1] - times[0])


def test_straight_line_acceleration_matches_torque_mass_and_inertia():
    torque = 400.0
    t_end = 2.0
    m = maneuver(torque=((0.0, 0.0), (0.2, torque)), t_end=t_end)
    proto = Prototype(PARAMS, m)
    run = proto.simulate()
    fz = run.tire_force[0, :, 2]
    radii = PARAMS.tire.unloaded_radius_m - fz / PARAMS.tire.vertical_stiffness_N_per_m
    spin = np.array([PARAMS.front.wheel.spin_inertia_kg_m2] * 2 + [PARAMS.rear.wheel.spin_inertia_kg_m2] * 2)
    mass = PARAMS.total_mass_kg + np.sum(spin / radii**2)
    drive = 2.0 * m.rear_torque_N_m.value(run.time) / radii[2:].mean()
    resist = PARAMS.tire.rolling_resistance * fz.sum()
    rolling = np.tanh(run.speed / PARAMS.tire.rolling_resistance_smoothing_m_per_s)
    accel = (drive - resist * rolling) / mass
    v_expected = np.concatenate([[0.0], np.cumsum(0.5 * (accel[1:] + accel[:-1]) * np.diff(run.time))])
    assert run.speed[-1] == pytest.approx(v_expected[-1], rel=0.03)
    assert run.com[-1, 0] > run.com[0, 0]                       # forward
    assert abs(run.com[-1, 1] - run.com[0, 1]) < 1e-6            # straight
    assert run.cardan[-1, 1] < 0.0                               # squat: nose up under traction


def test_steady_turn_yaw_rate_has_the_sign_and_size_of_the_steering():
    rack = 0.01   # to the left: steers right
    m = maneuver(rack=((0.0, 0.0), (0.5, rack)), torque=((0.0, 0.0), (0.5, 300.0), (2.0, 300.0), (2.5, 20.0)), t_end=4.0)
    run = Prototype(PARAMS, m).simulate()
    left = solve_corner(PARAMS.front, 0.0, rack).axis(PARAMS.front.spin_axis)
    right = solve_corner(PARAMS.front, 0.0, -rack).axis(PARAMS.front.spin_axis)  # mirror image
    delta_left = np.arctan2(-left[0], left[1])
    delta_right = -np.arctan2(-right[0], right[1])
    delta = 0.5 * (delta_left + delta_right)
    assert delta < 0.0
    yaw_rate = run.chassis_angular_velocity[-1, 2]
    kinematic = run.speed[-1] * delta / PARAMS.wheelbase_m
    assert np.sign(yaw_rate) == np.sign(kinematic) == -1.0
    # Measured: yaw_rate / kinematic = 0.998 at t = 4 s, the same to 1e-8 with dt = 0.5 ms.
    # v delta / L is what this car should turn at: the file's cornering stiffness is
    # proportional to load on all four tires, so the linear bicycle model's understeer
    # gradient is zero, and the lateral acceleration (0.09 m/s^2) is far too small for load
    # transfer or saturation to matter. Over the last second the ratio wanders between
    # 0.9975 and 1.0007 (the yaw transient of the torque drop at 2-2.5 s). 0.5 % is twice
    # that wander and would catch a steer angle taken from one front wheel only (ratio 1.0056
    # or 0.9906: the Ackermann difference) or a wheelbase or speed off by 1 %; 25 % (before)
    # would have passed a steering ratio off by a fifth.
    assert abs(yaw_rate) == pytest.approx(abs(kinematic), rel=5e-3)


def test_dependent_links_the_loader_rejects_would_give_exudyn_two_more_dof():
    """The loader's dependent-constraint check catches what Exudyn would build wrong.

    The upper rear link laid on the line of the upper front link (beyond its ends, so no
    two hard points coincide) repeats its constraint: Exudyn counts 2 redundant
    constraints and 16 degrees of freedom (both rear corners get a second one) and builds
    it without complaint; the loader names the two links.
    """
    a, b = (np.asarray(p) for p in PARAMS.rear.upper_front_link_m)
    u = (b - a) / np.linalg.norm(b - a)
    link = (tuple(a - 0.05 * u), tuple(b + 0.05 * u))
    bad = dataclasses.replace(PARAMS, rear=dataclasses.replace(PARAMS.rear, upper_rear_link_m=link))
    dof = Prototype(bad, maneuver()).degrees_of_freedom()
    assert dof["dof"] == 16 and dof["redundant_constraints"] == 2
    data = tomllib.loads(DEFAULT_PARAMETER_FILE.read_text())
    data["rear"]["upper_rear_link_m"] = [list(map(float, p)) for p in link]
    named = "'rear.upper_front_link_m', 'rear.upper_rear_link_m' are linearly dependent"
    with pytest.raises(ParameterError, match=named):
        parameters_from_dict(data)
