"""The tire law: the paper's "basic linearized formulation with saturation ellipse".

A pure function of the wheel's kinematic state, shared by the Exudyn prototype and the
in-house model (no Exudyn import here). Road: the flat plane z = 0 of the ground frame.

Symbols (all in the ground frame)
---------------------------------
``p, v``     wheel-centre position and velocity
``e``        unit spin axis of the wheel
``omega``    angular velocity of the wheel
``n = e_z``  road normal

Contact geometry::

    e_x = (e x n) / |e x n|         longitudinal (heading of the wheel on the road)
    e_y = n x e_x                   lateral, on the road
    d   = e x e_x                   in the wheel plane, pointing down
    r_l = p_z / (-d_z)              loaded radius: centre to road along d
    c   = r_l d                     contact point relative to the centre

Forces, with the material contact-point velocity ``v_c = v + omega x c``::

    delta   = r0 - r_l                                radial deflection
    F_z     = max(0, k_z delta - c_z (v_c . n))       radial spring-damper, no pull
    D       = sqrt((v . e_x)^2 + v_reg^2)             regularized slip denominator
    kappa   = -(v_c . e_x) / D                        slip ratio
    alpha   = atan((v_c . e_y) / D)                   slip angle
    F_x0    =  C_kappa F_z kappa                      linear in slip ratio
    F_y0    = -C_alpha F_z alpha                      linear in slip angle
    rho     = sqrt((F_x0 / (mu_x F_z))^2 + (F_y0 / (mu_y F_z))^2)
    (F_x, F_y) = (F_x0, F_y0) / max(1, rho)           scaled back onto the friction ellipse
    T_rr    = -f_rr F_z r_l tanh((omega . e) r_l / v_rr)   rolling resistance about e

Well-posedness at rest: ``D >= v_reg > 0`` so slip ratio and angle stay finite at zero
speed, and the tangential forces then act as stiff, linear dampers of the contact-point
slip velocity; ``tanh`` smooths the sign of the rolling-resistance torque.

The wrench acting on the wheel is returned reduced to the wheel centre:
``F = F_x e_x + F_y e_y + F_z n`` and ``M = c x F + T_rr e``.

One implementation, two arithmetics: :func:`tire_expressions` is written against a small
set of operations (:class:`TireMath`), so that the same source evaluates on floats
(:func:`tire_wrench`, used by the in-house model and the tests) and builds the C++
expression tree of Exudyn's symbolic user functions (the prototype). It is branch-free:
the contact indicator and ``max`` replace ``if`` statements, and ``rho`` is formed from
the slips so that no division by ``F_z`` occurs when the wheel is airborne.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple, Protocol

from vehicle.parameters import TireData

Vec = tuple[float, float, float]


class TireOutput(NamedTuple):
    """Tire wrench on the wheel at its centre, plus the slip quantities behind it."""

    force: Vec
    moment: Vec
    vertical_load: float
    slip_ratio: float
    slip_angle: float
    saturation: float  # rho: > 1 when the friction ellipse scales the forces back


class TireMath(Protocol):
    """The operations the tire law needs besides + - * /."""

    def sqrt(self, x: Any) -> Any: ...
    def atan(self, x: Any) -> Any: ...
    def tanh(self, x: Any) -> Any: ...
    def maximum(self, a: Any, b: Any) -> Any: ...
    def positive(self, x: Any) -> Any:
        """1 where x > 0, else 0."""
        ...


class FloatMath:
    """:class:`TireMath` on Python floats."""

    sqrt = staticmethod(math.sqrt)
    atan = staticmethod(math.atan)
    tanh = staticmethod(math.tanh)
    maximum = staticmethod(max)

    @staticmethod
    def positive(x: float) -> float:
        return 1.0 if x > 0.0 else 0.0


FLOAT_MATH = FloatMath()


def tire_expressions(p, v, e, omega, tire: TireData, ops: TireMath) -> tuple:
    """The tire law in the symbols of the module docstring, on any :class:`TireMath`.

    Returns ``(F, M, F_z, kappa, alpha, rho)`` with ``F`` and ``M`` 3-tuples.
    """
    ex0, ey0, ez0 = e[0], e[1], e[2]
    # e_x = (e x n) / |e x n| with n = (0, 0, 1)
    norm_h = ops.sqrt(ey0 * ey0 + ex0 * ex0)
    lx, ly = ey0 / norm_h, -ex0 / norm_h
    tx, ty = -ly, lx                                    # e_y = n x e_x
    dx, dy, dz = -ez0 * ly, ez0 * lx, ex0 * ly - ey0 * lx   # d = e x e_x
    r_loaded = p[2] / (-dz)
    deflection = tire.unloaded_radius_m - r_loaded
    cx, cy, cz = r_loaded * dx, r_loaded * dy, r_loaded * dz
    wx, wy, wz = omega[0], omega[1], omega[2]
    vcx = v[0] + wy * cz - wz * cy                      # v_c = v + omega x c
    vcy = v[1] + wz * cx - wx * cz
    vcz = v[2] + wx * cy - wy * cx
    fz = ops.positive(deflection) * ops.maximum(
        0.0, tire.vertical_stiffness_N_per_m * deflection - tire.vertical_damping_N_s_per_m * vcz
    )
    forward = v[0] * lx + v[1] * ly
    denominator = ops.sqrt(forward * forward + tire.slip_regularization_speed_m_per_s ** 2)
    kappa = -(vcx * lx + vcy * ly) / denominator
    alpha = ops.atan((vcx * tx + vcy * ty) / denominator)
    cx_mu = tire.longitudinal_stiffness_per_unit_load / tire.friction_longitudinal
    cy_mu = tire.cornering_stiffness_per_unit_load_per_rad / tire.friction_lateral
    rho = ops.sqrt((cx_mu * kappa) ** 2 + (cy_mu * alpha) ** 2)
    scale = fz / ops.maximum(1.0, rho)
    fx = tire.longitudinal_stiffness_per_unit_load * kappa * scale
    fy = -tire.cornering_stiffness_per_unit_load_per_rad * alpha * scale
    spin = wx * ex0 + wy * ey0 + wz * ez0
    t_rr = (-tire.rolling_resistance * fz * r_loaded
            * ops.tanh(spin * r_loaded / tire.rolling_resistance_smoothing_m_per_s))
    Fx, Fy, Fz = fx * lx + fy * tx, fx * ly + fy * ty, fz
    Mx = cy * Fz - cz * Fy + t_rr * ex0                 # M = c x F + T_rr e
    My = cz * Fx - cx * Fz + t_rr * ey0
    Mz = cx * Fy - cy * Fx + t_rr * ez0
    return (Fx, Fy, Fz), (Mx, My, Mz), fz, kappa, alpha, rho


def tire_wrench(p: Vec, v: Vec, e: Vec, omega: Vec, tire: TireData) -> TireOutput:
    """Evaluate the tire law for one wheel on floats.

    Parameters
    ----------
    p, v
        Wheel-centre position and velocity, ground frame (m, m/s).
    e
        Unit spin axis of the wheel, ground frame.
    omega
        Angular velocity of the wheel, ground frame (rad/s).
    tire
        Tire parameters.

    Returns
    -------
    TireOutput
        Force and moment on the wheel reduced to its centre; zero when airborne.
    """
    if e[0] * e[0] + e[1] * e[1] < 1e-18:
        raise ValueError(f"wheel spin axis {e!r} is normal to the road: tire law undefined")
    return TireOutput(*tire_expressions(p, v, e, omega, tire, FLOAT_MATH))
