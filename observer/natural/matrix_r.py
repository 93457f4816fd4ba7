"""The matrix-R method (paper Eqs. 3-7): independent coordinates z of a natural-coordinate
system, and the kinematic problems that express q, qd and qdd through them.

With the independent coordinates ``z = q[iz]`` and the dependent ``q_d = q[id]``:

* position problem: Newton-Raphson on ``Phi(q, t) = 0`` for q_d at fixed z;
* velocity problem, Eq. (4) plus the rheonomic term: ``qd = R zd + S`` with
  ``R[iz] = I``, ``R[id] = -Phi_d^{-1} Phi_z``, ``S[id] = -Phi_d^{-1} Phi_t``;
* acceleration, Eq. (5): ``qdd = R zdd + c`` with ``c = dR/dt zd + dS/dt``,
  ``c[id] = -Phi_d^{-1} (dPhi_q/dt qd + Phi_tt)``;
* Eq. (6): ``Mbar = R^T M R``, ``Qbar = R^T (Q - M c)``, ``Mbar zdd = Qbar``.

Redundant constraints: when ``Phi_q`` has fewer independent rows than equations, the
dependent block is solved in the least-squares sense with an SVD (numpy ``lstsq``),
which satisfies the consistent redundant equations exactly; otherwise with an LU
factorization.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from observer.natural.dense_solvers import CholeskyFactor, LUFactor
from observer.natural.multibody import MultibodySystem


class PositionProblemError(RuntimeError):
    """The position problem did not converge: names the residual and coordinates."""


@dataclass
class KinematicState:
    """q, qd, c and R at one configuration (all that the dynamics need)."""

    t: float
    q: np.ndarray
    qd: np.ndarray
    c: np.ndarray          # qdd = R zdd + c
    r: np.ndarray          # (n, n_i)
    position_iterations: int
    factor: tuple | None = field(default=None, repr=False, compare=False)   # of Phi_d at q


@dataclass
class MatrixR:
    """Independent coordinates and the kinematic solvers of a :class:`MultibodySystem`."""

    system: MultibodySystem
    independent: tuple[int, ...]
    tol: float = 1e-11
    max_iter: int = 20
    counters: dict[str, int] = field(default_factory=lambda: {
        "position_solves": 0, "position_iterations": 0, "factorizations": 0})

    def __post_init__(self) -> None:
        n = self.system.n
        self.iz = np.asarray(self.independent, dtype=int)
        if self.iz.size == 0:
            raise ValueError("at least one independent coordinate is needed")
        if len(set(self.iz.tolist())) != len(self.iz) or self.iz.min() < 0 or self.iz.max() >= n:
            raise ValueError(f"independent coordinates {self.independent} are not distinct indices below {n}")
        self.id = np.setdiff1d(np.arange(n), self.iz)
        self._last_factor = None
        q0 = self.system.coordinates.initial_vector()
        jac = self.system.phi_q(q0)
        rank = np.linalg.matrix_rank(jac)
        self.redundant = jac.shape[0] - rank
        dof = n - rank
        if dof != len(self.iz):
            raise ValueError(
                f"the system has {dof} degrees of freedom at its initial configuration but "
                f"{len(self.iz)} independent coordinates were chosen"
            )

    @property
    def n_independent(self) -> int:
        return len(self.iz)

    # ---------------------------------------------------------------- linear algebra
    def _factor(self, phi_d: np.ndarray):
        self.counters["factorizations"] += 1
        if self.redundant:
            return ("lstsq", phi_d)
        return ("lu", LUFactor(phi_d))

    @staticmethod
    def _solve(factor, rhs: np.ndarray) -> np.ndarray:
        kind, data = factor
        if kind == "lu":
            return data.solve(rhs)
        return np.linalg.lstsq(data, rhs, rcond=None)[0]

    # ---------------------------------------------------------------- problems
    def solve_position(self, q_guess: np.ndarray, z: np.ndarray, t: float) -> tuple[np.ndarray, int]:
        """q with ``q[iz] = z`` and ``Phi(q, t) = 0``, from a guess of the dependent part.

        Newton-Raphson on the dependent coordinates. It starts with the factorization of
        the last converged configuration (modified Newton: a kinematic step moves the
        mechanism little) and refactors whenever an iteration contracts the residual by
        less than a factor 4.
        """
        q = q_guess.copy()
        q[self.iz] = z
        self.system.angles.seed(q)
        self.counters["position_solves"] += 1
        factor = self._last_factor
        previous = np.inf
        for it in range(self.max_iter + 1):
            phi = self.system.phi(q, t)
            err = float(np.max(np.abs(phi)))
            if err < self.tol:
                self.counters["position_iterations"] += it
                return q, it
            if not np.isfinite(err) or it == self.max_iter:
                break
            if err > 0.25 * previous:
                factor = None      # poor contraction: full Newton from here on
            if factor is None:
                factor = self._factor(self.system.phi_q(q)[:, self.id])
            q[self.id] += self._solve(factor, -phi)
            previous = err
        worst = int(np.argmax(np.abs(phi)))
        raise PositionProblemError(
            f"position problem did not converge at t = {t:.6f} s: max |Phi| = {err:.3e} in "
            f"constraint '{self.system.constraint_labels[worst]}'; independent coordinates "
            f"{ {self.system.coordinates.names[i]: round(float(v), 6) for i, v in zip(self.iz, z)} }"
        )

    def kinematics(self, q_guess: np.ndarray, z: np.ndarray, zd: np.ndarray, t: float) -> KinematicState:
        """Position, velocity and acceleration problems at (z, zd, t)."""
        q, iterations = self.solve_position(q_guess, z, t)
        state = self.at_configuration(q, zd, t, iterations)
        self._last_factor = state.factor
        return state

    def at_configuration(self, q: np.ndarray, zd: np.ndarray, t: float, position_iterations: int = 0
                         ) -> KinematicState:
        """Velocity and acceleration problems, Eqs. (4)-(5), at a configuration q taken as given.

        No position problem is solved: q should satisfy ``Phi(q, t) = 0``. A first-order
        move along R (``q + eps R e_j``) violates it by O(eps^2) only, which is what the
        forward-difference Jacobians need.
        """
        jac = self.system.phi_q(q)
        factor = self._factor(jac[:, self.id])
        n, ni = self.system.n, self.n_independent
        r = np.zeros((n, ni))
        r[self.iz, np.arange(ni)] = 1.0
        rhs = np.column_stack([-jac[:, self.iz], -self.system.phi_t(t)])
        sol = self._solve(factor, rhs)
        r[self.id] = sol[:, :ni]
        qd = r @ zd
        qd[self.id] += sol[:, ni]
        return self._with_acceleration_term(KinematicState(t, q, qd, np.zeros(n), r, position_iterations, factor))

    def with_velocity(self, state: KinematicState, zd: np.ndarray, dz: np.ndarray | None = None) -> KinematicState:
        """The same configuration with other independent velocities: Eq. (4) and c anew.

        Reuses q, R and the factorization of ``state``; ``qd = R zd + S`` with the
        rheonomic part S kept. ``dz``: a last Newton correction (below the tolerance) to
        apply to first order, ``q + R dz``; it leaves ``Phi`` at O(|dz|^2) and R, S off by
        O(|dz|), which saves solving the kinematics again at the converged point.
        """
        if state.factor is None:
            raise ValueError("with_velocity needs a state from kinematics() or at_configuration()")
        q = state.q if dz is None else state.q + state.r @ dz
        qd = state.qd + state.r @ (np.asarray(zd, dtype=float) - state.qd[self.iz])
        return self._with_acceleration_term(
            KinematicState(state.t, q, qd, np.zeros(self.system.n), state.r, 0, state.factor))

    def _with_acceleration_term(self, state: KinematicState) -> KinematicState:
        """Fill ``c`` of Eq. (5): ``c[id] = -Phi_d^{-1} (dPhi_q/dt qd + Phi_tt)``."""
        state.c[self.id] = self._solve(state.factor, -self.system.acceleration_term(state.q, state.qd, state.t))
        return state

    def applied_forces(self, q: np.ndarray, qd: np.ndarray, t: float) -> np.ndarray:
        """``Q(q, qd, t)`` of the system's force elements."""
        return self.system.applied_forces(q, qd, t)

    def projected(self, state: KinematicState) -> tuple[np.ndarray, np.ndarray]:
        """Eq. (6): ``Mbar = R^T M R`` and ``Qbar = R^T (Q - M c)``."""
        m = self.system.mass
        mr = m @ state.r
        mbar = state.r.T @ mr
        qbar = state.r.T @ (self.applied_forces(state.q, state.qd, state.t) - m @ state.c)
        return mbar, qbar

    def projected_stiffness_damping(self, state: KinematicState, eps: float = 1e-7) -> tuple[np.ndarray, ...]:
        """``Mbar``, ``R^T K R`` and ``R^T C R`` with ``K = -dQ/dq``, ``C = -dQ/dqd``.

        K R and C R by forward differences of the applied forces along the columns of R
        (one force evaluation per independent coordinate and per matrix), as Eqs. (10)
        and (20) need them.
        """
        q, qd, r, t = state.q, state.qd, state.r, state.t
        q0 = self.applied_forces(q, qd, t)
        kr = np.empty_like(r)
        cr = np.empty_like(r)
        for j in range(r.shape[1]):
            kr[:, j] = -(self.applied_forces(q + eps * r[:, j], qd, t) - q0) / eps
            cr[:, j] = -(self.applied_forces(q, qd + eps * r[:, j], t) - q0) / eps
        return r.T @ self.system.mass @ r, r.T @ kr, r.T @ cr

    def velocity_sensitivity(self, state: KinematicState) -> np.ndarray:
        """``V = dqd/dz`` at fixed w, ``(n, n_i)``: ``Phi_d V[id] = -B(qd, R)``
        (:mod:`observer.natural.sensitivities` gives the equations)."""
        return self._dependent_rows(state, -self.system.hessian_product(state.q, state.qd, state.r))

    def acceleration_sensitivities(self, state: KinematicState, zdd: np.ndarray, v: np.ndarray | None = None
                                   ) -> tuple[np.ndarray, np.ndarray]:
        """``W_z = dqdd/dz`` (fixed w, zdd) and ``W_w = dqdd/dw`` (fixed zdd), each ``(n, n_i)``:
        ``Phi_d W_z[id] = -[B(qdd, R) + T_q R + 2 B(qd, V)]`` and ``W_w = 2 V`` (its right-hand
        side is twice V's, and the factor 2 is exact through the solve); ``v``: V at the same
        state, if already computed (:mod:`observer.natural.sensitivities`)."""
        q, qd, r = state.q, state.qd, state.r
        if v is None:
            v = self.velocity_sensitivity(state)
        qdd = r @ zdd + state.c
        rhs = (self.system.hessian_product(q, qdd, r) + self.system.acceleration_term_derivative(q, qd, state.t, r)
               + 2.0 * self.system.hessian_product(q, qd, v))
        return self._dependent_rows(state, -rhs), 2.0 * v

    def _dependent_rows(self, state: KinematicState, rhs: np.ndarray) -> np.ndarray:
        """The full ``(n, k)`` matrix with rows id ``Phi_d^{-1} rhs`` and rows iz zero."""
        if state.factor is None:
            raise ValueError("sensitivities need a state from MatrixR.kinematics() or at_configuration()")
        out = np.zeros((self.system.n, rhs.shape[1]))
        out[self.id] = self._solve(state.factor, rhs)
        return out

    def accelerations(self, state: KinematicState) -> np.ndarray:
        """Eq. (6): ``zdd = Mbar^{-1} Qbar``; a singular Mbar raises."""
        mbar, qbar = self.projected(state)
        try:
            chol = CholeskyFactor(mbar)
        except np.linalg.LinAlgError as exc:
            raise np.linalg.LinAlgError(
                f"projected mass matrix R^T M R is singular or not positive definite at t = {state.t:.6f} s"
            ) from exc
        return chol.solve(qbar)
