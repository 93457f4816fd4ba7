"""Run the in-house car model (the paper's "model") and its observer, and record them as VehicleRuns.

The maneuver is given at call time: each step sets the car's inputs for its new instant
(:mod:`observer.car.inputs`) before the model or the observer steps. Every run records the
true values of every sensor of :func:`observer.car.sensors.car_sensors` in
``VehicleRun.sensors``.
"""

from __future__ import annotations

import time

import numpy as np
from threadpoolctl import threadpool_limits

from observer.car.inputs import InputError, InputSample, maneuver_inputs
from observer.car.model import CarModel, build_car
from observer.car.sensors import bias_states, car_sensors
from observer.integrator import NewtonError, TrapezoidalIntegrator
from observer.natural.matrix_r import KinematicState, PositionProblemError
from observer.sensors.measurement import MeasurementPoint, sensor_output
from observer.natural.statics import static_equilibrium
from vehicle.maneuver import Maneuver
from vehicle.measurements import cardan_angles
from vehicle.parameters import VehicleParameters
from vehicle.run import SimulationError, VehicleRun

#: steps the model run makes between two recordings (their states: about 2.7 MB)
MODEL_BLOCK_STEPS = 250


def model_static_state(car: CarModel, z_guess: np.ndarray | None = None) -> np.ndarray:
    """Independent coordinates of the car at rest on flat ground."""
    q0 = car.system.coordinates.initial_vector()
    z = q0[car.kinematics.iz] if z_guess is None else np.asarray(z_guess, dtype=float)
    state, _ = static_equilibrium(car.kinematics, z, car.static_free)
    return state.q[car.kinematics.iz]


class _Recorder:
    """Collects the VehicleRun arrays from kinematic states."""

    def __init__(self, car: CarModel, steps: int) -> None:
        self.car = car
        n = steps + 1
        self.time = np.empty(n)
        self.channels = np.empty((n, car.kinematics.n_independent))
        self.com = np.empty((n, 3))
        self.rot = np.empty((n, 3, 3))
        self.com_vel = np.empty((n, 3))
        self.com_acc = np.empty((n, 3))
        self.omega = np.empty((n, 3))
        self.tire = np.empty((n, 4, 3))
        self.wheel_omega = np.empty((n, 4, 3))
        self.spin_axis = np.empty((n, 4, 3))
        self.rack = np.empty(n)
        self.sensors = car_sensors(car)
        self.sensor_values = {name: np.empty((n, s.info.size)) for name, s in self.sensors.items()}
        self.k = 0

    def run(self, maneuver: Maneuver, dt: float, cpu: float, wall: float, newton: int, jacobians: int) -> VehicleRun:
        """The recorded arrays as a checked :class:`VehicleRun`."""
        t = self.time
        run = VehicleRun(
            time=t, channels=self.channels, com=self.com, cardan=cardan_angles(self.rot), chassis_rotation=self.rot,
            com_velocity=self.com_vel, com_acceleration=self.com_acc, chassis_angular_velocity=self.omega,
            tire_force=self.tire, wheel_angular_velocity=self.wheel_omega, rack=self.rack,
            rack_input=np.asarray(maneuver.rack_m.value(t)),
            torque_input=np.asarray(maneuver.rear_torque_N_m.value(t)),
            dt=dt, steps=len(t) - 1, cpu_time_s=cpu, wall_time_s=wall,
            newton_iterations=newton, jacobian_evaluations=jacobians, sensors=self.sensor_values,
            wheel_spin_axis=self.spin_axis,
        )
        run.check_finite()
        return run

    def record(self, state: KinematicState, z: np.ndarray, zdd: np.ndarray) -> None:
        car, k = self.car, self.k
        q, qd = state.q, state.qd
        qdd = state.r @ zdd + state.c
        chassis = car.chassis
        o, axes = chassis.origin, chassis.axes
        a = np.column_stack([q[s:s + 3] for s in axes])
        ad = np.column_stack([qd[s:s + 3] for s in axes])
        add = np.column_stack([qdd[s:s + 3] for s in axes])
        c = np.asarray(chassis.com_local)
        self.time[k] = state.t
        self.channels[k] = z
        self.com[k] = q[o:o + 3] + a @ c
        self.rot[k] = a
        self.com_vel[k] = qd[o:o + 3] + ad @ c
        self.com_acc[k] = qdd[o:o + 3] + add @ c
        self.omega[k] = chassis.angular_velocity(q, qd)
        for i, corner in enumerate(car.corners):
            self.tire[k, i] = corner.tire.evaluate(q, qd).force
            self.wheel_omega[k, i] = corner.wheel.angular_velocity(q, qd)
            self.spin_axis[k, i] = q[corner.spin_axis:corner.spin_axis + 3]
        r = car.rack.origin
        rack_rel = q[r:r + 3] - (q[o:o + 3] + a @ (np.asarray(car.params.rack.centre_m) - np.asarray(car.params.p1_m)))
        self.rack[k] = rack_rel @ a[:, 1]
        point = MeasurementPoint(car.kinematics, state, zdd)
        for name, sensor in self.sensors.items():
            self.sensor_values[name][k] = sensor_output(sensor, point)
        self.k += 1


def simulate_model(
    params: VehicleParameters,
    maneuver: Maneuver,
    dt: float = 1e-3,
    t_end: float | None = None,
    z0: np.ndarray | None = None,
    acceleration_tol: float | None = None,
    compiled: bool = True,
) -> VehicleRun:
    """The in-house model from rest (its static equilibrium, or ``z0``) over the maneuver.

    ``acceleration_tol``: Newton's tolerance on the accelerations, None for the integrator's
    default at ``dt`` (:func:`observer.trapezoidal.default_acceleration_tol`).
    ``compiled``: on the compiled kernels (default) or the numpy reference (:func:`build_car`).

    Raises
    ------
    SimulationError
        With the time and step, if Newton-Raphson or the position problem fails.
    """
    t_end = maneuver.t_end_s if t_end is None else float(t_end)
    if not (np.isfinite(dt) and 0.0 < dt <= 0.01):
        raise ValueError(f"time step dt = {dt!r} s must be in (0, 0.01]")
    if not (np.isfinite(t_end) and t_end >= dt):
        raise ValueError(f"t_end = {t_end!r} s must be at least one step ({dt} s)")
    maneuver.check_rack_travel(params.rack.travel_m)
    car = build_car(params, compiled=compiled)
    z_start = model_static_state(car) if z0 is None else np.asarray(z0, dtype=float)
    steps = int(round(t_end / dt))
    car.inputs.set(maneuver_inputs(maneuver, 0.0))
    # the model's matrices are small (95 x 95): multithreaded BLAS only adds overhead
    # (measured: 3x the CPU time with two OpenBLAS threads on two cores)
    # timed: the model's start and its steps with their inputs, not the recording of the run
    with threadpool_limits(limits=1, user_api="blas"):
        cpu0, wall0 = time.process_time(), time.perf_counter()
        integ = TrapezoidalIntegrator(car.kinematics, z_start, np.zeros(car.kinematics.n_independent), dt, acceleration_tol=acceleration_tol)
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
        rec = _Recorder(car, steps)
        rec.record(integ.state, integ.z, integ.zdd)

        def set_inputs(k: int, t: float) -> None:
            car.inputs.set(maneuver_inputs(maneuver, k * dt))     # at k dt (t: the sum of the steps)

        try:
            # the steps in blocks, each block recorded after it (untimed)
            for first in range(1, steps + 1, MODEL_BLOCK_STEPS):
                cpu0, wall0 = time.process_time(), time.perf_counter()
                block = integ.advance(min(MODEL_BLOCK_STEPS, steps + 1 - first), set_inputs)
                cpu, wall = cpu + time.process_time() - cpu0, wall + time.perf_counter() - wall0
                for i in range(block.t.size):
                    rec.record(block.state(i), block.z[i], block.zdd[i])
        except (NewtonError, PositionProblemError, np.linalg.LinAlgError, InputError) as exc:
            raise SimulationError(f"in-house model failed: {exc}") from exc
    return rec.run(maneuver, dt, cpu, wall, integ.counters["newton_iterations"],
                   integ.counters["tangent_evaluations"])


OBSERVER_FORMULATIONS = ("n_i", "2n_i")

#: the car observer's limits on the correction terms of Eq. (13) at the prediction,
#: |K1 Delta| in m/s (rad/s for the angles) and |K2 Delta| in m/s^2: far above what the
#: sensor noise asks for once P has settled; with the gain-step limit of the EKF they let
#: the observer converge from a start 5 cm high, 2 deg of roll off and 1 m/s too fast
#: (studies.sensor_faults, case wrong_start). Without any limit, or with limits 10 times
#: larger, the first corrections threw the suspensions about and the run failed within
#: 0.1 s.
CAR_MAX_CORRECTION_RATE = 10.0
CAR_MAX_CORRECTION_ACCELERATION = 500.0


def car_inputs_setter(car: CarModel, maneuver: Maneuver | None):
    """``set_inputs(t, u)`` for the car's observers: ``u`` an :class:`InputSample` at t, or
    None for the maneuver's exact inputs (``maneuver`` given) at t."""

    def set_inputs(t: float, u: InputSample | None) -> None:
        if u is None:
            if maneuver is None:
                raise InputError(f"no inputs given for t = {t:.6f} s and no maneuver to take them from")
            u = maneuver_inputs(maneuver, t)
        elif not isinstance(u, InputSample):
            raise InputError(f"inputs at t = {t:.6f} s must be an InputSample, got {type(u).__name__}")
        elif abs(u.t - t) > 1e-9 * max(1.0, abs(t)):
            raise InputError(f"inputs stamped t = {u.t!r} s given for the update at t = {t!r} s")
        car.inputs.set(u)

    return set_inputs


def car_observer(params: VehicleParameters, maneuver: Maneuver | None, dt: float, t0: float = 0.0,
                 covariances=None, z0: np.ndarray | None = None, formulation: str = "n_i",
                 w0: np.ndarray | None = None, sensors: tuple[str, ...] = ("paper",), gnss: str = "rtk",
                 u0: InputSample | None = None, estimate_bias: tuple[str, ...] = (), compiled: bool = True,
                 **options):
    """The car's EKF observer, ready for ``update(t, y, u)`` (the online entry point).

    The model of ``params`` (the +100 kg car for the paper's study) at rest in its own
    static equilibrium, or at ``z0`` with velocities ``w0`` (default zero; see
    :func:`observer.car.perturbed_start.perturbed_start` for a displaced start), at ``t0``,
    with ``covariances`` (default :class:`~observer.car.covariances.ObserverCovariances` for
    ``dt``: Theta, P0 and the paper channels' noise).

    ``sensors``: the sensor groups that correct it (:func:`observer.car.sensors.car_sensors`,
    GNSS noise of grade ``gnss``); a sample is ``{group: values}`` (an array for a single
    group). ``u``: an :class:`~observer.car.inputs.InputSample` at t, or None for the exact
    inputs of ``maneuver`` (which may then not be None); ``u0`` the inputs at ``t0``
    (default: the maneuver's, or zero). ``estimate_bias``: sensor groups whose offsets
    the observer estimates (:func:`observer.car.sensors.bias_states`; with
    ``measurement="discrete"``).

    ``compiled``: the model on the compiled kernels (default) or the numpy reference
    (:func:`~observer.car.model.build_car`).

    ``formulation``: ``"n_i"`` (Eq. 19, :class:`~observer.filters.ekf.EKFObserver`) or ``"2n_i"``
    (:class:`~observer.filters.ekf.TwoSizeObserver`); ``options`` go to it (``gate``,
    ``acceleration_tol``, ...). Returns ``(car, observer)``; each update runs with one BLAS
    thread.
    """
    from observer.car.covariances import ObserverCovariances
    from observer.filters.ekf import EKFObserver, TwoSizeObserver

    observers = {"n_i": EKFObserver, "2n_i": TwoSizeObserver}
    if formulation not in observers:
        raise ValueError(f"formulation = {formulation!r}: use one of {OBSERVER_FORMULATIONS}")
    cov = covariances or ObserverCovariances(dt=dt)
    car = build_car(params, compiled=compiled)
    table = car_sensors(car, gnss, paper_std=np.asarray(cov.sensor_std) * np.sqrt(cov.xi_scale),
                        estimated_bias=estimate_bias)
    if estimate_bias:
        options = {"biases": bias_states(car, estimate_bias), **options}
    unknown = [g for g in sensors if g not in table]
    if unknown or not sensors:
        raise ValueError(f"sensors = {tuple(sensors)!r}: use groups of {tuple(table)}")
    set_inputs = car_inputs_setter(car, maneuver)
    if u0 is None:
        u0 = maneuver_inputs(maneuver, t0) if maneuver is not None else InputSample(float(t0), 0.0, 0.0, 0.0, 0.0)
    # the static equilibrium is solved at t = 0
    car.inputs.set(maneuver_inputs(maneuver, 0.0) if maneuver is not None else InputSample(0.0, 0.0, 0.0, 0.0, 0.0))
    z_start = model_static_state(car) if z0 is None else np.asarray(z0, dtype=float)
    w_start = np.zeros(len(z_start)) if w0 is None else np.asarray(w0, dtype=float)
    if z_start.shape != (car.kinematics.n_independent,) or w_start.shape != z_start.shape:
        raise ValueError(f"z0 and w0 need {car.kinematics.n_independent} values each, "
                         f"got shapes {z_start.shape} and {w_start.shape}")
    options = {"max_correction_rate": CAR_MAX_CORRECTION_RATE,
               "max_correction_acceleration": CAR_MAX_CORRECTION_ACCELERATION, **options}
    car.inputs.set(u0)
    obs = observers[formulation](car.kinematics, z_start, w_start, dt, cov.theta, None, cov.p0, t0=t0,
                                 sensors=[table[g] for g in sensors], set_inputs=set_inputs, **options)
    return car, obs


def simulate_observer(
    params: VehicleParameters,
    maneuver: Maneuver,
    measurements: VehicleRun,
    covariances=None,
    z0: np.ndarray | None = None,
    formulation: str = "n_i",
    w0: np.ndarray | None = None,
    **options,
) -> tuple[VehicleRun, dict]:
    """The paper's "observer": the model corrected by the EKF with the 14 measured channels.

    ``measurements`` is a recorded run (the prototype's); its channels at t_1, t_2, ... are
    fed one by one through :meth:`observer.filters.ekf.EKFObserver.update`. The observer starts
    from the model's own static equilibrium (or ``z0``) at rest; see :func:`car_observer`.
    Returns the estimated run and the counters.
    """
    steps = len(measurements.time) - 1
    with threadpool_limits(limits=1, user_api="blas"):
        # as for the model: building the car and its static equilibrium is not timed
        car, obs = car_observer(params, maneuver, measurements.dt, float(measurements.time[0]), covariances, z0,
                                formulation, w0, **options)
        rec = _Recorder(car, steps)
        rec.record(obs.state, obs.z, obs.dw)
        cpu = wall = 0.0      # timed: the updates, not the recording of the run
        try:
            for k in range(1, steps + 1):
                cpu0, wall0 = time.process_time(), time.perf_counter()
                obs.update(float(measurements.time[k]), measurements.channels[k])
                obs.run_deferred()       # the update's deferred work, as an online loop makes it
                cpu, wall = cpu + time.process_time() - cpu0, wall + time.perf_counter() - wall0
                rec.record(obs.state, obs.z, obs.dw)
        except (NewtonError, PositionProblemError, np.linalg.LinAlgError, InputError) as exc:
            raise SimulationError(f"observer failed: {exc}") from exc
    run = rec.run(maneuver, measurements.dt, cpu, wall, obs.counters["newton_iterations"],
                  obs.counters["tangent_evaluations"])
    return run, dict(obs.counters)
