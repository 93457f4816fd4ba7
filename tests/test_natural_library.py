"""Physics of the natural-coordinate library: matrix-R kinematics, derivatives, integrator.

Known answers (pendulum period, conservation of energy, order of the trapezoidal rule,
static weight balance) and consistency checks of the analytic derivatives against finite
differences (Phi_q, the acceleration term, the mass matrix, the integrator's tangent).
"""

import numpy as np
import pytest

from observer.natural.bodies import NaturalBody
from observer.car.inputs import maneuver_inputs
from observer.car.model import build_car
from observer.natural.constraints import QuadraticConstraints
from observer.natural.coordinates import block, constant
from observer.integrator import TrapezoidalIntegrator
from observer.trapezoidal import Correction, StepEquations, StepStart
from observer.natural.matrix_r import KinematicState, MatrixR, PositionProblemError
from observer.natural.mechanisms import four_bar, pendulum
from observer.natural.multibody import MultibodySystem
from observer.car.simulate import model_static_state
from vehicle.maneuver import load_maneuver
from vehicle.parameters import load_parameters

LENGTH, MASS, G = 1.0, 2.0, 9.81
I_PIVOT = MASS * LENGTH**2 / 3.0                 # slender rod about its end
STATIC_MOMENT = MASS * G * LENGTH / 2.0          # m g L/2: CoM at mid-length
SMALL_PERIOD = 2.0 * np.pi * np.sqrt(I_PIVOT / STATIC_MOMENT)
HANGING = np.pi / 2.0
SWING_STEPS = 4000
T_RACK = 14.025      # mid-segment of the rack knots: s, ds/dt and d2s/dt2 all nonzero


# ----------------------------------------------------------------------------- helpers
def simulate(mechanism, z0, zd0, dt, steps, acceleration_tol=None, every=None):
    """Integrate ``steps`` trapezoidal steps of a mechanism.

    Parameters
    ----------
    mechanism : Mechanism
        System and matrix-R solvers.
    z0, zd0 : array_like
        Initial independent positions and velocities.
    dt : float
        Time step.
    steps : int
        Number of steps.
    acceleration_tol : float, optional
        Newton tolerance of the integrator (its default if None).
    every : callable, optional
        Called as ``every(integrator)`` after each step.

    Returns
    -------
    TrapezoidalIntegrator
        The integrator at the final time.
    """
    integ = TrapezoidalIntegrator(mechanism.kinematics, np.atleast_1d(np.asarray(z0, float)),
                                  np.atleast_1d(np.asarray(zd0, float)), dt,
                                  **({} if acceleration_tol is None else {"acceleration_tol": acceleration_tol}))
    for _ in range(steps):
        integ.step()
        if every is not None:
            every(integ)
    return integ


def energy(system, q, qd):
    """Total energy ``1/2 qd^T M qd - Q_gravity . q`` (gravity is uniform).

    Parameters
    ----------
    system : MultibodySystem
        The built system.
    q, qd : numpy.ndarray
        Coordinates and their velocities.

    Returns
    -------
    float
        Kinetic plus potential energy.
    """
    return float(0.5 * qd @ system.mass @ qd - system.gravity_force @ q)


def zero_crossing_times(t, x):
    """Times where ``x`` changes sign (either way), by linear interpolation.

    Parameters
    ----------
    t, x : numpy.ndarray
        Samples.

    Returns
    -------
    numpy.ndarray
        Interpolated crossing times: half a period apart for an oscillation.
    """
    i = np.nonzero(np.signbit(x[:-1]) != np.signbit(x[1:]))[0]
    return t[i] + (t[i + 1] - t[i]) * x[i] / (x[i] - x[i + 1])


def random_rotation(rng):
    """A random proper rotation matrix.

    Parameters
    ----------
    rng : numpy.random.Generator
        Seeded random source.

    Returns
    -------
    numpy.ndarray
        ``(3, 3)`` orthogonal matrix with determinant +1.
    """
    a, r = np.linalg.qr(rng.normal(size=(3, 3)))
    a = a * np.sign(np.diag(r))
    if np.linalg.det(a) < 0.0:
        a[:, 0] = -a[:, 0]
    return a


def central_jacobian(fun, x, h):
    """Central-difference Jacobian of ``fun`` at ``x``.

    Parameters
    ----------
    fun : callable
        Vector function of a vector.
    x : numpy.ndarray
        Evaluation point.
    h : float
        Step.

    Returns
    -------
    numpy.ndarray
        ``(len(fun(x)), len(x))`` matrix.
    """
    cols = [(fun(x + h * e) - fun(x - h * e)) / (2.0 * h) for e in np.eye(x.size)]
    return np.column_stack(cols)


def relative(a, b):
    """Max-norm of ``a - b`` relative to the max-norm of ``b``.

    Parameters
    ----------
    a, b : array_like
        Values to compare (``b`` is the reference).

    Returns
    -------
    float
        ``max|a - b| / max|b|``.
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def car():
    """The car with the default maneuver's inputs at ``T_RACK`` (and zero at t = 0)."""
    car = build_car(load_parameters())
    car.inputs.set(maneuver_inputs(load_maneuver(), T_RACK))
    return car


@pytest.fixture(scope="module")
def car_state(car):
    """A non-design car configuration at a time where the rack is moving.

    Static equilibrium, bounced, pitched, suspension strokes perturbed, nonzero wheel
    angles and random independent velocities; ``t = T_RACK`` has nonzero s, ds/dt, d2s/dt2.
    """
    rng = np.random.default_rng(20240611)
    z = model_static_state(car).copy()
    z[2] += 0.01                                   # bounce
    z[4] += 0.003                                  # pitch
    z[6:10] += rng.uniform(-0.01, 0.01, 4)         # suspension strokes
    z[10:14] = (0.4, -0.7, 1.1, -0.2)              # wheel angles
    zd = rng.normal(size=14)
    q_guess = car.system.coordinates.initial_vector()
    return car.kinematics.kinematics(q_guess, z, zd, T_RACK)


@pytest.fixture(scope="module")
def swing():
    """Pendulum released from the horizontal (theta = 0): two large swings at dt = 1 ms."""
    mech = pendulum(LENGTH, MASS, 0.0, G)
    system = mech.system
    energies, violations, angles = [], [], []

    def record(integ):
        energies.append(energy(system, integ.state.q, integ.state.qd))
        violations.append(float(np.max(np.abs(system.phi(integ.state.q, integ.t)))))
        angles.append(integ.z[0])

    integ = TrapezoidalIntegrator(mech.kinematics, np.array([0.0]), np.array([0.0]), 1e-3)
    e0 = energy(system, integ.state.q, integ.state.qd)
    for _ in range(SWING_STEPS):                   # two periods of 1.933 s
        integ.step()
        record(integ)
    return e0, np.array(energies), np.array(violations), np.array(angles), integ


# ----------------------------------------------------------------------------- 1. pendulum
def test_pendulum_small_amplitude_period():
    amplitude, dt = 0.05, 1e-3
    theta0 = HANGING + amplitude
    mech = pendulum(LENGTH, MASS, theta0, G)
    times, angles, violations = [], [], []

    def record(integ):
        times.append(integ.t)
        angles.append(integ.z[0] - HANGING)
        violations.append(np.max(np.abs(mech.system.phi(integ.state.q, integ.t))))

    integ = simulate(mech, theta0, 0.0, dt, int(1.8 * SMALL_PERIOD / dt), every=record)
    # started on the right branch: the bar hangs, v1 = cos(theta) e_x - sin(theta) e_z
    bar = mech.bodies["bar"]
    theta = integ.z[0]
    np.testing.assert_allclose(integ.state.q[bar.axes[0]:bar.axes[0] + 3],
                               [np.cos(theta), 0.0, -np.sin(theta)], atol=1e-9)
    crossings = zero_crossing_times(np.array(times), np.array(angles))
    assert crossings.size >= 4
    period = 2.0 * float(np.mean(np.diff(crossings)))
    # measured: 1.638205 s vs 1.637947 s, +1.57e-4: the finite-amplitude term a^2/16
    assert period == pytest.approx(SMALL_PERIOD, rel=5e-3)
    # beyond it, the trapezoidal rule's period elongation (omega dt)^2/12 = 1.23e-6
    # (measured 1.25e-6 after the amplitude correction)
    omega_dt = 2.0 * np.pi / SMALL_PERIOD * dt
    expected = SMALL_PERIOD * (1.0 + amplitude**2 / 16.0) * (1.0 + omega_dt**2 / 12.0)
    assert period == pytest.approx(expected, rel=2e-7)
    assert max(violations) < 1e-10
    assert np.max(np.abs(angles)) == pytest.approx(amplitude, rel=1e-3)


def test_pendulum_large_amplitude_conserves_energy(swing):
    e0, energies, _, _, integ = swing
    assert integ.t == pytest.approx(1e-3 * SWING_STEPS)
    assert e0 == pytest.approx(0.0, abs=1e-12)          # at rest with the CoM at the pivot height
    drift = np.max(np.abs(energies - e0)) / STATIC_MOMENT
    # measured: 1.23e-6 of m g L/2, reached in the first swing and not growing after
    assert drift < 1e-5
    half = energies.size // 2
    assert np.max(np.abs(energies[half:] - e0)) < 1.01 * np.max(np.abs(energies[:half] - e0))


def test_pendulum_swing_reaches_opposite_horizontal(swing):
    """Energy conservation seen kinematically: released at theta = 0, it turns at pi."""
    _, _, _, angles, _ = swing
    assert np.max(angles) == pytest.approx(np.pi, abs=1e-3)
    assert np.min(angles) == pytest.approx(0.0, abs=1e-3)
    # a large-amplitude period: 1.18 times the small one (elliptic integral, amplitude pi/2)
    times = 1e-3 * np.arange(1, angles.size + 1)
    crossings = zero_crossing_times(times, angles - HANGING)
    assert crossings.size >= 4
    assert 2.0 * np.mean(np.diff(crossings)) == pytest.approx(1.1803 * SMALL_PERIOD, rel=1e-3)


def test_pendulum_constraints_hold_after_every_step(swing):
    _, _, violations, _, _ = swing
    assert violations.size == SWING_STEPS
    assert np.max(violations) < 1e-10


# ------------------------------------------------------------------- 2. convergence order
def test_trapezoidal_rule_is_second_order():
    """Richardson: with e(h) = C h^p, (x_h - x_{h/2}) / (x_{h/2} - x_{h/4}) = 2^p."""
    t_end = 1.0
    mech = pendulum(LENGTH, MASS, 0.0, G)

    def final(dt):
        integ = simulate(mech, 0.0, 0.0, dt, int(round(t_end / dt)), acceleration_tol=1e-6)
        assert integ.t == pytest.approx(t_end)
        return np.array([integ.z[0], integ.zd[0]])

    finals = [final(dt) for dt in (8e-3, 4e-3, 2e-3, 1e-3)]
    differences = np.array([np.max(np.abs(a - b)) for a, b in zip(finals[:-1], finals[1:])])
    orders = np.log2(differences[:-1] / differences[1:])
    # measured (max over theta, rate): 5.7e-4, 1.4e-4, 3.6e-5; orders 2.0000, 2.0000
    assert np.all((orders > 1.8) & (orders < 2.2)), orders
    # the error of the 1 ms solution (Richardson estimate) is small: theta and its rate
    assert differences[-1] / 3.0 < 1e-3


# ----------------------------------------------------------------- 3. R spans null(Phi_q)
def check_velocity_transformation(system, kinematics, state):
    """R is a basis of null(Phi_q) with R[iz] = I; qd and c solve Eqs. (4)-(5).

    Parameters
    ----------
    system : MultibodySystem
        The system.
    kinematics : MatrixR
        Its matrix-R solvers.
    state : KinematicState
        A solved configuration.
    """
    jac = system.phi_q(state.q)
    r = state.r
    assert np.max(np.abs(system.phi(state.q, state.t))) < 1e-10
    assert np.linalg.norm(jac @ r) < 1e-12 * np.linalg.norm(jac) * np.linalg.norm(r)
    np.testing.assert_array_equal(r[kinematics.iz], np.eye(kinematics.n_independent))
    assert np.linalg.matrix_rank(r) == kinematics.n_independent
    # and every admissible velocity is R zd: rank(Phi_q) + n_i = n
    assert np.linalg.matrix_rank(jac) + kinematics.n_independent == system.n
    scale = np.max(np.abs(jac)) * np.max(np.abs(state.qd)) + np.max(np.abs(system.phi_t(state.t)))
    assert np.max(np.abs(jac @ state.qd + system.phi_t(state.t))) < 1e-12 * scale
    # qdd = R zdd + c satisfies Phi_q qdd + (dPhi_q/dt qd + Phi_tt) = 0 for any zdd
    zdd = np.linspace(-1.0, 1.0, kinematics.n_independent)
    qdd = r @ zdd + state.c
    term = system.acceleration_term(state.q, state.qd, state.t)
    assert np.max(np.abs(jac @ qdd + term)) < 1e-10 * max(1.0, np.max(np.abs(term)))


def test_matrix_r_pendulum():
    mech = pendulum(LENGTH, MASS, 1.2, G)
    k = mech.kinematics
    assert k.redundant == 0 and k.n_independent == 1
    state = k.kinematics(mech.system.coordinates.initial_vector(), np.array([1.3]), np.array([0.7]), 0.0)
    check_velocity_transformation(mech.system, k, state)
    # the pivot is fixed and the CoM moves on a circle: |v_com| = L/2 |theta_dot|
    bar = mech.bodies["bar"]
    np.testing.assert_allclose(state.qd[bar.origin:bar.origin + 3], 0.0, atol=1e-14)
    v_com = state.qd[bar.axes[0]:bar.axes[0] + 3] * LENGTH / 2.0
    assert np.linalg.norm(v_com) == pytest.approx(0.35, rel=1e-12)


def test_matrix_r_four_bar_with_redundant_constraint():
    mech = four_bar()
    k = mech.kinematics
    assert k.redundant == 1
    state = k.kinematics(mech.system.coordinates.initial_vector(), np.array([np.pi / 2 + 0.4]),
                         np.array([1.5]), 0.0)
    check_velocity_transformation(mech.system, k, state)
    # the redundant, consistent equations are all satisfied to the position tolerance
    # (an exact solution of the consistent set, not a least-squares compromise)
    assert np.max(np.abs(mech.system.phi(state.q, 0.0))) < k.tol


def test_matrix_r_car(car, car_state):
    k = car.kinematics
    assert k.redundant == 0 and k.n_independent == 14
    assert np.max(np.abs(car_state.q[k.iz][10:14] - (0.4, -0.7, 1.1, -0.2))) == 0.0
    driver = car.system.constraint_labels.index("rack driver s(t)")
    assert car.system.phi_t(T_RACK)[driver] != 0.0                  # rheonomic at T_RACK
    check_velocity_transformation(car.system, k, car_state)


# ---------------------------------------------------------- 4. derivatives vs differences
@pytest.mark.parametrize("which", ["pendulum", "four_bar", "car"])
def test_constraint_jacobian_matches_central_differences(which, car, car_state):
    rng = np.random.default_rng(7)
    if which == "car":
        system, t, q = car.system, T_RACK, car_state.q
    else:
        mech = pendulum(LENGTH, MASS, 0.8, G) if which == "pendulum" else four_bar()
        system, t = mech.system, 0.0
        q = system.coordinates.initial_vector()
    q = q + 1e-2 * rng.normal(size=q.size)           # off the manifold: an identity in q
    numeric = central_jacobian(lambda x: system.phi(x, t), q, 1e-6)
    # measured: 6e-11 (pendulum), 1e-10 (four-bar), 2.7e-10 (car): rounding of the differences
    assert relative(system.phi_q(q), numeric) < 1e-8


def test_acceleration_term_is_second_time_derivative(car, car_state):
    """``d2/dtau2 Phi(q + tau qd, t + tau) = qd^T Phi_qq qd + Phi_tt`` (no Phi_qt here)."""
    system, q, t = car.system, car_state.q, T_RACK
    maneuver = load_maneuver()
    car.inputs.follow(lambda time: maneuver_inputs(maneuver, time))     # Phi(t) at any t near T_RACK
    rng = np.random.default_rng(11)
    qd = rng.normal(size=q.size)
    nq = system.quadratic.size
    analytic = system.acceleration_term(q, qd, t)

    def second_difference(h):
        return (system.phi(q + h * qd, t + h) - 2.0 * system.phi(q, t) + system.phi(q - h * qd, t - h)) / h**2

    # quadratic part (with the driver's Phi_tt): exact up to rounding for a large step
    quadratic = second_difference(1e-3)[:nq]
    assert relative(quadratic, analytic[:nq]) < 1e-7      # measured 3e-10
    # angle constraints: O(h^2) truncation, Richardson-extrapolated
    d1, d2 = second_difference(2e-4)[nq:], second_difference(1e-4)[nq:]
    extrapolated = (4.0 * d2 - d1) / 3.0
    assert relative(extrapolated, analytic[nq:]) < 1e-7    # measured 1.8e-9
    # the driver row carries -s''(t): zero velocities leave only Phi_tt
    driver = system.constraint_labels.index("rack driver s(t)")
    second = car_state_rack_second_derivative()
    assert second != 0.0
    assert system.acceleration_term(q, np.zeros_like(q), t)[driver] == pytest.approx(-second, rel=1e-14)
    car.inputs.follow(None)


def test_driver_values_are_the_drivers_time_functions_in_row_order(car):
    """``driver_values(t)`` (what the compiled kinematics read) holds f, df/dt, d2f/dt2 of
    each driver row, as ``_drive`` puts them in the rows of Phi, Phi_t and Phi_tt."""
    quad = car.system.quadratic
    maneuver = load_maneuver()
    car.inputs.follow(lambda time: maneuver_inputs(maneuver, time))
    values = quad.driver_values(T_RACK)
    assert values.shape == (3, 1) and values.flags["C_CONTIGUOUS"]
    rack = maneuver.rack_m.derivatives(T_RACK)
    assert tuple(values[:, 0]) == rack and all(v != 0.0 for v in rack)
    for which in range(3):
        np.testing.assert_array_equal(values[which], quad._drive(T_RACK, which)[quad.driver_rows])
    car.inputs.follow(None)


def car_state_rack_second_derivative():
    """``d2s/dt2`` of the default maneuver's rack at ``T_RACK``.

    Returns
    -------
    float
        Rack acceleration, m/s^2.
    """
    return float(load_maneuver().rack_m.second_derivative(T_RACK))


def single_body(rng):
    """A free rigid body with a random offset CoM and a random physical inertia.

    Parameters
    ----------
    rng : numpy.random.Generator
        Seeded random source.

    Returns
    -------
    system : MultibodySystem
        One body, no constraints, gravity along -z.
    body : NaturalBody
        The body (basis blocks at 0, 3, 6, 9).
    """
    system = MultibodySystem(gravity=(0.0, 0.0, -G))
    blocks = [system.coordinates.add_vector(name, np.zeros(3)) for name in ("r0", "v1", "v2", "v3")]
    second = rng.uniform(0.1, 1.0, 3)                 # int x_i^2 dm along principal axes
    principal = np.array([second[1] + second[2], second[0] + second[2], second[0] + second[1]])
    axes = random_rotation(rng)
    inertia = axes @ np.diag(principal) @ axes.T
    body = NaturalBody("body", blocks[0], tuple(blocks[1:]), 3.7, tuple(rng.normal(size=3)),
                       tuple(map(tuple, inertia)))
    system.bodies.append(body)
    system.build()
    return system, body


def rigid_motion(rng):
    """Random pose and rigid velocity of a body basis.

    Parameters
    ----------
    rng : numpy.random.Generator
        Seeded random source.

    Returns
    -------
    q, qd : numpy.ndarray
        The 12 basis coordinates and their rates (``dv_i/dt = omega x v_i``).
    rotation : numpy.ndarray
        Columns v1, v2, v3.
    omega : numpy.ndarray
        Angular velocity.
    """
    rotation = random_rotation(rng)
    omega = rng.normal(size=3)
    origin, origin_rate = rng.normal(size=3), rng.normal(size=3)
    q = np.concatenate([origin, *rotation.T])
    qd = np.concatenate([origin_rate, *(np.cross(omega, v) for v in rotation.T)])
    return q, qd, rotation, omega


def test_body_kinetic_energy_from_constant_mass_matrix():
    rng = np.random.default_rng(3)
    system, body = single_body(rng)
    c = np.asarray(body.com_local)
    i_com = np.asarray(body.inertia_com_local)
    for _ in range(5):
        q, qd, rotation, omega = rigid_motion(rng)
        np.testing.assert_allclose(body.angular_velocity(q, qd), omega, rtol=1e-12, atol=1e-14)
        v_com = qd[0:3] + np.cross(omega, rotation @ c)
        expected = 0.5 * body.mass * v_com @ v_com + 0.5 * omega @ (rotation @ i_com @ rotation.T) @ omega
        assert 0.5 * qd @ system.mass @ qd == pytest.approx(expected, rel=1e-12)
        # the weight at the CoM: V = -Q_g . q = m g z_com
        z_com = (q[0:3] + rotation @ c)[2]
        assert -system.gravity_force @ q == pytest.approx(body.mass * G * z_com, rel=1e-12, abs=1e-12)


def test_body_force_and_torque_by_virtual_power():
    rng = np.random.default_rng(5)
    _, body = single_body(rng)
    for _ in range(5):
        q, qd, rotation, omega = rigid_motion(rng)
        force, torque, local = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
        qforce = np.zeros(12)
        body.add_force(qforce, force, local)
        point_velocity = qd[0:3] + np.cross(omega, rotation @ local)
        assert qforce @ qd == pytest.approx(force @ point_velocity, rel=1e-12)
        qforce = np.zeros(12)
        body.add_torque(qforce, q, torque)
        assert qforce @ qd == pytest.approx(torque @ omega, rel=1e-12)


# ---------------------------------------------------------------- 5. integrator tangent
@pytest.mark.parametrize("dt", [1e-3, 1e-2])
def test_tangent_matches_finite_difference_of_residual(dt):
    mech = four_bar(spring=True)
    integ = simulate(mech, np.pi / 2 + 0.3, 2.0, dt, 3)
    start = StepStart(integ.t, integ.state, integ.z, integ.zd, integ.zd, integ.zdd)
    integ.step()
    eqs = StepEquations(mech.kinematics, start, integ.t, dt, Correction.none(1))
    z = integ.z
    assert np.max(np.abs(eqs.residual(z))) < 1e-10
    h = 1e-6
    numeric = (eqs.residual(z + h) - eqs.residual(z - h)) / (2.0 * h)
    state, _, _ = eqs.trial(z)
    tangent = integ._tangent_matrix(state)
    # measured: 2.4e-6 (dt = 1 ms), 2.3e-4 (dt = 10 ms); the paper's tangent omits M dR/dt
    assert relative(tangent, numeric) < 0.02


def test_tangent_stiffness_and_damping_along_r():
    """Split the tangent ``M + dt^2/4 (K + 2/dt C)`` (with R = I) by varying dt; compare
    K R and C R with central differences of the applied forces along R."""
    mech = four_bar(spring=True)
    system = mech.system
    integ = simulate(mech, np.pi / 2 + 0.3, 2.0, 1e-3, 0)
    state = integ.state
    n = system.n
    full = KinematicState(state.t, state.q, state.qd, state.c, np.eye(n), 0)
    steps = (1e-3, 2e-3, 4e-3)
    tangents = []
    for dt in steps:
        integ.dt = dt
        tangents.append(integ._tangent_matrix(full).ravel())
    basis = np.array([[1.0, dt * dt / 4.0, dt / 2.0] for dt in steps])
    mass, stiffness, damping = (x.reshape(n, n) for x in np.linalg.solve(basis, np.array(tangents)))
    np.testing.assert_allclose(mass, system.mass, atol=1e-9)
    r = state.r[:, 0]
    h = 1e-5
    kr = -(system.applied_forces(state.q + h * r, state.qd, state.t)
           - system.applied_forces(state.q - h * r, state.qd, state.t)) / (2.0 * h)
    cr = -(system.applied_forces(state.q, state.qd + h * r, state.t)
           - system.applied_forces(state.q, state.qd - h * r, state.t)) / (2.0 * h)
    assert np.max(np.abs(kr)) > 1.0 and np.max(np.abs(cr)) > 0.1   # the spring is engaged
    # measured: 2e-7 (K R), 6e-8 (C R): forward differences with eps = 1e-7
    assert relative(stiffness @ r, kr) < 1e-5
    assert relative(damping @ r, cr) < 1e-5


# ------------------------------------------------------------------------ 6. bad input
def test_wrong_number_of_independent_coordinates():
    mech = pendulum()
    with pytest.raises(ValueError, match=r"1 degrees of freedom .* 2 independent coordinates"):
        MatrixR(mech.system, (0, 12))
    with pytest.raises(ValueError, match="not distinct"):
        MatrixR(mech.system, (12, 12))
    # the four-bar has 37 coordinates and 37 equations, one redundant: still 1 DOF
    with pytest.raises(ValueError, match=r"1 degrees of freedom .* 2 independent coordinates"):
        MatrixR(four_bar().system, (0, 36))


def point_on_circle():
    """A point on the unit circle in the x-z plane, x independent.

    Returns
    -------
    MatrixR
        Solvers of the 1-DOF system (coordinates ``p.x, p.y, p.z``).
    """
    system = MultibodySystem()
    p = system.coordinates.add_vector("p", (0.6, 0.0, 0.8))
    system.start_constraints()
    quad: QuadraticConstraints = system.quadratic
    quad.dot("p on the x-z plane", block(p), constant((0.0, 1.0, 0.0)), 0.0)
    quad.dot("|p| = 1", block(p), block(p), 1.0)
    system.build()
    return MatrixR(system, (p,))


def test_impossible_position_names_constraint_and_coordinates(car):
    kinematics = point_on_circle()
    guess = kinematics.system.coordinates.initial_vector()
    q, _ = kinematics.solve_position(guess, np.array([0.28]), 0.0)
    assert q[2] == pytest.approx(0.96, abs=kinematics.tol)
    with pytest.raises(PositionProblemError, match=r"'\|p\| = 1'.*p\.x"):
        kinematics.solve_position(guess, np.array([2.0]), 0.0)
    # the car with a spring length far beyond the strut's reach
    z = car.system.coordinates.initial_vector()[car.kinematics.iz]
    z[6] = 1.0                                                        # d_fl, design 0.48 m
    with pytest.raises(PositionProblemError, match=r"constraint '.*'; independent coordinates .*d_fl"):
        car.kinematics.solve_position(car.system.coordinates.initial_vector(), z, 0.0)


@pytest.mark.parametrize("dt", [0.0, -1e-3, float("nan")])
def test_integrator_rejects_bad_time_step(dt):
    mech = pendulum()
    with pytest.raises(ValueError, match="time step"):
        TrapezoidalIntegrator(mech.kinematics, np.array([0.0]), np.array([0.0]), dt)


# ------------------------------------------------------------------------ 7. car statics
def test_car_static_equilibrium_carries_the_weight(car):
    params = car.params
    z = model_static_state(car)
    state = car.kinematics.kinematics(car.system.coordinates.initial_vector(), z, np.zeros(14), 0.0)
    loads = np.array([corner.tire.evaluate(state.q, state.qd).vertical_load for corner in car.corners])
    weight = params.total_mass_kg * params.gravity_m_per_s2
    assert np.all(loads > 0.0)
    assert loads.sum() == pytest.approx(weight, rel=1e-6)           # measured: 1e-16
    # left-right symmetric car at rest
    assert loads[0] == pytest.approx(loads[1], rel=1e-9)
    assert loads[2] == pytest.approx(loads[3], rel=1e-9)
    # and the system is at rest: Qbar vanishes in the loaded directions
    _, qbar = car.kinematics.projected(state)
    assert np.max(np.abs(qbar)) < 1e-6 * weight


# ------------------------------------------------------------------- angle branch
def test_position_problem_honours_the_angle_coordinate():
    """The angle equation is also solved by -u; the seeded guess keeps the named branch,
    even 2 rad away from the design angle (a bar released there must hang, not stand)."""
    mech = pendulum()                       # design angle -0.5
    bar = mech.bodies["bar"]
    q, _ = mech.kinematics.solve_position(mech.system.coordinates.initial_vector(), np.array([HANGING]), 0.0)
    np.testing.assert_allclose(q[bar.axes[0]:bar.axes[0] + 3], [0.0, 0.0, -1.0], atol=1e-9)
