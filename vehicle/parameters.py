"""The car's parameters: one TOML file, loaded into frozen, validated dataclasses.

Both engines, the Exudyn prototype and the in-house natural-coordinate model, are built
from the same :class:`VehicleParameters`. Hard points are given in the chassis-fixed
design frame for the left side; :func:`mirror` gives the right side.

Every key carries its unit in its name (``mass_kg``, ``stiffness_N_per_m``); a key that is
missing, unknown (for instance a quantity given with another unit suffix; reported with
the closest known key), of the wrong shape or sign raises :class:`ParameterError` naming
the key. Every number, also each element of a vector, matrix or point pair, must be an
int or a float: a bool or a string is rejected, naming the element (``chassis.com_m[0]``).

Degenerate geometry is rejected at load time, naming the hard points, before either
engine is built from it: two hard points of one corner within 1 mm of each other (a
zero-length link, strut, tie rod or spring, a lower arm without a pivot axis), a spring
whose chassis end is not above its knuckle end, a spin axis not pointing to the left, and
a corner whose constraints are dependent at design, give the wheel centre no vertical
travel, or leave the spring length unchanged by it (a Plücker-line check of the
constraint Jacobian, :func:`_check_guidance`).

The sensors' mounting points (``[sensors]``, :class:`SensorData`) must lie inside the
car's bounding box at design, from bumper to bumper, side to side and road to roof
(:func:`_check_inside_outline`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vehicle.measurements import SENSOR_CHANNELS
from vehicle.toml_file import check_keys, dotted, number, numeric_array, read_toml

DEFAULT_PARAMETER_FILE = Path(__file__).parent / "data" / "passat.toml"

Vector3 = tuple[float, float, float]
Matrix3 = tuple[Vector3, Vector3, Vector3]

#: The extra chassis mass of the paper's "model" (Section 7).
MODEL_EXTRA_MASS_KG = 100.0


class ParameterError(ValueError):
    """A parameter file or value is invalid; the message names the key."""


def mirror(point: Vector3) -> Vector3:
    """Mirror a left-side design-frame point onto the right side (y -> -y)."""
    return (point[0], -point[1], point[2])


def mirror_axis(axis: Vector3) -> Vector3:
    """Mirror an axis (an axial vector, such as a spin axis) onto the right side.

    The mirrored line, pointing the same way across the car as on the left: a wheel that
    spins positively about its axis rolls forward on both sides.
    """
    return (-axis[0], axis[1], -axis[2])


# --------------------------------------------------------------------------------------
# Dataclasses
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RigidBodyData:
    """Mass, centre of mass (design frame) and inertia about the CoM (design axes)."""

    mass_kg: float
    com_m: Vector3
    inertia_kg_m2: Matrix3


@dataclass(frozen=True)
class WheelData:
    """A wheel (rim, tire, disc), axisymmetric about its spin axis, CoM at the centre."""

    mass_kg: float
    spin_inertia_kg_m2: float
    transverse_inertia_kg_m2: float


@dataclass(frozen=True)
class SpringDamperData:
    """A linear spring with preload and a linear damper along a line of two points.

    Force along the line, positive in compression:
    ``F = preload + k (L_design - L) - d dL/dt``.
    """

    stiffness_N_per_m: float
    preload_N: float
    damping_N_s_per_m: float


@dataclass(frozen=True)
class McPhersonData:
    """Left front McPherson corner: hard points (design frame), bodies, spring, bar."""

    wheel_centre_m: Vector3
    lower_arm_front_pivot_m: Vector3
    lower_arm_rear_pivot_m: Vector3
    ball_joint_m: Vector3
    strut_top_m: Vector3
    strut_lower_m: Vector3
    tie_rod_inner_m: Vector3
    tie_rod_outer_m: Vector3
    spin_axis: Vector3
    knuckle: RigidBodyData
    wheel: WheelData
    spring: SpringDamperData
    anti_roll_bar_N_per_m: float


@dataclass(frozen=True)
class MultiLinkData:
    """Left rear five-link corner: each link is a (chassis point, knuckle point) pair."""

    wheel_centre_m: Vector3
    spin_axis: Vector3
    upper_front_link_m: tuple[Vector3, Vector3]
    upper_rear_link_m: tuple[Vector3, Vector3]
    lower_link_m: tuple[Vector3, Vector3]
    trailing_link_m: tuple[Vector3, Vector3]
    toe_link_m: tuple[Vector3, Vector3]
    spring_top_m: Vector3
    spring_lower_m: Vector3
    knuckle: RigidBodyData
    wheel: WheelData
    spring: SpringDamperData
    anti_roll_bar_N_per_m: float

    @property
    def links(self) -> tuple[tuple[Vector3, Vector3], ...]:
        """The five links in a fixed order."""
        return (
            self.upper_front_link_m,
            self.upper_rear_link_m,
            self.lower_link_m,
            self.trailing_link_m,
            self.toe_link_m,
        )


@dataclass(frozen=True)
class RackData:
    """Steering rack: a body sliding along the chassis y axis."""

    mass_kg: float
    inertia_kg_m2: Matrix3
    centre_m: Vector3
    travel_m: float


@dataclass(frozen=True)
class TireData:
    """Parameters of the linearized tire with friction ellipse (vehicle/tire.py)."""

    unloaded_radius_m: float
    vertical_stiffness_N_per_m: float
    vertical_damping_N_s_per_m: float
    longitudinal_stiffness_per_unit_load: float
    cornering_stiffness_per_unit_load_per_rad: float
    friction_longitudinal: float
    friction_lateral: float
    rolling_resistance: float
    slip_regularization_speed_m_per_s: float
    rolling_resistance_smoothing_m_per_s: float


@dataclass(frozen=True)
class SensorNoise:
    """Error model of one sensor group (``[sensors.<group>]``; vehicle/sensor_noise.py).

    Every value is in the group's unit, :data:`vehicle.measurements.SENSOR_UNITS`. A
    channel ``j`` sampled at row ``i`` reads
    ``y_ij = r round((x_ij + b_j + n_ij) / r)``, with the bias ``b_j ~ N(0, bias_std[j]^2)``
    drawn once per run, the white noise ``n_ij ~ N(0, noise_std[j]^2)`` drawn per sample
    and the resolution ``r`` (``r = 0``: no rounding). A wheel speed with
    ``|x_ij| < cutoff`` has no sample (NaN).

    Attributes
    ----------
    group
        The sensor group, a key of :data:`vehicle.measurements.SENSOR_CHANNELS`.
    sample_period_s
        Time between samples.
    noise_std, bias_std
        One figure per channel of the group, in its order.
    resolution
        Quantization step, 0 for none.
    cutoff
        Wheel speeds only: spin rate below which the sensor has no signal (rad/s), the
        file's ``cutoff_speed_m_per_s`` divided by ``tire.unloaded_radius_m``; 0 elsewhere.
    """

    group: str
    sample_period_s: float
    noise_std: tuple[float, ...]
    bias_std: tuple[float, ...]
    resolution: float
    cutoff: float = 0.0


@dataclass(frozen=True)
class GnssGrade:
    """A GNSS receiver grade: the error models of its position and velocity."""

    position: SensorNoise
    velocity: SensorNoise


@dataclass(frozen=True)
class DriveTorqueEstimate:
    """Error model of the drive torque the engine ECU reports (an engine-map estimate).

    ``T_est = r round(((1 + g) T + c) / r)``, sampled every ``sample_period_s``, with the
    gain error ``g ~ N(0, gain_std^2)`` and the offset ``c ~ N(0, offset_std_N_m^2)`` drawn
    once per run (vehicle/sensor_noise.py); ``r = resolution_N_m``, 0 for none.
    """

    sample_period_s: float
    gain_std: float
    offset_std_N_m: float
    resolution_N_m: float


#: The GNSS grades of ``[sensors.gnss]``.
GNSS_GRADES: tuple[str, ...] = ("standard", "rtk")


@dataclass(frozen=True)
class SensorData:
    """The car's sensors, ``[sensors]`` of the parameter file: where they sit, their errors.

    The measured quantities themselves are defined in
    :data:`vehicle.measurements.SENSOR_CHANNELS`: the accelerometer and the gyro are the
    IMU at ``imu_m`` (chassis-fixed), ``gnss_position`` and ``gnss_velocity`` the GNSS
    antenna's phase centre at ``gnss_antenna_m`` (chassis-fixed); both points in the
    design frame (m), inside the car's outline (:func:`_check_inside_outline`). The error
    models are :class:`SensorNoise` per group, GNSS in the grades of :data:`GNSS_GRADES`;
    :meth:`noise` gathers them for :func:`vehicle.sensor_noise.measured_samples`.
    """

    imu_m: Vector3
    gnss_antenna_m: Vector3
    accelerometer: SensorNoise
    gyro: SensorNoise
    wheel_speed: SensorNoise
    steering: SensorNoise
    suspension: SensorNoise
    gnss_standard: GnssGrade
    gnss_rtk: GnssGrade
    drive_torque: DriveTorqueEstimate

    def noise(self, gnss: str = "standard") -> dict[str, SensorNoise]:
        """Error model of every sensor group ('paper' excepted), GNSS of grade ``gnss``."""
        if gnss not in GNSS_GRADES:
            raise ParameterError(
                f"unknown GNSS grade {gnss!r}: use one of {', '.join(GNSS_GRADES)}"
            )
        grade: GnssGrade = getattr(self, f"gnss_{gnss}")
        return {
            "accelerometer": self.accelerometer,
            "gyro": self.gyro,
            "wheel_speed": self.wheel_speed,
            "steering": self.steering,
            "suspension": self.suspension,
            "gnss_position": grade.position,
            "gnss_velocity": grade.velocity,
        }


@dataclass(frozen=True)
class VehicleParameters:
    """Everything both engines need to build the car."""

    name: str
    wheelbase_m: float
    track_front_m: float
    track_rear_m: float
    overall_length_m: float
    overall_width_m: float
    overall_height_m: float
    front_overhang_m: float
    ride_height_m: float
    gravity_m_per_s2: float
    chassis: RigidBodyData
    p1_m: Vector3
    rack: RackData
    front: McPhersonData
    rear: MultiLinkData
    tire: TireData
    sensors: SensorData
    source: str = ""

    @property
    def total_mass_kg(self) -> float:
        """Sum of all body masses."""
        corners = 2 * (
            self.front.knuckle.mass_kg
            + self.front.wheel.mass_kg
            + self.rear.knuckle.mass_kg
            + self.rear.wheel.mass_kg
        )
        return self.chassis.mass_kg + self.rack.mass_kg + corners

    def with_extra_chassis_mass(self, extra_kg: float) -> VehicleParameters:
        """Return a copy with ``extra_kg`` added to the chassis at its CoM.

        ``params.with_extra_chassis_mass(MODEL_EXTRA_MASS_KG)`` is the paper's "model".
        The inertia is scaled with the mass (same radii of gyration).
        """
        if not np.isfinite(extra_kg):
            raise ParameterError(f"chassis extra mass must be finite, got {extra_kg!r}")
        new_mass = self.chassis.mass_kg + extra_kg
        if new_mass <= 0.0:
            raise ParameterError(f"chassis.mass_kg would become {new_mass} kg (must be > 0)")
        scale = new_mass / self.chassis.mass_kg
        inertia = tuple(tuple(scale * v for v in row) for row in self.chassis.inertia_kg_m2)
        chassis = dataclasses.replace(self.chassis, mass_kg=new_mass, inertia_kg_m2=inertia)
        return dataclasses.replace(
            self, chassis=chassis, name=f"{self.name}+{extra_kg:g}kg"
        )


# --------------------------------------------------------------------------------------
# Loading and validation
# --------------------------------------------------------------------------------------
_ROOT_KEYS = ("vehicle", "chassis", "rack", "front", "rear", "tire", "sensors")
_VEHICLE_KEYS = (
    "name", "wheelbase_m", "track_front_m", "track_rear_m", "overall_length_m",
    "overall_width_m", "overall_height_m", "front_overhang_m", "ride_height_m",
    "gravity_m_per_s2",
)
_RIGID_BODY_KEYS = ("mass_kg", "com_m", "inertia_kg_m2")
_CHASSIS_KEYS = (*_RIGID_BODY_KEYS, "p1_m")
_RACK_KEYS = ("mass_kg", "inertia_kg_m2", "centre_m", "travel_m")
_WHEEL_KEYS = ("mass_kg", "spin_inertia_kg_m2", "transverse_inertia_kg_m2")
_SPRING_KEYS = ("stiffness_N_per_m", "preload_N", "damping_N_s_per_m")
_ANTI_ROLL_BAR_KEYS = ("stiffness_N_per_m",)
_CORNER_PART_KEYS = ("spin_axis", "knuckle", "wheel", "spring", "anti_roll_bar")
_FRONT_POINTS = (
    "wheel_centre_m", "lower_arm_front_pivot_m", "lower_arm_rear_pivot_m", "ball_joint_m",
    "strut_top_m", "strut_lower_m", "tie_rod_inner_m", "tie_rod_outer_m",
)
_FRONT_KEYS = (*_FRONT_POINTS, *_CORNER_PART_KEYS)
_REAR_LINKS = ("upper_front_link_m", "upper_rear_link_m", "lower_link_m", "trailing_link_m", "toe_link_m")
_REAR_POINTS = ("wheel_centre_m", "spring_top_m", "spring_lower_m")
_REAR_KEYS = (*_REAR_POINTS, *_REAR_LINKS, *_CORNER_PART_KEYS)
_TIRE_KEYS = (
    "unloaded_radius_m", "vertical_stiffness_N_per_m", "vertical_damping_N_s_per_m",
    "longitudinal_stiffness_per_unit_load", "cornering_stiffness_per_unit_load_per_rad",
    "friction_longitudinal", "friction_lateral", "rolling_resistance",
    "slip_regularization_speed_m_per_s", "rolling_resistance_smoothing_m_per_s",
)
_SENSOR_POINTS = ("imu_m", "gnss_antenna_m")
#: unit suffix of the keys of each sensor group's table (its unit, SENSOR_UNITS)
_SENSOR_SUFFIX = {
    "accelerometer": "m_per_s2", "gyro": "rad_per_s", "wheel_speed": "rad_per_s",
    "steering": "m", "suspension": "m", "gnss_position": "m", "gnss_velocity": "m_per_s",
}
_SENSOR_GROUP_TABLES = ("accelerometer", "gyro", "wheel_speed", "steering", "suspension")
_SENSORS_KEYS = (*_SENSOR_POINTS, *_SENSOR_GROUP_TABLES, "gnss", "drive_torque")
_GNSS_GRADE_KEYS = ("position", "velocity")
_DRIVE_TORQUE_KEYS = ("sample_period_s", "gain_std", "offset_std_N_m", "resolution_N_m")


class _Table:
    """A TOML table with a declared set of keys: unknown and missing ones are rejected.

    The keys are checked when the table is opened (:func:`vehicle.toml_file.check_keys`):
    an unknown key is reported by its own name, with the closest declared one, before
    the key it was perhaps meant to be is reported missing. :meth:`finish` checks that
    the loader read every declared key (a declared key it ignored would be a loader bug).
    """

    def __init__(self, data: dict[str, Any], path: str, keys: tuple[str, ...]) -> None:
        check_keys(data, path, keys, ParameterError, required=keys)
        self._data = data
        self._path = path
        self._keys = keys
        self._used: set[str] = set()

    @property
    def path(self) -> str:
        """The table's dotted name."""
        return self._path

    def key(self, name: str) -> str:
        return dotted(self._path, name)

    def raw(self, name: str) -> Any:
        if name not in self._keys:
            raise KeyError(f"loader bug: '{self.key(name)}' is read but not declared")
        self._used.add(name)
        return self._data[name]

    def table(self, name: str, keys: tuple[str, ...]) -> _Table:
        value = self.raw(name)
        if not isinstance(value, dict):
            raise ParameterError(f"'{self.key(name)}' must be a table, got {value!r}")
        return _Table(value, self.key(name), keys)

    def scalar(self, name: str, *, positive: bool = False, nonnegative: bool = False) -> float:
        value = number(self.raw(name), self.key(name), ParameterError)
        if positive and value <= 0.0:
            raise ParameterError(f"'{self.key(name)}' must be > 0, got {value!r}")
        if nonnegative and value < 0.0:
            raise ParameterError(f"'{self.key(name)}' must be >= 0, got {value!r}")
        return value

    def array(self, name: str, shape: tuple[int, ...]) -> np.ndarray:
        return numeric_array(self.raw(name), shape, self.key(name), ParameterError)

    def vector3(self, name: str) -> Vector3:
        arr = self.array(name, (3,))
        return (float(arr[0]), float(arr[1]), float(arr[2]))

    def point_pair(self, name: str) -> tuple[Vector3, Vector3]:
        arr = self.array(name, (2, 3))
        return (tuple(map(float, arr[0])), tuple(map(float, arr[1])))  # type: ignore[return-value]

    def unit_vector(self, name: str) -> Vector3:
        v = self.vector3(name)
        n = float(np.linalg.norm(v))
        if abs(n - 1.0) > 1e-9:
            raise ParameterError(f"'{self.key(name)}' must be a unit vector, its norm is {n!r}")
        return v

    def inertia(self, name: str) -> Matrix3:
        arr = self.array(name, (3, 3))
        if not np.allclose(arr, arr.T, rtol=0.0, atol=1e-12 * max(1.0, np.abs(arr).max())):
            raise ParameterError(f"'{self.key(name)}' must be symmetric, got {arr.tolist()}")
        eig = np.linalg.eigvalsh(arr)
        if eig.min() <= 0.0:
            raise ParameterError(
                f"'{self.key(name)}' must be positive definite, eigenvalues {eig.tolist()}"
            )
        # triangle inequality of principal moments: a physical body satisfies it
        if 2.0 * eig.max() > eig.sum() * (1.0 + 1e-9):
            raise ParameterError(
                f"'{self.key(name)}' violates the triangle inequality of principal "
                f"moments {eig.tolist()}: no physical body has it"
            )
        return tuple(tuple(float(v) for v in row) for row in arr)  # type: ignore[return-value]

    def text(self, name: str) -> str:
        value = self.raw(name)
        if not isinstance(value, str):
            raise ParameterError(f"'{self.key(name)}' must be a string, got {value!r}")
        return value

    def finish(self) -> None:
        unread = [k for k in self._keys if k not in self._used]
        if unread:
            raise KeyError(f"loader bug: declared keys never read: {[self.key(k) for k in unread]}")


def _rigid_body(t: _Table) -> RigidBodyData:
    body = RigidBodyData(
        mass_kg=t.scalar("mass_kg", positive=True),
        com_m=t.vector3("com_m"),
        inertia_kg_m2=t.inertia("inertia_kg_m2"),
    )
    t.finish()
    return body


def _wheel(t: _Table) -> WheelData:
    wheel = WheelData(
        mass_kg=t.scalar("mass_kg", positive=True),
        spin_inertia_kg_m2=t.scalar("spin_inertia_kg_m2", positive=True),
        transverse_inertia_kg_m2=t.scalar("transverse_inertia_kg_m2", positive=True),
    )
    # an axisymmetric body: J_spin <= 2 J_transverse
    if wheel.spin_inertia_kg_m2 > 2.0 * wheel.transverse_inertia_kg_m2:
        raise ParameterError(
            f"'{t.key('spin_inertia_kg_m2')}' = {wheel.spin_inertia_kg_m2} exceeds twice "
            f"'{t.key('transverse_inertia_kg_m2')}': no physical wheel has it"
        )
    t.finish()
    return wheel


def _spring(t: _Table) -> SpringDamperData:
    spring = SpringDamperData(
        stiffness_N_per_m=t.scalar("stiffness_N_per_m", positive=True),
        preload_N=t.scalar("preload_N", nonnegative=True),
        damping_N_s_per_m=t.scalar("damping_N_s_per_m", nonnegative=True),
    )
    t.finish()
    return spring


def _anti_roll_bar(t: _Table) -> float:
    k = t.scalar("stiffness_N_per_m", nonnegative=True)
    t.finish()
    return k


#: Two hard points of one corner closer than this are taken as the same point (m).
_COINCIDENT_M = 1e-3
#: Relative singular value below which a corner's constraints are taken as dependent.
_DEPENDENT = 1e-6

_FRONT_ROLES = {
    ("lower_arm_front_pivot_m", "ball_joint_m"): "the lower arm's front link would have zero length",
    ("lower_arm_rear_pivot_m", "ball_joint_m"): "the lower arm's rear link would have zero length",
    ("lower_arm_front_pivot_m", "lower_arm_rear_pivot_m"): "the lower arm would have no pivot axis",
    ("strut_top_m", "strut_lower_m"): "the strut would have no axis and its spring no length",
    ("tie_rod_inner_m", "tie_rod_outer_m"): "the tie rod would have zero length",
}


def _check_left(key: str, point: Vector3) -> None:
    if point[1] <= 0.0:
        raise ParameterError(f"'{key}' must be a left-side point (y > 0), got {point!r}")


def _left_points(t: _Table, names: tuple[str, ...]) -> dict[str, Vector3]:
    points = {name: t.vector3(name) for name in names}
    for name, p in points.items():
        _check_left(t.key(name), p)
    return points


def _check_distinct(path: str, points: dict[str, Vector3], roles: dict[tuple[str, str], str]) -> None:
    """No two hard points of a corner within :data:`_COINCIDENT_M` of each other.

    Parameters
    ----------
    path
        The corner's table.
    points
        The corner's hard points by key (a rear link's ends as ``name[0]``, ``name[1]``).
    roles
        What a coincident pair would break, for the pairs that have a name; the others
        are distinct features of the corner, so a coincidence is a slip of the file.
        For the rear this includes ends shared by two links (an A-arm written as two
        links sharing a ball joint): the five-link layout has none.
    """
    names = list(points)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            gap = float(np.linalg.norm(np.subtract(points[a], points[b])))
            if gap < _COINCIDENT_M:
                role = roles.get((a, b)) or roles.get((b, a)) or (
                    "two distinct hard points of the corner may not coincide"
                )
                raise ParameterError(
                    f"'{dotted(path, a)}' and '{dotted(path, b)}' coincide ({gap * 1e3:.3f} mm "
                    f"apart, at {points[a]!r}): {role}"
                )


def _check_above(path: str, top: str, lower: str, points: dict[str, Vector3]) -> None:
    """The spring's chassis end above its knuckle end (else it extends as the wheel rises)."""
    if points[top][2] <= points[lower][2]:
        raise ParameterError(
            f"'{dotted(path, top)}' (z = {points[top][2]} m) must lie above "
            f"'{dotted(path, lower)}' (z = {points[lower][2]} m): the spring's chassis end "
            f"above its knuckle end"
        )


def _line(point: np.ndarray, direction: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Plücker coordinates ``((a - c) x u, u)`` of the line through ``a`` along ``u``.

    For a knuckle twist ``(omega, v)`` (``v``: the velocity of the reference point
    ``c``), ``line @ twist = u . (v + omega x (a - c))`` is the rate of a distance
    constraint along the line at ``a``: one row of the corner's constraint Jacobian.
    """
    u = np.asarray(direction, dtype=float)
    u = u / np.linalg.norm(u)
    return np.concatenate([np.cross(np.asarray(point, dtype=float) - reference, u), u])


def _check_guidance(
    path: str,
    constraints: list[tuple[tuple[str, ...], np.ndarray]],
    centre: Vector3,
    spring: tuple[str, str],
    points: dict[str, Vector3],
) -> None:
    """The corner's constraints (with the chassis and rack held) leave its knuckle one
    motion, which lifts the wheel centre and compresses the spring.

    Both engines need it: dependent constraints are redundant ones and give the knuckle a
    second degree of freedom (Exudyn counts more DOF; the in-house model's matrix R finds
    more DOF than independent coordinates), and the spring length ``d`` is the corner's
    independent coordinate of the in-house model. A corner without vertical travel, or
    whose spring the travel does not compress, cannot carry the car: both engines build
    it, and their static solvers then fail (a singular matrix; Exudyn's static solver
    reports failure).

    Parameters
    ----------
    path
        The corner's table.
    constraints
        ``(keys, row)`` of each constraint at design, rows from :func:`_line` about ``centre``.
    centre
        The wheel centre.
    spring
        Keys of the spring's chassis and knuckle ends in ``points``.
    points
        The corner's hard points.
    """
    c = np.asarray(centre, dtype=float)
    jacobian = np.array([row for _, row in constraints])
    left, singular, right = np.linalg.svd(jacobian)
    if singular[-1] < _DEPENDENT * singular[0]:
        weights = np.abs(left[:, -1])
        involved: list[str] = []
        for (keys, _), w in zip(constraints, weights):
            if w > 0.1 * weights.max():
                involved += [dotted(path, k) for k in keys if dotted(path, k) not in involved]
        names = ", ".join(f"'{k}'" for k in involved)
        raise ParameterError(
            f"'{path}': the constraints of {names} are linearly dependent at design (a "
            f"redundant constraint, and a second degree of freedom of the knuckle)"
        )
    twist = right[-1]               # the one motion: (omega, velocity of the wheel centre)
    lift = twist[5]
    if abs(lift) < _DEPENDENT:
        raise ParameterError(
            f"'{path}': the knuckle's one motion does not move the wheel centre "
            f"'{dotted(path, 'wheel_centre_m')}' up or down: no suspension travel"
        )
    top, lower = (np.asarray(points[k], dtype=float) for k in spring)
    # -dL/dz: spring compression per wheel lift (the spring's line rate is -dL/dt)
    ratio = float(_line(lower, top - lower, c) @ twist / lift)
    if ratio < _DEPENDENT:
        raise ParameterError(
            f"'{path}': the spring between '{dotted(path, spring[0])}' and "
            f"'{dotted(path, spring[1])}' must be compressed as the wheel rises; its motion "
            f"ratio -dL/dz is {ratio:.3g}"
        )


def _corner_parts(t: _Table) -> dict[str, Any]:
    """Entries every corner has: spin axis, knuckle, wheel, spring, anti-roll bar."""
    axis = t.unit_vector("spin_axis")
    if axis[1] <= 0.0:
        raise ParameterError(
            f"'{t.key('spin_axis')}' must point to the left (y > 0), as the left wheel's "
            f"axis, got {axis!r}"
        )
    return {
        "spin_axis": axis,
        "knuckle": _rigid_body(t.table("knuckle", _RIGID_BODY_KEYS)),
        "wheel": _wheel(t.table("wheel", _WHEEL_KEYS)),
        "spring": _spring(t.table("spring", _SPRING_KEYS)),
        "anti_roll_bar_N_per_m": _anti_roll_bar(t.table("anti_roll_bar", _ANTI_ROLL_BAR_KEYS)),
    }


def _front(t: _Table) -> McPhersonData:
    points = _left_points(t, _FRONT_POINTS)
    path = t.path
    _check_distinct(path, points, _FRONT_ROLES)
    _check_above(path, "strut_top_m", "strut_lower_m", points)
    p = {name: np.asarray(v) for name, v in points.items()}
    c = p["wheel_centre_m"]
    axis = p["strut_top_m"] - p["strut_lower_m"]
    axis /= np.linalg.norm(axis)
    normal = np.cross(axis, [1.0, 0.0, 0.0])     # strut axis not along x: it rises (above)
    normal /= np.linalg.norm(normal)
    strut = ("strut_top_m", "strut_lower_m")
    _check_guidance(path, [
        (("lower_arm_front_pivot_m", "ball_joint_m"),
         _line(p["ball_joint_m"], p["ball_joint_m"] - p["lower_arm_front_pivot_m"], c)),
        (("lower_arm_rear_pivot_m", "ball_joint_m"),
         _line(p["ball_joint_m"], p["ball_joint_m"] - p["lower_arm_rear_pivot_m"], c)),
        # the top mount on the strut axis: two lines through it normal to the axis
        (strut, _line(p["strut_top_m"], normal, c)),
        (strut, _line(p["strut_top_m"], np.cross(axis, normal), c)),
        (("tie_rod_inner_m", "tie_rod_outer_m"),
         _line(p["tie_rod_outer_m"], p["tie_rod_outer_m"] - p["tie_rod_inner_m"], c)),
    ], points["wheel_centre_m"], strut, points)
    data = McPhersonData(**points, **_corner_parts(t))
    t.finish()
    return data


def _rear(t: _Table) -> MultiLinkData:
    pairs = {name: t.point_pair(name) for name in _REAR_LINKS}
    points = _left_points(t, _REAR_POINTS)
    path = t.path
    hard_points = dict(points)
    roles = {("spring_top_m", "spring_lower_m"): "the spring would have no length"}
    for name, (a, b) in pairs.items():
        chassis_end, knuckle_end = f"{name}[0]", f"{name}[1]"
        _check_left(t.key(chassis_end), a)
        _check_left(t.key(knuckle_end), b)
        hard_points[chassis_end], hard_points[knuckle_end] = a, b
        roles[(chassis_end, knuckle_end)] = "the link would have zero length"
    _check_distinct(path, hard_points, roles)
    _check_above(path, "spring_top_m", "spring_lower_m", points)
    c = np.asarray(points["wheel_centre_m"])
    _check_guidance(path, [
        ((name,), _line(np.asarray(b), np.subtract(b, a), c)) for name, (a, b) in pairs.items()
    ], points["wheel_centre_m"], ("spring_top_m", "spring_lower_m"), points)
    data = MultiLinkData(**pairs, **points, **_corner_parts(t))
    t.finish()
    return data


def _tire(t: _Table) -> TireData:
    tire = TireData(
        unloaded_radius_m=t.scalar("unloaded_radius_m", positive=True),
        vertical_stiffness_N_per_m=t.scalar("vertical_stiffness_N_per_m", positive=True),
        vertical_damping_N_s_per_m=t.scalar("vertical_damping_N_s_per_m", nonnegative=True),
        longitudinal_stiffness_per_unit_load=t.scalar(
            "longitudinal_stiffness_per_unit_load", positive=True
        ),
        cornering_stiffness_per_unit_load_per_rad=t.scalar(
            "cornering_stiffness_per_unit_load_per_rad", positive=True
        ),
        friction_longitudinal=t.scalar("friction_longitudinal", positive=True),
        friction_lateral=t.scalar("friction_lateral", positive=True),
        rolling_resistance=t.scalar("rolling_resistance", nonnegative=True),
        slip_regularization_speed_m_per_s=t.scalar(
            "slip_regularization_speed_m_per_s", positive=True
        ),
        rolling_resistance_smoothing_m_per_s=t.scalar(
            "rolling_resistance_smoothing_m_per_s", positive=True
        ),
    )
    t.finish()
    return tire


def _noise_keys(group: str) -> tuple[str, ...]:
    suffix = _SENSOR_SUFFIX[group]
    keys = ("sample_period_s", f"noise_std_{suffix}", f"bias_std_{suffix}", f"resolution_{suffix}")
    return (*keys, "cutoff_speed_m_per_s") if group == "wheel_speed" else keys


def _per_channel(t: _Table, name: str, k: int) -> tuple[float, ...]:
    """One number for all ``k`` channels, or one per channel; each >= 0."""
    value = t.raw(name)
    if isinstance(value, (list, tuple)):
        arr = numeric_array(value, (k,), t.key(name), ParameterError,
                            what=f"a number or an array of {k} numbers (one per channel)")
    else:
        arr = np.full(k, number(value, t.key(name), ParameterError))
    for i, v in enumerate(arr):
        if v < 0.0:
            label = t.key(name) if not isinstance(value, (list, tuple)) else f"{t.key(name)}[{i}]"
            raise ParameterError(f"'{label}' must be >= 0, got {float(v)!r}")
    return tuple(float(v) for v in arr)


def _sensor_noise(t: _Table, group: str, tire_radius_m: float) -> SensorNoise:
    suffix = _SENSOR_SUFFIX[group]
    k = len(SENSOR_CHANNELS[group])
    cutoff = 0.0
    if group == "wheel_speed":
        cutoff = t.scalar("cutoff_speed_m_per_s", nonnegative=True) / tire_radius_m
    spec = SensorNoise(
        group=group,
        sample_period_s=t.scalar("sample_period_s", positive=True),
        noise_std=_per_channel(t, f"noise_std_{suffix}", k),
        bias_std=_per_channel(t, f"bias_std_{suffix}", k),
        resolution=t.scalar(f"resolution_{suffix}", nonnegative=True),
        cutoff=cutoff,
    )
    t.finish()
    return spec


def _gnss_grade(t: _Table, tire_radius_m: float) -> GnssGrade:
    grade = GnssGrade(
        position=_sensor_noise(t.table("position", _noise_keys("gnss_position")), "gnss_position",
                               tire_radius_m),
        velocity=_sensor_noise(t.table("velocity", _noise_keys("gnss_velocity")), "gnss_velocity",
                               tire_radius_m),
    )
    t.finish()
    return grade


def _drive_torque(t: _Table) -> DriveTorqueEstimate:
    spec = DriveTorqueEstimate(
        sample_period_s=t.scalar("sample_period_s", positive=True),
        gain_std=t.scalar("gain_std", nonnegative=True),
        offset_std_N_m=t.scalar("offset_std_N_m", nonnegative=True),
        resolution_N_m=t.scalar("resolution_N_m", nonnegative=True),
    )
    if spec.gain_std >= 0.5:
        raise ParameterError(
            f"'{t.key('gain_std')}' = {spec.gain_std} must be < 0.5: a gain error of 50 % or "
            f"more is no torque estimate (and would flip the torque's sign within 2 sigma)"
        )
    t.finish()
    return spec


def _sensors(t: _Table, tire: TireData) -> SensorData:
    radius = tire.unloaded_radius_m
    points = {name: t.vector3(name) for name in _SENSOR_POINTS}
    groups = {
        group: _sensor_noise(t.table(group, _noise_keys(group)), group, radius)
        for group in _SENSOR_GROUP_TABLES
    }
    gnss_t = t.table("gnss", GNSS_GRADES)
    grades = {
        f"gnss_{g}": _gnss_grade(gnss_t.table(g, _GNSS_GRADE_KEYS), radius) for g in GNSS_GRADES
    }
    gnss_t.finish()
    data = SensorData(
        **points, **groups, **grades,
        drive_torque=_drive_torque(t.table("drive_torque", _DRIVE_TORQUE_KEYS)),
    )
    t.finish()
    return data


def _check_inside_outline(p: VehicleParameters) -> None:
    """Each sensor point inside the car's bounding box at design, design frame.

    The box: ``x`` from the rear bumper, ``front_overhang_m - overall_length_m``, to the
    front bumper, ``front_overhang_m`` (the design frame's origin lies on the front axle);
    ``|y| <= overall_width_m / 2``; ``z`` from the road, ``-ride_height_m``, to the roof,
    ``overall_height_m - ride_height_m``. A box, not the body's shape: it catches a point
    given in another frame or unit, or with a sign slip, not one in the wheel arch.
    """
    bounds = (
        ("x", p.front_overhang_m - p.overall_length_m, p.front_overhang_m,
         "'vehicle.front_overhang_m' - 'vehicle.overall_length_m' (rear bumper) and "
         "'vehicle.front_overhang_m' (front bumper)"),
        ("y", -0.5 * p.overall_width_m, 0.5 * p.overall_width_m,
         "-/+ 'vehicle.overall_width_m' / 2"),
        ("z", -p.ride_height_m, p.overall_height_m - p.ride_height_m,
         "-'vehicle.ride_height_m' (the road) and 'vehicle.overall_height_m' - "
         "'vehicle.ride_height_m' (the roof)"),
    )
    for name in _SENSOR_POINTS:
        point = getattr(p.sensors, name)
        for i, (axis, low, high, what) in enumerate(bounds):
            if not low <= point[i] <= high:
                raise ParameterError(
                    f"'sensors.{name}' = {point!r} lies outside the car: {axis} = {point[i]} m "
                    f"is not between {low:.4f} and {high:.4f} m ({what}, design frame)"
                )


def parameters_from_dict(data: dict[str, Any], source: str = "") -> VehicleParameters:
    """Validate a parsed parameter file and build :class:`VehicleParameters`."""
    if not isinstance(data, dict):
        raise ParameterError(f"a parameter file must be a table of tables, got {data!r}")
    root = _Table(data, "", _ROOT_KEYS)
    veh = root.table("vehicle", _VEHICLE_KEYS)
    chassis_t = root.table("chassis", _CHASSIS_KEYS)
    chassis = RigidBodyData(
        mass_kg=chassis_t.scalar("mass_kg", positive=True),
        com_m=chassis_t.vector3("com_m"),
        inertia_kg_m2=chassis_t.inertia("inertia_kg_m2"),
    )
    p1 = chassis_t.vector3("p1_m")
    chassis_t.finish()
    rack_t = root.table("rack", _RACK_KEYS)
    rack = RackData(
        mass_kg=rack_t.scalar("mass_kg", positive=True),
        inertia_kg_m2=rack_t.inertia("inertia_kg_m2"),
        centre_m=rack_t.vector3("centre_m"),
        travel_m=rack_t.scalar("travel_m", positive=True),
    )
    rack_t.finish()
    tire = _tire(root.table("tire", _TIRE_KEYS))
    params = VehicleParameters(
        name=veh.text("name"),
        wheelbase_m=veh.scalar("wheelbase_m", positive=True),
        track_front_m=veh.scalar("track_front_m", positive=True),
        track_rear_m=veh.scalar("track_rear_m", positive=True),
        overall_length_m=veh.scalar("overall_length_m", positive=True),
        overall_width_m=veh.scalar("overall_width_m", positive=True),
        overall_height_m=veh.scalar("overall_height_m", positive=True),
        front_overhang_m=veh.scalar("front_overhang_m", nonnegative=True),
        ride_height_m=veh.scalar("ride_height_m", positive=True),
        gravity_m_per_s2=veh.scalar("gravity_m_per_s2", nonnegative=True),
        chassis=chassis,
        p1_m=p1,
        rack=rack,
        front=_front(root.table("front", _FRONT_KEYS)),
        rear=_rear(root.table("rear", _REAR_KEYS)),
        tire=tire,
        sensors=_sensors(root.table("sensors", _SENSORS_KEYS), tire),
        source=source,
    )
    veh.finish()
    root.finish()
    _check_consistency(params)
    return params


def _check_consistency(p: VehicleParameters) -> None:
    """Cross-checks between entries (geometry that must agree)."""
    checks = [
        ("front.wheel_centre_m", 2.0 * p.front.wheel_centre_m[1], p.track_front_m),
        ("rear.wheel_centre_m", 2.0 * p.rear.wheel_centre_m[1], p.track_rear_m),
        ("rear.wheel_centre_m", -p.rear.wheel_centre_m[0], p.wheelbase_m),
    ]
    for key, got, expected in checks:
        if abs(got - expected) > 1e-3:
            raise ParameterError(
                f"'{key}' = {got:.4f} m disagrees with vehicle data {expected:.4f} m"
            )
    front = p.front.wheel_centre_m
    if abs(front[0]) > 1e-3 or abs(front[2]) > 1e-3:
        raise ParameterError(
            f"'front.wheel_centre_m' = {front!r} must have x = 0 and z = 0: the design "
            f"frame's origin is midway between the front wheel centres"
        )
    if not 0.0 < p.tire.unloaded_radius_m - p.ride_height_m < 0.05:
        raise ParameterError(
            f"'vehicle.ride_height_m' = {p.ride_height_m} must be a little below "
            f"'tire.unloaded_radius_m' = {p.tire.unloaded_radius_m}"
        )
    # the rear wheel centre above the road, its tire loaded a little, as the front's
    rear_height = p.ride_height_m + p.rear.wheel_centre_m[2]
    if not 0.0 < p.tire.unloaded_radius_m - rear_height < 0.05:
        raise ParameterError(
            f"'rear.wheel_centre_m' is {rear_height:.4f} m above the road at design "
            f"('vehicle.ride_height_m' + its z): it must be a little below "
            f"'tire.unloaded_radius_m' = {p.tire.unloaded_radius_m}"
        )
    if abs(p.rack.centre_m[1]) > 1e-12:
        raise ParameterError(f"'rack.centre_m' must lie on the symmetry plane, got {p.rack.centre_m}")
    _check_inside_outline(p)


def load_parameters(path: str | Path | None = None, *, variant: str = "prototype") -> VehicleParameters:
    """Load and validate a parameter file.

    Parameters
    ----------
    path
        TOML file; default ``vehicle/data/passat.toml``.
    variant
        ``"prototype"`` (the file as it is) or ``"model"`` (the paper's model: +100 kg on
        the chassis, Section 7).
    """
    path = Path(path) if path is not None else DEFAULT_PARAMETER_FILE
    params = parameters_from_dict(read_toml(path, ParameterError, "parameter"), source=str(path))
    if variant == "prototype":
        return params
    if variant == "model":
        return params.with_extra_chassis_mass(MODEL_EXTRA_MASS_KG)
    raise ParameterError(f"unknown variant {variant!r}: use 'prototype' or 'model'")
