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
"""

from __future__ import annotations

import math
from typing import NamedTuple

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


_ZERO = (0.0, 0.0, 0.0)
_AIRBORNE = TireOutput(_ZERO, _ZERO, 0.0, 0.0, 0.0, 0.0)


def tire_wrench(p: Vec, v: Vec, e: Vec, omega: Vec, tire: TireData) -> TireOutput:
    """Evaluate the tire law for one wheel.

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
    ex0, ey0, ez0 = e
    # e_x = e x n with n = (0, 0, 1)
    hx, hy = ey0, -ex0
    norm_h = math.sqrt(hx * hx + hy * hy)
    if norm_h < 1e-9:
        raise ValueError(f"wheel spin axis {e!r} is normal to the road: tire law undefined")
    lx, ly = hx / norm_h, hy / norm_h          # e_x (z component 0)
    tx, ty = -ly, lx                            # e_y = n x e_x
    # d = e x e_x
    dx = -ez0 * ly
    dy = ez0 * lx
    dz = ex0 * ly - ey0 * lx
    r_loaded = p[2] / -dz
    deflection = tire.unloaded_radius_m - r_loaded
    if deflection <= 0.0:
        return _AIRBORNE
    cx, cy, cz = r_loaded * dx, r_loaded * dy, r_loaded * dz
    wx, wy, wz = omega
    # v_c = v + omega x c
    vcx = v[0] + wy * cz - wz * cy
    vcy = v[1] + wz * cx - wx * cz
    vcz = v[2] + wx * cy - wy * cx
    fz = tire.vertical_stiffness_N_per_m * deflection - tire.vertical_damping_N_s_per_m * vcz
    if fz <= 0.0:
        return _AIRBORNE
    forward = v[0] * lx + v[1] * ly
    denominator = math.sqrt(forward * forward + tire.slip_regularization_speed_m_per_s ** 2)
    slip_ratio = -(vcx * lx + vcy * ly) / denominator
    slip_angle = math.atan((vcx * tx + vcy * ty) / denominator)
    fx = tire.longitudinal_stiffness_per_unit_load * fz * slip_ratio
    fy = -tire.cornering_stiffness_per_unit_load_per_rad * fz * slip_angle
    ux = fx / (tire.friction_longitudinal * fz)
    uy = fy / (tire.friction_lateral * fz)
    rho = math.sqrt(ux * ux + uy * uy)
    if rho > 1.0:
        fx /= rho
        fy /= rho
    spin = wx * ex0 + wy * ey0 + wz * ez0
    t_rr = (
        -tire.rolling_resistance * fz * r_loaded
        * math.tanh(spin * r_loaded / tire.rolling_resistance_smoothing_m_per_s)
    )
    Fx = fx * lx + fy * tx
    Fy = fx * ly + fy * ty
    Fz = fz
    # M = c x F + T_rr e
    Mx = cy * Fz - cz * Fy + t_rr * ex0
    My = cz * Fx - cx * Fz + t_rr * ey0
    Mz = cx * Fy - cy * Fx + t_rr * ez0
    return TireOutput((Fx, Fy, Fz), (Mx, My, Mz), fz, slip_ratio, slip_angle, rho)
