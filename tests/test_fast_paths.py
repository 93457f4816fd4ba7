"""The observer's fast paths against the plain evaluations they replace.

Batched force elements against the element-by-element sum, the velocity-only kinematic
update against the full problems, the direct LAPACK solves against numpy, and the
Lyapunov transition reused over steps against a fresh one.
"""

import numpy as np
import pytest

from observer.car.model import build_car
from observer.natural.dense_solvers import CholeskyFactor, LUFactor
from observer.car.inputs import maneuver_inputs
from observer.car.tire_force import TireBatch, WheelTire
from observer.natural.force_batches import batch_force_elements
from observer.integrator import TrapezoidalIntegrator
from observer.filters.riccati import LyapunovTransition, lyapunov_flow
from observer.car.simulate import model_static_state
from vehicle.maneuver import load_maneuver
from vehicle.parameters import load_parameters


@pytest.fixture(scope="module")
def car():
    return build_car(load_parameters(variant="model"))


@pytest.fixture(scope="module")
def moving_state(car):
    """A consistent state with every coordinate moving (rack driven at t = 11 s)."""
    rng = np.random.default_rng(7)
    z = model_static_state(car) + rng.normal(scale=[0.1] * 3 + [0.01] * 3 + [0.005] * 4 + [0.3] * 4)
    zd = rng.normal(scale=[20.0, 2.0, 0.2] + [0.2] * 3 + [0.1] * 4 + [60.0] * 4)
    car.inputs.set(maneuver_inputs(load_maneuver(), 11.0))
    return car.kinematics.kinematics(car.system.coordinates.initial_vector(), z, zd, 11.0)


def test_batched_forces_equal_the_element_sum(car, moving_state):
    system, s = car.system, moving_state
    batched = system.applied_forces(s.q, s.qd, s.t)
    reference = system.applied_forces_one_by_one(s.q, s.qd, s.t)
    loads = [c.tire.evaluate(s.q, s.qd).vertical_load for c in car.corners]
    assert min(loads) > 1000.0                    # every tire in contact and loaded
    assert np.abs(reference).max() > 1e3          # forces of the size of the car's
    np.testing.assert_allclose(batched, reference, rtol=0, atol=1e-9 * np.abs(reference).max())


def test_batched_forces_airborne_wheel(car, moving_state):
    """A wheel lifted off the road: the batched tire gives zero force there too."""
    q = moving_state.q.copy()
    o = car.corners[0].wheel.origin
    q[o + 2] += 0.2
    system = car.system
    batched = system.applied_forces(q, moving_state.qd, 11.0)
    np.testing.assert_allclose(batched, system.applied_forces_one_by_one(q, moving_state.qd, 11.0), atol=1e-6)
    assert car.corners[0].tire.evaluate(q, moving_state.qd).vertical_load == 0.0


def test_batches_keep_every_element(car):
    batched = batch_force_elements(car.system.forces, car.system.n)
    assert [type(b).__name__ for b in batched].count("SpringDamperBatch") == 1
    assert [type(b).__name__ for b in batched].count("TireBatch") == 1
    assert batched[-1].origin.shape == (4, 3)
    assert batched[-2].count == 4


def test_tire_batch_rejects_shared_blocks(car):
    tire = car.corners[0].tire
    with pytest.raises(ValueError, match="share coordinate blocks"):
        TireBatch([tire, WheelTire(tire.wheel, tire.spin_axis_block, tire.tire)])


def test_tire_batch_rejects_vertical_spin_axis(car, moving_state):
    batch = TireBatch([c.tire for c in car.corners])
    q = moving_state.q.copy()
    e = car.corners[1].spin_axis
    q[e:e + 3] = (0.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="normal to the road"):
        batch.add_to(np.zeros(q.size), q, moving_state.qd, 0.0)


def test_velocity_only_update_equals_full_kinematics(car, moving_state):
    k, s = car.kinematics, moving_state
    zd_new = s.qd[k.iz] + np.linspace(-1.0, 1.0, k.n_independent)
    fast = k.with_velocity(s, zd_new)
    full = k.kinematics(s.q, s.q[k.iz], zd_new, s.t)
    np.testing.assert_allclose(fast.qd, full.qd, atol=1e-10)
    np.testing.assert_allclose(fast.c, full.c, atol=1e-7 * np.abs(full.c).max())
    np.testing.assert_allclose(k.accelerations(fast), k.accelerations(full), atol=1e-7)


def test_configuration_moved_along_r_is_consistent_to_second_order(car, moving_state):
    """``q + eps R e_j`` violates Phi by O(eps^2): the premise of the z-columns of A."""
    k, s = car.kinematics, moving_state
    violation = []
    for eps in (1e-3, 1e-4):
        moved = s.q + eps * s.r @ np.ones(k.n_independent)
        violation.append(np.abs(car.system.phi(moved, s.t)).max())
    assert violation[1] < 0.02 * violation[0]     # factor 100 for a factor 10 in eps
    state = k.at_configuration(s.q, s.qd[k.iz], s.t)
    np.testing.assert_allclose(state.r, s.r, atol=1e-12)
    np.testing.assert_allclose(state.c, s.c, atol=1e-9 * np.abs(s.c).max())


def test_dense_solvers_match_numpy():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(20, 20))
    b = rng.normal(size=(20, 3))
    np.testing.assert_allclose(LUFactor(a).solve(b), np.linalg.solve(a, b), atol=1e-10)
    m = a @ a.T + np.eye(20)
    np.testing.assert_allclose(CholeskyFactor(m).solve(b[:, 0]), np.linalg.solve(m, b[:, 0]), atol=1e-10)
    with pytest.raises(np.linalg.LinAlgError, match="singular"):
        LUFactor(np.zeros((3, 3)))
    with pytest.raises(np.linalg.LinAlgError, match="not positive definite"):
        CholeskyFactor(-np.eye(3))


def test_reused_lyapunov_transition_equals_a_fresh_flow():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(4, 4)) - 3.0 * np.eye(4)
    theta = np.diag([1.0, 2.0, 3.0, 4.0])
    p = np.eye(4)
    step = LyapunovTransition.of(a, theta, 0.01)
    reused, fresh = p, p
    for _ in range(5):
        reused = step.apply(reused)
        fresh = lyapunov_flow(fresh, a, theta, 0.01)
    np.testing.assert_allclose(reused, fresh, atol=1e-14)
    np.testing.assert_allclose(lyapunov_flow(p, a, theta, 0.05), reused, atol=1e-12)


def test_step_end_state_equals_the_kinematics_solved_at_the_converged_point(car):
    """The integrator and the observer move the last trial point's kinematics to the
    converged z to first order; solved anew there, they agree to the solver tolerances."""
    integ = TrapezoidalIntegrator(car.kinematics, model_static_state(car), np.zeros(14), 1e-3, t0=10.0)
    for _ in range(30):                              # rack and torque moving at t = 10 s
        integ.step()
    s = integ.state
    solved = car.kinematics.kinematics(s.q, integ.z, integ.zd, integ.t)
    assert np.abs(car.system.phi(s.q, integ.t)).max() < 1e-10
    np.testing.assert_allclose(s.q, solved.q, atol=1e-10)
    np.testing.assert_allclose(s.qd, solved.qd, atol=1e-8)
    np.testing.assert_allclose(car.kinematics.accelerations(s), car.kinematics.accelerations(solved), atol=1e-5)
