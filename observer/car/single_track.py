"""A single-track (bicycle) model EKF: the baseline a user would pick instead of the multibody observer.

It gets the sensors the multibody observer gets in the ``esc`` set
(:data:`vehicle.measurements.SENSOR_CHANNELS`): the IMU (``accelerometer``: specific
force in chassis axes, m/s^2; ``gyro``: angular velocity in chassis axes, rad/s), the four
``wheel_speed`` channels (spin relative to the knuckle, rad/s) and the ``steering`` (rack
displacement, m). It estimates the CoM velocity in chassis axes and the yaw rate, hence
the sideslip angle at the CoM and the axle lateral forces. The filter is filterpy's
:class:`filterpy.kalman.ExtendedKalmanFilter`, with this module's discrete model and
analytic Jacobians.

Model (symbols of the code)
---------------------------
State ``x = (v_x, v_y, r)``: CoM velocity in chassis axes (m/s) and yaw rate (rad/s).
Inputs ``delta`` (road-wheel steer angle, rad, from the rack displacement ``s`` through
the linear steering ratio: ``delta = k_s s``) and ``f_x`` (the measured longitudinal
specific force ``accelerometer_x``, m/s^2). The measured specific force is the usual
choice: it carries drive, brake, rolling resistance, drag and the ``F_yf sin(delta)``
term without a drivetrain model; a drive force would need the torques, which the car's
sensors do not give.

Slip angles, with the low-speed guard of the tire law itself (``vehicle/tire.py``
divides the contact-point slip velocities by ``D = sqrt(v_x^2 + v_reg^2)``, never by
``v_x``)::

    D       = sqrt(v_x^2 + v_min^2),  v_min = params.tire.slip_regularization_speed_m_per_s
    alpha_f = delta - (v_y + a r) / D
    alpha_r =       - (v_y - b r) / D
    F_yf = C_f alpha_f,   F_yr = C_r alpha_r        (linear tires, small angles)

Well above ``v_min`` (2.5 m/s) ``D`` is ``|v_x|`` to within ``v_min^2 / (2 v_x^2)``; below
it the slip angles are not defined and the axle forces act as the tire law's do: as
linear dampers of the lateral slip velocities, so the model is smooth through standstill.

Process, with the IMU's lever arm ``rho = (rho_x, rho_y)`` (IMU point minus CoM, chassis
axes: the accelerometer sees ``a_P = a_CoM + r' e_z x rho - r^2 rho``)::

    Y   = F_yf cos(delta) + F_yr                  lateral force on the car
    N   = a F_yf cos(delta) - b F_yr               yaw moment about the CoM
    r'   = N / I_z
    v_y' = Y / m - v_x r                           m (v_y' + v_x r) = Y
    v_x' = f_x + rho_x r^2 + rho_y r' + v_y r      f_x carried to the CoM

Measurements, ``h(x, u)``, one row per channel used::

    gyro_z          = r
    accelerometer_y = g_phi Y / m + rho_x r' - rho_y r^2
    wheel_speed_i   = (v_e,i + kappa_i D) / R_i
    v_e,fl = (v_x - r t_f / 2) cos(delta) + (v_y + a r) sin(delta)
    v_e,fr = (v_x + r t_f / 2) cos(delta) + (v_y + a r) sin(delta)
    v_e,rl = v_x - r t_r / 2,   v_e,rr = v_x + r t_r / 2

``g_phi = 1 + g k_phi``: the chassis-frame accelerometer also sees ``g sin(phi)`` of the
roll ``phi``; with a roll gradient ``k_phi`` (rad per m/s^2, ``phi = k_phi Y / m`` in a
steady turn) this is compensated; the default ``k_phi = 0`` does *not* compensate it (the
model has no roll and the file gives no roll gradient; on the prototype's double lane
change ``g sin(phi)`` is about 12 % of ``accelerometer_y``). Pitch is not compensated
either: ``f_x`` carries ``g sin(theta)`` under squat and dive into ``v_x'``, which the wheel
speeds correct.

``R_i`` is the tire law's free-rolling radius, which in ``vehicle/tire.py`` is the loaded
radius ``r0 - F_z / k_z``: the static one (``R_f``, ``R_r``) changed by the load transfer
(lateral ``Y_axle h / t`` per axle, longitudinal ``m f_x h / L``), and ``kappa_i`` the
driven (rear) wheels' slip ratio ``F_x / (C_kappa F_z)`` with ``F_x = m f_x / 2``
(:func:`wheel_speeds`). Both can be switched off
(:meth:`SingleTrackParameters.from_parameters`), leaving the plain
``wheel_speed_i = v_e,i / R_axle``; without them the left-right difference of the wheel
speeds, 3 % at 6 m/s^2, contradicts the gyro.

Discretisation at the sample period ``dt`` (explicit Euler, exact Jacobian)::

    x_{k+1} = x_k + dt f(x_k, u_k),   F_k = I + dt df/dx(x_k, u_k),   Q = diag(q^2) dt

with ``q`` the process-noise densities (m/s/sqrt(s), m/s/sqrt(s), rad/s/sqrt(s)). The
stiffest eigenvalue of ``df/dx`` is about ``-(C_f + C_r) / (m D)``, ``-70 1/s`` at ``v_min``:
``dt |lambda| = 0.07`` at 1 ms.

Multirate and missing data: a NaN channel is left out of that step's update (filterpy's
update with the rows present and their block of ``R``); a missing steering or
``accelerometer_x`` holds its last value. A sample group of the wrong size raises
:class:`ValueError` naming the group and the sizes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from vehicle.corner_kinematics import solve_corner
from vehicle.measurements import SENSOR_CHANNELS
from vehicle.parameters import TireData, VehicleParameters
from vehicle.tire import tire_wrench

#: the measurement rows of the model, in this order
MEASUREMENT_CHANNELS: tuple[str, ...] = (
    "gyro_z", "accelerometer_y",
    "wheel_speed_fl", "wheel_speed_fr", "wheel_speed_rl", "wheel_speed_rr",
)
#: keys :meth:`SingleTrackEKF.update` accepts in ``u`` (overriding the sample's inputs)
INPUT_KEYS: tuple[str, ...] = ("rack_m", "delta_rad", "a_x_m_s2")

#: default noise figures: ESC-class MEMS IMU (/work/shared/notes/sensors.md: noise below
#: 15 mg RMS and 0.4 deg/s RMS, Bosch SMI7 family)
ESC_ACCELEROMETER_STD_M_S2 = 0.015 * 9.81
ESC_GYRO_STD_RAD_S = math.radians(0.4)
#: wheel speed: not a sensor figure but the model's: free rolling radius and slip
#: differ from the wheel's by "a few tenths of a percent to a few percent" (sensors.md);
#: 0.2 rad/s is 0.06 m/s, 0.25 % at 25 m/s
DEFAULT_WHEEL_SPEED_STD_RAD_S = 0.2


# --------------------------------------------------------------------------------------
# Model parameters derived from the parameter file
# --------------------------------------------------------------------------------------
def car_centre_of_mass(params: VehicleParameters) -> np.ndarray:
    """CoM of all bodies (chassis, rack, knuckles, wheels), design frame (m).

    Wheels at their centres; right-side bodies mirrored from the left.
    """
    masses, points, _ = _bodies(params)
    return (masses[:, None] * points).sum(axis=0) / masses.sum()


def _bodies(params: VehicleParameters) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(masses, CoM points, own I_zz) of every body, design frame; right corners mirrored.

    A wheel's own ``I_zz`` is its transverse inertia (its spin axis is y at design).
    """
    masses = [params.chassis.mass_kg, params.rack.mass_kg]
    points = [params.chassis.com_m, params.rack.centre_m]
    own = [params.chassis.inertia_kg_m2[2][2], params.rack.inertia_kg_m2[2][2]]
    for corner in (params.front, params.rear):
        parts = ((corner.knuckle.mass_kg, corner.knuckle.com_m, corner.knuckle.inertia_kg_m2[2][2]),
                 (corner.wheel.mass_kg, corner.wheel_centre_m, corner.wheel.transverse_inertia_kg_m2))
        for body_mass, point, izz in parts:
            for side in (1.0, -1.0):
                masses.append(body_mass)
                points.append((point[0], side * point[1], point[2]))
                own.append(izz)
    return np.asarray(masses, float), np.asarray(points, float), np.asarray(own, float)


def yaw_inertia(params: VehicleParameters, com: np.ndarray) -> float:
    """``I_z`` of the whole car about the vertical axis through ``com`` (kg m^2).

    Sum over chassis, rack, four knuckles and four wheels of each body's ``I_zz`` about its
    own CoM (design axes; a wheel's is its transverse inertia) plus
    ``m ((x - x_G)^2 + (y - y_G)^2)``. The wheels' spin does not enter (no gyroscopic term).
    """
    masses, points, own = _bodies(params)
    d2 = (points[:, 0] - com[0]) ** 2 + (points[:, 1] - com[1]) ** 2
    return float(own.sum() + np.sum(masses * d2))


def static_axle_loads(params: VehicleParameters, a: float) -> tuple[float, float]:
    """Static vertical loads of the front and rear axle (N): ``m g b / L``, ``m g a / L``."""
    weight = params.total_mass_kg * params.gravity_m_per_s2
    length = params.wheelbase_m
    return weight * (length - a) / length, weight * a / length


def free_rolling_radius(tire: TireData, wheel_load: float) -> float:
    """Loaded radius ``r0 - F_z / k_z`` at ``wheel_load`` (m).

    In ``vehicle/tire.py`` the slip ratio is zero when ``v . e_x = omega r_l``: the free
    rolling radius is the loaded radius.
    """
    return tire.unloaded_radius_m - wheel_load / tire.vertical_stiffness_N_per_m


def cornering_stiffness(tire: TireData, wheel_load: float, *, speed: float = 20.0,
                        slip: float = 1e-4) -> float:
    """``-dF_y/dalpha`` of one tire at ``alpha = 0`` and ``wheel_load`` (N/rad).

    A central difference of :func:`vehicle.tire.tire_wrench` itself: the wheel upright on
    the road at the loaded radius of ``wheel_load``, rolling freely at ``speed`` along x,
    with lateral velocities ``+-speed tan(slip)``; the slope is the lateral force's
    difference over the difference of the law's own slip angles. The law is linear in
    ``alpha`` below the friction ellipse, so the difference is exact to rounding for
    any small ``slip`` (1e-4 rad here; saturation starts near 0.05 rad).

    Raises
    ------
    ValueError
        If the law's vertical load differs from ``wheel_load`` by more than 1e-6 of it.
    """
    radius = free_rolling_radius(tire, wheel_load)
    centre = (0.0, 0.0, radius)
    axis = (0.0, 1.0, 0.0)
    omega = (0.0, speed / radius, 0.0)
    out = [tire_wrench(centre, (speed, side * speed * math.tan(slip), 0.0), axis, omega, tire)
           for side in (1.0, -1.0)]
    if abs(out[0].vertical_load - wheel_load) > 1e-6 * wheel_load:
        raise ValueError(f"tire law load {out[0].vertical_load} N differs from {wheel_load} N")
    return -(out[0].force[1] - out[1].force[1]) / (out[0].slip_angle - out[1].slip_angle)


def front_steer_angle(params: VehicleParameters, rack: float) -> float:
    """Mean road-wheel steer angle of the two front wheels at rack displacement ``rack`` (rad).

    The left wheel's toe angle ``atan2(-e_x, e_y)`` of its spin axis ``e`` from
    :func:`vehicle.corner_kinematics.solve_corner` at design height; the right wheel is
    its mirror image, so the mean is the odd part ``(delta_L(s) - delta_L(-s)) / 2``.
    """
    def left(s: float) -> float:
        e = solve_corner(params.front, 0.0, s).axis(params.front.spin_axis)
        return math.atan2(-e[0], e[1])

    return 0.5 * (left(rack) - left(-rack))


def steering_ratio(params: VehicleParameters, half_range: float = 0.02,
                   points: int = 9) -> tuple[float, float]:
    """Linear fit ``delta = k_s s`` of :func:`front_steer_angle` (rad/m) and its worst residual (rad).

    Least squares through the origin on ``points`` rack displacements evenly spread over
    ``[-half_range, half_range]`` (default +-20 mm, over twice the default maneuver's
    +-8.3 mm). ``k_s < 0``: a rack moved left steers right.
    """
    if not 0.0 < half_range <= params.rack.travel_m:
        raise ValueError(
            f"half_range = {half_range!r} m must be in (0, rack travel {params.rack.travel_m} m]"
        )
    s = np.linspace(-half_range, half_range, points)
    delta = np.array([front_steer_angle(params, float(v)) for v in s])
    k_s = float(s @ delta / (s @ s))
    return k_s, float(np.max(np.abs(delta - k_s * s)))


@dataclass(frozen=True)
class SingleTrackParameters:
    """The bicycle model's parameters (SI units); see the module docstring for the equations.

    Attributes
    ----------
    mass_kg
        ``m``: all bodies of the car.
    yaw_inertia_kg_m2
        ``I_z`` about the vertical axis through the CoM: all bodies (:func:`yaw_inertia`).
    a_m, b_m
        CoM to front and rear axle, from the CoM of all bodies (:func:`car_centre_of_mass`).
    cornering_stiffness_front_N_per_rad, cornering_stiffness_rear_N_per_rad
        ``C_f``, ``C_r``: two tires' :func:`cornering_stiffness` at the static axle load.
    steering_ratio_rad_per_m
        ``k_s`` in ``delta = k_s s`` (:func:`steering_ratio`).
    track_front_m, track_rear_m
        ``t_f``, ``t_r``.
    rolling_radius_front_m, rolling_radius_rear_m
        ``R_f``, ``R_r``: :func:`free_rolling_radius` at the static wheel loads.
    imu_offset_m
        ``rho = (rho_x, rho_y)``: IMU point minus CoM, chassis axes.
    min_speed_m_s
        ``v_min`` of the slip-angle guard.
    roll_gravity_factor
        ``g_phi = 1 + g k_phi`` of the ``accelerometer_y`` row (1: no roll compensation).
    cg_height_m
        ``h``: CoM of all bodies above the road at design.
    radius_load_compliance_m_per_N
        ``c_z = 1 / k_z``: the tire law's loaded radius is its free-rolling radius, so
        each wheel's radius follows its load; load transfer (lateral ``Y_axle h / t`` per
        axle, roll stiffness distribution not modelled; longitudinal ``m f_x h / L``)
        changes the wheel speeds by up to 3 % at 6 m/s^2. 0: radii fixed at the static
        ones.
    rear_drive_slip
        The rear wheels drive (the maneuver's ``rear_torque_N_m``): their slip ratio
        ``kappa = F_x / (C_kappa F_z)`` with ``F_x = m f_x / 2`` enters their rows.
    longitudinal_stiffness_per_unit_load
        ``C_kappa`` of the tire law.
    static_load_rear_N
        ``F_zr_static``: static rear axle load.
    """

    mass_kg: float
    yaw_inertia_kg_m2: float
    a_m: float
    b_m: float
    cornering_stiffness_front_N_per_rad: float
    cornering_stiffness_rear_N_per_rad: float
    steering_ratio_rad_per_m: float
    track_front_m: float
    track_rear_m: float
    rolling_radius_front_m: float
    rolling_radius_rear_m: float
    imu_offset_m: tuple[float, float] = (0.0, 0.0)
    min_speed_m_s: float = 2.5
    roll_gravity_factor: float = 1.0
    cg_height_m: float = 0.55
    radius_load_compliance_m_per_N: float = 0.0
    rear_drive_slip: bool = False
    longitudinal_stiffness_per_unit_load: float = 22.0
    static_load_rear_N: float = 6000.0

    def __post_init__(self) -> None:
        positive = ("mass_kg", "yaw_inertia_kg_m2", "a_m", "b_m",
                    "cornering_stiffness_front_N_per_rad", "cornering_stiffness_rear_N_per_rad",
                    "track_front_m", "track_rear_m", "rolling_radius_front_m",
                    "rolling_radius_rear_m", "min_speed_m_s", "roll_gravity_factor",
                    "cg_height_m", "longitudinal_stiffness_per_unit_load", "static_load_rear_N")
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"SingleTrackParameters.{name} must be finite and > 0, got {value!r}")
        if not (math.isfinite(self.radius_load_compliance_m_per_N)
                and self.radius_load_compliance_m_per_N >= 0.0):
            raise ValueError(f"radius_load_compliance_m_per_N must be finite and >= 0, "
                             f"got {self.radius_load_compliance_m_per_N!r}")
        if not math.isfinite(self.steering_ratio_rad_per_m):
            raise ValueError(f"steering_ratio_rad_per_m must be finite, got {self.steering_ratio_rad_per_m!r}")

    @property
    def wheelbase_m(self) -> float:
        """``L = a + b``."""
        return self.a_m + self.b_m

    @property
    def understeer_gradient_s2_per_m2(self) -> float:
        """``K = m (b C_r - a C_f) / (L^2 C_f C_r)``, in ``r / delta = v / (L (1 + K v^2))``."""
        c_f, c_r = self.cornering_stiffness_front_N_per_rad, self.cornering_stiffness_rear_N_per_rad
        return self.mass_kg * (self.b_m * c_r - self.a_m * c_f) / (self.wheelbase_m ** 2 * c_f * c_r)

    @classmethod
    def from_parameters(
        cls,
        params: VehicleParameters,
        *,
        imu_position_m: tuple[float, float, float] | None = None,
        roll_gradient_rad_per_m_s2: float = 0.0,
        steering_half_range_m: float = 0.02,
        load_transfer_radius: bool = True,
        rear_drive_slip: bool = True,
    ) -> SingleTrackParameters:
        """Derive the bicycle model from the car's parameter file.

        Parameters
        ----------
        params
            The car.
        imu_position_m
            IMU point, design frame; default ``params.sensors.imu_m`` when the file has
            it, else the CoM (no lever arm).
        roll_gradient_rad_per_m_s2
            ``k_phi`` for ``g_phi = 1 + g k_phi``; default 0, no roll compensation.
        steering_half_range_m
            Range of the steering-ratio fit (:func:`steering_ratio`).
        load_transfer_radius
            Wheel radii under load transfer (``c_z = 1 / k_z``), else fixed (``c_z = 0``).
        rear_drive_slip
            The rear wheels' drive slip in their rows.
        """
        com = car_centre_of_mass(params)
        a = float(-com[0])                 # the design frame's origin is on the front axle
        b = params.wheelbase_m - a
        load_f, load_r = static_axle_loads(params, a)
        if imu_position_m is None:
            sensors = getattr(params, "sensors", None)
            imu_position_m = tuple(sensors.imu_m) if sensors is not None else tuple(com)
        k_s, _ = steering_ratio(params, steering_half_range_m)
        return cls(
            mass_kg=params.total_mass_kg,
            yaw_inertia_kg_m2=yaw_inertia(params, com),
            a_m=a,
            b_m=b,
            cornering_stiffness_front_N_per_rad=2.0 * cornering_stiffness(params.tire, 0.5 * load_f),
            cornering_stiffness_rear_N_per_rad=2.0 * cornering_stiffness(params.tire, 0.5 * load_r),
            steering_ratio_rad_per_m=k_s,
            track_front_m=params.track_front_m,
            track_rear_m=params.track_rear_m,
            rolling_radius_front_m=free_rolling_radius(params.tire, 0.5 * load_f),
            rolling_radius_rear_m=free_rolling_radius(params.tire, 0.5 * load_r),
            imu_offset_m=(float(imu_position_m[0] - com[0]), float(imu_position_m[1] - com[1])),
            min_speed_m_s=params.tire.slip_regularization_speed_m_per_s,
            roll_gravity_factor=1.0 + params.gravity_m_per_s2 * roll_gradient_rad_per_m_s2,
            cg_height_m=float(com[2] + params.ride_height_m),
            radius_load_compliance_m_per_N=(
                1.0 / params.tire.vertical_stiffness_N_per_m if load_transfer_radius else 0.0),
            rear_drive_slip=rear_drive_slip,
            longitudinal_stiffness_per_unit_load=params.tire.longitudinal_stiffness_per_unit_load,
            static_load_rear_N=load_r,
        )


# --------------------------------------------------------------------------------------
# The model: slip angles, forces, derivatives, measurements, with their Jacobians
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class AxleForces:
    """``F_yf``, ``F_yr`` (N) and their gradients with respect to ``x`` (each ``(3,)``)."""

    front: float
    rear: float
    d_front: np.ndarray
    d_rear: np.ndarray


def axle_forces(model: SingleTrackParameters, x: np.ndarray, delta: float) -> AxleForces:
    """Linear axle forces ``F_yf = C_f alpha_f``, ``F_yr = C_r alpha_r`` and their gradients.

    ``dD/dv_x = v_x / D``, so ``d alpha_f / dx = ((v_y + a r) v_x / D^3, -1/D, -a/D)`` and
    ``d alpha_r / dx = ((v_y - b r) v_x / D^3, -1/D, b/D)``.
    """
    v_x, v_y, r = x
    a, b = model.a_m, model.b_m
    d = math.sqrt(v_x * v_x + model.min_speed_m_s ** 2)
    lat_f, lat_r = v_y + a * r, v_y - b * r
    alpha_f = delta - lat_f / d
    alpha_r = -lat_r / d
    d_alpha_f = np.array([lat_f * v_x / d ** 3, -1.0 / d, -a / d])
    d_alpha_r = np.array([lat_r * v_x / d ** 3, -1.0 / d, b / d])
    c_f, c_r = model.cornering_stiffness_front_N_per_rad, model.cornering_stiffness_rear_N_per_rad
    return AxleForces(c_f * alpha_f, c_r * alpha_r, c_f * d_alpha_f, c_r * d_alpha_r)


def _yaw_and_lateral(model: SingleTrackParameters, x: np.ndarray, delta: float):
    """``(Y, N, dY/dx, dN/dx)`` of the module docstring."""
    forces = axle_forces(model, x, delta)
    c = math.cos(delta)
    lateral = forces.front * c + forces.rear
    yaw = model.a_m * forces.front * c - model.b_m * forces.rear
    d_lateral = forces.d_front * c + forces.d_rear
    d_yaw = model.a_m * forces.d_front * c - model.b_m * forces.d_rear
    return lateral, yaw, d_lateral, d_yaw


def derivatives(model: SingleTrackParameters, x: np.ndarray, delta: float,
                f_x: float) -> tuple[np.ndarray, np.ndarray]:
    """``f(x, u) = (v_x', v_y', r')`` and ``df/dx`` (3 x 3) of the module docstring."""
    x = np.asarray(x, float)
    v_x, v_y, r = x
    rho_x, rho_y = model.imu_offset_m
    lateral, yaw, d_lateral, d_yaw = _yaw_and_lateral(model, x, delta)
    r_dot = yaw / model.yaw_inertia_kg_m2
    d_r_dot = d_yaw / model.yaw_inertia_kg_m2
    f = np.array([
        f_x + rho_x * r * r + rho_y * r_dot + v_y * r,
        lateral / model.mass_kg - v_x * r,
        r_dot,
    ])
    jac = np.empty((3, 3))
    jac[0] = rho_y * d_r_dot + np.array([0.0, r, v_y + 2.0 * rho_x * r])
    jac[1] = d_lateral / model.mass_kg - np.array([r, 0.0, v_x])
    jac[2] = d_r_dot
    return f, jac


def discrete_step(model: SingleTrackParameters, x: np.ndarray, delta: float, f_x: float,
                  dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Explicit Euler step ``x + dt f`` and its Jacobian ``F = I + dt df/dx``."""
    f, jac = derivatives(model, x, delta, f_x)
    return np.asarray(x, float) + dt * f, np.eye(3) + dt * jac


def wheel_speeds(model: SingleTrackParameters, x: np.ndarray, delta: float,
                 f_x: float) -> tuple[np.ndarray, np.ndarray]:
    """The four wheel-speed rows ``omega_i = (v_e,i + kappa_i D) / R_i`` and their gradients (4 x 3).

    ``v_e,i`` is the wheel centre's velocity along the wheel's heading (front wheels turned
    by ``delta``), ``D = sqrt(v_x^2 + v_min^2)``, ``kappa_i`` the drive slip and ``R_i`` the
    loaded radius under load transfer (see :class:`SingleTrackParameters`)::

        R_i = R_axle + c_z (s_i Y_axle h / t_axle + l_i m f_x h / (2 L))
        kappa_rear = m f_x / (2 C_kappa F_z,r),  F_z,r = (F_zr_static + m f_x h / L) / 2

    with ``s_i = +1`` left, ``-1`` right, ``l_i = +1`` front, ``-1`` rear,
    ``Y_front = F_yf cos(delta)``, ``Y_rear = F_yr``.
    """
    v_x, v_y, r = (float(v) for v in x)
    c, s = math.cos(delta), math.sin(delta)
    m, h, c_z = model.mass_kg, model.cg_height_m, model.radius_load_compliance_m_per_N
    half_f, half_r = 0.5 * model.track_front_m, 0.5 * model.track_rear_m
    lat_f = v_y + model.a_m * r
    forces = axle_forces(model, x, delta)
    pitch = c_z * m * f_x * h / (2.0 * model.wheelbase_m)
    ahead = np.array([[c, s, -half_f * c + model.a_m * s], [c, s, half_f * c + model.a_m * s],
                      [1.0, 0.0, -half_r], [1.0, 0.0, half_r]])
    v_e = np.array([(v_x - r * half_f) * c + lat_f * s, (v_x + r * half_f) * c + lat_f * s,
                    v_x - r * half_r, v_x + r * half_r])
    roll_f = c_z * h / model.track_front_m * c
    roll_r = c_z * h / model.track_rear_m
    radius = np.array([
        model.rolling_radius_front_m + pitch + roll_f * forces.front,
        model.rolling_radius_front_m + pitch - roll_f * forces.front,
        model.rolling_radius_rear_m - pitch + roll_r * forces.rear,
        model.rolling_radius_rear_m - pitch - roll_r * forces.rear,
    ])
    d_radius = np.array([roll_f * forces.d_front, -roll_f * forces.d_front,
                         roll_r * forces.d_rear, -roll_r * forces.d_rear])
    d = math.sqrt(v_x * v_x + model.min_speed_m_s ** 2)
    kappa = np.zeros(4)
    if model.rear_drive_slip:
        load = 0.5 * (model.static_load_rear_N + m * f_x * h / model.wheelbase_m)
        kappa[2:] = 0.5 * m * f_x / (model.longitudinal_stiffness_per_unit_load * load)
    numerator = v_e + kappa * d
    d_numerator = ahead + np.outer(kappa * v_x / d, [1.0, 0.0, 0.0])
    omega = numerator / radius
    d_omega = d_numerator / radius[:, None] - (omega / radius)[:, None] * d_radius
    return omega, d_omega


def measurement(model: SingleTrackParameters, x: np.ndarray, delta: float,
                f_x: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``h(x, u)`` and ``dh/dx`` (6 x 3) of :data:`MEASUREMENT_CHANNELS`."""
    x = np.asarray(x, float)
    r = float(x[2])
    rho_x, rho_y = model.imu_offset_m
    lateral, yaw, d_lateral, d_yaw = _yaw_and_lateral(model, x, delta)
    i_z, m = model.yaw_inertia_kg_m2, model.mass_kg
    omega, d_omega = wheel_speeds(model, x, delta, f_x)
    h = np.concatenate([
        [r, model.roll_gravity_factor * lateral / m + rho_x * yaw / i_z - rho_y * r * r],
        omega,
    ])
    jac = np.vstack([
        [0.0, 0.0, 1.0],
        model.roll_gravity_factor * d_lateral / m + rho_x * d_yaw / i_z
        - np.array([0.0, 0.0, 2.0 * rho_y * r]),
        d_omega,
    ])
    return h, jac


# --------------------------------------------------------------------------------------
# The online filter
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SingleTrackEstimate:
    """The filter's estimate after one update, with standard deviations from its covariance.

    ``v_x``, ``v_y`` (m/s, chassis axes, CoM), ``r`` (rad/s); ``sideslip_rad`` is
    ``beta = atan2(v_y, v_x)`` (std through ``dbeta/dx = (-v_y, v_x, 0) / (v_x^2 + v_y^2)``,
    infinite at standstill); ``speed_m_s = sqrt(v_x^2 + v_y^2)`` (std through
    ``(v_x, v_y, 0) / speed``, that of ``v_x`` at standstill); the axle lateral forces
    ``F_yf``, ``F_yr`` in wheel axes (N, std through their gradients, ``delta`` taken as
    known). ``delta_rad`` is the steer angle used, ``channels_used`` the measurement rows
    of this update.
    """

    t: float
    v_x: float
    v_y: float
    r: float
    sideslip_rad: float
    speed_m_s: float
    lateral_force_front_N: float
    lateral_force_rear_N: float
    v_x_std: float
    v_y_std: float
    r_std: float
    sideslip_std_rad: float
    speed_std_m_s: float
    lateral_force_front_std_N: float
    lateral_force_rear_std_N: float
    delta_rad: float
    channels_used: tuple[str, ...]


def _std(gradient: np.ndarray, p: np.ndarray) -> float:
    return float(math.sqrt(max(0.0, float(gradient @ p @ gradient))))


def make_estimate(model: SingleTrackParameters, t: float, x: np.ndarray, p: np.ndarray,
                  delta: float, channels_used: tuple[str, ...] = ()) -> SingleTrackEstimate:
    """Build a :class:`SingleTrackEstimate` from the state ``x`` and its covariance ``p``."""
    v_x, v_y, r = (float(v) for v in x)
    speed2 = v_x * v_x + v_y * v_y
    if speed2 > 0.0:
        speed = math.sqrt(speed2)
        beta_std = _std(np.array([-v_y, v_x, 0.0]) / speed2, p)
        speed_std = _std(np.array([v_x, v_y, 0.0]) / speed, p)
    else:
        speed, beta_std, speed_std = 0.0, math.inf, math.sqrt(p[0, 0])
    forces = axle_forces(model, np.array([v_x, v_y, r]), delta)
    return SingleTrackEstimate(
        t=t, v_x=v_x, v_y=v_y, r=r, sideslip_rad=math.atan2(v_y, v_x), speed_m_s=speed,
        lateral_force_front_N=forces.front, lateral_force_rear_N=forces.rear,
        v_x_std=math.sqrt(p[0, 0]), v_y_std=math.sqrt(p[1, 1]), r_std=math.sqrt(p[2, 2]),
        sideslip_std_rad=beta_std, speed_std_m_s=speed_std,
        lateral_force_front_std_N=_std(forces.d_front, p),
        lateral_force_rear_std_N=_std(forces.d_rear, p),
        delta_rad=delta, channels_used=channels_used,
    )


def check_sample(sample: Mapping[str, np.ndarray] | None) -> dict[str, np.ndarray]:
    """The sample's groups as float arrays of their sizes in :data:`SENSOR_CHANNELS`.

    Raises
    ------
    ValueError
        For a group not in :data:`SENSOR_CHANNELS` or an array of the wrong size; the
        message names the group and both sizes.
    """
    checked: dict[str, np.ndarray] = {}
    for group, values in (sample or {}).items():
        if group not in SENSOR_CHANNELS:
            raise ValueError(f"unknown sensor group {group!r}: the groups are {sorted(SENSOR_CHANNELS)}")
        arr = np.asarray(values, dtype=float).reshape(-1)
        expected = len(SENSOR_CHANNELS[group])
        if arr.size != expected:
            raise ValueError(
                f"sample[{group!r}] has {arr.size} values, the group has {expected} channels "
                f"{SENSOR_CHANNELS[group]}"
            )
        checked[group] = arr
    return checked


def _channel_values(sample: dict[str, np.ndarray]) -> np.ndarray:
    """The values of :data:`MEASUREMENT_CHANNELS` in the sample, NaN where absent."""
    gyro = sample.get("gyro", np.full(3, np.nan))
    accel = sample.get("accelerometer", np.full(3, np.nan))
    wheels = sample.get("wheel_speed", np.full(4, np.nan))
    return np.concatenate([[gyro[2], accel[1]], wheels])


class SingleTrackEKF:
    """Online single-track EKF on filterpy's :class:`~filterpy.kalman.ExtendedKalmanFilter`.

    Parameters
    ----------
    model
        The bicycle model (:meth:`SingleTrackParameters.from_parameters`).
    dt
        Sample period (s): every update comes ``n dt`` after the previous one, ``n >= 1``.
    t0
        Time of the initial state.
    x0
        Initial ``(v_x, v_y, r)``; default None: taken at the first update from the
        sample (``v_x`` from the mean of the rear wheel speeds present, else of the front
        ones, times their radius; ``r`` from ``gyro_z``; ``v_y = 0``), missing ones 0.
    initial_std
        Standard deviations of ``x0`` (m/s, m/s, rad/s); default (1.0, 0.5, 0.05).
    process_noise
        Densities ``q`` of ``Q = diag(q^2) dt`` (m/s/sqrt(s), m/s/sqrt(s), rad/s/sqrt(s));
        default (0.5, 0.3, 0.1): tuning, covering the linear-tire, no-roll and no-pitch
        model errors, not derived.
    accelerometer_std, gyro_std
        Measurement stds of ``accelerometer_y`` (m/s^2) and ``gyro_z`` (rad/s); defaults
        the ESC-class noise figures :data:`ESC_ACCELEROMETER_STD_M_S2` (15 mg) and
        :data:`ESC_GYRO_STD_RAD_S` (0.4 deg/s).
    wheel_speed_std
        Measurement std of each wheel speed (rad/s); default
        :data:`DEFAULT_WHEEL_SPEED_STD_RAD_S`.
    """

    def __init__(
        self,
        model: SingleTrackParameters,
        *,
        dt: float = 1e-3,
        t0: float = 0.0,
        x0: tuple[float, float, float] | None = None,
        initial_std: tuple[float, float, float] = (1.0, 0.5, 0.05),
        process_noise: tuple[float, float, float] = (0.5, 0.3, 0.1),
        accelerometer_std: float = ESC_ACCELEROMETER_STD_M_S2,
        gyro_std: float = ESC_GYRO_STD_RAD_S,
        wheel_speed_std: float = DEFAULT_WHEEL_SPEED_STD_RAD_S,
    ) -> None:
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be finite and > 0, got {dt!r}")
        for name, value in (("accelerometer_std", accelerometer_std), ("gyro_std", gyro_std),
                            ("wheel_speed_std", wheel_speed_std)):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        self.model = model
        self.dt = float(dt)
        self.t0 = float(t0)
        self.t = self.t0
        self._step = 0                      # t = t0 + _step dt
        self._updated = False               # an update at t0 is allowed once
        self._initial_std = _positive3("initial_std", initial_std)
        q = _positive3("process_noise", process_noise, allow_zero=True)
        self._stds = np.array([gyro_std, accelerometer_std, *4 * [wheel_speed_std]], float)
        self.kf = ExtendedKalmanFilter(dim_x=3, dim_z=len(MEASUREMENT_CHANNELS))
        self.kf.Q = np.diag(q ** 2) * self.dt
        self.kf.R = np.diag(self._stds ** 2)
        self.kf.P = np.diag(self._initial_std ** 2)
        self._initialised = x0 is not None
        if x0 is not None:
            self.kf.x = _positive3("x0", x0, any_sign=True).reshape(3, 1)
        self._rack = 0.0
        self._delta: float | None = None
        self._f_x = 0.0

    @classmethod
    def from_parameters(cls, params: VehicleParameters, **kwargs) -> SingleTrackEKF:
        """The filter on :meth:`SingleTrackParameters.from_parameters` of ``params``."""
        return cls(SingleTrackParameters.from_parameters(params), **kwargs)

    @classmethod
    def from_sensor_parameters(cls, params: VehicleParameters, **kwargs) -> SingleTrackEKF:
        """The filter with its measurement stds from ``params.sensors`` (the parameter file).

        Each std is the channel's white noise and its quantization in quadrature,
        ``sqrt(noise_std^2 + resolution^2 / 12)``, of ``accelerometer_y``, ``gyro_z`` and
        the wheel speeds (the largest of the four). The sensors' biases are not in ``R``:
        the three-state filter has no bias states, and a bias is no white noise. Other
        keyword arguments go to the constructor (and override these).
        """
        sensors = params.sensors

        def std(noise, channel: int) -> float:
            return float(math.hypot(noise.noise_std[channel], noise.resolution / math.sqrt(12.0)))

        wheel = max(std(sensors.wheel_speed, i) for i in range(len(sensors.wheel_speed.noise_std)))
        stds = {"accelerometer_std": std(sensors.accelerometer, 1),
                "gyro_std": std(sensors.gyro, 2), "wheel_speed_std": wheel}
        return cls.from_parameters(params, **{**stds, **kwargs})

    @property
    def x(self) -> np.ndarray:
        """Current state ``(v_x, v_y, r)`` (a copy)."""
        return self.kf.x.reshape(3).copy()

    @property
    def P(self) -> np.ndarray:
        """Current covariance (a copy)."""
        return self.kf.P.copy()

    @property
    def delta(self) -> float:
        """Steer angle held for the next prediction (rad)."""
        return self._delta if self._delta is not None else self.model.steering_ratio_rad_per_m * self._rack

    def _steps_to(self, t: float) -> int:
        """Prediction steps from ``self.t`` to ``t``; raises if ``t`` is off the grid or past."""
        if not math.isfinite(t):
            raise ValueError(f"t = {t!r} s is not finite")
        k = round((t - self.t0) / self.dt)
        if abs(t - self.t0 - k * self.dt) > 1e-6 * self.dt or k < self._step:
            raise ValueError(
                f"t = {t!r} s is not on the grid t0 + k dt = {self.t0!r} + k {self.dt!r} s "
                f"with k >= {self._step} (the last update's)"
            )
        n = k - self._step
        if n == 0 and self._updated:
            raise ValueError(f"t = {t!r} s repeats the time of the last update")
        return int(n)

    def _inputs(self, sample: dict[str, np.ndarray], u: Mapping[str, float] | None) -> None:
        """Hold the sample's rack and ``accelerometer_x`` (NaN: keep the last); ``u`` overrides."""
        rack = sample.get("steering", np.array([np.nan]))[0]
        if math.isfinite(rack):
            self._rack, self._delta = float(rack), None
        f_x = sample.get("accelerometer", np.full(3, np.nan))[0]
        if math.isfinite(f_x):
            self._f_x = float(f_x)
        for key, value in (u or {}).items():
            if key not in INPUT_KEYS:
                raise ValueError(f"unknown input {key!r}: the inputs are {INPUT_KEYS}")
            if not math.isfinite(value):
                raise ValueError(f"input u[{key!r}] = {value!r} is not finite")
            if key == "rack_m":
                self._rack, self._delta = float(value), None
            elif key == "delta_rad":
                self._delta = float(value)
            else:
                self._f_x = float(value)

    def _initialise(self, values: np.ndarray) -> None:
        r_f, r_r = self.model.rolling_radius_front_m, self.model.rolling_radius_rear_m
        rear, front = values[4:6] * r_r, values[2:4] * r_f
        rear, front = rear[np.isfinite(rear)], front[np.isfinite(front)]
        v_x = rear.mean() if rear.size else front.mean() if front.size else 0.0
        r = values[0] if math.isfinite(values[0]) else 0.0
        self.kf.x = np.array([[v_x], [0.0], [r]])
        self._initialised = True

    def predict(self) -> None:
        """One step ``dt`` of the model with the held inputs (filterpy's predict)."""
        x_next, jac = discrete_step(self.model, self.x, self.delta, self._f_x, self.dt)
        self.kf.F = jac
        self.kf.x = x_next.reshape(3, 1)
        # filterpy's predict() would form F x; the model is nonlinear, so the state is
        # stepped above and only the covariance P = F P F^T + Q is filterpy's
        self.kf.P = jac @ self.kf.P @ jac.T + self.kf.Q
        self.kf.x_prior, self.kf.P_prior = self.kf.x.copy(), self.kf.P.copy()

    def update(self, t: float, sample: Mapping[str, np.ndarray] | None,
               u: Mapping[str, float] | None = None) -> SingleTrackEstimate:
        """Predict to ``t`` with the held inputs, then correct with the channels present.

        Parameters
        ----------
        t
            Time of the sample (s), on the grid ``t0 + n dt``.
        sample
            Sensor group name -> array of its channels (:data:`SENSOR_CHANNELS`); NaN: a
            missing channel; None or empty: predict only. Used: ``gyro_z``,
            ``accelerometer_y``, the four wheel speeds (measurements), ``accelerometer_x``
            and ``steering`` (inputs, held from this sample on); other groups and channels
            are checked for size and ignored.
        u
            Optional inputs overriding the sample's: ``rack_m``, ``delta_rad`` (the steer
            angle itself) or ``a_x_m_s2``.

        Raises
        ------
        ValueError
            A sample group of the wrong size or unknown, an unknown or non-finite input,
            a time off the grid; nothing is changed then.
        """
        checked = check_sample(sample)
        steps = self._steps_to(float(t))
        for key, value in (u or {}).items():
            if key not in INPUT_KEYS or not math.isfinite(value):
                raise ValueError(f"input u[{key!r}] = {value!r}: the inputs are finite {INPUT_KEYS}")
        values = _channel_values(checked)
        for _ in range(steps):
            self.predict()
        self._step += steps
        self.t = self.t0 + self._step * self.dt
        self._updated = True
        self._inputs(checked, u)
        if not self._initialised:
            self._initialise(values)
        present = np.flatnonzero(np.isfinite(values))
        if present.size:
            self._correct(values[present], present)
        return make_estimate(self.model, self.t, self.x, self.kf.P, self.delta,
                             tuple(MEASUREMENT_CHANNELS[i] for i in present))

    def _correct(self, z: np.ndarray, rows: np.ndarray) -> None:
        """filterpy's EKF update on the rows present, with their block of ``R``."""
        delta, f_x = self.delta, self._f_x
        model = self.model

        def h_jacobian(x: np.ndarray) -> np.ndarray:
            return measurement(model, x.reshape(3), delta, f_x)[1][rows]

        def h_x(x: np.ndarray) -> np.ndarray:
            return measurement(model, x.reshape(3), delta, f_x)[0][rows].reshape(-1, 1)

        self.kf.update(z.reshape(-1, 1), h_jacobian, h_x, R=np.diag(self._stds[rows] ** 2))


def _positive3(name: str, values, *, allow_zero: bool = False, any_sign: bool = False) -> np.ndarray:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.size != 3 or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be three finite numbers, got {values!r}")
    if not any_sign and (np.any(arr < 0.0) or (not allow_zero and np.any(arr == 0.0))):
        raise ValueError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {values!r}")
    return arr


# --------------------------------------------------------------------------------------
# Demonstration on a recorded run of the car (not a study)
# --------------------------------------------------------------------------------------
#: the sensor groups the filter reads (the multibody observer's ``esc`` set)
ESC_GROUPS: tuple[str, ...] = ("accelerometer", "gyro", "wheel_speed", "steering")


def sensors_from_run(run, params: VehicleParameters) -> tuple[dict[str, np.ndarray], tuple[float, float, float]]:
    """The ``esc`` groups of a :class:`vehicle.run.VehicleRun` as ``(N, k)`` arrays, and the IMU point.

    The run's own ``sensors`` when it has all of :data:`ESC_GROUPS` (the IMU then at
    ``params.sensors.imu_m``); otherwise the true channels from its reference motion, with
    ``A`` = ``run.chassis_rotation`` (columns: the chassis axes, ground frame) and the IMU
    at the chassis CoM: ``accelerometer = A^T (a_com - g)``, ``gyro = A^T omega``,
    ``wheel_speed`` the central difference of the ``theta_*`` channels, ``steering`` the
    achieved rack displacement.
    """
    own = getattr(run, "sensors", None) or {}
    if all(group in own for group in ESC_GROUPS):
        return {g: np.asarray(own[g], float) for g in ESC_GROUPS}, tuple(params.sensors.imu_m)
    rot_t = np.transpose(run.chassis_rotation, (0, 2, 1))
    gravity = np.array([0.0, 0.0, -params.gravity_m_per_s2])
    theta = run.channels[:, list(run.channel_names).index("theta_fl"):][:, :4]
    samples = {
        "accelerometer": np.einsum("nij,nj->ni", rot_t, run.com_acceleration - gravity),
        "gyro": np.einsum("nij,nj->ni", rot_t, run.chassis_angular_velocity),
        "wheel_speed": np.gradient(theta, run.time, axis=0),
        "steering": np.asarray(run.rack, float).reshape(-1, 1),
    }
    return samples, tuple(params.chassis.com_m)


def reference_from_run(run, params: VehicleParameters) -> dict[str, np.ndarray]:
    """True ``v_x``, ``v_y`` (car CoM, chassis axes), ``r``, sideslip and axle forces of a run.

    The chassis CoM's velocity carried to the CoM of all bodies (``+ r e_z x (G - G_ch)``,
    design offsets); the axle forces are the tire forces' chassis-y components summed per
    axle (``F_yf cos(delta) + F_xf sin(delta)`` for the front).
    """
    rot_t = np.transpose(run.chassis_rotation, (0, 2, 1))
    v = np.einsum("nij,nj->ni", rot_t, run.com_velocity)
    omega = np.einsum("nij,nj->ni", rot_t, run.chassis_angular_velocity)
    offset = car_centre_of_mass(params) - np.asarray(params.chassis.com_m)
    r = omega[:, 2]
    v_x, v_y = v[:, 0] - r * offset[1], v[:, 1] + r * offset[0]
    force = np.einsum("nij,nkj->nki", rot_t, run.tire_force)
    return {
        "v_x": v_x, "v_y": v_y, "r": r, "sideslip_rad": np.arctan2(v_y, v_x),
        "lateral_force_front_N": force[:, 0, 1] + force[:, 1, 1],
        "lateral_force_rear_N": force[:, 2, 1] + force[:, 3, 1],
    }


def filter_samples(ekf: SingleTrackEKF, time: np.ndarray,
                   samples: Mapping[str, np.ndarray]) -> list[SingleTrackEstimate]:
    """Feed ``ekf`` the rows of ``samples`` (group -> ``(N, k)``) at ``time`` (``(N,)``), in order."""
    return [ekf.update(float(t), {g: v[i] for g, v in samples.items()}) for i, t in enumerate(time)]


def demonstrate_on_run(run, params: VehicleParameters, t_start: float, t_end: float,
                       **filter_kwargs) -> dict[str, float]:
    """Run the filter on ``[t_start, t_end]`` of a recorded run; RMS and max errors against its truth.

    The filter starts at ``t_start`` from the first sample (:class:`SingleTrackEKF`,
    ``x0=None``), on the run's step. Returns ``{quantity}_rms`` and ``{quantity}_max`` for
    ``v_x``, ``v_y``, ``r``, ``sideslip_rad``, ``lateral_force_front_N`` (estimate resolved on
    the chassis y axis, ``F_yf cos(delta)``) and ``lateral_force_rear_N``, and
    ``sideslip_std_rad_mean``, the filter's mean reported sideslip std.
    """
    samples, imu = sensors_from_run(run, params)
    keep = (run.time >= t_start - 1e-9) & (run.time <= t_end + 1e-9)
    if keep.sum() < 2:
        raise ValueError(f"[{t_start!r}, {t_end!r}] s keeps fewer than two samples of the run")
    time = run.time[keep]
    model = SingleTrackParameters.from_parameters(params, imu_position_m=imu)
    ekf = SingleTrackEKF(model, dt=float(run.dt), t0=float(time[0]), **filter_kwargs)
    estimates = filter_samples(ekf, time, {g: v[keep] for g, v in samples.items()})
    truth = {k: v[keep] for k, v in reference_from_run(run, params).items()}
    est = {
        "v_x": [e.v_x for e in estimates], "v_y": [e.v_y for e in estimates],
        "r": [e.r for e in estimates], "sideslip_rad": [e.sideslip_rad for e in estimates],
        "lateral_force_front_N": [e.lateral_force_front_N * math.cos(e.delta_rad) for e in estimates],
        "lateral_force_rear_N": [e.lateral_force_rear_N for e in estimates],
    }
    summary: dict[str, float] = {}
    for key, values in est.items():
        err = np.asarray(values) - truth[key]
        summary[f"{key}_rms"] = float(np.sqrt(np.mean(err ** 2)))
        summary[f"{key}_max"] = float(np.max(np.abs(err)))
        summary[f"{key}_true_max"] = float(np.max(np.abs(truth[key])))
    summary["sideslip_std_rad_mean"] = float(np.mean([e.sideslip_std_rad for e in estimates]))
    return summary
