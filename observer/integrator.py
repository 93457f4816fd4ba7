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

from observer.natural.dense_solvers import LUFactor
from observer.natural.matrix_r import KinematicState, MatrixR


class NewtonError(RuntimeError):
    """Newton-Raphson did not converge within the step; says when."""


#: a position correction below ROUNDOFF |z| is floating-point noise, not information
ROUNDOFF = 16.0 * np.finfo(float).eps

#: default Newton tolerance on the leftover in the accelerations, m/s^2 or rad/s^2: a
#: millionth of g or less on the car's bodies, and below the trapezoidal rule's own error
#: at 0.25 ms on the four-bar (tests/test_integrator_convergence.py)
DEFAULT_ACCELERATION_TOL = 1e-4


def position_tolerance(acceleration_tol: float, dt: float, z: np.ndarray) -> np.ndarray:
    """Tolerance on each Newton correction of ``z_{n+1}``, from one on the accelerations.

    By Eq. (17), ``zdd_{n+1} = 4/dt^2 z_{n+1} - wbar_n``: a leftover ``delta`` in the
    positions is a leftover ``4 delta / dt^2`` in the accelerations, and through Eq. (15)
    ``2 delta / dt`` in the velocities; a fixed tolerance on ``delta`` therefore lets the
    acceleration error grow as ``1/dt^2`` and a smaller step gives a worse answer. The
    tolerance is put on the accelerations instead::

        tol_z = max(acceleration_tol dt^2 / 4,  ROUNDOFF |z|)

    the second term being the floor below which a correction is rounding noise.
    """
    return np.maximum(0.25 * acceleration_tol * dt**2, ROUNDOFF * np.abs(z))


def predict_positions(z: np.ndarray, zd: np.ndarray, zdd: np.ndarray, zdd_previous: np.ndarray | None,
                      dt: float) -> np.ndarray:
    """Newton's starting point for ``z_{n+1}``: a Taylor step to third order.

    ``z + dt zd + dt^2/2 zdd + dt^3/6 (zdd - zdd_{n-1}) / dt``, the jerk by a backward
    difference (second order without ``zdd_previous``, at the first step). Its error,
    O(dt^4) instead of O(dt^3), is what the first Newton correction removes; the smaller
    it is, the fewer iterations reach the tolerance.
    """
    pred = z + dt * zd + 0.5 * dt**2 * zdd
    if zdd_previous is not None:
        pred = pred + dt**2 / 6.0 * (zdd - zdd_previous)
    return pred


def newton(
    residual: Callable[[np.ndarray], np.ndarray],
    solve: Callable[[np.ndarray], np.ndarray],
    x0: np.ndarray,
    tol: float | np.ndarray,
    max_iter: int,
    contraction_limit: float = 0.5,
) -> tuple[bool, int, np.ndarray]:
    """Newton-Raphson with a given linear solve of the (approximate) tangent.

    With an approximate tangent the iteration contracts linearly, ``|e_k| ~ theta |e_{k-1}|``,
    so the error left after the correction ``dx_k`` is about ``theta / (1 - theta) |dx_k|``
    (Hairer and Wanner's stopping rule for simplified Newton), ``theta`` being the ratio
    of the last two corrections. Converged when that estimate is within ``tol`` in every
    component (a scalar or one tolerance per component); after the first correction, whose
    rate is unknown, ``theta = 1/2``, i.e. when the correction itself is within ``tol``
    (which is also always enough: ``tol`` may be the roundoff floor, where corrections no
    longer contract). Gives up early when a correction, measured in units of ``tol``, does
    not shrink by ``contraction_limit`` (the tangent is then stale).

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
        size = float(np.max(np.abs(dx) / tol))
        rate = size / previous if it > 1 else 0.5
        theta = min(rate, 0.5)
        if size * theta / (1.0 - theta) <= 1.0:
            return True, it, x
        if rate > contraction_limit:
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
    acceleration_tol
        Newton tolerance on the leftover in the accelerations (m/s^2, rad/s^2), turned
        into one on the position correction by :func:`position_tolerance`.
    max_iter
        Newton iterations per try, a cap and not a cost (1-3 is usual); a try that stalls
        (a correction, in units of the tolerance, shrinking by less than 0.8) refreshes the
        tangent once. Where the tires sit on the friction ellipse's kink at standstill the
        iteration contracts only linearly (a UKF sigma point 0.05 rad/s of wheel spin off
        the mean needed more than 12).
    fd_step
        Step of the forward differences of the applied forces in the tangent.
    """

    kinematics: MatrixR
    z0: np.ndarray
    zd0: np.ndarray
    dt: float
    t0: float = 0.0
    acceleration_tol: float = DEFAULT_ACCELERATION_TOL
    max_iter: int = 60
    fd_step: float = 1e-7
    counters: dict[str, int] = field(default_factory=lambda: {
        "steps": 0, "newton_iterations": 0, "residual_evaluations": 0,
        "tangent_evaluations": 0, "tangent_factorizations": 0})

    def __post_init__(self) -> None:
        if not (np.isfinite(self.dt) and self.dt > 0.0):
            raise ValueError(f"time step dt = {self.dt!r} must be positive")
        if not (np.isfinite(self.acceleration_tol) and self.acceleration_tol > 0.0):
            raise ValueError(f"acceleration_tol = {self.acceleration_tol!r} must be positive")
        q_guess = self.kinematics.system.coordinates.initial_vector()
        self.state = self.kinematics.kinematics(q_guess, np.asarray(self.z0, float), np.asarray(self.zd0, float), self.t0)
        self.t = self.t0
        self.z = self.state.q[self.kinematics.iz].copy()
        self.zd = np.asarray(self.zd0, dtype=float).copy()
        self.zdd = self.kinematics.accelerations(self.state)
        self._stiffness = None
        self._zdd_previous: np.ndarray | None = None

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
        mbar, qbar = self.kinematics.projected(state)
        self._last_trial = (z, state, mbar)
        return 0.25 * self.dt**2 * (mbar @ zdd - qbar)

    def _stiffness_damping(self, state: KinematicState) -> np.ndarray:
        """The force part of Eq. (20), ``dt^2/4 R^T (K R + 2/dt C R)`` (see the module docstring)."""
        self.counters["tangent_evaluations"] += 1
        _, rkr, rcr = self.kinematics.projected_stiffness_damping(state, self.fd_step)
        return 0.25 * self.dt**2 * (rkr + 2.0 / self.dt * rcr)

    def _tangent_matrix(self, state: KinematicState) -> np.ndarray:
        """Eq. (20) with K_1 = K_2 = 0 at ``state``, its force part evaluated there."""
        mbar, _ = self.kinematics.projected(state)
        return mbar + self._stiffness_damping(state)

    def _solve_tangent(self, rhs: np.ndarray) -> np.ndarray:
        """Eq. (20) at the last trial point: its own Mbar, the force part of the last refresh."""
        self.counters["tangent_factorizations"] += 1
        return LUFactor(self._last_trial[2] + self._stiffness).solve(rhs)

    def restart(self, t: float, state: KinematicState, zd: np.ndarray) -> None:
        """Continue from another state: time ``t``, kinematics ``state`` with velocities ``zd``.

        The accelerations come from Eq. (6) at that state; the predictor's history is
        cleared, the tangent (a cache) is kept. A sigma-point filter steps every sigma
        point from its own state this way.
        """
        self.t, self.state = float(t), state
        self.z = state.q[self.kinematics.iz].copy()
        self.zd = np.asarray(zd, dtype=float).copy()
        self.zdd = self.kinematics.accelerations(state)
        self._zdd_previous = None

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
        z_pred = predict_positions(self.z, self.zd, self.zdd, self._zdd_previous, dt)
        tol = position_tolerance(self.acceleration_tol, dt, z_pred)

        def residual(z: np.ndarray) -> np.ndarray:
            return self._residual(z, t_new)

        for attempt in range(2):
            if self._stiffness is None or attempt == 1:
                trial, _, _ = self._kinematics_at(z_pred, t_new)
                self._stiffness = self._stiffness_damping(trial)
            converged, iterations, z = newton(residual, self._solve_tangent, z_pred, tol, self.max_iter,
                                              contraction_limit=0.8)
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
        z_last, state_last, _ = self._last_trial
        state = self.kinematics.with_velocity(state_last, zd, z - z_last)
        if not (np.all(np.isfinite(state.q)) and np.all(np.isfinite(zd))):
            raise NewtonError(f"non-finite state at t = {t_new:.6f} s (step {self.counters['steps'] + 1})")
        self._zdd_previous = self.zdd
        self.t, self.z, self.zd, self.zdd, self.state = t_new, z, zd, zdd, state
