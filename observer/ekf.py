"""The continuous extended Kalman filter observer on a matrix-R model (paper Sections 3-6).

State ``x = (z, w)``, sensors ``y_hat`` of the independent positions: ``h(x) = z`` and
``C = [I 0]`` (Eq. 11). With ``Delta = h(x) - y_hat`` the observer equations, Eq. (13),

    dz/dt = w - K1 Delta,        Mbar dw/dt = Qbar - Mbar K2 Delta

(Eq. (18) of the paper prints ``- Mbar Delta K2`` in the residual; Eqs. (13) and (19) fix
the sign used here), are combined with the trapezoidal rule, Eqs. (14)-(17), into the
position-level system of size n_i, Eq. (19)::

    w_{n+1}   = 2/dt z - zhat_n + K1 Delta                  zhat_n = 2/dt z_n + zd_n
    dw_{n+1}  = 2/dt w_{n+1} - what_n                      what_n = 2/dt w_n + dw_n
    g(z)      = dt^2/4 [Mbar dw - Qbar + Mbar K2 Delta]_{n+1} = 0

with the tangent of Eq. (20) for C1 = I, C2 = 0::

    dg/dz = Mbar + dt/2 Mbar (K1 + dt/2 K2) + dt^2/4 R^T [K R + C R (2/dt + K1)]

The gain ``K = P C^T Xi^{-1}`` comes from the Riccati equation (:mod:`observer.riccati`)
with the state matrix A, Eq. (9), by forward differences of f through the kinematics
(default), or as the paper's approximation Eq. (10) (``jacobian="eq10"``), refreshed every
``refresh_every`` steps; the tangent of Eq. (20) is built from the same blocks.

:class:`TwoSizeObserver` is the formulation of the paper's earlier works: the trapezoidal
rule on both sets of Eq. (13), a Newton-Raphson of size 2 n_i. It gives the same
estimates; it exists to show that, and what the reduction to n_i saves.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import scipy.linalg as la

from observer.dense_solvers import LUFactor
from observer.filter_interface import Estimate, MeasurementError, check_measurement
from observer.integrator import NewtonError, newton
from observer.matrix_r import KinematicState, MatrixR
from observer.riccati import CovarianceError, LyapunovTransition, check_covariance, kalman_gain, riccati_step


__all__ = ["EKFObserver", "Estimate", "Linearization", "MeasurementError", "TwoSizeObserver"]


class Linearization(NamedTuple):
    """The model linearized at one state: the blocks of Eqs. (9)/(20) and the P flow of A."""

    mbar: np.ndarray         # R^T M R
    rkr: np.ndarray          # -dQbar/dz
    rcr: np.ndarray          # -dQbar/dw
    a: np.ndarray            # Eq. (9), 2 n_i square
    transition: LyapunovTransition   # exp(A dt) and Q_d over one step


@dataclass
class EKFObserver:
    """Continuous EKF observer at position level, size n_i (Eq. 19).

    Parameters
    ----------
    kinematics
        Matrix-R solvers of the model.
    z0, w0
        Initial estimate of the independent positions and velocities.
    dt
        Fixed time step (the sensors' sampling period).
    theta, xi, p0
        Process, measurement and initial covariances (2n_i, n_i, 2n_i square, SPD).
    t0
        Time of the initial estimate; each :meth:`update` must be one ``dt`` later.
    tol, max_iter
        Newton-Raphson tolerance on the position correction and iteration limit per try.
        The limit is a cap, not a cost: a step converges in 1-3 iterations, but after a
        jump in the sensors at standstill (a 1 mrad yaw outlier) the tires sit on the
        friction ellipse's kink, where the refreshed tangent makes Newton cycle and only
        the stale one converges, linearly, in about 17 iterations.
    fd_step
        Step of the forward differences of the applied forces (``jacobian="eq10"``).
    jacobian
        ``"finite-difference"`` (A = df/dx, default) or ``"eq10"`` (the paper's Eq. 10).
    refresh_every
        Steps between linearizations (A, its Lyapunov transition, the tangent); a step
        whose Newton-Raphson stalls refreshes at once. On the car's first 2 s, 20 instead of
        10 costs 10 % more Newton iterations and 12 % less CPU, and moves the estimate by
        less than 1e-4 m from one linearized at every step.
    """

    kinematics: MatrixR
    z0: np.ndarray
    w0: np.ndarray
    dt: float
    theta: np.ndarray
    xi: np.ndarray
    p0: np.ndarray
    t0: float = 0.0
    tol: float = 1e-9
    max_iter: int = 30
    fd_step: float = 1e-7
    jacobian: str = "finite-difference"
    refresh_every: int = 20
    counters: dict[str, int] = field(default_factory=lambda: {
        "steps": 0, "newton_iterations": 0, "residual_evaluations": 0, "tangent_evaluations": 0,
        "predict_only_steps": 0})

    def __post_init__(self) -> None:
        ni = self.kinematics.n_independent
        if not (np.isfinite(self.dt) and self.dt > 0.0):
            raise ValueError(f"time step dt = {self.dt!r} must be positive")
        if self.jacobian not in ("finite-difference", "eq10"):
            raise ValueError(f"jacobian = {self.jacobian!r}: use 'finite-difference' or 'eq10'")
        if self.refresh_every < 1:
            raise ValueError(f"refresh_every = {self.refresh_every!r} must be at least 1")
        self.theta = check_covariance("Theta", self.theta, 2 * ni)
        self.xi = check_covariance("Xi", self.xi, ni)
        self.p = check_covariance("P0", self.p0, 2 * ni)
        self.c = np.hstack([np.eye(ni), np.zeros((ni, ni))])
        q0 = self.kinematics.system.coordinates.initial_vector()
        self.t = self.t0
        self.state = self.kinematics.kinematics(q0, np.asarray(self.z0, float), np.asarray(self.w0, float), self.t0)
        self.z = self.state.q[self.kinematics.iz].copy()
        self.w = np.asarray(self.w0, dtype=float).copy()
        self.dw = self.kinematics.accelerations(self.state)
        self.zd = self.w.copy()
        self._blocks = self._linearization(self.state)

    # ------------------------------------------------------------------ model pieces
    def _linearization(self, state: KinematicState) -> Linearization:
        """``Mbar``, ``-dQbar/dz``, ``-dQbar/dw`` (as ``R^T K R``, ``R^T C R``), A and its P flow.

        ``jacobian="eq10"``: the paper's Eq. (10) with K R and C R from the applied forces
        alone. It misses the geometric stiffness ``(dR/dz)^T (Q - M c)`` of forces carried
        by the constraints (a pendulum's gravity has K = 0), so it is not the Jacobian of f
        even at rest. ``"finite-difference"`` (default): A = df/dx by forward differences
        of ``f = (w, Mbar^{-1} Qbar)`` through the kinematics, one evaluation per state.
        """
        self.counters["tangent_evaluations"] += 1
        if self.jacobian == "eq10":
            mbar, rkr, rcr = self.kinematics.projected_stiffness_damping(state, self.fd_step)
        else:
            mbar, rkr, rcr = self._jacobian_of_f(state)
        ni = rkr.shape[0]
        a = np.zeros((2 * ni, 2 * ni))
        a[:ni, ni:] = np.eye(ni)
        a[ni:, :ni] = -la.solve(mbar, rkr, assume_a="pos")
        a[ni:, ni:] = -la.solve(mbar, rcr, assume_a="pos")
        return Linearization(mbar, rkr, rcr, a, LyapunovTransition.of(a, self.theta, self.dt))

    def _jacobian_of_f(self, state: KinematicState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``Mbar``, ``-Mbar df_w/dz`` and ``-Mbar df_w/dw`` by forward differences.

        A z-column moves the configuration along R, ``q + eps R e_j`` (consistent to
        O(eps^2), no position problem); a w-column keeps q, R and the factorization and
        redoes only the velocity and acceleration terms.
        """
        k = self.kinematics
        w = state.qd[k.iz]
        mbar, _ = k.projected(state)
        dw0 = k.accelerations(state)
        eps = 1e-6   # ~sqrt(machine eps) of O(1) coordinates: no position solve's tolerance in f now
        ni = k.n_independent
        dz, dwv = np.empty((ni, ni)), np.empty((ni, ni))
        for j in range(ni):
            moved = k.at_configuration(state.q + eps * state.r[:, j], w, state.t)
            dz[:, j] = (k.accelerations(moved) - dw0) / eps
            e = np.zeros(ni)
            e[j] = eps
            dwv[:, j] = (k.accelerations(k.with_velocity(state, w + e)) - dw0) / eps
        return mbar, -mbar @ dz, -mbar @ dwv

    # ------------------------------------------------------------------ online API
    def update(self, t: float, y: np.ndarray | None) -> Estimate:
        """Feed the measurement ``y`` taken at ``t`` (one step after the last); get the estimate.

        ``y=None`` (a missing sample) makes a predict-only step: the model runs on with
        K = 0 and P grows by the Lyapunov flow alone.
        """
        y = check_measurement(t, y, self.t, self.dt, self.kinematics.n_independent)
        blocks = self._blocks
        if y is None:
            self.p = blocks.transition.apply(self.p)
            gain = np.zeros((2 * self.kinematics.n_independent, self.kinematics.n_independent))
            y = np.zeros(self.kinematics.n_independent)
            self.counters["predict_only_steps"] += 1
        else:
            self.p = riccati_step(self.p, blocks.a, self.c, self.theta, self.xi, self.dt, blocks.transition)
            gain = kalman_gain(self.p, self.c, self.xi)
        try:
            np.linalg.cholesky(self.p)
        except np.linalg.LinAlgError:
            raise CovarianceError(f"P lost positive definiteness at t = {t:.6f} s") from None
        iterations = self._step_impl(t, y, gain)
        self.counters["steps"] += 1
        return Estimate(self.t, self.z.copy(), self.w.copy(), self.p.copy(), iterations)

    def _trial(self, z: np.ndarray, t: float, y: np.ndarray, k1: np.ndarray):
        delta = z - y
        w = 2.0 / self.dt * z - self._zhat + k1 @ delta
        dw = 2.0 / self.dt * w - self._what
        state = self.kinematics.kinematics(self._q_guess, z, w, t)
        return state, delta, w, dw

    def _step_impl(self, t: float, y: np.ndarray, gain: np.ndarray) -> int:
        ni, dt = self.kinematics.n_independent, self.dt
        k1, k2 = gain[:ni], gain[ni:]
        has_measurement = bool(np.any(gain))
        self._zhat = 2.0 / dt * self.z + self.zd
        self._what = 2.0 / dt * self.w + self.dw
        qdd = self.state.r @ self.dw + self.state.c
        self._q_guess = self.state.q + dt * self.state.qd + 0.5 * dt**2 * qdd
        z_pred = self.z + dt * self.zd + 0.5 * dt**2 * self.dw

        evaluated: list[tuple[np.ndarray, KinematicState]] = []   # the last trial point

        def residual(z: np.ndarray) -> np.ndarray:
            self.counters["residual_evaluations"] += 1
            state, delta, _, dw = self._trial(z, t, y, k1)
            evaluated[:] = [(z, state)]
            mbar, qbar = self.kinematics.projected(state)
            correction = mbar @ (k2 @ delta) if has_measurement else 0.0
            return 0.25 * dt**2 * (mbar @ dw - qbar + correction)

        total = 0
        for attempt in range(2):
            if attempt == 1:   # stale linearization: refresh it at the prediction
                self._blocks = self._linearization(self._trial(z_pred, t, y, k1)[0])
            mbar0, rkr, rcr = self._blocks[:3]
            # Eq. (20) with C1 = I, C2 = 0
            tangent = (mbar0 + 0.5 * dt * mbar0 @ (k1 + 0.5 * dt * k2)
                       + 0.25 * dt**2 * (rkr + rcr @ (2.0 / dt * np.eye(ni) + k1)))
            converged, iterations, z = newton(residual, LUFactor(tangent).solve,
                                              z_pred, self.tol, self.max_iter, contraction_limit=0.8)
            total += iterations
            if converged:
                break
        self.counters["newton_iterations"] += total
        if not converged:
            raise NewtonError(f"observer Newton-Raphson did not converge at t = {t:.6f} s "
                              f"(step {self.counters['steps'] + 1}) in {total} iterations, tangent refreshed")
        delta = z - y
        w = 2.0 / dt * z - self._zhat + k1 @ delta
        dw = 2.0 / dt * w - self._what
        # the converged z is the last trial point plus a correction below tol: move that
        # point's kinematics to it to first order instead of solving them again
        z_last, state_last = evaluated[0]
        state = self.kinematics.with_velocity(state_last, w, z - z_last)
        self.t, self.z, self.w, self.dw, self.state = t, z, w, dw, state
        self.zd = w - k1 @ delta
        if (self.counters["steps"] + 1) % self.refresh_every == 0:
            self._blocks = self._linearization(state)
        return total


@dataclass
class TwoSizeObserver(EKFObserver):
    """The 2 n_i formulation: trapezoidal rule on both sets of Eq. (13), unknowns (z, w).

    Residual ``r1 = z - z_n - dt/2 (zd_n + w - K1 Delta)``,
    ``r2 = w - w_n - dt/2 (dw_n + Mbar^{-1} (Qbar - Mbar K2 Delta))``, solved by Newton with
    a forward-difference Jacobian of size 2 n_i (refreshed every step).
    """

    def _step_impl(self, t: float, y: np.ndarray, gain: np.ndarray) -> int:
        ni, dt = self.kinematics.n_independent, self.dt
        k1, k2 = gain[:ni], gain[ni:]
        qdd = self.state.r @ self.dw + self.state.c
        self._q_guess = self.state.q + dt * self.state.qd + 0.5 * dt**2 * qdd

        def accel(z: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, KinematicState]:
            state = self.kinematics.kinematics(self._q_guess, z, w, t)
            mbar, qbar = self.kinematics.projected(state)
            return la.solve(mbar, qbar, assume_a="pos") - k2 @ (z - y), state

        def residual(x: np.ndarray) -> np.ndarray:
            self.counters["residual_evaluations"] += 1
            z, w = x[:ni], x[ni:]
            dw, _ = accel(z, w)
            return np.concatenate([
                z - self.z - 0.5 * dt * (self.zd + w - k1 @ (z - y)),
                w - self.w - 0.5 * dt * (self.dw + dw),
            ])

        x0 = np.concatenate([self.z + dt * self.zd + 0.5 * dt**2 * self.dw, self.w + dt * self.dw])
        x, total = x0, 0
        for _attempt in range(2):   # the second with the Jacobian at the last iterate
            r0 = residual(x)
            jac = np.empty((2 * ni, 2 * ni))
            for j in range(2 * ni):
                dx = np.zeros(2 * ni)
                dx[j] = self.fd_step
                jac[:, j] = (residual(x + dx) - r0) / self.fd_step
            converged, iterations, x = newton(residual, LUFactor(jac).solve,
                                              x, self.tol, self.max_iter, contraction_limit=0.8)
            total += iterations
            if converged:
                break
        self.counters["newton_iterations"] += total
        if not converged:
            raise NewtonError(f"2n_i observer Newton-Raphson did not converge at t = {t:.6f} s")
        z, w = x[:ni], x[ni:]
        dw, state = accel(z, w)
        self.t, self.z, self.w, self.dw, self.state = t, z, w, dw, state
        self.zd = w - k1 @ (z - y)
        if (self.counters["steps"] + 1) % self.refresh_every == 0:
            self._blocks = self._linearization(state)
        return total
