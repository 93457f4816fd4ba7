"""The compiled kinematics (observer/natural/compiled) against the numpy reference.

What must agree: every kinematic problem, the projected dynamics and the applied forces
at arbitrary (seeded) configurations of the car and a pendulum to 1e-10 relative, one
model step to 1e-10, and 2 s of the car's model on the maneuver to 1e-8 m. What must
not happen: a system the compiled path cannot take (redundant constraints, a force
element without a compiled form) silently giving other answers; it falls back to the
reference with a warning.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.sparse as sp

from observer.car.inputs import InputSample, maneuver_inputs
from observer.car.model import build_car
from observer.car.simulate import model_static_state, simulate_model
from observer.integrator import TrapezoidalIntegrator
from observer.natural.block_triangular import StructurallySingularError, block_triangular_order
from observer.natural.compiled.kinematics import CompiledMatrixR, CompiledPathWarning, compiled_kinematics
from observer.natural.matrix_r import MatrixR
from observer.natural.mechanisms import four_bar, pendulum
from vehicle.maneuver import load_maneuver
from vehicle.parameters import load_parameters


def rel(a: np.ndarray, b: np.ndarray) -> float:
    """Largest difference relative to the largest entry of the reference (at least 1)."""
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / max(1.0, float(np.max(np.abs(b)))))


@pytest.fixture(scope="module")
def car_pair():
    car = build_car(load_parameters(), compiled=False)
    return car, compiled_kinematics(car.kinematics)


def _random_state(car, rng: np.random.Generator):
    q0 = car.system.coordinates.initial_vector()
    z = q0[car.kinematics.iz] + 0.02 * rng.standard_normal(car.kinematics.n_independent)
    zd = rng.standard_normal(car.kinematics.n_independent)
    return q0, z, zd


def test_block_triangular_order_is_block_lower_triangular():
    rng = np.random.default_rng(11)
    sizes = [2, 5, 1, 4]
    n = sum(sizes)
    a = np.zeros((n, n))
    o = 0
    for s in sizes:
        a[o:o + s, o:o + s] = rng.standard_normal((s, s))
        a[o:o + s, :o] += (rng.random((s, o)) < 0.3) * rng.standard_normal((s, o))
        o += s
    perm_r, perm_c = rng.permutation(n), rng.permutation(n)
    order = block_triangular_order(a[perm_r][:, perm_c] != 0)
    b = (a[perm_r][:, perm_c])[order.row_order][:, order.column_order]
    for k in range(len(order.offsets) - 1):
        lo, hi = order.offsets[k], order.offsets[k + 1]
        assert not np.any(b[lo:hi, hi:]), "entries above a diagonal block"
    assert sorted(order.block_sizes.tolist()) == sorted(sizes)


def test_structurally_singular_pattern_raises():
    pattern = sp.csr_matrix(np.array([[1, 1, 0], [1, 1, 0], [1, 1, 0]]))
    with pytest.raises(StructurallySingularError, match="structurally singular"):
        block_triangular_order(pattern)


def test_car_kinematics_equal_reference(car_pair):
    car, fast = car_pair
    ref = car.kinematics
    rng = np.random.default_rng(5)
    car.inputs.set(InputSample(0.0, 0.004, -0.02, 0.3, 120.0))
    for _ in range(3):
        q0, z, zd = _random_state(car, rng)
        s_ref = ref.kinematics(q0, z, zd, 0.0)
        s_fast = fast.kinematics(q0, z, zd, 0.0)
        for name in ("q", "qd", "c", "r"):
            assert rel(getattr(s_fast, name), getattr(s_ref, name)) < 1e-10, name
        forces_ref = car.system.applied_forces_one_by_one(s_ref.q, s_ref.qd, 0.0)
        assert rel(fast.applied_forces(s_ref.q, s_ref.qd, 0.0), forces_ref) < 1e-10
        mbar_ref, qbar_ref = ref.projected(s_ref)
        mbar, qbar = fast.projected(s_fast)
        assert rel(mbar, mbar_ref) < 1e-10 and rel(qbar, qbar_ref) < 1e-10
        assert rel(fast.accelerations(s_fast), ref.accelerations(s_ref)) < 1e-10
        dz = 1e-6 * rng.standard_normal(z.size)
        zd2 = rng.standard_normal(z.size)
        moved_ref, moved = ref.with_velocity(s_ref, zd2, dz), fast.with_velocity(s_fast, zd2, dz)
        for name in ("q", "qd", "c"):
            assert rel(getattr(moved, name), getattr(moved_ref, name)) < 1e-10, name
        rhs = rng.standard_normal((len(ref.id), 3))
        assert rel(fast._solve(s_fast.factor, rhs), ref._solve(s_ref.factor, rhs)) < 1e-10
        for blocks_fast, blocks_ref in zip(fast.projected_stiffness_damping(s_fast),
                                           ref.projected_stiffness_damping(s_ref)):
            assert rel(blocks_fast, blocks_ref) < 1e-6   # forward differences of equal forces


def test_velocity_problem_padding_changes_no_value(car_pair):
    """The velocity problem solves R and S padded to a multiple of ``RHS_WIDTH`` columns: each
    column must be the unpadded block solve's to the bit, the factorization that of
    ``factor_blocks`` on the same Phi_q, and qd = R zd + S summed in the same order."""
    from observer.natural.compiled import constraint_kernels as ck
    from observer.natural.compiled import kinematic_kernels as kk

    car, kin = car_pair
    rng = np.random.default_rng(20261222)
    q0, z, zd = _random_state(car, rng)
    q = kin.kinematics(q0, z, zd, 0.0).q
    a, cs = kin.arrays, kin.compiled
    n, ni, nd = a.n, a.iz.size, a.id.size
    assert (ni + 1) % kk.RHS_WIDTH != 0      # the car's case pads (15 -> 16 columns)
    rate = 0.3 + rng.standard_normal(a.driver_rows.size)
    empty = kin._no_factor
    lu, piv, lower = empty.lu.copy(), empty.piv.copy(), empty.lower.copy()
    bad, r, qd = kk.velocity_problem(cs, q, zd, rate, lu, piv, lower)
    assert bad == -1
    jac = np.empty((nd, n))
    ck.phi_q(cs, q, jac)
    lu_ref, piv_ref, lower_ref = empty.lu.copy(), empty.piv.copy(), empty.lower.copy()
    assert ck.factor_blocks(cs, jac, lu_ref, piv_ref, lower_ref) == -1
    assert np.array_equal(lu, lu_ref) and np.array_equal(piv, piv_ref) and np.array_equal(lower, lower_ref)
    rhs = np.zeros((nd, ni + 1))
    rhs[:, :ni] = -jac[:, a.iz]
    rhs[a.driver_rows, ni] = rate
    sol = np.empty((nd, ni + 1))
    ck.solve_blocks(cs, lu_ref, piv_ref, lower_ref, rhs, sol)
    r_ref = np.zeros((n, ni))
    r_ref[a.iz, np.arange(ni)] = 1.0
    r_ref[a.id] = sol[:, :ni]
    assert np.array_equal(r, r_ref)
    qd_ref = np.zeros(n)
    for i in range(n):
        acc = 0.0
        for j in range(ni):
            acc += r_ref[i, j] * zd[j]
        qd_ref[i] = acc
    qd_ref[a.id] += sol[:, ni]
    assert np.array_equal(qd, qd_ref)


def test_position_problem_error_names_the_constraint(car_pair):
    car, fast = car_pair
    q0 = car.system.coordinates.initial_vector()
    z = q0[car.kinematics.iz].copy()
    z[car.kinematics.independent.index(car.system.coordinates.index("d_fl"))] = 5.0  # a 5 m spring
    with pytest.raises(Exception, match="position problem did not converge at t = 0.000000 s"):
        fast.solve_position(q0, z, 0.0)


def test_pendulum_equal_reference():
    mech = pendulum()
    ref = mech.kinematics
    fast = compiled_kinematics(ref)
    assert isinstance(fast, CompiledMatrixR)
    q0 = mech.system.coordinates.initial_vector()
    for angle, rate in ((-0.5, 0.0), (1.3, 2.0), (3.0, -4.0)):
        z, zd = np.array([angle]), np.array([rate])
        s_ref, s_fast = ref.kinematics(q0, z, zd, 0.0), fast.kinematics(q0, z, zd, 0.0)
        for name in ("q", "qd", "c", "r"):
            assert rel(getattr(s_fast, name), getattr(s_ref, name)) < 1e-10, name
        assert rel(fast.accelerations(s_fast), ref.accelerations(s_ref)) < 1e-10


def test_step_kernel_constants_are_the_reference_ones():
    from observer import trapezoidal
    from observer.natural.compiled import step_kernel

    assert step_kernel.ROUNDOFF == trapezoidal.ROUNDOFF
    assert step_kernel.DEFAULT_ACCELERATION_TOL == trapezoidal.DEFAULT_ACCELERATION_TOL
    assert step_kernel.CONTRACTION_LIMIT == trapezoidal.STEP_CONTRACTION_LIMIT


def test_redundant_system_falls_back_with_warning():
    mech = four_bar()
    with pytest.warns(CompiledPathWarning, match="redundant"):
        kinematics = compiled_kinematics(mech.kinematics)
    assert kinematics is mech.kinematics


class _PythonOnlyForce:
    """A force element a user wrote in Python: no compiled form."""

    def add_to(self, qforce, q, qd, t):
        qforce[0] += 1.0


def test_python_force_element_falls_back_with_warning():
    mech = pendulum()
    mech.system.forces.append(_PythonOnlyForce())
    with pytest.warns(CompiledPathWarning, match="_PythonOnlyForce"):
        kinematics = compiled_kinematics(mech.kinematics)
    assert type(kinematics) is MatrixR


def test_one_model_step_equal_reference():
    params = load_parameters()
    maneuver = load_maneuver()
    results = []
    for compiled in (False, True):
        car = build_car(params, compiled=compiled)
        car.inputs.set(maneuver_inputs(maneuver, 0.0))
        z = model_static_state(car)
        integ = TrapezoidalIntegrator(car.kinematics, z, np.full(z.size, 0.3), 1e-3)
        car.inputs.set(maneuver_inputs(maneuver, 1e-3))
        integ.step()
        results.append((integ.z, integ.zd, integ.zdd, integ.counters["newton_iterations"]))
    (z_r, zd_r, zdd_r, it_r), (z_f, zd_f, zdd_f, it_f) = results
    assert it_r == it_f
    assert rel(z_f, z_r) < 1e-10 and rel(zd_f, zd_r) < 1e-10 and rel(zdd_f, zdd_r) < 1e-10


def test_model_two_seconds_equal_reference():
    params = load_parameters()
    maneuver = load_maneuver()
    with warnings.catch_warnings():
        warnings.simplefilter("error", CompiledPathWarning)
        fast = simulate_model(params, maneuver, 1e-3, t_end=2.0, compiled=True)
    ref = simulate_model(params, maneuver, 1e-3, t_end=2.0, compiled=False)
    assert np.max(np.abs(fast.com - ref.com)) < 1e-8          # m
    assert np.max(np.abs(fast.channels - ref.channels)) < 1e-8


@pytest.fixture(scope="module")
def model_truth():
    return simulate_model(load_parameters(), load_maneuver(), 1e-3, t_end=0.3, compiled=False)


def test_paper_observer_equal_reference(model_truth):
    """The paper's observer (14 position channels, continuous EKF) on both paths: the same
    steps, the same estimates to 1e-8 over 0.3 s including the start transient."""
    from observer.car.simulate import simulate_observer

    runs = {compiled: simulate_observer(load_parameters(variant="model"), load_maneuver(), model_truth,
                                        compiled=compiled) for compiled in (False, True)}
    (ref, c_ref), (fast, c_fast) = runs[False], runs[True]
    assert c_fast == c_ref
    assert np.max(np.abs(fast.channels - ref.channels)) < 1e-8


def test_esc_observer_equal_reference(model_truth):
    """The ESC set (IMU, wheel speeds, steering; discrete updates, estimated offsets): the
    general sensors' h and Jacobians read the compiled kinematics' factorization."""
    from observer.car.observe import car_measurements, observe_car

    params = load_parameters(variant="model")
    meas = car_measurements(params, model_truth, ("accelerometer", "gyro", "wheel_speed"), None, noise=False)
    runs = {compiled: observe_car(params, load_maneuver(), model_truth, "esc", meas, compiled=compiled,
                                  measurement="discrete", estimate_bias=("accelerometer", "gyro"))
            for compiled in (False, True)}
    ref, fast = runs[False], runs[True]
    assert fast.counters == ref.counters
    assert np.max(np.abs(fast.z - ref.z)) < 1e-8 and np.max(np.abs(fast.w - ref.w)) < 1e-8
    assert np.max(np.abs(fast.state_std - ref.state_std)) < 1e-10


def test_inputs_set_anew_for_the_same_instant_are_seen(car_pair):
    """An input set again for the same t (a corrected sample) reaches the compiled force
    kernels as it reaches the reference's force elements."""
    car, fast = car_pair
    q0 = car.system.coordinates.initial_vector()
    state = car.kinematics.kinematics(q0, q0[car.kinematics.iz], np.zeros(car.kinematics.n_independent), 0.0)
    for torque in (100.0, 250.0):
        car.inputs.set(InputSample(0.0, 0.0, 0.0, 0.0, torque))
        reference = car.system.applied_forces_one_by_one(state.q, state.qd, 0.0)
        assert rel(fast.applied_forces(state.q, state.qd, 0.0), reference) < 1e-12


def test_force_inputs_of_a_wrong_count_raise(car_pair):
    """A group's input function giving other than its count of values is an error that
    says so (not a value broadcast or left out)."""
    _, fast = car_pair
    forces = fast.forces
    offset, count, _ = forces.input_functions[0]
    for wrong in (count - 1, count + 1):
        bad = forces._replace(input_functions=((offset, count, lambda t, n=wrong: [1.0] * n),))
        with pytest.raises(ValueError, match=f"gave {wrong} values for its {count}"):
            bad.inputs(0.0)
    assert forces.inputs(0.0).shape == (forces.n_inputs,)


def test_accelerations_see_a_force_element_added_after_build():
    """The compiled Eq. (6) lays the force elements out again when one is added to the built
    system, as applied_forces does: a spring from the pendulum's tip to a ground point
    changes zdd, on both paths alike."""
    from observer.natural.coordinates import constant
    from observer.natural.forces import PointSpringDamper

    mech = pendulum()
    ref = mech.kinematics
    fast = compiled_kinematics(ref)
    q0 = mech.system.coordinates.initial_vector()
    z, zd = np.array([0.7]), np.array([1.5])
    before = fast.accelerations(fast.kinematics(q0, z, zd, 0.0))
    bar = mech.system.bodies[0]
    mech.system.forces.append(PointSpringDamper(bar.point((1.0, 0.0, 0.0)), constant((2.0, 0.0, 0.0)),
                                                500.0, 3.0, 0.0, 0.5))
    s_ref, s_fast = ref.kinematics(q0, z, zd, 0.0), fast.kinematics(q0, z, zd, 0.0)
    after = fast.accelerations(s_fast)
    assert abs(after[0] - before[0]) > 1.0
    assert rel(after, ref.accelerations(s_ref)) < 1e-10
