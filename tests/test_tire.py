"""The tire law: linear range, friction ellipse, free rolling, rest, symmetry."""

import math

import numpy as np
import pytest

from vehicle.parameters import load_parameters
from vehicle.tire import tire_wrench

TIRE = load_parameters().tire
R0 = TIRE.unloaded_radius_m
DEFLECTION = 0.015
H = R0 - DEFLECTION           # wheel-centre height
AXIS = (0.0, 1.0, 0.0)        # upright wheel heading +x


def rolling(v: float, slip_ratio: float = 0.0, slip_angle: float = 0.0):
    """Wheel at height H moving at v (heading +x) with the given slip ratio / angle."""
    vx = v
    vy = v * math.tan(slip_angle)
    # kappa = (omega r - v_x) / D with D = sqrt(v^2 + v_reg^2)
    d = math.hypot(vx, TIRE.slip_regularization_speed_m_per_s)
    omega = (vx + slip_ratio * d) / H
    return tire_wrench((0.0, 0.0, H), (vx, vy, 0.0), AXIS, (0.0, omega, 0.0), TIRE)


def test_vertical_force_is_the_radial_spring_at_rest():
    out = tire_wrench((0.0, 0.0, H), (0, 0, 0), AXIS, (0, 0, 0), TIRE)
    assert out.vertical_load == pytest.approx(TIRE.vertical_stiffness_N_per_m * DEFLECTION)
    assert out.force[0] == 0.0 and out.force[1] == 0.0


def test_vertical_damping():
    out = tire_wrench((0.0, 0.0, H), (0, 0, -0.1), AXIS, (0, 0, 0), TIRE)
    expected = TIRE.vertical_stiffness_N_per_m * DEFLECTION + 0.1 * TIRE.vertical_damping_N_s_per_m
    assert out.vertical_load == pytest.approx(expected)


def test_zero_tangential_force_when_free_rolling():
    out = rolling(25.0)
    assert abs(out.force[0]) < 1e-9 and abs(out.force[1]) < 1e-9
    assert out.slip_ratio == pytest.approx(0.0, abs=1e-14)


def test_longitudinal_slope_equals_stiffness():
    k = 1e-4
    fz = rolling(20.0).vertical_load
    slope = (rolling(20.0, k).force[0] - rolling(20.0, -k).force[0]) / (2 * k)
    assert slope == pytest.approx(TIRE.longitudinal_stiffness_per_unit_load * fz, rel=1e-6)


def test_lateral_slope_equals_cornering_stiffness():
    a = 1e-4
    fz = rolling(20.0).vertical_load
    plus, minus = rolling(20.0, 0.0, a), rolling(20.0, 0.0, -a)
    # the law's slip angle uses the regularized denominator: differentiate against it
    slope = (plus.force[1] - minus.force[1]) / (plus.slip_angle - minus.slip_angle)
    assert slope == pytest.approx(-TIRE.cornering_stiffness_per_unit_load_per_rad * fz, rel=1e-6)


@pytest.mark.parametrize("kappa, alpha", [(0.3, 0.0), (0.0, 0.2), (0.1, 0.1), (-0.5, -0.3)])
def test_saturated_forces_lie_on_the_friction_ellipse(kappa, alpha):
    out = rolling(20.0, kappa, alpha)
    assert out.saturation > 1.0
    fz = out.vertical_load
    ux = out.force[0] / (TIRE.friction_longitudinal * fz)
    uy = out.force[1] / (TIRE.friction_lateral * fz)
    assert math.hypot(ux, uy) == pytest.approx(1.0, rel=1e-12)
    # direction kept: the ellipse scales both components by the same factor
    assert ux * kappa >= 0.0 and uy * alpha <= 0.0


def test_finite_at_zero_speed_with_spinning_wheel():
    out = tire_wrench((0.0, 0.0, H), (0, 0, 0), AXIS, (0, 5.0, 0), TIRE)
    assert all(math.isfinite(v) for v in (*out.force, *out.moment))
    assert out.force[0] > 0.0  # a wheel spinning forward at rest pushes the car forward


def test_mirror_symmetry():
    state = ((0.1, 0.7, H), (20.0, 0.8, -0.02), (0.0, 1.0, 0.0), (0.3, 65.0, 0.2))
    a = tire_wrench(*state, TIRE)
    # mirror y -> -y: positions/velocities flip y; axial vectors (axis, omega) flip x and z
    (p, v, e, w) = state
    mp = (p[0], -p[1], p[2])
    mv = (v[0], -v[1], v[2])
    me = (-e[0], e[1], -e[2])
    mw = (-w[0], w[1], -w[2])
    b = tire_wrench(mp, mv, me, mw, TIRE)
    np.testing.assert_allclose(b.force, (a.force[0], -a.force[1], a.force[2]), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(b.moment, (-a.moment[0], a.moment[1], -a.moment[2]), rtol=1e-12, atol=1e-9)


def test_airborne_wheel_has_no_force():
    out = tire_wrench((0.0, 0.0, R0 + 0.01), (20.0, 0, 0), AXIS, (0, 60.0, 0), TIRE)
    assert out.force == (0.0, 0.0, 0.0) and out.moment == (0.0, 0.0, 0.0)


def test_rolling_resistance_opposes_spin():
    out = rolling(20.0)
    assert out.moment[1] < 0.0   # spin is +y when rolling forward
    expected = TIRE.rolling_resistance * out.vertical_load * H
    # moment about the spin axis: c x F (F_z at the contact point under the centre: none) + T_rr
    assert out.moment[1] == pytest.approx(-expected, rel=1e-6)


def test_spin_axis_normal_to_road_is_rejected():
    with pytest.raises(ValueError, match="normal to the road"):
        tire_wrench((0.0, 0.0, H), (0, 0, 0), (0.0, 0.0, 1.0), (0, 0, 0), TIRE)
