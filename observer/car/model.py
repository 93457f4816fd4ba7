"""The car in natural coordinates, from the same parameter file as the prototype.

Bodies, joints and massless links are those of :mod:`vehicle.prototype`:

============  ==================================================================
chassis       basis (p1, v1, v2, v3): the sensed point p1 and the chassis axes
rack          basis (r_rack, v1, v2, v3): shares the chassis axes (no relative rotation)
knuckle       basis (wheel centre, a, e, b) with e the spin axis
wheel         basis (wheel centre, u, e, w): shares centre and spin axis with its knuckle
============  ==================================================================

Relative coordinates: the four suspension distances ``d`` (spring lengths) and the four
wheel-to-knuckle angles ``theta``. Constraints: unit and orthogonality conditions of each
basis; rack on the chassis y axis (two projections) and driven along it by s(t); McPherson:
two lower-arm links, the top mount on the strut axis (two projections), the tie rod;
five-link rear: five links; distance coordinates; wheel angles.

Independent coordinates z, in the order of :data:`vehicle.measurements.CHANNEL_NAMES`:
``p1_x, p1_y, p1_z, v1_y, v1_z, v2_z, d_fl ... d_rr, theta_fl ... theta_rr``.

Inputs (rack travel and rates, rear-wheel torque) are not part of the car: the rack driver
and the axle torques read them from :attr:`CarModel.inputs`
(:class:`~observer.car.inputs.InputSignals`), which whoever steps the model sets for each
instant (:mod:`observer.car.inputs`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from observer.natural.bodies import NaturalBody
from observer.natural.coordinates import Linear3, block
from observer.car.inputs import InputSample, InputSignals
from observer.car.tire_force import WheelTire
from observer.natural.forces import AxleTorque, CoordinateDifferenceSpring, PointSpringDamper
from observer.natural.compiled.kinematics import compiled_kinematics
from observer.natural.matrix_r import MatrixR
from observer.natural.multibody import MultibodySystem
from vehicle.corner_kinematics import spring_points
from vehicle.frames import frame_with_y_axis
from vehicle.measurements import CORNERS
from vehicle.parameters import RigidBodyData, VehicleParameters, mirror, mirror_axis

EX, EY, EZ = np.eye(3)


@dataclass(frozen=True)
class CarCorner:
    name: str
    knuckle: NaturalBody
    wheel: NaturalBody
    spin_axis: int          # coordinate block of e
    distance: int           # index of d
    angle: int              # index of theta
    spring: PointSpringDamper
    tire: WheelTire


@dataclass(frozen=True)
class CarModel:
    """The assembled car: system, matrix-R solvers and handles for measurements."""

    params: VehicleParameters
    system: MultibodySystem
    kinematics: MatrixR
    chassis: NaturalBody
    rack: NaturalBody
    corners: tuple[CarCorner, ...]
    design_offset: np.ndarray   # ground position of the design-frame origin at t = 0
    inputs: InputSignals        # what the rack driver and the axle torques read, set per instant

    @property
    def independent_names(self) -> list[str]:
        return [self.system.coordinates.names[i] for i in self.kinematics.iz]

    @property
    def static_free(self) -> tuple[int, ...]:
        """z indices a static equilibrium solves for: height, pitch and roll of the chassis
        (``p1_z``, ``v1_z``, ``v2_z``) and the four suspension distances; the road-plane
        position, yaw and wheel angles are neutral at rest."""
        names = self.independent_names
        free = {"chassis.r0.z", "chassis.v1.z", "chassis.v2.z", *(f"d_{c.name}" for c in self.corners)}
        return tuple(i for i, name in enumerate(names) if name in free)


def _basis(system: MultibodySystem, name: str, origin, frame: np.ndarray, share: dict | None = None) -> tuple:
    """Coordinate blocks of a basis; entries of ``share`` reuse existing blocks."""
    share = share or {}
    coords = system.coordinates
    o = share.get("origin", None)
    if o is None:
        o = coords.add_vector(f"{name}.r0", origin)
    axes = []
    for k, label in enumerate(("v1", "v2", "v3")):
        s = share.get(label)
        axes.append(coords.add_vector(f"{name}.{label}", frame[:, k]) if s is None else s)
    return o, tuple(axes)


def _local_body_data(data: RigidBodyData, origin: np.ndarray, frame: np.ndarray) -> tuple:
    com = frame.T @ (np.asarray(data.com_m) - origin)
    inertia = frame.T @ np.asarray(data.inertia_kg_m2) @ frame
    return tuple(com), tuple(map(tuple, inertia))


def _mirrored(data: RigidBodyData) -> RigidBodyData:
    m = np.diag([1.0, -1.0, 1.0])
    return RigidBodyData(data.mass_kg, mirror(data.com_m), tuple(map(tuple, m @ np.asarray(data.inertia_kg_m2) @ m)))


def build_car(params: VehicleParameters, compiled: bool = True) -> CarModel:
    """Assemble the car; coordinates start at the design configuration, inputs at zero at t = 0.

    ``compiled``: the kinematics and dynamics run on the compiled kernels
    (:mod:`observer.natural.compiled`; equal to the numpy reference to rounding), or on the
    numpy reference (``False``).
    """
    inputs = InputSignals(InputSample(0.0, 0.0, 0.0, 0.0, 0.0))
    offset = np.array([0.0, 0.0, params.ride_height_m])
    system = MultibodySystem(gravity=(0.0, 0.0, -params.gravity_m_per_s2))
    coords = system.coordinates
    eye = np.eye(3)

    # ---- coordinates -------------------------------------------------------------
    p1 = np.asarray(params.p1_m)
    c_origin, c_axes = _basis(system, "chassis", p1 + offset, eye)
    com, inertia = _local_body_data(params.chassis, p1, eye)
    chassis = NaturalBody("chassis", c_origin, c_axes, params.chassis.mass_kg, com, inertia)
    rack_centre = np.asarray(params.rack.centre_m)
    r_origin, _ = _basis(system, "rack", rack_centre + offset, eye,
                         share={"v1": c_axes[0], "v2": c_axes[1], "v3": c_axes[2]})
    rack = NaturalBody("rack", r_origin, c_axes, params.rack.mass_kg, (0.0, 0.0, 0.0), params.rack.inertia_kg_m2)
    system.bodies += [chassis, rack]

    corner_specs = []
    for name in CORNERS:
        axle, side = name[0], name[1]
        data = params.front if axle == "f" else params.rear
        left = side == "l"
        centre = np.asarray(data.wheel_centre_m if left else mirror(data.wheel_centre_m))
        frame = frame_with_y_axis(data.spin_axis if left else mirror_axis(data.spin_axis))
        k_origin, k_axes = _basis(system, f"knuckle_{name}", centre + offset, frame)
        kdata = data.knuckle if left else _mirrored(data.knuckle)
        kcom, kinertia = _local_body_data(kdata, centre, frame)
        knuckle = NaturalBody(f"knuckle_{name}", k_origin, k_axes, kdata.mass_kg, kcom, kinertia)
        _, w_axes = _basis(system, f"wheel_{name}", None, frame,
                           share={"origin": k_origin, "v2": k_axes[1]})
        w = data.wheel
        wheel = NaturalBody(f"wheel_{name}", k_origin, w_axes, w.mass_kg, (0.0, 0.0, 0.0),
                            ((w.transverse_inertia_kg_m2, 0, 0), (0, w.spin_inertia_kg_m2, 0),
                             (0, 0, w.transverse_inertia_kg_m2)))
        system.bodies += [knuckle, wheel]
        corner_specs.append((name, data, left, centre, frame, knuckle, wheel))

    distance_index, angle_index = {}, {}
    for name, data, left, centre, frame, knuckle, wheel in corner_specs:
        top, lower = _spring_points(data, left)
        distance_index[name] = coords.add_scalar(f"d_{name}", float(np.linalg.norm(top - lower)))
    for name, *_ in corner_specs:
        angle_index[name] = coords.add_scalar(f"theta_{name}", 0.0)

    # ---- constraints -------------------------------------------------------------
    system.start_constraints()
    quad = system.quadratic

    def on_chassis(point) -> Linear3:
        return chassis.point(np.asarray(point) - p1)

    system.add_rigid_conditions(chassis)
    rack_offset = block(r_origin) - on_chassis(rack_centre)
    quad.dot("rack on chassis y axis (v1)", rack_offset, block(c_axes[0]), 0.0)
    quad.dot("rack on chassis y axis (v3)", rack_offset, block(c_axes[2]), 0.0)
    quad.driver("rack driver s(t)", rack_offset, block(c_axes[1]), inputs.rack)

    corners = []
    for name, data, left, centre, frame, knuckle, wheel in corner_specs:
        def pt(p, left=left) -> np.ndarray:
            return np.asarray(p if left else mirror(p), dtype=float)

        def on_knuckle(point, knuckle=knuckle, centre=centre, frame=frame) -> Linear3:
            return knuckle.point(frame.T @ (np.asarray(point) - centre))

        system.add_rigid_conditions(knuckle)
        # wheel: |u| = |w| = 1, u.e = w.e = u.w = 0 (e is the knuckle's)
        quad.dot(f"{wheel.name}: |u| = 1", block(wheel.axes[0]), block(wheel.axes[0]), 1.0)
        quad.dot(f"{wheel.name}: |w| = 1", block(wheel.axes[2]), block(wheel.axes[2]), 1.0)
        quad.dot(f"{wheel.name}: u.e = 0", block(wheel.axes[0]), block(wheel.axes[1]), 0.0)
        quad.dot(f"{wheel.name}: w.e = 0", block(wheel.axes[2]), block(wheel.axes[1]), 0.0)
        quad.dot(f"{wheel.name}: u.w = 0", block(wheel.axes[0]), block(wheel.axes[2]), 0.0)
        system.angles.add(f"theta_{name}", block(wheel.axes[0]), block(knuckle.axes[0]),
                          block(knuckle.axes[2]), angle_index[name], w=block(wheel.axes[2]))

        if name.startswith("f"):
            ball = on_knuckle(pt(data.ball_joint_m))
            for pivot in (data.lower_arm_front_pivot_m, data.lower_arm_rear_pivot_m):
                length = float(np.linalg.norm(pt(data.ball_joint_m) - pt(pivot)))
                quad.distance(f"{name}: lower arm link", ball, on_chassis(pt(pivot)), length)
            axis = pt(data.strut_top_m) - pt(data.strut_lower_m)
            axis /= np.linalg.norm(axis)
            n1 = np.cross(axis, EX)
            n1 /= np.linalg.norm(n1)
            n2 = np.cross(axis, n1)
            gap = on_chassis(pt(data.strut_top_m)) - on_knuckle(pt(data.strut_lower_m))
            for k, normal in enumerate((n1, n2)):
                quad.dot(f"{name}: top mount on strut axis ({k + 1})", gap, knuckle.vector(frame.T @ normal), 0.0)
            inner = pt(data.tie_rod_inner_m)
            tie_length = float(np.linalg.norm(pt(data.tie_rod_outer_m) - inner))
            quad.distance(f"{name}: tie rod", rack.point(inner - rack_centre), on_knuckle(pt(data.tie_rod_outer_m)),
                          tie_length)
        else:
            for k, (chassis_point, knuckle_point) in enumerate(data.links):
                length = float(np.linalg.norm(pt(chassis_point) - pt(knuckle_point)))
                quad.distance(f"{name}: link {k + 1}", on_chassis(pt(chassis_point)), on_knuckle(pt(knuckle_point)), length)
        top, lower = _spring_points(data, left)
        top_e, lower_e = on_chassis(top), on_knuckle(lower)
        quad.distance_coordinate(f"d_{name}", top_e, lower_e, distance_index[name])

        spring = PointSpringDamper(top_e, lower_e, data.spring.stiffness_N_per_m, data.spring.damping_N_s_per_m,
                                   data.spring.preload_N, float(np.linalg.norm(top - lower)))
        tire = WheelTire(wheel, wheel.axes[1], params.tire)
        system.forces += [spring, tire]
        if name.startswith("r"):
            system.forces.append(AxleTorque(wheel, chassis, wheel.axes[1], inputs.torque))
        corners.append(CarCorner(name, knuckle, wheel, wheel.axes[1], distance_index[name], angle_index[name],
                                 spring, tire))

    for axle, data in (("f", params.front), ("r", params.rear)):
        system.forces.append(CoordinateDifferenceSpring(
            distance_index[f"{axle}l"], distance_index[f"{axle}r"], data.anti_roll_bar_N_per_m))

    system.build()
    index = coords.index
    independent = (
        index("chassis.r0.x"), index("chassis.r0.y"), index("chassis.r0.z"),
        index("chassis.v1.y"), index("chassis.v1.z"), index("chassis.v2.z"),
        *(distance_index[c] for c in CORNERS), *(angle_index[c] for c in CORNERS),
    )
    kinematics = MatrixR(system, independent)
    if compiled:
        kinematics = compiled_kinematics(kinematics)
    return CarModel(params, system, kinematics, chassis, rack, tuple(corners), offset, inputs)


def _spring_points(data, left: bool) -> tuple[np.ndarray, np.ndarray]:
    """(chassis end, knuckle end) of a corner's spring, mirrored for the right side."""
    top, lower = spring_points(data)
    if left:
        return top, lower
    return np.asarray(mirror(top)), np.asarray(mirror(lower))
