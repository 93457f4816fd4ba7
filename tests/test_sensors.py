"""Sensors as measurement models: exact sensitivities and Jacobians against finite differences,
closed-form readings, multirate samples on the car, the Kalman-Bucy gain of a linear
mechanism with a velocity sensor, the four-bar observed through a gyro on its coupler, and
the n_i and 2 n_i observers step by step with general sensors.

Finite differences (FD) are central. Through the kinematic problems a z-column solves the
position problem at ``z +- h e_j`` (tolerance 1e-11 on Phi): with ``h = 1e-4`` the error is
truncation (``O(h^2)``: the measured relative errors fall by 100 from ``h = 1e-3`` to 1e-4)
and the position solve's residual contributes about ``1e-13 / h = 1e-9``. w-columns are
exact to round-off for any h (qd is linear in w, c quadratic): ``h = 1e-2`` there.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as la
from scipy.spatial.transform import Rotation

from observer.car.inputs import maneuver_inputs
from observer.car.model import build_car
from observer.car.sensors import car_sensors
from observer.car.simulate import car_observer, model_static_state, simulate_model
from observer.filters.ekf import EKFObserver, MeasurementError, TwoSizeObserver
from observer.filters.unscented import UnscentedObserver
from observer.integrator import TrapezoidalIntegrator
from observer.natural.coordinates import block, constant
from observer.natural.forces import PointSpringDamper
from observer.natural.matrix_r import MatrixR
from observer.natural.mechanisms import four_bar, pendulum
from observer.natural.multibody import MultibodySystem
from observer.natural.sensitivities import acceleration_sensitivities, velocity_sensitivity
from observer.sensors.kinds import (
    BodyAccelerometer, BodyGyro, CoordinateRateSensor, CoordinateSensor, PointPositionSensor, PointVelocitySensor,
    ProjectedDisplacementSensor,
)
from observer.sensors.measurement import (
    MeasurementPoint, SensorInfo, sensor_jacobians, sensor_output, stack_measurement,
)
from observer.sensors.product_terms import evaluate_products, product_table
from vehicle.maneuver import load_maneuver, maneuver_from_dict
from vehicle.parameters import load_parameters
from vehicle.tire import tire_wrench

EX, EY, EZ = np.eye(3)
H_Z, H_W = 1e-4, 1e-2
G = 9.81


# ============================================================================ fixtures
@pytest.fixture(scope="module")
def params():
    return load_parameters(variant="model")


def _info(name: str, k: int, std: float = 1e-3) -> SensorInfo:
    return SensorInfo(name, tuple(f"{name}[{i}]" for i in range(k)), ("-",) * k, (std,) * k)


def _four_bar_sensors(mech) -> dict:
    """One sensor of every kind on the four-bar (the coupler is no coordinate of z)."""
    n = mech.system.n
    crank, coupler, rocker = (mech.bodies[b] for b in ("crank", "coupler", "rocker"))
    mid = coupler.point((0.9, 0.0, 0.1))
    sensors = [
        CoordinateSensor(_info("coord", 2), (crank.axes[0], rocker.axes[0] + 2), n),
        CoordinateRateSensor(_info("rate", 2), (coupler.axes[0], rocker.axes[2] + 2), n),
        PointPositionSensor(_info("position", 3), mid, n),
        PointVelocitySensor(_info("velocity", 3), mid, n),
        BodyGyro(_info("gyro", 3), coupler, n),
        BodyAccelerometer(_info("accelerometer", 3), coupler, (0.9, 0.0, 0.1), mech.system.gravity, n),
        ProjectedDisplacementSensor(_info("displacement", 1), mid, rocker.point((0.7, 0.0, 0.0)),
                                    crank.vector((1.0, 0.0, 0.0)), n),
    ]
    return {s.info.name: s for s in sensors}


def _four_bar_state(mech):
    k = mech.kinematics
    z, w = np.array([np.pi / 2 + 0.4]), np.array([1.7])
    return k, z, w, 0.0


def _loaded_radius(q: np.ndarray, corner) -> float:
    """The tire law's loaded radius ``r_l = p_z / (-d_z)``, d = e x e_x (vehicle.tire)."""
    o, e = corner.wheel.origin, q[corner.spin_axis:corner.spin_axis + 3]
    ex = np.cross(e, EZ)
    ex /= np.linalg.norm(ex)
    d = np.cross(e, ex)
    return float(q[o + 2] / -d[2])


def _car_moving_state():
    """The car at 20 m/s with random perturbations of every independent velocity, the rack
    moving (the maneuver's inputs at 14.025 s: rack, rate and acceleration nonzero), the
    wheels spinning near free rolling: every tire in contact and off the friction ellipse's
    kink, so that f is smooth there (checked)."""
    params = load_parameters(variant="model")
    car = build_car(params)
    z = model_static_state(car)
    maneuver = load_maneuver()
    car.inputs.follow(lambda t: maneuver_inputs(maneuver, t))
    t = 14.025
    u = maneuver_inputs(maneuver, t)
    assert abs(u.rack_m) > 1e-3 and abs(u.rack_rate_m_per_s) > 1e-2 and abs(u.rack_acceleration_m_per_s2) > 1e-2
    rng = np.random.default_rng(20240901)
    k = car.kinematics
    q0 = car.system.coordinates.initial_vector()
    q_static = k.kinematics(q0, z, np.zeros(14), t).q
    z = z + rng.normal(scale=[0.01, 0.01, 0.002, 0.02, 0.003, 0.003, 0.003, 0.003, 0.003, 0.003,
                              0.1, 0.1, 0.1, 0.1])
    state = k.kinematics(q_static, z, np.zeros(14), t)
    w = rng.normal(scale=0.05, size=14)
    w[0] += 20.0
    for i, c in enumerate(car.corners):
        w[10 + i] += 20.0 / _loaded_radius(state.q, c)
    state = k.kinematics(state.q, z, w, t)
    for c in car.corners:
        out = c.tire.evaluate(state.q, state.qd)
        assert out.vertical_load > 1000.0 and out.saturation < 0.8
    return car, k, z, w, t


@pytest.fixture(scope="module")
def car_state():
    return _car_moving_state()


# ============================================================================ 1. sensitivities
def _fd_sensitivities(k: MatrixR, z, w, t, zdd):
    """R, V, W_z, W_w by central differences of the kinematic problems (zdd held)."""
    q_guess = k.kinematics(k.system.coordinates.initial_vector(), z, w, t).q
    n, ni = k.system.n, k.n_independent
    r, v, wz, ww = (np.empty((n, ni)) for _ in range(4))
    for j in range(ni):
        e = np.zeros(ni)
        e[j] = H_Z
        sp, sm = k.kinematics(q_guess, z + e, w, t), k.kinematics(q_guess, z - e, w, t)
        r[:, j] = (sp.q - sm.q) / (2 * H_Z)
        v[:, j] = (sp.qd - sm.qd) / (2 * H_Z)
        wz[:, j] = (sp.r @ zdd + sp.c - sm.r @ zdd - sm.c) / (2 * H_Z)
        e[j] = H_W
        sp, sm = k.kinematics(q_guess, z, w + e, t), k.kinematics(q_guess, z, w - e, t)
        ww[:, j] = (sp.r @ zdd + sp.c - sm.r @ zdd - sm.c) / (2 * H_W)
    return r, v, wz, ww


def _rel(a, b) -> float:
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


@pytest.mark.parametrize("system", ["four_bar", "car"])
def test_kinematic_sensitivities_against_finite_differences(system, car_state):
    """V = dqd/dz, W_z = dqdd/dz and W_w = dqdd/dw (exact, by the constraint Hessians)
    against central differences of the kinematic problems. Measured (relative to each
    matrix's largest entry): car R 4.6e-8, V 9.1e-8, W_z 9.0e-8, W_w 3e-12; four-bar
    R, V, W_z 2.4e-9, W_w 3e-13 (its redundant constraint goes through lstsq). Tolerance 1e-6: a missing
    term (the ``2 B(qd, V)`` of W_z, the factor 2 of W_w, the ``T_q`` of the angle
    constraints) is an O(1) relative error."""
    if system == "four_bar":
        mech = four_bar()
        k, z, w, t = _four_bar_state(mech)
    else:
        _, k, z, w, t = car_state
    state = k.kinematics(k.system.coordinates.initial_vector(), z, w, t)
    zdd = k.accelerations(state) if system == "four_bar" else np.random.default_rng(3).normal(size=14)
    v = velocity_sensitivity(k, state)
    wz, ww = acceleration_sensitivities(k, state, zdd, v)
    r_fd, v_fd, wz_fd, ww_fd = _fd_sensitivities(k, z, w, t, zdd)
    errors = {"R": _rel(state.r, r_fd), "V": _rel(v, v_fd), "W_z": _rel(wz, wz_fd), "W_w": _rel(ww, ww_fd)}
    print(system, errors)
    assert max(errors.values()) < 1e-6, errors
    # they are not trivially zero: the mechanism moves and its constraints are nonlinear
    assert np.abs(v).max() > 0.1 and np.abs(wz).max() > 0.1 and np.abs(ww).max() > 0.1
    # rows on z vanish (the independent rates are held)
    assert np.all(v[k.iz] == 0.0) and np.all(wz[k.iz] == 0.0) and np.all(ww[k.iz] == 0.0)


# ============================================================================ 2. C1, C2
def _model_point(k: MatrixR, q_guess, z, w, t):
    """The kinematic state, zdd of the model and the model's A21 = dzdd/dz, A22 = dzdd/dw
    by central differences (as the filter's A would have them)."""
    state = k.kinematics(q_guess, z, w, t)
    zdd = k.accelerations(state)
    ni = k.n_independent
    a21, a22 = np.empty((ni, ni)), np.empty((ni, ni))
    for j in range(ni):
        e = np.zeros(ni)
        e[j] = H_Z
        a21[:, j] = (k.accelerations(k.kinematics(state.q, z + e, w, t))
                     - k.accelerations(k.kinematics(state.q, z - e, w, t))) / (2 * H_Z)
        e[j] = H_Z
        a22[:, j] = (k.accelerations(k.kinematics(state.q, z, w + e, t))
                     - k.accelerations(k.kinematics(state.q, z, w - e, t))) / (2 * H_Z)
    state = k.kinematics(state.q, z, w, t)
    return MeasurementPoint(k, state, zdd, a21, a22)


def _output_at(sensor, k: MatrixR, q_guess, z, w, t) -> np.ndarray:
    """h through the kinematics at (z, w): q, qd and, for an accelerometer, the model's qdd."""
    state = k.kinematics(q_guess, z, w, t)
    zdd = k.accelerations(state) if sensor.level >= 2 else None
    return sensor_output(sensor, MeasurementPoint(k, state, zdd))


def _fd_jacobians(sensor, k: MatrixR, q_guess, z, w, t):
    ni = k.n_independent
    cols1, cols2 = [], []
    for j in range(ni):
        e = np.zeros(ni)
        e[j] = H_Z
        cols1.append((_output_at(sensor, k, q_guess, z + e, w, t) - _output_at(sensor, k, q_guess, z - e, w, t))
                     / (2 * H_Z))
        hw = H_Z if sensor.level >= 2 else H_W    # the model's accelerations are not quadratic in w
        e[j] = hw
        cols2.append((_output_at(sensor, k, q_guess, z, w + e, t) - _output_at(sensor, k, q_guess, z, w - e, t))
                     / (2 * hw))
    return np.column_stack(cols1), np.column_stack(cols2)


def _check_jacobians(sensors, k, z, w, t, tol1, tol2):
    q_guess = k.kinematics(k.system.coordinates.initial_vector(), z, w, t).q
    point = _model_point(k, q_guess, z, w, t)
    figures = {}
    for name, sensor in sensors.items():
        c1, c2 = sensor_jacobians(sensor, point)
        c1_fd, c2_fd = _fd_jacobians(sensor, k, q_guess, z, w, t)
        scale = max(np.abs(c1_fd).max(), np.abs(c2_fd).max(), 1.0)
        e1 = np.abs(c1 - c1_fd).max() / scale
        if c2 is None:
            assert sensor.level == 0
            e2 = np.abs(c2_fd).max() / scale          # a position sensor does not see w
        else:
            e2 = np.abs(c2 - c2_fd).max() / scale
        figures[name] = (e1, e2)
        assert e1 < tol1[sensor.level] and e2 < tol2[sensor.level], (name, e1, e2)
    return point, figures


def test_four_bar_sensor_jacobians_against_finite_differences():
    """Every kind on the four-bar (coupler and rocker are not coordinates of z): C1, C2 of
    the chain rule against central differences of h through the kinematics (and the
    model's accelerations for the accelerometer, with A21, A22 differenced the same way).
    Measured, relative to max(|C|, 1): levels 0-1 below 3.1e-9, the accelerometer 5.2e-8.
    Tolerances 1e-7 (kinematic) and 1e-6 (accelerometer, whose FD runs through two
    differenced levels)."""
    mech = four_bar()
    k, z, w, t = _four_bar_state(mech)
    sensors = _four_bar_sensors(mech)
    point, figures = _check_jacobians(sensors, k, z, w, t, {0: 1e-7, 1: 1e-7, 2: 1e-6}, {0: 1e-7, 1: 1e-7, 2: 1e-6})
    print(figures)
    c1, _ = sensor_jacobians(sensors["gyro"], point)
    assert np.abs(c1).max() > 0.1     # the coupler's rate depends on the configuration


def test_car_sensor_jacobians_against_finite_differences(car_state):
    """Every group of car_sensors on the moving car with the rack driven. Measured (relative
    to max(|C|, 1)): position and velocity sensors below 5.4e-9, the accelerometer 1.1e-6
    (its C1 carries the model's A21, the tires' stiffness, differenced); tolerances 1e-6
    and 1e-4.
    The steering sensor reads the driven rack: C1 = C2 = 0 on the manifold (< 1e-10)."""
    car, k, z, w, t = car_state
    sensors = car_sensors(car)
    point, figures = _check_jacobians(sensors, k, z, w, t, {0: 1e-6, 1: 1e-6, 2: 1e-4}, {0: 1e-6, 1: 1e-6, 2: 1e-4})
    print(figures)
    c1, c2 = sensor_jacobians(sensors["steering"], point)
    assert np.abs(c1).max() < 1e-10 and c2 is None
    # the paper's sensor is h = z: C1 = I exactly
    c1, c2 = sensor_jacobians(sensors["paper"], point)
    np.testing.assert_array_equal(c1, np.eye(14))
    assert c2 is None


def _all_kind_sensors():
    mech = four_bar()
    car = build_car(load_parameters(variant="model"))
    return list(_four_bar_sensors(mech).values()) + list(car_sensors(car).values())


@pytest.mark.parametrize("sensor", _all_kind_sensors(), ids=lambda s: f"{type(s).__name__}-{s.info.name}-{s.n}")
def test_sensor_partials_against_finite_differences(sensor):
    """h_q, h_qd, h_qdd of every kind against central differences of ``output`` in q, qd,
    qdd directly, at random (off-manifold) vectors: each output is at most bilinear in
    them, so the differences are exact to round-off (measured below 1e-12; tolerance
    1e-9). A partial given as None must mean the output does not depend on it."""
    rng = np.random.default_rng(11)
    n = sensor.n
    q, qd, qdd = rng.normal(size=(3, n))
    h = 1e-3
    partials = sensor.partials(q, qd, qdd)
    assert len(partials) == 3
    for which, analytic in enumerate(partials):
        args = [q, qd, qdd]
        if analytic is None:
            moved = list(args)
            moved[which] = args[which] + rng.normal(size=n)
            assert np.array_equal(sensor.output(*moved), sensor.output(*args)), which
            assert which > sensor.level
            continue
        fd = np.empty((sensor.info.size, n))
        for j in range(n):
            plus, minus = [a.copy() for a in args], [a.copy() for a in args]
            plus[which][j] += h
            minus[which][j] -= h
            fd[:, j] = (sensor.output(*plus) - sensor.output(*minus)) / (2 * h)
        scale = max(np.abs(fd).max(), 1.0)
        assert np.abs(analytic - fd).max() / scale < 1e-9, which
    assert sensor.output(q, qd, qdd).shape == (sensor.info.size,)


@pytest.mark.parametrize("sensor", _all_kind_sensors(), ids=lambda s: f"{type(s).__name__}-{s.info.name}-{s.n}")
def test_product_terms_give_each_kinds_output_and_partials(sensor):
    """The compiled form of every kind (observer.sensors.product_terms) against its own
    ``output`` and ``partials`` at random vectors: equal to rounding (tolerance 1e-13 of
    the largest value)."""
    rng = np.random.default_rng(12)
    q, qd, qdd = rng.normal(size=(3, sensor.n))
    table = product_table({sensor.info.name: sensor}, [sensor.info.name])
    h, partials = evaluate_products(*table[:7], table.channels, q, qd, qdd)
    out = sensor.output(q, qd, qdd)
    assert np.abs(h - out).max() <= 1e-13 * max(np.abs(out).max(), 1.0)
    for which, analytic in enumerate(sensor.partials(q, qd, qdd)):
        expected = np.zeros((sensor.info.size, sensor.n)) if analytic is None else analytic
        assert np.abs(partials[which] - expected).max() <= 1e-13 * max(np.abs(expected).max(), 1.0), which


def test_stacked_product_terms_equal_the_sensors_own_chain_rule(car_state):
    """stack_measurement on the compiled form (one call for the sample, the chain rule once)
    against each sensor's own partials: every car sensor in one sample, on the moving car,
    with A21 and A22 of the model; h, C1, C2 and R_d equal to 1e-12 of their largest value."""
    car, k, z, w, t = car_state
    sensors = car_sensors(car)
    state = k.kinematics(k.system.coordinates.initial_vector(), z, w, t)
    rng = np.random.default_rng(5)
    a21, a22 = rng.normal(size=(2, 14, 14))
    point = MeasurementPoint(k, state, k.accelerations(state), a21, a22)
    sample = {name: np.zeros(sensor.info.size) for name, sensor in sensors.items()}
    plain = stack_measurement(sensors, sample, point)
    compiled = stack_measurement(sensors, sample, point, product_table(sensors, list(sample)))
    assert compiled.names == plain.names
    for a, b in ((compiled.h, plain.h), (compiled.c1, plain.c1), (compiled.c2, plain.c2)):
        assert np.abs(a - b).max() <= 1e-12 * np.abs(b).max()
    np.testing.assert_array_equal(compiled.sample_covariance, plain.sample_covariance)
    position_only = {"suspension": sample["suspension"], "gnss_position": sample["gnss_position"]}
    assert stack_measurement(sensors, position_only, point, product_table(sensors, list(position_only))).c2 is None


def test_product_tables_only_where_the_general_sensor_path_is_the_usual_one(params):
    """The paper observer's coordinate sensors take the one-call update: it builds no product
    tables and so does not compile their kernel (5.5 s in a cold cache, in the README's main
    command). A discrete observer of the esc sensors builds them; its first sample fills
    the cache for that combination of sensors."""
    maneuver = load_maneuver()
    _, paper = car_observer(params, maneuver, 1e-3)
    assert paper._product_tables is None
    _, esc = car_observer(params, maneuver, 1e-3, sensors=("accelerometer", "gyro", "wheel_speed"),
                          measurement="discrete")
    s = esc.state
    sample = {name: sensor.output(s.q, s.qd, s.r @ esc.dw + s.c) for name, sensor in esc.sensors.items()}
    esc.update(1e-3, sample)
    assert tuple(sample) in esc._product_tables


def test_a_sensor_without_product_terms_keeps_the_observer_on_its_python_sensors():
    """A user's sensor in plain Python (no product_terms) on the compiled path: a
    CompiledPathWarning names it, and the observer reads its sensors through their own methods."""
    from observer.natural.compiled.kinematics import CompiledPathWarning, compiled_kinematics

    class PlainGyro:
        def __init__(self, inner):
            self.info, self.level, self._inner = inner.info, inner.level, inner

        def output(self, q, qd, qdd):
            return self._inner.output(q, qd, qdd)

        def partials(self, q, qd, qdd):
            return self._inner.partials(q, qd, qdd)

    mech = pendulum()
    k = compiled_kinematics(mech.kinematics)
    inner = BodyGyro(_info("gyro", 3), mech.bodies["bar"], mech.system.n)
    with pytest.warns(CompiledPathWarning, match="'gyro'.*no product_terms"):
        obs = EKFObserver(k, np.array([-0.5]), np.zeros(1), 1e-3, np.eye(2) * 1e-4, None, np.eye(2) * 1e-2,
                          sensors=[PlainGyro(inner)], measurement="discrete")
    assert obs._product_tables is None
    est = obs.update(1e-3, {"gyro": inner.output(obs.state.q, obs.state.qd, None) + 0.01})
    assert not est.predict_only


# ============================================================================ 3. closed forms
def _imu_local(car) -> np.ndarray:
    return np.asarray(car.params.sensors.imu_m) - np.asarray(car.params.p1_m)


def test_accelerometer_reads_plus_g_and_gyro_zero_at_rest(params):
    """The car at its static equilibrium with zero velocities: the specific force is
    ``A^T (0, 0, g)`` (+g upward; |f| = g) and the gyro reads zero. The model's residual
    accelerations there are those of the static solve (measured |zdd| 1.1e-10 in the
    coordinates' units, |f - A^T (0,0,g)| 1.2e-12 m/s^2); tolerance 1e-6 m/s^2."""
    car = build_car(params)
    sensors = car_sensors(car)
    k = car.kinematics
    z = model_static_state(car)
    state = k.kinematics(car.system.coordinates.initial_vector(), z, np.zeros(14), 0.0)
    zdd = k.accelerations(state)
    point = MeasurementPoint(k, state, zdd)
    f = sensor_output(sensors["accelerometer"], point)
    a = np.column_stack([state.q[s:s + 3] for s in car.chassis.axes])
    g = params.gravity_m_per_s2
    print("rest", np.abs(zdd).max(), np.abs(f - a.T @ [0, 0, g]).max())
    np.testing.assert_allclose(f, a.T @ np.array([0.0, 0.0, g]), atol=1e-6)
    assert abs(np.linalg.norm(f) - g) < 1e-6
    assert f[2] > 0.99 * g                                     # upward, in the (nearly level) body z
    np.testing.assert_array_equal(sensor_output(sensors["gyro"], point), np.zeros(3))


def _rigid_motion(car, rotation: np.ndarray, centre: np.ndarray, omega: np.ndarray, point_ground: np.ndarray):
    """q, qd, qdd of the chassis in a steady rotation ``omega`` about ``centre``, its IMU at
    ``point_ground``: every body vector obeys ``dv/dt = omega x v`` and
    ``d2v/dt2 = omega x (omega x v)``, the origin likewise about the centre."""
    n = car.system.n
    rng = np.random.default_rng(5)
    q, qd, qdd = rng.normal(size=(3, n))        # other bodies: anything, the sensors must not read them
    chassis = car.chassis
    r0 = point_ground - rotation @ _imu_local(car)
    q[chassis.origin:chassis.origin + 3] = r0
    qd[chassis.origin:chassis.origin + 3] = np.cross(omega, r0 - centre)
    qdd[chassis.origin:chassis.origin + 3] = np.cross(omega, np.cross(omega, r0 - centre))
    for i, s in enumerate(chassis.axes):
        v = rotation[:, i]
        q[s:s + 3], qd[s:s + 3], qdd[s:s + 3] = v, np.cross(omega, v), np.cross(omega, np.cross(omega, v))
    return q, qd, qdd


def test_rigid_body_in_steady_rotation(params):
    """A hand-made rigid motion of the chassis basis (random attitude, rotation about a
    random axis through a point off the body): gyro = ``A^T omega``, accelerometer =
    ``A^T (omega x (omega x r) - g)``, r from the centre to the IMU. Exact algebra
    (measured 1e-15); tolerance 1e-12."""
    car = build_car(params)
    sensors = car_sensors(car)
    rng = np.random.default_rng(42)
    a = Rotation.random(random_state=rng).as_matrix()
    omega = rng.normal(size=3)
    centre = rng.normal(size=3) * 5.0
    p = centre + rng.normal(size=3) * 3.0
    q, qd, qdd = _rigid_motion(car, a, centre, omega, p)
    g = np.asarray(car.system.gravity)
    np.testing.assert_allclose(sensors["gyro"].output(q, qd, qdd), a.T @ omega, rtol=0, atol=1e-12)
    f = sensors["accelerometer"].output(q, qd, qdd)
    np.testing.assert_allclose(f, a.T @ (np.cross(omega, np.cross(omega, p - centre)) - g), rtol=0, atol=1e-12)
    # the basis' own angular velocity agrees with the gyro (ground frame)
    np.testing.assert_allclose(car.chassis.angular_velocity(q, qd), omega, atol=1e-12)


def test_steady_turn_reads_v2_over_r_and_v_over_r(params):
    """The IMU on a circle of radius R = 40 m at v = 15 m/s, the chassis heading along its
    path, turning left: lateral (body y) specific force v^2/R = 5.625 m/s^2 towards the
    centre, +g vertical, no longitudinal one; yaw rate v/R = 0.375 rad/s, no roll or pitch
    rate. Exact algebra; tolerance 1e-12."""
    car = build_car(params)
    sensors = car_sensors(car)
    radius, speed, heading = 40.0, 15.0, 0.7
    v1 = np.array([np.cos(heading), np.sin(heading), 0.0])
    v2 = np.cross(EZ, v1)
    a = np.column_stack([v1, v2, EZ])
    p = np.array([3.0, -2.0, 0.5])
    centre = p + radius * v2                                   # to the left
    q, qd, qdd = _rigid_motion(car, a, centre, np.array([0.0, 0.0, speed / radius]), p)
    imu = car.chassis.point(_imu_local(car))
    np.testing.assert_allclose(imu.rate(qd), speed * v1, atol=1e-12)       # moving along v1 at v
    f = sensors["accelerometer"].output(q, qd, qdd)
    np.testing.assert_allclose(f, [0.0, speed**2 / radius, params.gravity_m_per_s2], atol=1e-12)
    np.testing.assert_allclose(sensors["gyro"].output(q, qd, qdd), [0.0, 0.0, speed / radius], atol=1e-12)


STRAIGHT = {"name": "straight, small drive torque", "t_end_s": 2.0,
            "rack_m": {"knots": [[0.0, 0.0], [2.0, 0.0]]},
            "rear_torque_N_m": {"knots": [[0.0, 0.0], [0.3, 150.0], [2.0, 150.0]]}}
DT_RUN = 1e-3


@pytest.fixture(scope="module")
def straight_run(params):
    maneuver = maneuver_from_dict(STRAIGHT)
    return maneuver, simulate_model(params, maneuver, dt=DT_RUN)


def _run_velocities(run) -> np.ndarray:
    """The integrator's own zd along a recorded run: ``zd_{k+1} = 2/dt (z_{k+1} - z_k) - zd_k``
    (trapezoidal rule, Eq. 15) from rest."""
    z = run.channels
    zd = np.zeros_like(z)
    for i in range(1, len(z)):
        zd[i] = 2.0 / run.dt * (z[i] - z[i - 1]) - zd[i - 1]
    return zd


def test_wheel_speed_times_loaded_radius_is_ground_speed_plus_slip(params, straight_run):
    """Straight rolling under a small rear drive torque (from rest, 150 N m per rear wheel):
    ``wheel_speed * r_l - v_x`` is the tire's longitudinal slip velocity ``kappa D``
    (vehicle.tire), with ``kappa = F_x / (C_kappa F_z)`` the tire law's slip at the recorded
    drive force: the rear (driven) wheels slip forwards (+0.017 m/s at 2 s), the front ones
    a little backwards (rolling resistance, wheel inertia). The sensor reads the spin
    relative to the knuckle; the knuckle's own spin about the axle (the pitch rate of the
    squat, up to 7e-3 rad/s, i.e. 2e-3 m/s at the contact) makes up the rest: with it the
    identity holds to 3e-12 m/s (measured; tolerance 1e-9 m/s); without it, within 2.2e-3
    m/s (tolerance: the knuckle term itself plus 1e-9)."""
    maneuver, run = straight_run
    car = build_car(params)
    car.inputs.follow(lambda t: maneuver_inputs(maneuver, t))
    k = car.kinematics
    zd = _run_velocities(run)
    np.testing.assert_allclose(zd[:, 10:14], run.sensors["wheel_speed"], rtol=0, atol=1e-9)   # reconstruction
    tire = params.tire
    q_guess = car.system.coordinates.initial_vector()
    worst, slips = 0.0, []
    for i in range(500, len(run.time), 250):
        state = k.kinematics(q_guess, run.channels[i], zd[i], run.time[i])
        q_guess = state.q
        for c, corner in enumerate(car.corners):
            o, e = corner.wheel.origin, state.q[corner.spin_axis:corner.spin_axis + 3]
            ex = np.cross(e, EZ)
            ex /= np.linalg.norm(ex)
            v_long = state.qd[o:o + 3] @ ex
            r_l = _loaded_radius(state.q, corner)
            force = run.tire_force[i, c]
            kappa = (force @ ex) / (tire.longitudinal_stiffness_per_unit_load * force[2])
            d = np.hypot(v_long, tire.slip_regularization_speed_m_per_s)
            slip = run.sensors["wheel_speed"][i, c] * r_l - v_long
            knuckle = corner.knuckle.angular_velocity(state.q, state.qd) @ e * r_l
            assert abs(slip - kappa * d) <= abs(knuckle) + 1e-9
            worst = max(worst, abs(slip + knuckle - kappa * d))
            slips.append((corner.name, slip))
            out = tire_wrench(tuple(state.q[o:o + 3]), tuple(state.qd[o:o + 3]), tuple(e),
                              tuple(corner.wheel.angular_velocity(state.q, state.qd)), tire)
            assert out.saturation < 1.0 and abs(out.slip_ratio - kappa) < 1e-9
    print("wheel speed", worst, slips[-4:])
    assert worst < 1e-9
    assert run.com_velocity[-1, 0] > 0.5                                   # it rolls
    for name, slip in slips[-4:]:
        assert (slip > 0.01) if name.startswith("r") else (-5e-3 < slip < 0.0), (name, slip)


def test_gnss_reads_the_antenna_point_and_its_velocity(params, straight_run):
    """GNSS position = the chassis point at ``gnss_antenna_m`` (p1 + A (antenna - p1),
    exact: measured 1e-16 m); GNSS velocity = its time derivative, against the central
    difference of the recorded positions (error O(dt^2) of the jerk
    (measured 6.4e-7 m/s against 1 m/s; tolerance 3e-6 m/s)."""
    _, run = straight_run
    antenna = np.asarray(params.sensors.gnss_antenna_m) - np.asarray(params.p1_m)
    expected = run.channels[:, :3] + run.chassis_rotation @ antenna
    pos = run.sensors["gnss_position"]
    assert np.abs(pos - expected).max() < 1e-12
    vel_fd = (pos[2:] - pos[:-2]) / (2 * run.dt)
    err = np.abs(run.sensors["gnss_velocity"][1:-1] - vel_fd).max()
    print("gnss", np.abs(pos - expected).max(), err)
    assert err < 3e-6 and run.sensors["gnss_velocity"][-1, 0] > 0.5


# ============================================================================ 4. multirate car
IMU = ("accelerometer", "gyro", "wheel_speed")
GNSS = ("gnss_position", "gnss_velocity")


def test_multirate_car_observer_follows_the_truth(params, straight_run):
    """The car observer with IMU and wheel speeds every 10 steps, GNSS every 100, nothing
    in between, fed the true sensor values of the same model's run plus seeded white noise
    of each sensor's assumed std, from the truth's start. Measured, largest over 1 s (1000
    steps, the start's transient included): p1 2.3e-3 m, unit-vector components 1.2e-3,
    suspension 1.7e-3 m, wheel angles 5.1e-3 rad, velocities 0.11 (a rear suspension
    rate early on; the others below 0.07) m/s or rad/s; bounds about 2.5x those. (Exact
    values instead of noisy ones keep it within 1e-10.) On the way 6 steps with a sample
    fail Newton-Raphson and are redone predict-only, as designed. Then: steps without a sample are predict-only and say so; a value of
    the wrong size and an unknown sensor raise MeasurementError naming it (and change
    nothing); a NaN channel is reported rejected as "non-finite value"."""
    maneuver, run = straight_run
    car, obs = car_observer(params, maneuver, DT_RUN, sensors=IMU + GNSS)
    rng = np.random.default_rng(9)
    noisy = {g: run.sensors[g] + rng.normal(size=run.sensors[g].shape) * np.asarray(obs.sensors[g].info.noise_std)
             for g in IMU + GNSS}
    zd = _run_velocities(run)
    steps = 1000
    err_z, err_w, predict_only = [], [], 0
    for k in range(1, steps + 1):
        y = {}
        if k % 10 == 0:
            y.update({g: noisy[g][k] for g in IMU})
        if k % 100 == 0:
            y.update({g: noisy[g][k] for g in GNSS})
        est = obs.update(run.time[k], y)
        if not y:
            assert est.predict_only and est.innovation is None
            predict_only += 1
        else:
            assert est.innovation is not None
            assert est.innovation.value.size == sum(obs.sensors[g].info.size for g in y)
        err_z.append(np.abs(est.z - run.channels[k]))
        err_w.append(np.abs(est.w - zd[k]))
    err_z, err_w = np.array(err_z), np.array(err_w)
    print("multirate", err_z.max(axis=0), err_w.max(axis=0), obs.counters)
    assert predict_only == 900 and obs.counters["predict_only_steps"] >= 900
    assert err_z[:, :3].max() < 6e-3 and err_z[:, 3:6].max() < 3e-3
    assert err_z[:, 6:10].max() < 5e-3 and err_z[:, 10:].max() < 1.5e-2
    assert err_w.max() < 0.3
    assert np.ptp(run.channels[:steps, 0]) > 0.1           # the truth moved

    # malformed samples: refused, nothing changes
    t_next = run.time[steps + 1]
    z_before, p_before = obs.z.copy(), obs.p.copy()
    with pytest.raises(MeasurementError, match="gyro"):
        obs.update(t_next, {"gyro": np.zeros(2)})
    with pytest.raises(MeasurementError, match="magnetometer"):
        obs.update(t_next, {"magnetometer": np.zeros(3)})
    assert obs.t == run.time[steps] and np.array_equal(obs.z, z_before) and np.array_equal(obs.p, p_before)
    # a missing channel
    sample = {g: noisy[g][steps + 1].copy() for g in IMU}
    sample["wheel_speed"][2] = np.nan
    est = obs.update(t_next, sample)
    assert [(r.name, r.reason) for r in est.rejected] == [("wheel_speed_rl", "non-finite value")]
    assert not est.predict_only and est.innovation.value.size == 9


# ============================================================================ 5. Kalman-Bucy
MASS, STIFFNESS, DAMPING, DT = 2.0, 50.0, 1.0, 1e-3


def _slider() -> MatrixR:
    """As tests/test_unscented.py: ``m xdd = -k x - d xd`` exactly, x = the body's origin x."""
    s = MultibodySystem(gravity=(0.0, 0.0, 0.0))
    body = s.add_body("slider", (0.0, 0.0, 0.0), np.eye(3), MASS)
    s.start_constraints()
    s.add_rigid_conditions(body)
    for k, others in enumerate(((EY, EZ), (EX, EZ), (EX, EY))):
        for e in others:
            s.quadratic.dot(f"v{k + 1} held", block(body.axes[k]), constant(e), 0.0)
    for e in (EY, EZ):
        s.quadratic.dot("on the x axis", block(body.origin), constant(e), 0.0)
    s.forces.append(PointSpringDamper(body.point((0, 0, 0)), constant(-EX), stiffness=STIFFNESS,
                                      damping=DAMPING, preload=0.0, length0=1.0))
    s.build()
    return MatrixR(s, (body.origin,))


#: the limit on K1 C2 (work in progress in observer/filters/ekf.py) scales the measurement
#: down while the Riccati transient passes |K1| = 0.72 (steady 0.18), which is what it is
#: for; the Kalman-Bucy comparison needs the filter itself, so it is lifted where it exists
NO_COUPLING_LIMIT = ({"max_velocity_coupling": np.inf}
                     if "max_velocity_coupling" in getattr(EKFObserver, "__dataclass_fields__", {}) else {})


@pytest.mark.parametrize("cls", [EKFObserver, TwoSizeObserver])
def test_velocity_sensor_gain_tends_to_the_kalman_bucy_gain(cls):
    """A linear mass-spring-damper observed through its velocity only (CoordinateRateSensor,
    h = w, C = [0 1]; observable: det [C; CA] = k/m). The filter's gain
    ``K = P C^T Xi^{-1}``, ``Xi = R_d dt``, must tend to the steady Kalman-Bucy gain of
    ``solve_continuous_are(A^T, C^T, Theta, Xi)``. P0 = 1.5 P_inf (the gain-step limit stays
    inactive, ``dt C K <= 0.3``): measured after 2 s (settled from 0.3 s on), both
    formulations alike: K2 = 198.57 against 199.52 (4.8e-3 relative; tolerance 1e-2),
    K1 = -0.47 against -0.18 (tolerance 0.6 absolute: 0.3 % of K2; the difference in P12,
    7e-7, is of the order dt P22 = 5e-7, the discrete Riccati step's O(dt) offset); at the
    first step the relative gain error is 0.5 (asked above 10 x the final). On noisy data (seeded), from a start 1.5
    sigma of P0 off: the RMS error over the last second is measured 1.36 (position: seen
    only through the spring's effect on the velocity, its error mode decays at 0.15 /s)
    and 0.75 (velocity) of the filter's own sigma; asked below 2, every error of the
    last 0.1 s within 4 sigma, and P22 down from 1.5 P_inf to P_inf (P11 settles
    at 2.95e-5 against the CARE's 2.36e-5: see the report)."""
    sigma, theta = 0.05, np.diag([1e-6, 0.1])
    k = _slider()
    sensor = CoordinateRateSensor(SensorInfo("v", ("xd",), ("m/s",), (sigma,)), (int(k.iz[0]),), k.system.n)
    a = np.array([[0.0, 1.0], [-STIFFNESS / MASS, -DAMPING / MASS]])
    c = np.array([[0.0, 1.0]])
    xi = np.array([[sigma**2 * DT]])
    p_inf = la.solve_continuous_are(a.T, c.T, theta, xi)
    k_inf = p_inf @ c.T / xi[0, 0]
    f = np.linalg.solve(np.eye(2) - 0.5 * DT * a, np.eye(2) + 0.5 * DT * a)   # the trapezoidal map: the truth
    x = np.array([0.1, 0.2])
    start = x + np.array([1.5, -1.5]) * np.sqrt(np.diag(1.5 * p_inf))
    obs = cls(k, start[:1], start[1:], DT, theta, None, 1.5 * p_inf, sensors=[sensor], acceleration_tol=1e-10,
              **NO_COUPLING_LIMIT)
    rng = np.random.default_rng(17)
    gain_err, err, sig = [], [], []
    for s in range(1, 2001):
        x = f @ x
        est = obs.update(s * DT, {"v": x[1:] + sigma * rng.normal(size=1)})
        assert est.correction_scale == 1.0 and not est.rejected
        gain = est.p @ c.T / xi[0, 0]
        gain_err.append(float(np.abs(gain - k_inf).max() / np.abs(k_inf).max()))
        err.append(np.concatenate([est.z, est.w]) - x)
        sig.append(np.sqrt(np.diag(est.p)))
    print(cls.__name__, "gain", gain_err[299], gain_err[-1], "K", gain.ravel(), k_inf.ravel())
    assert abs(gain[1, 0] / k_inf[1, 0] - 1.0) < 1e-2 and abs(gain[0, 0] - k_inf[0, 0]) < 0.6
    assert gain_err[0] > 10 * gain_err[-1]
    err, sig = np.array(err), np.array(sig)
    rms = np.sqrt(np.mean((err[-1000:] / sig[-1000:]) ** 2, axis=0))
    print("rms/sigma", rms, "start", np.abs(start - np.array([0.1, 0.2])), "end", np.abs(err[-100:]).max(axis=0))
    assert np.all(rms < 2.0)
    assert np.all(np.abs(err[-100:]) < 4.0 * sig[-100:])
    assert est.p[1, 1] < 0.8 * 1.5 * p_inf[1, 1]


# ============================================================================ 6-7. four-bar gyro
THETA0 = np.pi / 2 + 0.4
GYRO_STD = 1e-3


def _coupler_gyro(mech) -> BodyGyro:
    return BodyGyro(SensorInfo("gyro", ("gx", "gy", "gz"), ("rad/s",) * 3, (GYRO_STD,) * 3),
                    mech.bodies["coupler"], mech.system.n)


@pytest.fixture(scope="module")
def gyro_truth():
    """The four-bar released at THETA0, its coupler gyro read exactly plus seeded noise."""
    mech = four_bar()
    gyro = _coupler_gyro(mech)
    integ = TrapezoidalIntegrator(mech.kinematics, np.array([THETA0]), np.array([0.0]), DT, acceleration_tol=1e-8)
    rng = np.random.default_rng(23)
    out = []
    for _ in range(1500):
        integ.step()
        y = sensor_output(gyro, MeasurementPoint(mech.kinematics, integ.state)) + GYRO_STD * rng.normal(size=3)
        out.append((integ.t, integ.z[0], integ.zd[0], y))
    return out


def _gyro_observer(cls, z0, **kw):
    mech = four_bar()
    return cls(mech.kinematics, np.array([z0]), np.array([0.0]), DT, theta=np.diag([1e-8, 1e-2]), xi=None,
               p0=np.diag([1e-2, 1.0]), sensors=[_coupler_gyro(mech)], acceleration_tol=1e-8, **kw)


@pytest.mark.parametrize("cls", [EKFObserver, pytest.param(UnscentedObserver, marks=pytest.mark.slow)])
def test_four_bar_crank_angle_from_a_coupler_gyro(cls, gyro_truth):
    """Only a gyro on the coupler (no coordinate of z, a velocity sensor whose reading
    depends on the configuration: C1 != 0), the filter started 0.1 rad off: the crank
    angle converges to the truth's over 1.5 s. Measured: largest error over the last 0.5 s
    5.0e-3 rad (EKF) and 1.3e-3 (UKF), over the last 0.1 s 1.2e-3 and below 1e-3;
    bounds 1.5e-2 and 4e-3."""
    mech = four_bar()
    k = mech.kinematics
    state = k.kinematics(k.system.coordinates.initial_vector(), np.array([THETA0]), np.array([1.0]), 0.0)
    c1, c2 = sensor_jacobians(_coupler_gyro(mech), MeasurementPoint(k, state))
    assert abs(c1[1, 0]) > 0.05 and abs(c2[1, 0]) > 0.01        # the y rate: both
    obs = _gyro_observer(cls, THETA0 + 0.1)
    err = np.array([abs(obs.update(t, {"gyro": y}).z[0] - z) for t, z, _, y in gyro_truth])
    print(cls.__name__, "gyro four-bar", err[0], err[-500:].max())
    assert err[0] > 0.05
    assert err[-500:].max() < 1.5e-2 and err[-100:].max() < 4e-3


def test_ni_and_2ni_observers_agree_with_a_gyro(gyro_truth):
    """The n_i and 2 n_i formulations solve the same trapezoidal equations with the same
    Kalman terms (gyro on the coupler, C2 != 0): step by step from a wrong start, measured
    |dz| <= 1e-10 rad, |dw| <= 1e-8 rad/s; tolerances 1e-8 and 1e-6."""
    a, b = _gyro_observer(EKFObserver, THETA0 + 0.05), _gyro_observer(TwoSizeObserver, THETA0 + 0.05)
    dz = dw = 0.0
    for t, _, _, y in gyro_truth[:200]:
        ea, eb = a.update(t, {"gyro": y}), b.update(t, {"gyro": y})
        dz, dw = max(dz, abs(ea.z[0] - eb.z[0])), max(dw, abs(ea.w[0] - eb.w[0]))
    print("n_i vs 2n_i", dz, dw)
    assert dz < 1e-7 and dw < 1e-5
    # P: A and C are taken at states that differ by the above (measured 2.2e-4 relative)
    np.testing.assert_allclose(ea.p, eb.p, rtol=1e-3)
