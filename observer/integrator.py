"""The trapezoidal rule combined with the equations of motion at position level.

Paper Section 6 with the Kalman terms set to zero (the "model"). Eq. (15)::

    zd_{n+1}  = 2/dt z_{n+1} - zhat_n,       zhat_n = 2/dt z_n + zd_n
    zdd_{n+1} = 4/dt^2 z_{n+1} - wbar_n,     wbar_n = 4/dt^2 z_n + 4/dt zd_n + zdd_n

so that the equations of motion at t_{n+1}, scaled by dt^2/4, become a nonlinear system
in the positions z_{n+1} alone, Eq. (19) with Delta K = 0::

    g(z) = dt^2/4 [Mbar zdd - Qbar]_{n+1} = Mbar z - dt^2/4 (Qbar + Mbar wbar_n) = 0

solved by Newton-Raphson with the tangent of Eq. (20) with K_1 = K_2 = 0::

    dg/dz ~ Mbar + dt^2/4 R^T (K R + 2/dt C R)

where ``K = -dQ/dq`` and ``C = -dQ/dqd`` are formed along the columns of R by forward
differences of the applied forces (``K R = -(Q(q + eps R) - Q(q)) / eps``, one force
evaluation per independent coordinate and per matrix). The paper's ``M dR/dt`` term of
Eq. (20) is omitted: it only changes the convergence rate, not the solution. The tangent
is reused over steps (modified Newton) and refreshed when an iteration contracts poorly.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from observer.dense_solvers import LUFactor
from observer.matrix_r import KinematicState, MatrixR


class NewtonError(RuntimeError):
    """Newton-Raphson did not converge within the step; says when."""


def newton(
    residual: Callable[[np.ndarray], np.ndarray],
    solve: Callable[[np.ndarray], np.ndarray],
    x0: np.ndarray,
    tol: float,
    max_iter: int,
    contraction_limit: float = 0.5,
) -> tuple[bool, int, np.ndarray]:
    """Newton-Raphson with a given linear solve of the (approximate) tangent.

    Converged when the correction's max-norm falls below ``tol``; gives up early when a
    correction does not shrink by ``contraction_limit`` (the tangent is then stale).

    Returns
    -------
    converged, n_iter, x
    """
    x = x0.copy()
    previous = np.inf
    for it in range(1, max_iter + 1):
        dx = solve(-residual(x))
        if not np.all(np.isfinite(dx)):
            return False, it, x
        x = x + dx
        size = float(np.max(np.abs(dx)))
        if size < tol:
            return True, it, x
        if size > contraction_limit * previous:
            return False, it, x
        previous = size
    return False, max_iter, x


@dataclass
class TrapezoidalIntegrator:
    """Fixed-step trapezoidal rule at position level (paper Eqs. 14-20, no Kalman terms).

    Parameters
    ----------
    kinematics
        The matrix-R solvers of the system.
    z0, zd0
        Initial independent positions and velocities.
    dt
        Time step.
    t0
        Initial time.
    tol
        Newton tolerance on the position correction (m, rad).
    """

    kinematics: MatrixR
    z0: np.ndarray
    zd0: np.ndarray
    dt: float
    t0: float = 0.0
    tol: float = 1e-9
    max_iter: int = 12
    fd_step: float = 1e-7
    counters: dict[str, int] = field(default_factory=lambda: {
        "steps": 0, "newton_iterations": 0, "residual_evaluations": 0,
        "tangent_evaluations": 0, "tangent_factorizations": 0})

    def __post_init__(self) -> None:
        if not (np.isfinite(self.dt) and self.dt > 0.0):
            raise ValueError(f"time step dt = {self.dt!r} must be positive")
        q_guess = self.kinematics.system.coordinates.initial_vector()
        self.state = self.kinematics.kinematics(q_guess, np.asarray(self.z0, float), np.asarray(self.zd0, float), self.t0)
        self.t = self.t0
        self.z = self.state.q[self.kinematics.iz].copy()
        self.zd = np.asarray(self.zd0, dtype=float).copy()
        self.zdd = self.kinematics.accelerations(self.state)
        self._tangent = None

    # -------------------------------------------------------------------------------
    def _kinematics_at(self, z: np.ndarray, t: float) -> tuple[KinematicState, np.ndarray, np.ndarray]:
        """State at step end for a trial z: Eqs. (15) give zd and zdd."""
        dt = self.dt
        zd = 2.0 / dt * z - self._zhat
        zdd = 4.0 / dt**2 * z - self._wbar
        state = self.kinematics.kinematics(self._q_guess, z, zd, t)
        return state, zd, zdd

    def _residual(self, z: np.ndarray, t: float) -> np.ndarray:
        """Eq. (19) with Delta K = 0, written as dt^2/4 (Mbar zdd - Qbar); keeps the trial point."""
        self.counters["residual_evaluations"] += 1
        state, _, zdd = self._kinematics_at(z, t)
        self._last_trial = (z, state)
        mbar, qbar = self.kinematics.projected(state)
        return 0.25 * self.dt**2 * (mbar @ zdd - qbar)

    def _tangent_matrix(self, state: KinematicState) -> np.ndarray:
        """Eq. (20) with K_1 = K_2 = 0 (see the module docstring)."""
        self.counters["tangent_evaluations"] += 1
        mbar, rkr, rcr = self.kinematics.projected_stiffness_damping(state, self.fd_step)
        return mbar + 0.25 * self.dt**2 * (rkr + 2.0 / self.dt * rcr)

    def _factor_tangent(self, state: KinematicState) -> None:
        self.counters["tangent_factorizations"] += 1
        self._tangent = LUFactor(self._tangent_matrix(state))

    # -------------------------------------------------------------------------------
    def step(self) -> None:
        """Advance one step; raises :class:`NewtonError` with the time if it fails."""
        t_new = self.t + self.dt
        self._step_impl(t_new)
        self.counters["steps"] += 1

    def _step_impl(self, t_new: float) -> None:
        dt = self.dt
        self._zhat = 2.0 / dt * self.z + self.zd
        self._wbar = 4.0 / dt**2 * self.z + 4.0 / dt * self.zd + self.zdd
        qdd = self.state.r @ self.zdd + self.state.c
        self._q_guess = self.state.q + dt * self.state.qd + 0.5 * dt**2 * qdd
        z_pred = self.z + dt * self.zd + 0.5 * dt**2 * self.zdd

        def residual(z: np.ndarray) -> np.ndarray:
            return self._residual(z, t_new)

        def solve(rhs: np.ndarray) -> np.ndarray:
            return self._tangent.solve(rhs)

        for attempt in range(2):
            if self._tangent is None or attempt == 1:
                trial, _, _ = self._kinematics_at(z_pred, t_new)
                self._factor_tangent(trial)
            converged, iterations, z = newton(residual, solve, z_pred, self.tol, self.max_iter)
            self.counters["newton_iterations"] += iterations
            if converged:
                break
        else:
            raise NewtonError(
                f"Newton-Raphson did not converge at t = {t_new:.6f} s (step "
                f"{self.counters['steps'] + 1}) after {iterations} iterations with a fresh tangent"
            )
        zd = 2.0 / dt * z - self._zhat
        zdd = 4.0 / dt**2 * z - self._wbar
        # the converged z is the last trial point plus a correction below tol: move that
        # point's kinematics to it to first order instead of solving them again
        z_last, state_last = self._last_trial
        state = self.kinematics.with_velocity(state_last, zd, z - z_last)
        if not (np.all(np.isfinite(state.q)) and np.all(np.isfinite(zd))):
            raise NewtonError(f"non-finite state at t = {t_new:.6f} s (step {self.counters['steps'] + 1})")
        self.t, self.z, self.zd, self.zdd, self.state = t_new, z, zd, zdd, state
