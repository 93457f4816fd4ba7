"""The car's parameters: one TOML file, loaded into frozen, validated dataclasses.

Both engines, the Exudyn prototype and the in-house natural-coordinate model, are built
from the same :class:`VehicleParameters`. Hard points are given in the chassis-fixed
design frame for the left side; :func:`mirror` gives the right side.

Every key carries its unit in its name (``mass_kg``, ``stiffness_N_per_m``); a key that is
missing, unknown (for instance a quantity given with another unit suffix), of the wrong
shape or sign raises :class:`ParameterError` naming the key.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vehicle.toml_file import read_toml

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
class VehicleParameters:
    """Everything both engines need to build the car."""

    name: str
    wheelbase_m: float
    track_front_m: float
    track_rear_m: float
    overall_length_m: float
    overall_width_m: float
    front_overhang_m: float
    ride_height_m: float
    gravity_m_per_s2: float
    chassis: RigidBodyData
    p1_m: Vector3
    rack: RackData
    front: McPhersonData
    rear: MultiLinkData
    tire: TireData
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
class _Table:
    """A TOML table that tracks which keys were read, to reject unknown ones."""

    def __init__(self, data: dict[str, Any], path: str) -> None:
        self._data = data
        self._path = path
        self._used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self._path}.{name}" if self._path else name

    def raw(self, name: str) -> Any:
        if name not in self._data:
            raise ParameterError(f"missing key '{self.key(name)}'")
        self._used.add(name)
        return self._data[name]

    def table(self, name: str) -> _Table:
        value = self.raw(name)
        if not isinstance(value, dict):
            raise ParameterError(f"'{self.key(name)}' must be a table")
        return _Table(value, self.key(name))

    def scalar(self, name: str, *, positive: bool = False, nonnegative: bool = False) -> float:
        value = self.raw(name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"'{self.key(name)}' must be a number, got {value!r}")
        value = float(value)
        if not np.isfinite(value):
            raise ParameterError(f"'{self.key(name)}' must be finite, got {value!r}")
        if positive and value <= 0.0:
            raise ParameterError(f"'{self.key(name)}' must be > 0, got {value!r}")
        if nonnegative and value < 0.0:
            raise ParameterError(f"'{self.key(name)}' must be >= 0, got {value!r}")
        return value

    def vector3(self, name: str) -> Vector3:
        value = self.raw(name)
        arr = _as_array(value, (3,), self.key(name))
        return (float(arr[0]), float(arr[1]), float(arr[2]))

    def point_pair(self, name: str) -> tuple[Vector3, Vector3]:
        arr = _as_array(self.raw(name), (2, 3), self.key(name))
        return (tuple(map(float, arr[0])), tuple(map(float, arr[1])))  # type: ignore[return-value]

    def unit_vector(self, name: str) -> Vector3:
        v = self.vector3(name)
        n = float(np.linalg.norm(v))
        if abs(n - 1.0) > 1e-9:
            raise ParameterError(f"'{self.key(name)}' must be a unit vector, its norm is {n!r}")
        return v

    def inertia(self, name: str) -> Matrix3:
        arr = _as_array(self.raw(name), (3, 3), self.key(name))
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
        unknown = sorted(set(self._data) - self._used)
        if unknown:
            names = ", ".join(f"'{self.key(u)}'" for u in unknown)
            known = ", ".join(sorted(self._used))
            raise ParameterError(
                f"unknown key(s) {names} (wrong unit suffix or misspelt?); "
                f"known keys here: {known}"
            )


def _as_array(value: Any, shape: tuple[int, ...], key: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"'{key}' must be numeric of shape {shape}, got {value!r}") from exc
    if arr.shape != shape:
        raise ParameterError(f"'{key}' must have shape {shape}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"'{key}' must be finite, got {value!r}")
    return arr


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


def _check_left(key: str, point: Vector3) -> None:
    if point[1] <= 0.0:
        raise ParameterError(f"'{key}' must be a left-side point (y > 0), got {point!r}")


def _left_points(t: _Table, names: tuple[str, ...]) -> dict[str, Vector3]:
    points = {name: t.vector3(name) for name in names}
    for name, p in points.items():
        _check_left(t.key(name), p)
    return points


def _corner_parts(t: _Table) -> dict[str, Any]:
    """Entries every corner has: spin axis, knuckle, wheel, spring, anti-roll bar."""
    return {
        "spin_axis": t.unit_vector("spin_axis"),
        "knuckle": _rigid_body(t.table("knuckle")),
        "wheel": _wheel(t.table("wheel")),
        "spring": _spring(t.table("spring")),
        "anti_roll_bar_N_per_m": _anti_roll_bar(t.table("anti_roll_bar")),
    }


def _front(t: _Table) -> McPhersonData:
    points = _left_points(t, (
        "wheel_centre_m", "lower_arm_front_pivot_m", "lower_arm_rear_pivot_m", "ball_joint_m",
        "strut_top_m", "strut_lower_m", "tie_rod_inner_m", "tie_rod_outer_m",
    ))
    data = McPhersonData(**points, **_corner_parts(t))
    t.finish()
    return data


def _rear(t: _Table) -> MultiLinkData:
    pairs = {
        name: t.point_pair(name)
        for name in (
            "upper_front_link_m",
            "upper_rear_link_m",
            "lower_link_m",
            "trailing_link_m",
            "toe_link_m",
        )
    }
    for name, (a, b) in pairs.items():
        _check_left(t.key(name), a)
        _check_left(t.key(name), b)
        if np.linalg.norm(np.subtract(a, b)) < 1e-3:
            raise ParameterError(f"'{t.key(name)}' has coincident end points {a!r}")
    points = _left_points(t, ("wheel_centre_m", "spring_top_m", "spring_lower_m"))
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


def parameters_from_dict(data: dict[str, Any], source: str = "") -> VehicleParameters:
    """Validate a parsed parameter file and build :class:`VehicleParameters`."""
    root = _Table(data, "")
    veh = root.table("vehicle")
    chassis_t = root.table("chassis")
    chassis = RigidBodyData(
        mass_kg=chassis_t.scalar("mass_kg", positive=True),
        com_m=chassis_t.vector3("com_m"),
        inertia_kg_m2=chassis_t.inertia("inertia_kg_m2"),
    )
    p1 = chassis_t.vector3("p1_m")
    chassis_t.finish()
    rack_t = root.table("rack")
    rack = RackData(
        mass_kg=rack_t.scalar("mass_kg", positive=True),
        inertia_kg_m2=rack_t.inertia("inertia_kg_m2"),
        centre_m=rack_t.vector3("centre_m"),
        travel_m=rack_t.scalar("travel_m", positive=True),
    )
    rack_t.finish()
    params = VehicleParameters(
        name=veh.text("name"),
        wheelbase_m=veh.scalar("wheelbase_m", positive=True),
        track_front_m=veh.scalar("track_front_m", positive=True),
        track_rear_m=veh.scalar("track_rear_m", positive=True),
        overall_length_m=veh.scalar("overall_length_m", positive=True),
        overall_width_m=veh.scalar("overall_width_m", positive=True),
        front_overhang_m=veh.scalar("front_overhang_m", nonnegative=True),
        ride_height_m=veh.scalar("ride_height_m", positive=True),
        gravity_m_per_s2=veh.scalar("gravity_m_per_s2", nonnegative=True),
        chassis=chassis,
        p1_m=p1,
        rack=rack,
        front=_front(root.table("front")),
        rear=_rear(root.table("rear")),
        tire=_tire(root.table("tire")),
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
    if not 0.0 < p.tire.unloaded_radius_m - p.ride_height_m < 0.05:
        raise ParameterError(
            f"'vehicle.ride_height_m' = {p.ride_height_m} must be a little below "
            f"'tire.unloaded_radius_m' = {p.tire.unloaded_radius_m}"
        )
    if abs(p.rack.centre_m[1]) > 1e-12:
        raise ParameterError(f"'rack.centre_m' must lie on the symmetry plane, got {p.rack.centre_m}")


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
