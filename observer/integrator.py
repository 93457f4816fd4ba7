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

The step itself is :func:`observer.trapezoidal.trapezoidal_step` with no Kalman terms
(:func:`observer.compiled_trapezoidal.compiled_trapezoidal_step` for compiled kinematics);
this class keeps the state between steps and the counters.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from observer.compiled_trapezoidal import model_steps, step_function
from observer.natural.matrix_r import KinematicState, MatrixR
from observer.trapezoidal import (  # noqa: F401  (re-exported: the integrator's vocabulary)
    DEFAULT_ACCELERATION_TOL, REFERENCE_DT, ROUNDOFF, Correction, NewtonError, StepResult, StepStart, TangentBlocks,
    default_acceleration_tol, extrapolated_dw_step, first_contraction, newton, position_tolerance, predict_positions, trapezoidal_step,
)


@dataclass(frozen=True)
class StepRecords:
    """Where each of a run of steps arrived: ``t`` (k,), ``z, zd, zdd`` (k, n_i), ``q, qd, c``
    (k, n) and ``r`` (k, n, n_i); :meth:`state` gives step i's kinematics (without its
    factorization)."""

    t: np.ndarray
    z: np.ndarray
    zd: np.ndarray
    zdd: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    c: np.ndarray
    r: np.ndarray

    @classmethod
    def empty(cls, steps: int, n: int, ni: int) -> StepRecords:
        return cls(np.empty(steps), np.empty((steps, ni)), np.empty((steps, ni)), np.empty((steps, ni)),
                   np.empty((steps, n)), np.empty((steps, n)), np.empty((steps, n)), np.empty((steps, n, ni)))

    def put(self, i: int, t: float, q: np.ndarray, qd: np.ndarray, c: np.ndarray, r: np.ndarray, z: np.ndarray,
            zd: np.ndarray, zdd: np.ndarray) -> None:
        self.t[i] = t
        self.q[i], self.qd[i], self.c[i], self.r[i] = q, qd, c, r
        self.z[i], self.zd[i], self.zdd[i] = z, zd, zdd

    def state(self, i: int) -> KinematicState:
        return KinematicState(float(self.t[i]), self.q[i], self.qd[i], self.c[i], self.r[i], 0)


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
        into one on the position correction by :func:`position_tolerance`; None (the
        default): :func:`default_acceleration_tol` of ``dt``, 1e-4 at 1 ms and above, shrinking
        with dt^2 below, so that the run stays at second order in dt.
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
    acceleration_tol: float | None = None
    max_iter: int = 60
    fd_step: float = 1e-7
    counters: dict[str, int] = field(default_factory=lambda: {
        "steps": 0, "newton_iterations": 0, "residual_evaluations": 0,
        "tangent_evaluations": 0, "tangent_factorizations": 0})

    def __post_init__(self) -> None:
        if not (np.isfinite(self.dt) and self.dt > 0.0):
            raise ValueError(f"time step dt = {self.dt!r} must be positive")
        if self.acceleration_tol is None:
            self.acceleration_tol = default_acceleration_tol(self.dt)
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
        self._newton_rate: float | None = None   # the last contraction Newton observed

    # -------------------------------------------------------------------------------
    def _stiffness_damping(self, state: KinematicState) -> TangentBlocks:
        """The force part of Eq. (20), ``R^T K R`` and ``R^T C R`` (module docstring), as
        C-contiguous float arrays (what :class:`~observer.compiled_trapezoidal.ModelSteps`
        takes as they are)."""
        self.counters["tangent_evaluations"] += 1
        _, rkr, rcr = self.kinematics.projected_stiffness_damping(state, self.fd_step)
        return TangentBlocks(np.ascontiguousarray(rkr, dtype=float), np.ascontiguousarray(rcr, dtype=float))

    def _tangent_matrix(self, state: KinematicState) -> np.ndarray:
        """Eq. (20) with K_1 = K_2 = 0 at ``state``, its force part evaluated there."""
        mbar, _ = self.kinematics.projected(state)
        blocks = self._stiffness_damping(state)
        return mbar + 0.25 * self.dt**2 * (blocks.rkr + 2.0 / self.dt * blocks.rcr)

    def restart(self, t: float, state: KinematicState, zd: np.ndarray) -> None:
        """Continue from another state: time ``t``, kinematics ``state`` with velocities ``zd``.

        The accelerations come from Eq. (6) at that state; the predictor's history is
        cleared, the tangent (a cache) is kept.
        """
        self.t, self.state = float(t), state
        self.z = state.q[self.kinematics.iz].copy()
        self.zd = np.asarray(zd, dtype=float).copy()
        self.zdd = self.kinematics.accelerations(state)
        self._zdd_previous = None

    # -------------------------------------------------------------------------------
    def step(self) -> None:
        """Advance one step; raises :class:`NewtonError` with the time and step if it fails."""
        self._commit(self._step_impl(self.t + self.dt))

    def _commit(self, result: StepResult) -> None:
        """The step's result becomes the state; the counters take its work."""
        self.counters["steps"] += 1
        self.counters["newton_iterations"] += result.iterations
        self.counters["residual_evaluations"] += result.residual_evaluations
        self.counters["tangent_factorizations"] += result.factorizations
        self._stiffness = result.tangent
        if result.newton_rate is not None:
            self._newton_rate = result.newton_rate
        self._zdd_previous = self.zdd
        self.t, self.z, self.zd, self.zdd, self.state = result.t, result.z, result.zd, result.dw, result.state

    def advance(self, steps: int, set_inputs: Callable[[int, float], None] | None = None) -> StepRecords:
        """Make ``steps`` steps, each after ``set_inputs(k, t)`` (step number k, 1 at the first
        step from ``t0``, and its new instant t: the system's time inputs there), and return
        where each arrived.

        The same steps as as many calls of :meth:`step`, to the last bit, with the same
        counters. On compiled kinematics, a step whose first try converges is one kernel call
        that writes the step into its row of the records
        (:class:`~observer.compiled_trapezoidal.ModelSteps`), and the next step starts from
        that row: the kinematic state and its factorizations become objects only where a
        step of :meth:`step` follows, and at the end. Any other step (a retry, an error), and
        every step on the reference path, is :meth:`step` itself. Where a step (or
        ``set_inputs``) raises, the integrator is left at the last step made, as :meth:`step`
        leaves it.
        """
        if steps < 0:
            raise ValueError(f"steps = {steps!r} must not be negative")
        records = StepRecords.empty(steps, self.state.q.size, self.z.size)
        run = model_steps(self.kinematics, (records.z, records.zd, records.zdd, records.q, records.qd, records.c,
                                            records.r))
        pending = -1     # the row of the last first try, while self.state and the factorizations wait
        try:
            for i in range(steps):
                t_new = self.t + self.dt
                if set_inputs is not None:
                    set_inputs(self.counters["steps"] + 1, t_new)
                made = None
                if run is not None and self._stiffness is not None:
                    s = self.state
                    start = ((s.q, s.qd, s.c, s.r) if pending < 0 else
                             (records.q[pending], records.qd[pending], records.c[pending], records.r[pending]))
                    made = run.first_try(i, t_new, self.dt, start + (self.z, self.zd, self.zdd),
                                         extrapolated_dw_step(self.zdd, self._zdd_previous), self._stiffness,
                                         self.acceleration_tol, self.max_iter, first_contraction(self._newton_rate))
                if made is None:
                    self._settle(run, pending)
                    pending = -1
                    self.step()
                    if run is not None:
                        run.take_last_factor()
                    s = self.state
                    records.put(i, self.t, s.q, s.qd, s.c, s.r, self.z, self.zd, self.zdd)
                else:
                    records.t[i] = t_new
                    self._commit_first_try(t_new, *made, records.z[i], records.zd[i], records.zdd[i])
                    pending = i
        finally:
            self._settle(run, pending)
        return records

    def _commit_first_try(self, t_new: float, counts: list[int], observed: float, z: np.ndarray, zd: np.ndarray,
                          zdd: np.ndarray) -> None:
        """:meth:`_commit` of a converged first try (its ``z, zd, zdd`` rows of the records),
        without its result objects (the state waits)."""
        residuals, tangent_lus, _, _, _, iterations = counts
        self.counters["steps"] += 1
        self.counters["newton_iterations"] += iterations
        self.counters["residual_evaluations"] += residuals
        self.counters["tangent_factorizations"] += tangent_lus
        if observed >= 0.0:
            self._newton_rate = float(observed)
        self._zdd_previous = self.zdd
        self.t, self.z, self.zd, self.zdd = t_new, z, zd, zdd

    def _settle(self, run, pending: int) -> None:
        """The pending first try's state and factorizations become objects, and z, zd, zdd
        copies of its row (nothing of the integrator refers to the records then)."""
        if pending >= 0:
            self.state = run.settle(self.t, pending)
            self.z, self.zd, self.zdd = self.z.copy(), self.zd.copy(), self.zdd.copy()
            if self._zdd_previous is not None:
                self._zdd_previous = self._zdd_previous.copy()

    def _step_impl(self, t_new: float) -> StepResult:
        start = StepStart(self.t, self.state, self.z, self.zd, self.zd, self.zdd,
                          extrapolated_dw_step(self.zdd, self._zdd_previous))
        step = step_function(self.kinematics)     # the compiled step on the compiled path
        return step(self.kinematics, start, t_new, self.dt, Correction.none(self.z.size), self._stiffness,
                    self._stiffness_damping, self.acceleration_tol, self.max_iter,
                    step_label=f" (step {self.counters['steps'] + 1})",
                    first_theta=first_contraction(self._newton_rate))
