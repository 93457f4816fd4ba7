"""The car's sensors (issue 9) in the Exudyn prototype, the run that carries them, the cache,
and the per-channel sensor cross-check.

Short Exudyn runs at 1 ms: at rest (0.5 s), straight acceleration (1.5 s) and a steering
pulse under traction (1 s).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from exudyn.utilities import SensorBody

import studies.prototype_cache as pc
from studies.cross_check import SENSOR_RMS_FLOOR, sensor_differences, sensor_table
from vehicle.maneuver import maneuver_from_dict
from vehicle.measurements import CORNERS, SENSOR_CHANNELS
from vehicle.parameters import load_parameters
from vehicle.prototype import Prototype, _OV
from vehicle.run import SimulationError, VehicleRun

PARAMS = load_parameters()
G = PARAMS.gravity_m_per_s2
COM = np.asarray(PARAMS.chassis.com_m)


def _maneuver(rack=((0.0, 0.0),), torque=((0.0, 0.0),), t_end=1.0):
    return maneuver_from_dict({
        "name": "sensors", "t_end_s": t_end,
        "rack_m": {"knots": [list(k) for k in rack]},
        "rear_torque_N_m": {"knots": [list(k) for k in torque]},
    })


@pytest.fixture(scope="module")
def rest():
    return Prototype(PARAMS, _maneuver(t_end=0.5)).simulate()


@pytest.fixture(scope="module")
def straight():
    """Traction from rest, no steering; plus Exudyn sensors of the wheel centres (for the test)."""
    proto = Prototype(PARAMS, _maneuver(torque=((0.0, 0.0), (0.2, 500.0)), t_end=1.5))
    extra = {}
    for c in proto._corners:
        for kind, ov in (("pos", _OV.Position), ("vel", _OV.Velocity)):
            extra[c.name, kind] = proto.mbs.AddSensor(
                SensorBody(bodyNumber=c.wheel, outputVariableType=ov, storeInternal=True))
        extra[c.name, "knuckle_omega_local"] = proto.mbs.AddSensor(
            SensorBody(bodyNumber=c.knuckle, outputVariableType=_OV.AngularVelocityLocal, storeInternal=True))
    proto.mbs.Assemble()
    run = proto.simulate()
    data = {key: np.asarray(proto.mbs.GetSensorStoredData(s))[:, 1:] for key, s in extra.items()}
    # the knuckle's rate about the spin axis: the axis is constant in the knuckle frame
    for c in proto._corners:
        data[c.name, "knuckle_spin"] = data.pop((c.name, "knuckle_omega_local")) @ c.wheel_frame[:, 1]
    return run, data


@pytest.fixture(scope="module")
def pulse():
    """Steering pulse under traction: every sensor channel moves."""
    m = _maneuver(rack=((0.0, 0.0), (0.2, 0.0), (0.5, 0.008), (0.8, 0.0)),
                  torque=((0.0, 0.0), (0.2, 500.0)), t_end=1.0)
    return Prototype(PARAMS, m).simulate()


def _central_difference(x: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``(x[i+1] - x[i-1]) / (t[i+1] - t[i-1])`` at the inner samples."""
    return (x[2:] - x[:-2]) / (t[2:] - t[:-2])[:, None]


def test_every_group_has_its_channels(pulse):
    assert list(pulse.sensors) == list(SENSOR_CHANNELS)
    for group, names in SENSOR_CHANNELS.items():
        assert pulse.sensors[group].shape == (len(pulse.time), len(names)), group
    np.testing.assert_array_equal(pulse.sensors["paper"], pulse.channels)


def test_accelerometer_at_rest_reads_gravity_up_in_chassis_axes(rest):
    f = rest.sensors["accelerometer"]
    a = rest.chassis_rotation
    # exactly the projection of -g on the chassis axes, f = A^T (0, 0, g) = g A[2, :]:
    # the car rests to within 1e-5 m/s^2 (test_prototype: CoM speed < 1e-3 m/s)
    np.testing.assert_allclose(f, G * a[:, 2, :], atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(f, axis=1), G, atol=1e-5)
    # z: +g to 1e-4 (cos of the static pitch, 2.5 mrad, is 1 - 3e-6);
    # x: g sin(pitch): the static pose pitches 2.5 mrad from the design frame (front and
    # rear sag differ), 0.024 m/s^2, so |f_x| < 0.03 m/s^2 (0.3 % of g) is the bound;
    # y: the car is symmetric, the IMU on the symmetry plane: round-off
    assert np.abs(f[:, 2] - G).max() < 1e-4
    assert np.abs(f[:, 0]).max() < 0.03
    assert np.abs(f[:, 1]).max() < 1e-8


def test_gyro_at_rest_reads_zero(rest):
    # at rest to the Newton tolerance: the chassis' rotation changes by < 1e-5 over 0.5 s
    assert np.abs(rest.sensors["gyro"]).max() < 1e-5


def test_accelerometer_is_the_rigid_body_acceleration_of_the_imu_point(pulse):
    """``f = A^T (a_c + alpha x r + omega x (omega x r) - g)`` with ``r = A (imu - com)``.

    ``a_c`` is Exudyn's CoM acceleration, ``omega`` its angular velocity and ``alpha`` the
    central difference of ``omega``: measured 1.2e-3 m/s^2 at most (the difference of
    alpha at the torque and rack knots), against channels of 0.09-9.9 m/s^2.
    """
    t, a = pulse.time, pulse.chassis_rotation
    r = np.einsum("nij,j->ni", a, np.asarray(PARAMS.sensors.imu_m) - COM)
    w = pulse.chassis_angular_velocity
    alpha = _central_difference(w, t)
    inner = slice(1, -1)
    acc = (pulse.com_acceleration[inner] + np.cross(alpha, r[inner])
           + np.cross(w[inner], np.cross(w[inner], r[inner])) - np.array([0.0, 0.0, -G]))
    f = np.einsum("nji,nj->ni", a[inner], acc)
    assert np.abs(f - pulse.sensors["accelerometer"][inner]).max() < 3e-3
    assert np.abs(pulse.sensors["accelerometer"][:, 0]).max() > 1.0     # it accelerates


def test_gyro_is_the_chassis_angular_velocity_in_chassis_axes(pulse):
    expected = np.einsum("nji,nj->ni", pulse.chassis_rotation, pulse.chassis_angular_velocity)
    np.testing.assert_allclose(pulse.sensors["gyro"], expected, atol=1e-12)
    assert np.abs(pulse.sensors["gyro"][:, 2]).max() > 5e-3             # it yaws


def test_wheel_speed_is_the_rate_of_theta(pulse):
    """Central differences of theta: truncation ``dt^2 / 6 |theta'''|``, measured 1.1e-4 rad/s."""
    fd = _central_difference(pulse.channels[:, 10:14], pulse.time)
    np.testing.assert_allclose(pulse.sensors["wheel_speed"][1:-1], fd, atol=5e-4)
    assert pulse.sensors["wheel_speed"].min() > -1e-6                   # rolling forward: positive


def test_wheel_speed_times_radius_is_the_wheel_centre_speed_within_the_slip(straight):
    """Straight traction: ``(omega + omega_k) r_l - v_x = kappa D`` by the tire law.

    ``omega`` is the wheel speed (relative to the knuckle), ``omega_k`` the knuckle's own
    rate about the spin axis (Exudyn's ``AngularVelocityLocal`` of the knuckle: the squat
    pitches it, up to 0.06 rad/s), ``r_l`` the wheel-centre height, ``v_x`` the forward
    speed of the wheel centre (Exudyn's sensors on the wheel body), ``kappa = F_x /
    (C_kappa F_z)`` the slip ratio of the tire force (unsaturated here) and ``D =
    sqrt(v_x^2 + v_reg^2)`` the law's slip denominator. Measured: at most 7.6e-5 m/s left
    (camber: the law's loaded radius is along the wheel plane, not vertical), against slip
    velocities up to 0.08 m/s on the driven wheels and knuckle terms up to 0.018 m/s.
    """
    run, data = straight
    tire = PARAMS.tire
    worst_slip = 0.0
    for k, name in enumerate(CORNERS):
        omega = run.sensors["wheel_speed"][:, k]
        omega_k = data[name, "knuckle_spin"]
        r_l = data[name, "pos"][:, 2]
        v_x = data[name, "vel"][:, 0]
        fx, fz = run.tire_force[:, k, 0], run.tire_force[:, k, 2]
        kappa = fx / (tire.longitudinal_stiffness_per_unit_load * fz)
        slip = kappa * np.sqrt(v_x**2 + tire.slip_regularization_speed_m_per_s**2)
        assert np.abs((omega + omega_k) * r_l - v_x - slip).max() < 2e-4, name
        # so omega r_l is the ground speed of the centre to within the slip (and the knuckle's pitch)
        assert np.all(np.abs(omega * r_l - v_x) <= np.abs(slip) + np.abs(omega_k) * r_l + 2e-4), name
        assert np.abs(omega_k * r_l).max() < 0.02, name
        worst_slip = max(worst_slip, float(np.abs(slip).max()))
    assert worst_slip > 0.05                                           # the slip is resolved
    assert run.speed[-1] > 2.0


def test_gnss_position_is_the_chassis_point(pulse):
    expected = pulse.com + np.einsum("nij,j->ni", pulse.chassis_rotation,
                                     np.asarray(PARAMS.sensors.gnss_antenna_m) - COM)
    np.testing.assert_allclose(pulse.sensors["gnss_position"], expected, atol=1e-12)


def test_gnss_velocity_is_the_rate_of_gnss_position(pulse):
    """Central differences: measured 3.2e-6 m/s at most (the chassis' jerk at the knots)."""
    fd = _central_difference(pulse.sensors["gnss_position"], pulse.time)
    np.testing.assert_allclose(pulse.sensors["gnss_velocity"][1:-1], fd, atol=2e-5)
    assert np.abs(pulse.sensors["gnss_velocity"][:, 0]).max() > 1.0


def test_steering_and_suspension_are_the_rack_and_the_spring_lengths(pulse):
    np.testing.assert_array_equal(pulse.sensors["steering"][:, 0], pulse.rack)
    assert np.abs(pulse.rack).max() == pytest.approx(0.008, rel=1e-6)
    np.testing.assert_array_equal(pulse.sensors["suspension"], pulse.channels[:, 6:10])


# ------------------------------------------------------------------------------------------
# the run: until, check_finite, save/load, cache
# ------------------------------------------------------------------------------------------
def test_until_slices_the_sensors(pulse):
    short = pulse.until(0.3)
    assert len(short.time) == 301
    for group, values in pulse.sensors.items():
        np.testing.assert_array_equal(short.sensors[group], values[:301])


def test_save_load_round_trip_keeps_the_sensors(pulse, tmp_path):
    pulse.save_npz(tmp_path / "run.npz")
    back = VehicleRun.load_npz(tmp_path / "run.npz")
    assert list(back.sensors) == list(pulse.sensors)
    for group, values in pulse.sensors.items():
        np.testing.assert_array_equal(back.sensors[group], values)
    np.testing.assert_array_equal(back.channels, pulse.channels)


def _run(samples: int = 5, sensors: dict | None = None) -> VehicleRun:
    """A run without Exudyn: zeros, and ``sensors``."""
    z3, z43 = np.zeros((samples, 3)), np.zeros((samples, 4, 3))
    return VehicleRun(
        time=np.arange(samples) * 1e-3, channels=np.zeros((samples, 14)), com=z3, cardan=z3,
        chassis_rotation=np.tile(np.eye(3), (samples, 1, 1)), com_velocity=z3, com_acceleration=z3,
        chassis_angular_velocity=z3, tire_force=z43, wheel_angular_velocity=z43, rack=np.zeros(samples),
        rack_input=np.zeros(samples), torque_input=np.zeros(samples), dt=1e-3, steps=samples - 1,
        cpu_time_s=0.0, wall_time_s=0.0, newton_iterations=0, jacobian_evaluations=0,
        sensors=sensors or {},
    )


def test_a_file_without_sensors_loads_with_none(tmp_path):
    run = _run()
    data = {f.name: getattr(run, f.name) for f in dataclasses.fields(run)
            if f.name not in ("sensors", "wheel_spin_axis")}
    data["channel_names"] = np.asarray(run.channel_names)
    np.savez_compressed(tmp_path / "old.npz", **data)          # the format before issue 9
    assert VehicleRun.load_npz(tmp_path / "old.npz").sensors == {}


def test_check_finite_names_the_group_and_the_channel():
    gyro = np.zeros((5, 3))
    gyro[3, 2] = np.nan
    with pytest.raises(SimulationError, match=r"sensor 'gyro' channel 'gyro_z' = nan at t = 0.0030 s \(step 3\)"):
        _run(sensors={"gyro": gyro}).check_finite()


def test_a_sensor_group_of_the_wrong_shape_or_name_is_refused():
    with pytest.raises(ValueError, match=r"'gyro' has shape \(5, 2\), expected \(5, 3\)"):
        _run(sensors={"gyro": np.zeros((5, 2))})
    with pytest.raises(ValueError, match="'compass' is not one of"):
        _run(sensors={"compass": np.zeros((5, 3))})


def test_the_cache_keeps_the_sensors_and_old_entries_are_not_returned(tmp_path, monkeypatch):
    run = _run(sensors={"gyro": np.arange(15.0).reshape(5, 3)})
    key = pc.cache_key(PARAMS.source, PARAMS.source, 1e-3, 0.004)
    pc.store_entry(tmp_path, key, run)
    np.testing.assert_array_equal(pc.load_entry(tmp_path, key).sensors["gyro"], run.sensors["gyro"])
    # an entry stored under the format before the sensors has another key: never found
    monkeypatch.setattr(pc, "FORMAT", 1)
    old_key = pc.cache_key(PARAMS.source, PARAMS.source, 1e-3, 0.004)
    assert old_key != key
    assert pc.load_entry(tmp_path, old_key) is None


# ------------------------------------------------------------------------------------------
# the per-channel sensor cross-check
# ------------------------------------------------------------------------------------------
def _sensor_runs(offset: float = 0.0):
    rng = np.random.default_rng(9)
    p = {"gyro": rng.normal(size=(200, 3)), "steering": np.zeros((200, 1))}
    m = {"gyro": p["gyro"] + np.array([offset, 0.0, 0.0]), "steering": np.full((200, 1), 2e-6)}
    return _run(200, p), _run(200, m)


def test_sensor_cross_check_of_identical_runs_is_zero(pulse):
    d = sensor_differences(pulse, pulse)
    names = [n for names in SENSOR_CHANNELS.values() for n in names]
    assert list(d) == list(dict.fromkeys(names))            # every channel, once
    assert all(x["max_rel"] == 0.0 and x["rms_rel"] == 0.0 for x in d.values())
    assert d["d_fl"]["group"] == "suspension" and d["d_fl"]["also_in"] == ["paper"]


def test_sensor_cross_check_of_a_known_offset():
    proto, model = _sensor_runs(offset=0.01)
    d = sensor_differences(proto, model)
    rms = np.sqrt(np.mean(proto.sensors["gyro"][:, 0] ** 2))
    assert d["gyro_x"]["max_rel"] == pytest.approx(0.01 / rms, rel=1e-9)
    assert d["gyro_x"]["rms_rel"] == pytest.approx(0.01 / rms, rel=1e-9)
    assert d["gyro_x"]["max_abs"] == pytest.approx(0.01, rel=1e-9) and not d["gyro_x"]["floored"]
    assert d["gyro_y"]["max_rel"] == 0.0
    assert set(d) == {"gyro_x", "gyro_y", "gyro_z", "rack"}   # only the groups both carry


def test_sensor_cross_check_floors_a_channel_that_does_not_move():
    proto, model = _sensor_runs()
    d = sensor_differences(proto, model)["rack"]
    assert d["prototype_rms"] == 0.0 and d["floored"]
    floor = SENSOR_RMS_FLOOR["m"]
    assert d["max_rel"] == pytest.approx(2e-6 / floor) and d["rms_rel"] == pytest.approx(2e-6 / floor)
    assert np.isfinite(d["max_rel"])
    table = sensor_table(sensor_differences(proto, model), 1e-3)
    assert "| steering | rack * | m |" in table and "| gyro | gyro_x | rad/s |" in table


def test_sensor_cross_check_without_shared_groups_is_empty():
    proto, _ = _sensor_runs()
    assert sensor_differences(proto, _run(200)) == {}
    assert "No sensor group" in sensor_table({}, 1e-3)


def test_the_study_writes_the_sensor_cross_check(tmp_path, monkeypatch):
    """``studies.cross_check`` end to end on 0.05 s, with a model run that carries sensors:
    the prototype's, the gyro's x channel offset by 1e-3 rad/s (until observer/ fills them)."""
    import json

    import studies.cross_check as cc

    protos: list[VehicleRun] = []

    class Recording(Prototype):
        def simulate(self, *args, **kwargs):
            protos.append(super().simulate(*args, **kwargs))
            return protos[-1]

    def model_with_sensors(*args, **kwargs):
        model = real_simulate_model(*args, **kwargs)
        sensors = {g: v.copy() for g, v in protos[-1].sensors.items()}
        sensors["gyro"][:, 0] += 1e-3
        return dataclasses.replace(model, sensors=sensors)

    real_simulate_model = cc.simulate_model
    monkeypatch.setattr(cc, "Prototype", Recording)
    monkeypatch.setattr(cc, "simulate_model", model_with_sensors)
    out = tmp_path / "cc"
    assert cc.main(["--t-end", "0.05", "--dts", "0.002", "0.001", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sensor_channels_dt"] == 0.001
    gyro_x = summary["sensor_channels"]["gyro_x"]
    assert gyro_x["max_abs"] == pytest.approx(1e-3) and gyro_x["floored"]      # the car barely turns
    assert gyro_x["max_rel"] == pytest.approx(1e-3 / SENSOR_RMS_FLOOR["rad/s"])
    assert summary["sensor_channels"]["accelerometer_z"]["max_rel"] == 0.0
    assert [x["sensor_max_rel"] for x in summary["by_dt"]] == pytest.approx([10.0, 10.0])
    for key in ("com_max_diff_m", "cardan_max_diff_deg", "channels", "by_dt", "reference_dt"):
        assert key in summary                                                  # the keys of before
    assert "| gyro | gyro_x * | rad/s |" in (out / "sensor_channels.md").read_text()
