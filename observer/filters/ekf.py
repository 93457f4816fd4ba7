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

With some channels missing or rejected, ``C`` keeps the rows of the channels used
(``C1 = I[A]``), ``Delta = z[A] - y[A]`` and ``K`` has one column per used channel.

The gain ``K = P C^T Xi^{-1}`` comes from the Riccati equation (:mod:`observer.filters.riccati`)
with the state matrix A, Eq. (9), by forward differences of f through the kinematics
(default), or as the paper's approximation Eq. (10) (``jacobian="eq10"``), refreshed every
``refresh_every`` steps; the tangent of Eq. (20) is built from the same blocks.

:class:`TwoSizeObserver` is the formulation of the paper's earlier works: the trapezoidal
rule on both sets of Eq. (13), a Newton-Raphson of size 2 n_i. It gives the same
estimates; it exists to show that, and what the reduction to n_i saves.

Robustness (see :mod:`observer.filters.filter_interface` for what every update guarantees)
----------------------------------------------------------------------------------
* Innovation: against the model's prediction ``x- = (z-, .)`` of this instant (the
  Taylor step of :func:`~observer.integrator.predict_positions`) with the covariance
  ``S = C P- C^T + Xi / dt``, ``P- = F P F^T + Q_d`` the Lyapunov flow over the step
  (``Xi / dt`` is the per-sample variance of a sensor whose intensity is ``Xi``).
  Channels beyond the gate are left out of this step.
* Correction limit. The trapezoidal rule on ``dz/dt = w - K1 Delta`` multiplies an error
  in z by ``(1 - K1 dt/2) / (1 + K1 dt/2)`` per step: for ``K1 dt >> 2`` (P large, the
  sensors precise: a start far from the truth) that is close to -1, the error rings
  from side to side for hundreds of steps while the exact Riccati flow has already
  collapsed P, and the gate then rejects correct samples. So the measurement covariance
  of a step is inflated by ``1 / s``, with the largest ``s <= 1`` for which the largest
  eigenvalue of ``K1 C1`` times dt is at most ``max_gain_step`` (1: no overshoot),
  ``|K1 Delta| <= max_correction_rate`` and ``|K2 Delta| <= max_correction_acceleration``
  at the prediction. The state and P then
  take the same, smaller, part of the measurement, so P stays consistent with the error
  that is left.
* Atomic update: the step is computed on copies; a step whose Newton-Raphson fails with
  the measurement is retried as a predict-only step (K = 0, P by the Lyapunov flow) and
  says so; if that fails too, the model is stepped alone in 2, 4 or 8 substeps; only a
  model that cannot step even so raises :class:`~observer.integrator.NewtonError`, and
  then nothing has changed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import scipy.linalg as la

from observer.natural.dense_solvers import LUFactor
from observer.filters.filter_interface import (
    Estimate, InnovationGate, MeasurementError, channel_names, check_measurement, innovation, one_blas_thread,
)
from observer.integrator import (
    DEFAULT_ACCELERATION_TOL, ROUNDOFF, NewtonError, TrapezoidalIntegrator, newton, position_tolerance,
    predict_positions,
)
from observer.natural.matrix_r import KinematicState, MatrixR, PositionProblemError
from observer.filters.riccati import (
    CovarianceError, LyapunovTransition, check_covariance, check_positive_semidefinite, kalman_gain, riccati_step,
)


__all__ = ["EKFObserver", "Estimate", "Linearization", "MeasurementError", "TwoSizeObserver"]


class Linearization(NamedTuple):
    """The model linearized at one state: the blocks of Eqs. (9)/(20) and the P flow of A."""

    mbar: np.ndarray         # R^T M R
    rkr: np.ndarray          # -dQbar/dz
    rcr: np.ndarray          # -dQbar/dw
    a: np.ndarray            # Eq. (9), 2 n_i square
    transition: LyapunovTransition   # exp(A dt) and Q_d over one step


class _Prediction(NamedTuple):
    """What one step starts from: the model's prediction of this instant and P-."""

    z: np.ndarray            # Taylor prediction of z (Newton's start)
    w: np.ndarray            # Taylor prediction of w
    q_guess: np.ndarray      # seed of the position problems
    zhat: np.ndarray         # Eq. (15): 2/dt z_n + zd_n
    what: np.ndarray         # Eq. (15): 2/dt w_n + dw_n
    p_minus: np.ndarray      # F P F^T + Q_d


class _Step(NamedTuple):
    """The outcome of one step, committed only when the whole update has succeeded."""

    z: np.ndarray
    w: np.ndarray
    dw: np.ndarray
    zd: np.ndarray
    state: KinematicState
    iterations: int
    blocks: Linearization     # refreshed when Newton-Raphson stalled


def _largest_eigenvalue(c1k1: np.ndarray) -> float:
    """Spectral radius of ``C1 K1`` (the nonzero eigenvalues of ``K1 C1``), real and
    non-negative as those of ``P_A Xi_A^{-1}``; the row-sum bound first, which is enough
    in the usual case."""
    bound = float(np.max(np.sum(np.abs(c1k1), axis=1))) if c1k1.size else 0.0
    if bound == 0.0:
        return 0.0
    return min(bound, float(np.max(np.abs(np.linalg.eigvals(c1k1)))))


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
        Process, measurement and initial covariances (2n_i, n_i, 2n_i square). Theta and
        P0 may be positive semi-definite (a zero variance: that part is known exactly,
        the Riccati flow keeps it so); Xi must be positive definite (its inverse is the
        gain's weight).
    t0
        Time of the initial estimate; each :meth:`update` must be one ``dt`` later.
    acceleration_tol, max_iter
        Newton-Raphson tolerance on the leftover in the accelerations (see
        :func:`observer.integrator.position_tolerance`) and iteration limit per try.
        The limit is a cap, not a cost: a step converges in 1-3 iterations, but after a
        jump in the sensors at standstill (a 1 mrad yaw outlier) the tires sit on the
        friction ellipse's kink, where the refreshed tangent makes Newton cycle and only
        the stale one converges, linearly, in about 17 iterations; from a start 1 m/s too
        fast, 5 cm high and 2 deg of roll off, one step of the first few needed more
        than 30.
    fd_step
        Step of the forward differences of the applied forces (``jacobian="eq10"``).
    jacobian
        ``"finite-difference"`` (A = df/dx, default) or ``"eq10"`` (the paper's Eq. 10).
    refresh_every
        Steps between linearizations (A, its Lyapunov transition, the tangent); a step
        whose Newton-Raphson stalls refreshes at once. On the car's first 2 s, 20 instead of
        10 costs 10 % more Newton iterations and 12 % less CPU, and moves the estimate by
        less than 1e-4 m from one linearized at every step.
    gate
        The per-channel chi-square gate on the innovations.
    max_gain_step
        Limit on the largest eigenvalue of ``K1 C1`` times dt (module docstring). In the
        scalar picture an error is multiplied by ``(1 - x/2) / (1 + x/2)`` per step, 1/3 at
        ``x = 1``: it shrinks without overshoot, with a margin for the couplings the
        picture leaves out (at 2, the car's clean start overshot and the gate rejected the
        four suspension channels at the third step). At the settled gain of the car
        ``x`` is about 0.44, so the limit acts only while P is large.
    max_correction_rate, max_correction_acceleration
        Limits on ``|K1 Delta|`` (z units per second) and ``|K2 Delta|`` (per second
        squared) at the prediction (module docstring); no limit by default, since they
        are in the model's units (:func:`observer.car.simulate.car_observer` sets the car's).
    names
        Channel names for the rejections (default ``z[i]``).
    """

    kinematics: MatrixR
    z0: np.ndarray
    w0: np.ndarray
    dt: float
    theta: np.ndarray
    xi: np.ndarray
    p0: np.ndarray
    t0: float = 0.0
    acceleration_tol: float = DEFAULT_ACCELERATION_TOL
    max_iter: int = 60
    fd_step: float = 1e-7
    jacobian: str = "finite-difference"
    refresh_every: int = 20
    gate: InnovationGate = InnovationGate()
    max_correction_rate: float = np.inf
    max_correction_acceleration: float = np.inf
    max_gain_step: float = 1.0
    names: Sequence[str] | None = None
    counters: dict[str, int] = field(default_factory=lambda: {
        "steps": 0, "newton_iterations": 0, "residual_evaluations": 0, "tangent_evaluations": 0,
        "predict_only_steps": 0, "rejected_channels": 0, "newton_failures": 0, "limited_corrections": 0,
        "substepped_predictions": 0})

    def __post_init__(self) -> None:
        ni = self.kinematics.n_independent
        if not (np.isfinite(self.dt) and self.dt > 0.0):
            raise ValueError(f"time step dt = {self.dt!r} must be positive")
        if self.jacobian not in ("finite-difference", "eq10"):
            raise ValueError(f"jacobian = {self.jacobian!r}: use 'finite-difference' or 'eq10'")
        if self.refresh_every < 1:
            raise ValueError(f"refresh_every = {self.refresh_every!r} must be at least 1")
        if not (np.isfinite(self.acceleration_tol) and self.acceleration_tol > 0.0):
            raise ValueError(f"acceleration_tol = {self.acceleration_tol!r} must be positive")
        for name in ("max_correction_rate", "max_correction_acceleration"):
            value = getattr(self, name)
            if not (value > 0.0):      # inf: no limit
                raise ValueError(f"{name} = {value!r} must be positive (inf for no limit)")
        self.theta = check_covariance("Theta", self.theta, 2 * ni, semidefinite=True)
        self.xi = check_covariance("Xi", self.xi, ni)
        self.p = check_covariance("P0", self.p0, 2 * ni, semidefinite=True)
        self.names = channel_names(self.names, ni)
        q0 = self.kinematics.system.coordinates.initial_vector()
        self.t = self.t0
        self.state = self.kinematics.kinematics(q0, np.asarray(self.z0, float), np.asarray(self.w0, float), self.t0)
        self.z = self.state.q[self.kinematics.iz].copy()
        self.w = np.asarray(self.w0, dtype=float).copy()
        self.dw = self.kinematics.accelerations(self.state)
        self.zd = self.w.copy()
        self._dw_previous: np.ndarray | None = None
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
        K = 0 and P grows by the Lyapunov flow alone; a NaN channel is a missing channel.
        See the module docstring for the gate, the correction limit and the retry.

        Raises
        ------
        MeasurementError
            A sample of the wrong size or off the time grid (nothing changes).
        NewtonError
            The model cannot step even without the measurement (nothing changes).
        """
        y = check_measurement(t, y, self.t, self.dt, self.kinematics.n_independent)
        with one_blas_thread():
            return self._update(t, y)

    def _update(self, t: float, y: np.ndarray | None) -> Estimate:
        ni = self.kinematics.n_independent
        prior = self._prediction()
        notes: list[str] = []
        innov, rejected = None, ()
        used = np.empty(0, dtype=int)
        if y is not None:
            s_full = prior.p_minus[:ni, :ni] + self.xi / self.dt
            innov, rejected = innovation(y, prior.z, s_full, self.gate, self.names)
            used = innov.channels[innov.accepted]
        scale, step = 1.0, None
        if used.size:
            p_new, gain, scale = self._measurement(used, y, prior)
            try:
                step = self._step_impl(t, y, gain, used, prior)
            except (NewtonError, PositionProblemError, np.linalg.LinAlgError) as exc:
                notes.append(f"Newton-Raphson failed with the measurement ({exc}); "
                             "the step was made again without it (predict-only)")
                self.counters["newton_failures"] += 1
        if step is None:
            used, p_new, scale = np.empty(0, dtype=int), prior.p_minus, 1.0
            try:
                step = self._step_impl(t, y, np.zeros((2 * ni, 0)), used, prior)
            except (NewtonError, PositionProblemError, np.linalg.LinAlgError) as exc:
                step, substeps = self._substepped_prediction(t, exc)
                notes.append(f"the predict-only step failed too ({exc}); it was made in {substeps} substeps")
        predict_only = used.size == 0
        if predict_only and y is not None and not notes:
            notes.append("every channel rejected: predict-only step")
        if scale < 1.0:
            notes.append(f"correction limited: measurement covariance inflated by {1.0 / scale:.3g}")
        self._commit(t, step, p_new, prior)
        self.counters["predict_only_steps"] += int(predict_only)
        self.counters["rejected_channels"] += sum(r.reason != "non-finite value" for r in rejected)
        self.counters["limited_corrections"] += int(scale < 1.0)
        return Estimate(self.t, self.z.copy(), self.w.copy(), self.p.copy(), step.iterations, innov,
                        rejected, predict_only, tuple(notes), scale)

    def _prediction(self) -> _Prediction:
        """The model's prediction of the next instant from the current estimate (nothing changes)."""
        dt, s = self.dt, self.state
        qdd = s.r @ self.dw + s.c
        return _Prediction(
            z=predict_positions(self.z, self.zd, self.dw, self._dw_previous, dt),
            w=self.w + dt * self.dw,
            q_guess=s.q + dt * s.qd + 0.5 * dt**2 * qdd,
            zhat=2.0 / dt * self.z + self.zd,
            what=2.0 / dt * self.w + self.dw,
            p_minus=self._blocks.transition.apply(self.p),
        )

    def _substepped_prediction(self, t: float, first_error: Exception) -> tuple[_Step, int]:
        """The model alone from the current estimate to ``t`` in 2, 4 or 8 trapezoidal substeps.

        The last resort of an update: where even the predict-only step's Newton-Raphson
        fails (the tires on the friction ellipse's kink at standstill, with noisy wheel
        angles), a smaller step brings the prediction and the solution closer together.
        Raises :class:`NewtonError`, naming t and the first failure, if 8 substeps fail too.
        """
        for substeps in (2, 4, 8):
            integ = None
            try:
                integ = TrapezoidalIntegrator(self.kinematics, self.z, self.w, self.dt / substeps, t0=self.t,
                                              acceleration_tol=self.acceleration_tol, max_iter=self.max_iter)
                integ.restart(self.t, self.state, self.w)
                for _ in range(substeps):
                    integ.step()
            except (NewtonError, PositionProblemError, np.linalg.LinAlgError):
                continue
            finally:
                if integ is not None:
                    self.counters["newton_iterations"] += integ.counters["newton_iterations"]
            self.counters["substepped_predictions"] += 1
            return _Step(integ.z, integ.zd, integ.zdd, integ.zd, integ.state, 0, self._blocks), substeps
        raise NewtonError(f"observer step to t = {t:.6f} s failed without the measurement too, "
                          f"also in 8 substeps: {first_error}") from first_error

    def _measurement(self, used: np.ndarray, y: np.ndarray, prior: _Prediction
                     ) -> tuple[np.ndarray, np.ndarray, float]:
        """P at the new instant and the gain for the channels ``used``, with the correction limit.

        Returns ``P``, ``K = P C^T (Xi_A / s)^{-1}`` and ``s``.
        """
        ni = self.kinematics.n_independent
        c = np.zeros((used.size, 2 * ni))
        c[np.arange(used.size), used] = 1.0
        xi = self.xi[np.ix_(used, used)]
        delta = prior.z[used] - y[used]
        blocks = self._blocks
        scale = 1.0
        for _ in range(4):   # the gain grows a little as P shrinks less: check again
            p_new = riccati_step(self.p, blocks.a, c, self.theta, xi / scale, self.dt, blocks.transition)
            gain = kalman_gain(p_new, c, xi / scale)
            excess = max(
                self.dt * _largest_eigenvalue(gain[used]) / self.max_gain_step,     # of K1 C1 = C1 K1
                np.max(np.abs(gain[:ni] @ delta)) / self.max_correction_rate,
                np.max(np.abs(gain[ni:] @ delta)) / self.max_correction_acceleration,
            )
            if excess <= 1.0 + 1e-6:
                break
            scale /= excess
        return p_new, gain, scale

    def _commit(self, t: float, step: _Step, p_new: np.ndarray, prior: _Prediction) -> None:
        """The new estimate replaces the old one: the only place the observer's state changes."""
        check_positive_semidefinite("P", p_new, f"at t = {t:.6f} s")
        self._dw_previous = self.dw
        self.t, self.z, self.w, self.dw, self.zd, self.state = t, step.z, step.w, step.dw, step.zd, step.state
        self.p = p_new
        self._blocks = step.blocks
        self.counters["steps"] += 1
        self.counters["newton_iterations"] += step.iterations
        if self.counters["steps"] % self.refresh_every == 0:
            self._blocks = self._linearization(step.state)

    @staticmethod
    def _correction_terms(gain: np.ndarray, used: np.ndarray, y: np.ndarray | None, ni: int
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``K1 C1``, ``K2 C1`` (n_i square) for ``C1 = I[used]``, and y on the used channels
        (zero elsewhere), so that ``K C1 (z - y_full)`` is ``K Delta``."""
        k1c, k2c, y_full = np.zeros((ni, ni)), np.zeros((ni, ni)), np.zeros(ni)
        k1c[:, used] = gain[:ni]
        k2c[:, used] = gain[ni:]
        if used.size:
            y_full[used] = y[used]
        return k1c, k2c, y_full

    def _step_impl(self, t: float, y: np.ndarray | None, gain: np.ndarray, used: np.ndarray,
                   prior: _Prediction) -> _Step:
        """Solve Eq. (19) for z at ``t`` with the gain of the channels ``used`` (none: predict-only)."""
        ni, dt = self.kinematics.n_independent, self.dt
        k1c, k2c, y_full = self._correction_terms(gain, used, y, ni)
        tol = position_tolerance(self.acceleration_tol, dt, prior.z)
        evaluated: list[tuple[np.ndarray, KinematicState, np.ndarray]] = []   # the last trial point

        def trial(z: np.ndarray) -> tuple[KinematicState, np.ndarray, np.ndarray, np.ndarray]:
            delta = z - y_full          # only the used columns of K1 C1, K2 C1 are non-zero
            w = 2.0 / dt * z - prior.zhat + k1c @ delta        # Eq. (16)
            dw = 2.0 / dt * w - prior.what                     # Eq. (17)
            return self.kinematics.kinematics(prior.q_guess, z, w, t), delta, w, dw

        def residual(z: np.ndarray) -> np.ndarray:
            self.counters["residual_evaluations"] += 1
            state, delta, _, dw = trial(z)
            mbar, qbar = self.kinematics.projected(state)
            evaluated[:] = [(z, state, mbar)]
            return 0.25 * dt**2 * (mbar @ dw - qbar + mbar @ (k2c @ delta))    # Eq. (18)

        blocks = self._blocks
        eye = np.eye(ni)
        total = 0
        for attempt in range(2):
            if attempt == 1:   # stale linearization: refresh it at the prediction
                blocks = self._linearization(trial(prior.z)[0])
            _, rkr, rcr = blocks[:3]
            force_part = 0.25 * dt**2 * (rkr + rcr @ (2.0 / dt * eye + k1c))
            gain_part = 0.5 * dt * (k1c + 0.5 * dt * k2c)

            def solve(rhs: np.ndarray) -> np.ndarray:
                # Eq. (20) with C1 = I[used], C2 = 0, at the last trial point's own Mbar
                mbar = evaluated[0][2]
                return LUFactor(mbar + mbar @ gain_part + force_part).solve(rhs)

            converged, iterations, z = newton(residual, solve, prior.z, tol, self.max_iter, contraction_limit=0.8)
            total += iterations
            if converged:
                break
        if not converged:
            raise NewtonError(f"observer Newton-Raphson did not converge at t = {t:.6f} s "
                              f"(step {self.counters['steps'] + 1}) in {total} iterations, tangent refreshed")
        delta = z - y_full
        w = 2.0 / dt * z - prior.zhat + k1c @ delta
        dw = 2.0 / dt * w - prior.what
        # the converged z is the last trial point plus a correction below tol: move that
        # point's kinematics to it to first order instead of solving them again
        z_last, state_last, _ = evaluated[0]
        state = self.kinematics.with_velocity(state_last, w, z - z_last)
        if not (np.all(np.isfinite(state.q)) and np.all(np.isfinite(w))):
            raise NewtonError(f"non-finite observer state at t = {t:.6f} s (step {self.counters['steps'] + 1})")
        return _Step(z, w, dw, w - k1c @ delta, state, total, blocks)


@dataclass
class TwoSizeObserver(EKFObserver):
    """The 2 n_i formulation: trapezoidal rule on both sets of Eq. (13), unknowns (z, w).

    Residual ``r1 = z - z_n - dt/2 (zd_n + w - K1 Delta)``,
    ``r2 = w - w_n - dt/2 (dw_n + Mbar^{-1} (Qbar - Mbar K2 Delta))``, solved by Newton with
    a forward-difference Jacobian of size 2 n_i (refreshed once if it stalls). The
    tolerance on w is the acceleration tolerance times dt/2 (a leftover in w is one of
    ``2/dt`` times it in dw, Eq. 15).
    """

    def _step_impl(self, t: float, y: np.ndarray | None, gain: np.ndarray, used: np.ndarray,
                   prior: _Prediction) -> _Step:
        ni, dt = self.kinematics.n_independent, self.dt
        k1c, k2c, y_full = self._correction_terms(gain, used, y, ni)

        def accel(z: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, KinematicState]:
            state = self.kinematics.kinematics(prior.q_guess, z, w, t)
            mbar, qbar = self.kinematics.projected(state)
            return la.solve(mbar, qbar, assume_a="pos") - k2c @ (z - y_full), state

        def residual(x: np.ndarray) -> np.ndarray:
            self.counters["residual_evaluations"] += 1
            z, w = x[:ni], x[ni:]
            dw, _ = accel(z, w)
            return np.concatenate([
                z - self.z - 0.5 * dt * (self.zd + w - k1c @ (z - y_full)),
                w - self.w - 0.5 * dt * (self.dw + dw),
            ])

        x0 = np.concatenate([prior.z, prior.w])
        tol = np.concatenate([position_tolerance(self.acceleration_tol, dt, prior.z),
                              np.maximum(0.5 * self.acceleration_tol * dt, ROUNDOFF * np.abs(prior.w))])
        x, total = x0, 0
        for _attempt in range(2):   # the second with the Jacobian at the last iterate
            r0 = residual(x)
            jac = np.empty((2 * ni, 2 * ni))
            for j in range(2 * ni):
                dx = np.zeros(2 * ni)
                dx[j] = self.fd_step
                jac[:, j] = (residual(x + dx) - r0) / self.fd_step
            converged, iterations, x = newton(residual, LUFactor(jac).solve, x, tol, self.max_iter,
                                              contraction_limit=0.8)
            total += iterations
            if converged:
                break
        if not converged:
            raise NewtonError(f"2n_i observer Newton-Raphson did not converge at t = {t:.6f} s")
        z, w = x[:ni], x[ni:]
        dw, state = accel(z, w)
        if not (np.all(np.isfinite(state.q)) and np.all(np.isfinite(w))):
            raise NewtonError(f"non-finite 2n_i observer state at t = {t:.6f} s")
        return _Step(z, w, dw, w - k1c @ (z - y_full), state, total, self._blocks)
