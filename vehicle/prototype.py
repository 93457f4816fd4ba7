"""The "prototype": the car simulated in Exudyn, playing the real car of the paper.

The only module of the project that imports ``exudyn``. Topology (paper Section 2, the
same as the in-house model's):

* chassis, a rigid body;
* steering rack, a rigid body on a prismatic joint along the chassis y axis, driven
  kinematically by the maneuver's rack displacement (``ObjectConnectorCoordinate``);
* front McPherson corners: knuckle (rigid body); lower arm = two massless distance links
  from its chassis pivots to the ball joint; strut = generic joint that keeps the chassis
  top mount on the knuckle's strut axis (two constrained translations); tie rod = massless
  distance link rack - steering arm; spring-damper along the strut;
* rear five-link corners: knuckle guided by five massless distance links; coil-over;
* wheels on revolute joints to their knuckles;
* anti-roll bars: linear springs on the difference of the left and right suspension
  distances (spring lengths), acting along the spring lines;
* tires: the law of :mod:`vehicle.tire`, applied by a rigid-body spring-damper connector
  between the ground and each wheel whose force/torque user function evaluates it (the
  connector's arguments carry the wheel's pose and velocity, so no model query happens in
  the user function; Exudyn differentiates it numerically for the Jacobian);
* traction/braking torque on each rear wheel about its spin axis, reacted by the chassis
  (a driveline), applied by a connector chassis -> wheel.

The connector user functions (tires, drive) are Python callbacks evaluated in every Newton
iteration: they read only their own arguments (about 2 us for the tire law). Exudyn's
symbolic user functions, which run in C++, were measured 16 times slower on this law
(18.1 s against 1.1 s for 2 s of maneuver): their expression trees re-evaluate every
shared sub-expression, and the tire law shares many.

Time-only inputs (rack displacement, torque) are set once per step in a pre-step user
function at the step's end time, which is exact for the implicit integrator.
The 14 dynamic degrees of freedom are those of the paper; the rack's is driven.

The car's sensors (``vehicle.measurements.SENSOR_CHANNELS``: accelerometer and gyro at the
IMU, wheel speeds, rack, springs, GNSS antenna position and velocity) are Exudyn sensors
(:meth:`Prototype._build_car_sensors`); the run carries them in ``VehicleRun.sensors``.

Ctrl-C during a solve: Exudyn catches a ``KeyboardInterrupt`` raised inside a Python user
function (Python raises it in whichever callback runs when SIGINT arrives: tire, drive,
anti-roll bar, pre-step) and turns it into a failed solve, a ``RuntimeError`` "Error in
Python USER FUNCTION ...: KeyboardInterrupt", after printing "DYNAMIC SOLVER FAILED" (the
studies exited with code 2 and a solver error). So while Exudyn solves
(:func:`_interrupt_after_solve`), SIGINT only sets a flag; the pre-step function returns
False on it, which makes Exudyn stop after the current step, and the ``KeyboardInterrupt``
is raised once the solver has returned.
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import exudyn as exu
import numpy as np
from exudyn.utilities import (
    MarkerBodiesRelativeTranslationCoordinate,
    MarkerBodyRigid,
    MarkerNodeCoordinate,
    NodePointGround,
    ObjectConnectorCoordinate,
    ObjectConnectorRigidBodySpringDamper,
    RigidBodyInertia,
    SensorBody,
    SensorMarker,
    SensorObject,
)

from vehicle.frames import frame_with_y_axis
from vehicle.maneuver import Maneuver
from vehicle.measurements import CORNERS, SENSOR_CHANNELS, cardan_angles, relative_spin_angle
from vehicle.parameters import RigidBodyData, VehicleParameters, mirror, mirror_axis
from vehicle.run import SimulationError, VehicleRun
from vehicle.tire import FLOAT_MATH, tire_expressions

_OV = exu.OutputVariableType


@dataclass(frozen=True)
class SolverOptions:
    """Exudyn integrator settings of the prototype."""

    spectral_radius: float = 0.8            # generalized-alpha rho_inf; 0.9 failed at dt = 2 ms (t = 11.6 s)
    newton_relative_tolerance: float = 1e-8
    newton_absolute_tolerance: float = 1e-8
    modified_newton: bool = True


def _column_y(rotation, sin: Callable, cos: Callable) -> tuple:
    """Second column of ``Rx(r0) Ry(r1) Rz(r2)`` (Exudyn's Tait-Bryan xyz ``rotation``)."""
    s0, c0 = sin(rotation[0]), cos(rotation[0])
    s1, c1 = sin(rotation[1]), cos(rotation[1])
    s2, c2 = sin(rotation[2]), cos(rotation[2])
    return (-c1 * s2, c0 * c2 - s0 * s1 * s2, s0 * c2 + c0 * s1 * s2)


@dataclass
class _StopRequest:
    """Set by SIGINT during a solve (see :func:`_interrupt_after_solve`)."""

    requested: bool = False


@contextlib.contextmanager
def _interrupt_after_solve(stop: _StopRequest) -> Iterator[None]:
    """Defer Ctrl-C to the end of the block: SIGINT sets ``stop.requested``, and on leaving
    the block a ``KeyboardInterrupt`` is raised if it came (it supersedes an error of the
    stopped solve). Python's default SIGINT handler only: another handler, or a block run
    outside the main thread, is left as it is."""
    stop.requested = False
    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield
        return

    def on_sigint(signum: int, frame) -> None:
        stop.requested = True

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if stop.requested:
            raise KeyboardInterrupt    # the interrupt wins over an error of the stopped solve


@dataclass
class _TimeInput:
    """A time-only input, set once per step by the pre-step function."""

    value: float = 0.0


@dataclass
class _Corner:
    name: str
    centre: np.ndarray
    knuckle: int
    wheel: int
    spring: int
    wheel_frame: np.ndarray
    knuckle_com: np.ndarray
    tire: int = -1
    spring_points: tuple[np.ndarray, np.ndarray] = (np.zeros(3), np.zeros(3))
    spring_length0: float = 0.0


@dataclass
class Prototype:
    """The Exudyn car, built from parameters and a maneuver; call :meth:`simulate`.

    Parameters
    ----------
    params
        Car parameters (``load_parameters()``).
    maneuver
        Inputs (``load_maneuver()``).
    dt
        Fixed time step, s.
    options
        Integrator settings.
    """

    params: VehicleParameters
    maneuver: Maneuver
    dt: float = 1e-3
    options: SolverOptions = field(default_factory=SolverOptions)
    # Euler parameters: with rotation-vector (Lie group) nodes the spinning wheels made
    # Newton fail at t = 3.04 s of the default maneuver
    node_type: exu.NodeType = exu.NodeType.RotationEulerParameters
    steering: Callable[[float, Prototype], float] | None = None

    def __post_init__(self) -> None:
        if not (np.isfinite(self.dt) and 0.0 < self.dt <= 0.01):
            raise ValueError(f"time step dt = {self.dt!r} s must be in (0, 0.01]")
        self.maneuver.check_rack_travel(self.params.rack.travel_m)
        self._drive_torque = _TimeInput()
        self.system_container = exu.SystemContainer()
        self.mbs = self.system_container.AddSystem()
        self._corners: list[_Corner] = []
        self._static_phase = False
        self._stop = _StopRequest()
        self.static_lock_force_N = float("nan")
        self.commanded_rack: list[tuple[float, float]] = []
        self._sensors: dict[str, int] = {}
        self._build()

    # ---------------------------------------------------------------------------------
    # building
    # ---------------------------------------------------------------------------------
    def _to_ground(self, design_point) -> np.ndarray:
        """Design-frame point at t = 0 in the ground frame."""
        return np.asarray(design_point, dtype=float) + np.array([0.0, 0.0, self.params.ride_height_m])

    def _body(self, name: str, data: RigidBodyData, frame: np.ndarray | None = None) -> int:
        frame = np.eye(3) if frame is None else frame
        inertia = RigidBodyInertia(
            mass=data.mass_kg, inertiaTensor=frame.T @ np.asarray(data.inertia_kg_m2) @ frame
        )
        return self.mbs.CreateRigidBody(
            name=name,
            inertia=inertia,
            referencePosition=self._to_ground(data.com_m),
            referenceRotationMatrix=frame,
            gravity=[0.0, 0.0, -self.params.gravity_m_per_s2],
            nodeType=self.node_type,
        )

    def _build(self) -> None:
        p = self.params
        mbs = self.mbs
        self.ground = mbs.CreateGround()
        self.chassis = self._body("chassis", p.chassis)
        self._chassis_com = np.asarray(p.chassis.com_m)
        rack_data = RigidBodyData(p.rack.mass_kg, p.rack.centre_m, p.rack.inertia_kg_m2)
        self.rack = self._body("rack", rack_data)
        mbs.CreatePrismaticJoint(
            itemNumbers=[self.chassis, self.rack],
            position=self._to_ground(p.rack.centre_m),
            axis=[0.0, 1.0, 0.0],
            show=False,
        )
        # rheonomic driver: rack displacement relative to the chassis = s(t)
        ground_node = mbs.AddNode(NodePointGround())
        m_ground_coord = mbs.AddMarker(MarkerNodeCoordinate(nodeNumber=ground_node, coordinate=0))
        m_rack_coord = mbs.AddMarker(
            MarkerBodiesRelativeTranslationCoordinate(
                bodyNumbers=[self.chassis, self.rack],
                localPosition0=list(np.asarray(p.rack.centre_m) - self._chassis_com),
                localPosition1=[0.0, 0.0, 0.0],
                axis0=[0.0, 1.0, 0.0],
            )
        )
        self.rack_driver = mbs.AddObject(
            ObjectConnectorCoordinate(
                markerNumbers=[m_ground_coord, m_rack_coord],
                offset=self.maneuver.rack(0.0),
            )
        )
        self._sensors["rack"] = mbs.AddSensor(
            SensorMarker(markerNumber=m_rack_coord, outputVariableType=_OV.Coordinates, storeInternal=True)
        )
        for side in ("l", "r"):
            self._build_front(side)
        for side in ("l", "r"):
            self._build_rear(side)
        self._build_anti_roll_bars()
        for corner in self._corners:
            self._build_tire(corner)
        self._build_drive()
        self._build_sensors()
        self._locks = self._static_locks()
        for lock in self._locks:
            mbs.SetObjectParameter(lock, "activeConnector", False)
        mbs.SetPreStepUserFunction(self._pre_step)
        mbs.Assemble()

    def _side(self, point, side: str) -> np.ndarray:
        return np.asarray(point if side == "l" else mirror(point), dtype=float)

    def _wheel_body(self, name: str, corner_data, side: str) -> tuple[int, np.ndarray]:
        axis = np.asarray(corner_data.spin_axis if side == "l" else mirror_axis(corner_data.spin_axis))
        frame = frame_with_y_axis(axis)
        w = corner_data.wheel
        inertia = RigidBodyInertia(
            mass=w.mass_kg,
            inertiaTensor=np.diag(
                [w.transverse_inertia_kg_m2, w.spin_inertia_kg_m2, w.transverse_inertia_kg_m2]
            ),
        )
        centre = self._side(corner_data.wheel_centre_m, side)
        body = self.mbs.CreateRigidBody(
            name=name,
            inertia=inertia,
            referencePosition=self._to_ground(centre),
            referenceRotationMatrix=frame,
            gravity=[0.0, 0.0, -self.params.gravity_m_per_s2],
            nodeType=self.node_type,
        )
        return body, frame

    def _knuckle_body(self, name: str, corner_data, side: str) -> tuple[int, np.ndarray]:
        k = corner_data.knuckle
        if side == "l":
            data = k
        else:
            mirror_m = np.diag([1.0, -1.0, 1.0])
            inertia = mirror_m @ np.asarray(k.inertia_kg_m2) @ mirror_m
            data = RigidBodyData(k.mass_kg, mirror(k.com_m), tuple(map(tuple, inertia)))
        return self._body(name, data), np.asarray(data.com_m)

    def _local(self, design_point, com: np.ndarray) -> list[float]:
        return list(np.asarray(design_point, dtype=float) - com)

    def _distance_link(self, body0: int, com0: np.ndarray, point0, body1: int, com1: np.ndarray, point1) -> None:
        self.mbs.CreateDistanceConstraint(
            itemNumbers=[body0, body1],
            localPosition0=self._local(point0, com0),
            localPosition1=self._local(point1, com1),
            distance=None,
            show=False,
        )

    def _spring(self, knuckle: int, knuckle_com: np.ndarray, top, lower, data) -> int:
        length = float(np.linalg.norm(np.subtract(top, lower)))
        return self.mbs.CreateSpringDamper(
            itemNumbers=[self.chassis, knuckle],
            localPosition0=self._local(top, self._chassis_com),
            localPosition1=self._local(lower, knuckle_com),
            referenceLength=length,
            stiffness=data.stiffness_N_per_m,
            damping=data.damping_N_s_per_m,
            force=-data.preload_N,  # Exudyn: f > 0 is tension
            show=False,
        )

    def _wheel_joint(self, knuckle: int, wheel: int, centre: np.ndarray, axis: np.ndarray) -> None:
        self.mbs.CreateRevoluteJoint(
            itemNumbers=[knuckle, wheel], position=self._to_ground(centre), axis=list(axis), show=False
        )

    def _build_front(self, side: str) -> None:
        c = self.params.front
        pt = {name: self._side(getattr(c, name), side) for name in (
            "wheel_centre_m", "lower_arm_front_pivot_m", "lower_arm_rear_pivot_m", "ball_joint_m",
            "strut_top_m", "strut_lower_m", "tie_rod_inner_m", "tie_rod_outer_m")}
        knuckle, kcom = self._knuckle_body(f"knuckle_f{side}", c, side)
        wheel, frame = self._wheel_body(f"wheel_f{side}", c, side)
        self._wheel_joint(knuckle, wheel, pt["wheel_centre_m"], frame[:, 1])
        ccom = self._chassis_com
        for pivot in ("lower_arm_front_pivot_m", "lower_arm_rear_pivot_m"):
            self._distance_link(self.chassis, ccom, pt[pivot], knuckle, kcom, pt["ball_joint_m"])
        # strut: the chassis top mount stays on the knuckle's strut axis (x, y of J0 locked)
        axis = pt["strut_top_m"] - pt["strut_lower_m"]
        axis /= np.linalg.norm(axis)
        strut_frame = frame_with_y_axis(axis) @ np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
        assert np.allclose(strut_frame[:, 2], axis)
        self.mbs.CreateGenericJoint(
            itemNumbers=[knuckle, self.chassis],
            position=self._to_ground(pt["strut_top_m"]),
            rotationMatrixAxes=strut_frame,
            constrainedAxes=[1, 1, 0, 0, 0, 0],
            show=False,
        )
        rack_com = np.asarray(self.params.rack.centre_m)
        self._distance_link(self.rack, rack_com, pt["tie_rod_inner_m"], knuckle, kcom, pt["tie_rod_outer_m"])
        points = (pt["strut_top_m"], pt["strut_lower_m"])
        spring = self._spring(knuckle, kcom, *points, c.spring)
        self._corners.append(_Corner(f"f{side}", pt["wheel_centre_m"], knuckle, wheel, spring, frame, kcom,
                                     spring_points=points, spring_length0=float(np.linalg.norm(points[0] - points[1]))))

    def _build_rear(self, side: str) -> None:
        c = self.params.rear
        knuckle, kcom = self._knuckle_body(f"knuckle_r{side}", c, side)
        wheel, frame = self._wheel_body(f"wheel_r{side}", c, side)
        centre = self._side(c.wheel_centre_m, side)
        self._wheel_joint(knuckle, wheel, centre, frame[:, 1])
        for chassis_point, knuckle_point in c.links:
            self._distance_link(
                self.chassis, self._chassis_com, self._side(chassis_point, side),
                knuckle, kcom, self._side(knuckle_point, side),
            )
        points = (self._side(c.spring_top_m, side), self._side(c.spring_lower_m, side))
        spring = self._spring(knuckle, kcom, *points, c.spring)
        self._corners.append(_Corner(f"r{side}", centre, knuckle, wheel, spring, frame, kcom,
                                     spring_points=points, spring_length0=float(np.linalg.norm(points[0] - points[1]))))

    def _build_anti_roll_bars(self) -> None:
        """``V = k/2 (d_l - d_r)^2`` on the two spring lengths of an axle.

        One force-only spring-damper per corner, on the same points as the suspension
        spring, whose user function returns the bar's tension ``k (d_this - d_other)``; it
        reads the other side's current length, so the force is exact at every Newton
        iterate (only the cross-coupling is missing from the Jacobian).
        """
        by_name = {c.name: c for c in self._corners}
        for axle, data in (("f", self.params.front), ("r", self.params.rear)):
            k = data.anti_roll_bar_N_per_m
            pair = (by_name[f"{axle}l"], by_name[f"{axle}r"])
            for this, other in (pair, pair[::-1]):
                def bar(mbs, t, item, delta_length, delta_length_t, stiffness, damping, force,
                        this=this, other=other, k=k):
                    d_this = this.spring_length0 + delta_length
                    return k * (d_this - mbs.GetObjectOutput(other.spring, _OV.Distance))

                top, lower = this.spring_points
                self.mbs.CreateSpringDamper(
                    itemNumbers=[self.chassis, this.knuckle],
                    localPosition0=self._local(top, self._chassis_com),
                    localPosition1=self._local(lower, this.knuckle_com),
                    referenceLength=this.spring_length0, stiffness=0.0, damping=0.0,
                    springForceUserFunction=bar, show=False,
                )

    def _build_tire(self, corner: _Corner) -> None:
        tire = self.params.tire
        sin, cos = math.sin, math.cos

        def wheel_wrench(mbs, t, item, displacement, rotation, velocity, omega, k, d, rj0, rj1, offset):
            # marker 0: ground frame, so the arguments are the wheel's global pose and
            # velocities; the wheel frame's local y is its spin axis
            axle = _column_y(rotation, sin, cos)
            f, m, *_ = tire_expressions(displacement, velocity, axle, omega, tire, FLOAT_MATH)
            # the connector applies minus its value to marker 1 (the wheel)
            return [-f[0], -f[1], -f[2], -m[0], -m[1], -m[2]]

        m_ground = self.mbs.AddMarker(MarkerBodyRigid(bodyNumber=self.ground, localPosition=[0.0, 0.0, 0.0]))
        m_wheel = self.mbs.AddMarker(MarkerBodyRigid(bodyNumber=corner.wheel, localPosition=[0.0, 0.0, 0.0]))
        corner.tire = self.mbs.AddObject(
            ObjectConnectorRigidBodySpringDamper(
                markerNumbers=[m_ground, m_wheel],
                springForceTorqueUserFunction=wheel_wrench,
            )
        )

    def _build_drive(self) -> None:
        """Torque T(t) on each rear wheel about its spin axis, -T on the chassis.

        A connector chassis -> wheel whose user function returns the torque about the
        wheel's spin axis, expressed in the chassis frame (its ``rotation`` argument is the
        wheel's orientation relative to the chassis): the driveline reaction goes into the
        body, as through a differential and half shafts, and the pair is exactly balanced.
        """
        torque = self._drive_torque

        def drive(mbs, t, item, displacement, rotation, velocity, omega, k, d, rj0, rj1, offset):
            axle = _column_y(rotation, math.sin, math.cos)
            value = torque.value
            return [0.0, 0.0, 0.0, -value * axle[0], -value * axle[1], -value * axle[2]]

        for corner in self._corners:
            if corner.name.startswith("r"):
                m_chassis = self.mbs.AddMarker(MarkerBodyRigid(
                    bodyNumber=self.chassis, localPosition=self._local(corner.centre, self._chassis_com)))
                m_wheel = self.mbs.AddMarker(MarkerBodyRigid(bodyNumber=corner.wheel, localPosition=[0.0, 0.0, 0.0]))
                self.mbs.AddObject(ObjectConnectorRigidBodySpringDamper(
                    markerNumbers=[m_chassis, m_wheel],
                    springForceTorqueUserFunction=drive,
                ))

    def _pre_step(self, mbs, t: float) -> bool:
        """Set the time-only inputs at the end time ``t`` of the step being solved.

        The static solver calls it too, with its load-step "time": it gets t = 0 inputs.
        Returns False (Exudyn stops after this step) once Ctrl-C has been pressed.
        """
        if self._static_phase:
            t = 0.0
        if self.steering is None or self._static_phase:
            rack = self.maneuver.rack(t)
        else:
            rack = float(np.clip(self.steering(t, self), -self.params.rack.travel_m, self.params.rack.travel_m))
            self.commanded_rack.append((t, rack))
        mbs.SetObjectParameter(self.rack_driver, "offset", rack)
        self._drive_torque.value = self.maneuver.torque(t)
        return not self._stop.requested

    def _build_sensors(self) -> None:
        mbs, s = self.mbs, self._sensors

        def add(key: str, sensor) -> None:
            s[key] = mbs.AddSensor(sensor)

        add("p1", SensorBody(bodyNumber=self.chassis, localPosition=self._local(self.params.p1_m, self._chassis_com),
                             outputVariableType=_OV.Position, storeInternal=True))
        add("com", SensorBody(bodyNumber=self.chassis, outputVariableType=_OV.Position, storeInternal=True))
        add("chassis_rot", SensorBody(bodyNumber=self.chassis, outputVariableType=_OV.RotationMatrix, storeInternal=True))
        add("com_vel", SensorBody(bodyNumber=self.chassis, outputVariableType=_OV.Velocity, storeInternal=True))
        add("com_acc", SensorBody(bodyNumber=self.chassis, outputVariableType=_OV.Acceleration, storeInternal=True))
        add("chassis_omega", SensorBody(bodyNumber=self.chassis, outputVariableType=_OV.AngularVelocity, storeInternal=True))
        for c in self._corners:
            add(f"spring_{c.name}", SensorObject(objectNumber=c.spring, outputVariableType=_OV.Distance, storeInternal=True))
            add(f"wheel_rot_{c.name}", SensorBody(bodyNumber=c.wheel, outputVariableType=_OV.RotationMatrix, storeInternal=True))
            add(f"knuckle_rot_{c.name}", SensorBody(bodyNumber=c.knuckle, outputVariableType=_OV.RotationMatrix, storeInternal=True))
            add(f"tire_{c.name}", SensorObject(objectNumber=c.tire, outputVariableType=_OV.ForceLocal, storeInternal=True))
            add(f"wheel_omega_{c.name}", SensorBody(bodyNumber=c.wheel, outputVariableType=_OV.AngularVelocity, storeInternal=True))
        self._build_car_sensors()

    def _build_car_sensors(self) -> None:
        """The sensors a car carries (``vehicle.measurements.SENSOR_CHANNELS``), as Exudyn sensors.

        Mounting points ``params.sensors.imu_m`` and ``params.sensors.gnss_antenna_m`` are
        design-frame points; the chassis body's reference frame is the design frame's axes
        at its CoM, so their local positions are ``r = point - chassis.com_m``.

        * ``imu_acc``: ``SensorBody(chassis, r_imu, AccelerationLocal)``, ``A^T a_P``;
        * ``gyro``: ``SensorBody(chassis, AngularVelocityLocal)``, ``A^T omega``;
        * ``gnss_pos``, ``gnss_vel``: ``SensorBody(chassis, r_gnss, Position | Velocity)``,
          ground frame;
        * ``knuckle_omega_<corner>``: ``SensorBody(knuckle, AngularVelocity)``, ground
          frame; with the wheel's (``wheel_omega_<corner>``, ground frame) and its
          rotation matrix (``wheel_rot_<corner>``) it gives the spin rate relative to the
          knuckle in :meth:`_car_sensor_values`.

        The rack (``rack``: ``SensorMarker`` ``Coordinates`` of the chassis-rack relative
        translation marker) and the springs (``spring_<corner>``: ``SensorObject``
        ``Distance``) are sensed already.
        """
        mbs, s, mount = self.mbs, self._sensors, self.params.sensors
        r_imu = self._local(mount.imu_m, self._chassis_com)
        r_gnss = self._local(mount.gnss_antenna_m, self._chassis_com)
        s["imu_acc"] = mbs.AddSensor(SensorBody(bodyNumber=self.chassis, localPosition=r_imu,
                                                outputVariableType=_OV.AccelerationLocal, storeInternal=True))
        s["gyro"] = mbs.AddSensor(SensorBody(bodyNumber=self.chassis, outputVariableType=_OV.AngularVelocityLocal,
                                             storeInternal=True))
        s["gnss_pos"] = mbs.AddSensor(SensorBody(bodyNumber=self.chassis, localPosition=r_gnss,
                                                 outputVariableType=_OV.Position, storeInternal=True))
        s["gnss_vel"] = mbs.AddSensor(SensorBody(bodyNumber=self.chassis, localPosition=r_gnss,
                                                 outputVariableType=_OV.Velocity, storeInternal=True))
        for c in self._corners:
            s[f"knuckle_omega_{c.name}"] = mbs.AddSensor(SensorBody(
                bodyNumber=c.knuckle, outputVariableType=_OV.AngularVelocity, storeInternal=True))

    # ---------------------------------------------------------------------------------
    # analysis
    # ---------------------------------------------------------------------------------
    def chassis_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Current chassis CoM position, rotation matrix and CoM velocity (ground frame)."""
        get = self.mbs.GetSensorValues
        return (
            np.asarray(get(self._sensors["com"])),
            np.asarray(get(self._sensors["chassis_rot"])).reshape(3, 3),
            np.asarray(get(self._sensors["com_vel"])),
        )

    def degrees_of_freedom(self) -> dict[str, int]:
        """Exudyn's own count: ``ComputeSystemDegreeOfFreedom`` on the assembled system.

        ``constraints`` counts the joint equations only: Exudyn's algebraic equations less
        the unused ones that generic joints reserve ("pure" AE) and less one Euler-parameter
        normalization per rigid body, when Euler parameters are the rotation coordinates.
        """
        info = self.mbs.ComputeSystemDegreeOfFreedom(verbose=False)
        bodies = 2 + 2 * len(self._corners)   # chassis, rack, knuckles, wheels
        normalizations = bodies if self.node_type == exu.NodeType.RotationEulerParameters else 0
        return {
            "dof": int(info["degreeOfFreedom"]),
            "redundant_constraints": int(info["redundantConstraints"]),
            "bodies": bodies,
            "ode2_coordinates": int(info["nODE2"]),
            "constraints": int(info["nAE"]) - int(info["nPureAE"]) - normalizations,
        }

    def _settings(self, t_end: float) -> exu.SimulationSettings:
        ss = exu.SimulationSettings()
        steps = int(round(t_end / self.dt))
        ss.timeIntegration.numberOfSteps = steps
        ss.timeIntegration.endTime = steps * self.dt
        ss.timeIntegration.adaptiveStep = False
        ss.timeIntegration.verboseMode = 0
        ss.timeIntegration.generalizedAlpha.spectralRadius = self.options.spectral_radius
        ss.timeIntegration.newton.useModifiedNewton = self.options.modified_newton
        ss.timeIntegration.newton.relativeTolerance = self.options.newton_relative_tolerance
        ss.timeIntegration.newton.absoluteTolerance = self.options.newton_absolute_tolerance
        ss.solution.file.write = False
        ss.solution.sensors.writePeriod = self.dt
        ss.show.computationTime = False
        ss.show.statistics = False
        return ss

    def _static_locks(self) -> list[int]:
        """Springs on the neutral directions of the static problem (see :meth:`solve_static`)."""
        k_lin, k_rot = 1e6, 1e6
        locks = []
        m_ground = self.mbs.AddMarker(
            MarkerBodyRigid(bodyNumber=self.ground, localPosition=list(self._to_ground(self._chassis_com)))
        )
        m_chassis = self.mbs.AddMarker(MarkerBodyRigid(bodyNumber=self.chassis, localPosition=[0.0, 0.0, 0.0]))
        locks.append(self.mbs.AddObject(ObjectConnectorRigidBodySpringDamper(
            markerNumbers=[m_ground, m_chassis],
            stiffness=np.diag([k_lin, k_lin, 0.0, 0.0, 0.0, k_rot]),
        )))
        for corner in self._corners:
            m_knuckle = self.mbs.AddMarker(MarkerBodyRigid(
                bodyNumber=corner.knuckle, localPosition=list(self._local(corner.centre, corner.knuckle_com))))
            m_wheel = self.mbs.AddMarker(MarkerBodyRigid(bodyNumber=corner.wheel, localPosition=[0.0, 0.0, 0.0]))
            locks.append(self.mbs.AddObject(ObjectConnectorRigidBodySpringDamper(
                markerNumbers=[m_knuckle, m_wheel],
                stiffness=np.diag([0.0, 0.0, 0.0, 0.0, k_rot, 0.0]),
                rotationMarker0=corner.wheel_frame,
            )))
        return locks

    def solve_static(self) -> None:
        """Static equilibrium on flat ground at t = 0; it becomes the initial state.

        At rest the tangential tire forces vanish, so the chassis' road-plane translation
        and yaw and the wheel spins are neutral directions: the static Jacobian is
        singular there. Springs on exactly those directions (chassis x, y, yaw to the
        ground; each wheel's spin to its knuckle) make it regular; with no horizontal
        load on the car they carry no force at the equilibrium, and they are switched off
        before the dynamic run. The largest force left in them is checked.
        """
        for lock in self._locks:
            self.mbs.SetObjectParameter(lock, "activeConnector", True)
        self._static_phase = True
        ss = self._settings(self.dt)
        ss.staticSolver.newton.relativeTolerance = 1e-10
        ss.staticSolver.newton.absoluteTolerance = 1e-8
        ss.staticSolver.numberOfLoadSteps = 1
        ss.staticSolver.adaptiveStep = False
        ss.staticSolver.verboseMode = 0
        try:
            with _interrupt_after_solve(self._stop):
                ok = self.mbs.SolveStatic(ss)
        except exu.exudynCPP.SolverError as exc:  # type: ignore[attr-defined]
            raise SimulationError(f"static equilibrium: Exudyn's static solver failed: {exc}") from exc
        finally:
            self._static_phase = False
        if not ok:
            raise SimulationError("static equilibrium: Exudyn's static solver did not converge")
        q = self.mbs.systemData.GetODE2Coordinates(configuration=exu.ConfigurationType.Current)
        if not np.all(np.isfinite(q)):
            raise SimulationError("static equilibrium produced non-finite coordinates")
        self.static_lock_force_N = max(
            float(np.max(np.abs(self.mbs.GetObjectOutput(lock, _OV.ForceLocal)))) for lock in self._locks
        )
        for lock in self._locks:
            self.mbs.SetObjectParameter(lock, "activeConnector", False)
        self.mbs.systemData.SetODE2Coordinates(q, configuration=exu.ConfigurationType.Initial)
        self.mbs.systemData.SetODE2Coordinates_t(np.zeros_like(q), configuration=exu.ConfigurationType.Initial)

    def simulate(self, t_end: float | None = None, *, static_start: bool = True) -> VehicleRun:
        """Run the maneuver from rest; returns the recorded run.

        Raises
        ------
        SimulationError
            With the simulated time, if Newton fails or the state stops being finite.
        KeyboardInterrupt
            After the step that was being solved when Ctrl-C came.
        """
        t_end = self.maneuver.t_end_s if t_end is None else float(t_end)
        if not (np.isfinite(t_end) and t_end >= self.dt):
            raise ValueError(f"t_end = {t_end!r} s must be at least one step ({self.dt} s)")
        if static_start:
            self.solve_static()
        ss = self._settings(t_end)
        cpu0 = time.process_time()
        wall0 = time.perf_counter()
        try:
            with _interrupt_after_solve(self._stop):
                ok = self.mbs.SolveDynamic(ss, solverType=exu.DynamicSolverType.GeneralizedAlpha)
        except RuntimeError as exc:  # Exudyn raises on a failed Newton with some settings
            t_fail = self.mbs.systemData.GetTime()
            raise SimulationError(f"Exudyn failed at t = {t_fail:.4f} s: {exc}") from exc
        cpu = time.process_time() - cpu0
        wall = time.perf_counter() - wall0
        t_now = self.mbs.systemData.GetTime()
        if not ok or t_now < ss.timeIntegration.endTime - 0.5 * self.dt:
            raise SimulationError(
                f"Exudyn's Newton iteration failed at t = {t_now:.4f} s "
                f"(step {int(round(t_now / self.dt))} of {ss.timeIntegration.numberOfSteps})"
            )
        stats = self.mbs.sys["dynamicSolver"]
        run = self._collect(cpu, wall, int(stats.it.newtonStepsCount), int(stats.it.newtonJacobiCount),
                            int(ss.timeIntegration.numberOfSteps))
        return run

    def _data(self, key: str) -> np.ndarray:
        return np.asarray(self.mbs.GetSensorStoredData(self._sensors[key]))

    def _car_sensor_values(self, rot: np.ndarray, channels: np.ndarray) -> dict[str, np.ndarray]:
        """The sensor groups of ``SENSOR_CHANNELS`` from the stored sensor data.

        Parameters
        ----------
        rot
            ``(N, 3, 3)`` chassis rotation matrices ``A`` (body axes as columns).
        channels
            ``(N, 14)`` paper channels of the same samples.

        Returns
        -------
        dict
            Group -> ``(N, k)``. Only frame changes are made here:

            * accelerometer ``f = A^T (a_P - g) = A^T a_P + gravity A^T e_z`` with
              ``g = (0, 0, -gravity)``; ``A^T e_z`` is the third row of ``A``;
            * wheel speed ``omega_rel = e_y . A_w^T (omega_w - omega_k)
              = A_w[:, 1] . (omega_w - omega_k)``: the rate of the wheel about its spin axis
              (the wheel frame's local y, the revolute joint's axis) relative to the
              knuckle, i.e. ``d theta / dt`` of :func:`relative_spin_angle`.
        """
        gravity = self.params.gravity_m_per_s2
        spin = []
        for name in CORNERS:
            a_w = self._data(f"wheel_rot_{name}")[:, 1:].reshape(-1, 3, 3)
            omega_w = self._data(f"wheel_omega_{name}")[:, 1:]
            omega_k = self._data(f"knuckle_omega_{name}")[:, 1:]
            spin.append(np.einsum("ni,ni->n", a_w[:, :, 1], omega_w - omega_k))
        values = {
            "accelerometer": self._data("imu_acc")[:, 1:] + gravity * rot[:, 2, :],
            "gyro": self._data("gyro")[:, 1:],
            "wheel_speed": np.column_stack(spin),
            "steering": self._data("rack")[:, 1:2],
            "suspension": np.column_stack([self._data(f"spring_{name}")[:, 1] for name in CORNERS]),
            "gnss_position": self._data("gnss_pos")[:, 1:],
            "gnss_velocity": self._data("gnss_vel")[:, 1:],
            "paper": channels,
        }
        assert set(values) == set(SENSOR_CHANNELS)
        return {group: values[group] for group in SENSOR_CHANNELS}

    def _collect(self, cpu: float, wall: float, newton: int, jacobians: int, steps: int) -> VehicleRun:
        t = self._data("com")[:, 0]
        rot = self._data("chassis_rot")[:, 1:].reshape(-1, 3, 3)
        p1 = self._data("p1")[:, 1:]
        v1, v2 = rot[:, :, 0], rot[:, :, 1]
        channels = [p1[:, 0], p1[:, 1], p1[:, 2], v1[:, 1], v1[:, 2], v2[:, 2]]
        by = {c.name: c for c in self._corners}
        for name in CORNERS:
            channels.append(self._data(f"spring_{name}")[:, 1])
        for name in CORNERS:
            c = by[name]
            a_w = self._data(f"wheel_rot_{name}")[:, 1:].reshape(-1, 3, 3)
            a_k = self._data(f"knuckle_rot_{name}")[:, 1:].reshape(-1, 3, 3)
            channels.append(relative_spin_angle(a_k, a_w, c.wheel_frame))
        channels_arr = np.column_stack(channels)
        tire_force = np.stack([-self._data(f"tire_{n}")[:, 1:4] for n in CORNERS], axis=1)
        wheel_omega = np.stack([self._data(f"wheel_omega_{n}")[:, 1:] for n in CORNERS], axis=1)
        # the wheel body's y axis is its spin axis (row-major rotation: components 1, 4, 7)
        spin_axis = np.stack([self._data(f"wheel_rot_{n}")[:, 1:].reshape(-1, 3, 3)[:, :, 1] for n in CORNERS], axis=1)
        run = VehicleRun(
            time=t,
            channels=channels_arr,
            com=self._data("com")[:, 1:],
            cardan=cardan_angles(rot),
            chassis_rotation=rot,
            com_velocity=self._data("com_vel")[:, 1:],
            com_acceleration=self._data("com_acc")[:, 1:],
            chassis_angular_velocity=self._data("chassis_omega")[:, 1:],
            tire_force=tire_force,
            wheel_angular_velocity=wheel_omega,
            rack=self._data("rack")[:, 1],
            rack_input=np.asarray(self.maneuver.rack_m.value(t)) if self.steering is None else self._data("rack")[:, 1],
            torque_input=np.asarray(self.maneuver.rear_torque_N_m.value(t)),
            dt=self.dt,
            steps=steps,
            cpu_time_s=cpu,
            wall_time_s=wall,
            newton_iterations=newton,
            jacobian_evaluations=jacobians,
            sensors=self._car_sensor_values(rot, channels_arr),
            wheel_spin_axis=spin_axis,
        )
        run.check_finite()
        return run


def simulate_prototype(
    params: VehicleParameters,
    maneuver: Maneuver,
    dt: float = 1e-3,
    t_end: float | None = None,
    options: SolverOptions | None = None,
    on_build: Callable[[Prototype], None] | None = None,
) -> VehicleRun:
    """Build and run the prototype in one call."""
    proto = Prototype(params, maneuver, dt, options or SolverOptions())
    if on_build is not None:
        on_build(proto)
    return proto.simulate(t_end)
