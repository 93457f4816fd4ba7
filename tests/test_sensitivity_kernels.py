"""The compiled kinematic sensitivities (observer/natural/compiled/sensitivity_kernels.py)
against the numpy reference (observer/natural/sensitivities.py).

At seeded random states of the car (drivers moving, so qd has an S part) and of the
pendulum: V, W_z, W_w to 1e-10 relative to the largest entry (the compiled and the
reference kinematic states agree to ~1e-13 themselves), and the internal constraint
products ``Phi_qq[x, Y]`` and ``T_q Y`` to 1e-12 at the same configuration, also for
random x and Y. The four-bar has a redundant constraint, which the compiled path does not
take (it falls back to the reference, tests/test_compiled_kinematics.py), so it has no
compiled sensitivities to compare.
"""

from __future__ import annotations

import numpy as np
import pytest

from observer.car.inputs import InputSample
from observer.car.model import build_car
from observer.natural.compiled import sensitivity_kernels as sk
from observer.natural.compiled.kinematics import CompiledMatrixR, compiled_kinematics
from observer.natural.mechanisms import pendulum
from observer.natural.sensitivities import acceleration_sensitivities, velocity_sensitivity
from vehicle.parameters import load_parameters


def rel(a: np.ndarray, b: np.ndarray) -> float:
    """Largest difference relative to the largest entry of the reference."""
    scale = float(np.max(np.abs(b)))
    assert scale > 0.0, "a reference that is all zeros tests nothing"
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / scale)


@pytest.fixture(scope="module")
def car_pair():
    car = build_car(load_parameters(), compiled=False)
    fast = compiled_kinematics(car.kinematics)
    assert isinstance(fast, CompiledMatrixR)
    return car, fast


@pytest.fixture(scope="module")
def pendulum_pair():
    mech = pendulum()
    fast = compiled_kinematics(mech.kinematics)
    assert isinstance(fast, CompiledMatrixR)
    return mech, fast


def _compare_at(ref, fast, q_guess, z, zd, t, rng):
    """Kernels on the compiled state, reference functions on the reference state at the same (z, zd, t)."""
    system = ref.system
    s_ref = ref.kinematics(q_guess, z, zd, t)
    s_fast = fast.kinematics(q_guess, z, zd, t)
    zdd = fast.accelerations(s_fast)
    f, sa = s_fast.factor, fast.compiled

    v_ref = velocity_sensitivity(ref, s_ref)
    wz_ref, ww_ref = acceleration_sensitivities(ref, s_ref, zdd, v_ref)
    v = sk.velocity_sensitivity(sa, s_fast.q, s_fast.qd, s_fast.r, f.lu, f.piv, f.lower)
    qdd = s_fast.r @ zdd + s_fast.c
    wz, ww = sk.acceleration_sensitivities(sa, s_fast.q, s_fast.qd, qdd, s_fast.r, v, f.lu, f.piv, f.lower)
    errors = {"V": rel(v, v_ref), "W_z": rel(wz, wz_ref), "W_w": rel(ww, ww_ref)}
    assert max(errors.values()) <= 1e-10, errors
    # they are not trivial, and the rows on z are zero (the independent rates are held)
    assert np.abs(v).max() > 1e-2 and np.abs(wz).max() > 1e-2
    assert np.all(v[ref.iz] == 0.0) and np.all(wz[ref.iz] == 0.0) and np.all(ww[ref.iz] == 0.0)
    assert np.array_equal(ww, 2.0 * v)
    # the one-call variant gives the same numbers
    v1, wz1, ww1 = sk.kinematic_sensitivities(sa, s_fast.q, s_fast.qd, qdd, s_fast.r, f.lu, f.piv, f.lower)
    assert np.array_equal(v1, v) and np.array_equal(wz1, wz) and np.array_equal(ww1, ww)

    # the internal products at the reference's own configuration: round-off only
    q, qd, r = s_ref.q, s_ref.qd, s_ref.r
    qdd_ref = r @ zdd + s_ref.c
    for x, y in ((qd, r), (qdd_ref, r), (qd, v_ref),
                 (rng.standard_normal(system.n), rng.standard_normal((system.n, 3)))):
        assert rel(sk.hessian_product(sa, q, x, y), system.hessian_product(q, x, y)) <= 1e-12
    y = rng.standard_normal((system.n, 2))
    for x in (qd, rng.standard_normal(system.n)):
        for yy in (r, y):
            t_ref = system.acceleration_term_derivative(q, x, t, yy)
            t_fast = sk.acceleration_term_derivative(sa, q, x, yy)
            assert np.all(t_fast[:system.quadratic.size] == 0.0)
            assert rel(t_fast, t_ref) <= 1e-12
    return errors


def test_car_sensitivities_equal_reference(car_pair):
    car, fast = car_pair
    ref = car.kinematics
    assert car.system.angles.size > 0 and fast.arrays.driver_rows.size > 0 and fast.arrays.scalar_row.size > 0
    q0 = car.system.coordinates.initial_vector()
    for k, seed in enumerate((3, 17, 2024)):
        rng = np.random.default_rng(seed)
        t = 1.0 + k + float(rng.uniform(0.0, 0.5))     # the car's inputs move forward in time only
        car.inputs.set(InputSample(t, 0.004 * rng.standard_normal(), 0.05 * rng.standard_normal(),
                                   0.5 * rng.standard_normal(), 100.0))
        z = q0[ref.iz] + 0.02 * rng.standard_normal(ref.n_independent)
        zd = rng.standard_normal(ref.n_independent)
        _compare_at(ref, fast, q0, z, zd, t, rng)


def test_pendulum_sensitivities_equal_reference(pendulum_pair):
    mech, fast = pendulum_pair
    ref = mech.kinematics
    q0 = mech.system.coordinates.initial_vector()
    for seed in (1, 8, 42):
        rng = np.random.default_rng(seed)
        z = q0[ref.iz] + rng.uniform(-1.5, 1.5, ref.n_independent)
        zd = rng.uniform(-4.0, 4.0, ref.n_independent)
        _compare_at(ref, fast, q0, z, zd, 0.0, rng)


def test_pendulum_sensitivities_by_hand(pendulum_pair):
    """A pendulum's bar axis ``v1 = (cos th, 0, -sin th)``: ``qd_v1 = (-sin, 0, -cos) w`` so
    ``V_v1 = dqd_v1/dth = (-cos, 0, sin) w``; with ``qdd_v1 = (-sin, 0, -cos) zdd + (-cos, 0, sin) w^2``
    at zdd held, ``W_z = (-cos, 0, sin) zdd + (sin, 0, cos) w^2`` and ``W_w = 2 (-cos, 0, sin) w``."""
    mech, fast = pendulum_pair
    v1 = mech.bodies["bar"].axes[0]
    q0 = mech.system.coordinates.initial_vector()
    th, w, zdd = 0.7, -1.3, 2.1
    s = fast.kinematics(q0, np.array([th]), np.array([w]), 0.0)
    f = s.factor
    qdd = s.r @ np.array([zdd]) + s.c
    v, wz, ww = sk.kinematic_sensitivities(fast.compiled, s.q, s.qd, qdd, s.r, f.lu, f.piv, f.lower)
    c, sn = np.cos(th), np.sin(th)
    np.testing.assert_allclose(v[v1:v1 + 3, 0], np.array([-c, 0.0, sn]) * w, atol=1e-12)
    np.testing.assert_allclose(wz[v1:v1 + 3, 0], np.array([-c, 0.0, sn]) * zdd + np.array([sn, 0.0, c]) * w * w,
                               atol=1e-12)
    np.testing.assert_allclose(ww[v1:v1 + 3, 0], 2.0 * np.array([-c, 0.0, sn]) * w, atol=1e-12)
