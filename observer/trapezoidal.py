"""One step of the trapezoidal rule at position level, with or without Kalman terms.

The pure step that the model integrator (:class:`observer.integrator.TrapezoidalIntegrator`),
both EKF formulations and the UKF's sigma points call (paper Section 6). Nothing is
mutated: a :class:`StepStart` and a :class:`Correction` go in, a :class:`StepResult`
comes out, with the counts of what it evaluated.

The observer equations, Eq. (13), with a general measurement ``y = h(z, w)``::

    dz/dt = w - K1 Delta,        Mbar dw/dt = Qbar - Mbar K2 Delta,        Delta = h(x) - y

``Delta`` is taken with h linearized at the step's prediction ``x- = (z-, w-)``::

    Delta(z, w) = d0 + C1 z + C2 w,        d0 = h(x-) - C1 z- - C2 w- - y

(C1 = dh/dz, C2 = dh/dw, Eq. 11 in general form). It is exact for the paper's sensors
(``h = z``, ``C1 = I``, ``C2 = 0``) and for any h linear in x; otherwise its error is of
second order in ``x - x-``, the step's own correction, far below the EKF's linearization
of h in the gain. With Eqs. (14)-(16) the velocities follow from the positions::

    w = 2/dt z - zhat + K1 Delta(z, w)
      = L^{-1} [(2/dt I + K1 C1) z - zhat + K1 d0] = G z + w0,     L = I - K1 C2   (Eq. 16)
    dw = 2/dt w - what                                                              (Eq. 17)

and the equations of motion at ``t_{n+1}``, scaled by ``dt^2/4``, are a system in z alone::

    g(z) = dt^2/4 [Mbar dw - Qbar + Mbar K2 Delta]_{n+1} = 0                       (Eqs. 18-19)

solved by Newton-Raphson with the tangent of Eq. (20) in this notation
(``G = 2/dt I + E``, ``E = L^{-1} (K1 C1 + 2/dt K1 C2)``)::

    dg/dz ~ Mbar + Mbar [dt/2 E + dt^2/4 (K2 C1 + K2 C2 G)] + dt^2/4 (R^T K R + R^T C R G)

``R^T K R = -dQbar/dz`` and ``R^T C R = -dQbar/dw`` come from the caller
(:class:`TangentBlocks`) and are refreshed once, at the prediction, when the iteration
stalls; the Mbar of each trial point is its own. With no Kalman terms (``Correction`` of no
channels) this is the model's step, Eqs. (14)-(20) with ``Delta K = 0``.

:func:`two_size_step` is the formulation of the paper's earlier works on the same inputs:
the trapezoidal rule on both sets of Eq. (13), a Newton-Raphson of size 2 n_i.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import NamedTuple

import numpy as np

from observer.natural.dense_solvers import LUFactor
from observer.natural.matrix_r import KinematicState, MatrixR
from observer.natural.newton_rule import CONTINUE, CONVERGED, newton_verdict
from observer.natural.step_prediction import predicted_configuration, predicted_positions


class NewtonError(RuntimeError):
    """Newton-Raphson did not converge within the step; says when."""


#: a position correction below ROUNDOFF |z| is floating-point noise, not information
ROUNDOFF = 16.0 * np.finfo(float).eps

#: default Newton tolerance on the leftover in the accelerations, m/s^2 or rad/s^2, at a
#: step of :data:`REFERENCE_DT` and above: a millionth of g or less on the car's bodies
#: (:func:`default_acceleration_tol` scales it down for smaller steps)
DEFAULT_ACCELERATION_TOL = 1e-4
#: the step, s, below which :func:`default_acceleration_tol` shrinks with dt^2: the paper's 1 ms
REFERENCE_DT = 1e-3

#: a step's Newton gives up (and refreshes its tangent once) when a correction, in units of
#: the tolerance, shrinks by less than this
STEP_CONTRACTION_LIMIT = 0.8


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


def default_acceleration_tol(dt: float) -> float:
    """The model's default Newton tolerance on the accelerations at a step ``dt``::

        acceleration_tol = DEFAULT_ACCELERATION_TOL min(1, (dt / REFERENCE_DT)^2)

    A step's leftover ``delta`` in ``z_{n+1}`` is a leftover ``4 delta / dt^2`` in the
    accelerations (:func:`position_tolerance`). Leftovers of one sign over many steps, as a
    first correction accepted within its tolerance leaves them (the prediction's error is
    smooth in t), act on the run as an acceleration error of up to ``acceleration_tol``
    whose effect at a time T does not shrink with dt, while the trapezoidal rule's error
    falls as dt^2. At a fixed tolerance of 1e-4 the four-bar's error at 10 s thus fell at
    order 1.42 from 0.5 to 0.25 ms (tests/test_integrator_convergence.py). Scaled with
    dt^2 below 1 ms, the leftovers' share of the error stays what it is at 1 ms, and the
    Newton iterations per step stay the same (1.32 on the four-bar at 1, 0.5 and 0.25 ms).
    """
    return DEFAULT_ACCELERATION_TOL * min(1.0, (dt / REFERENCE_DT) ** 2)


def predict_positions(z: np.ndarray, zd: np.ndarray, zdd: np.ndarray, zdd_previous: np.ndarray | None,
                      dt: float) -> np.ndarray:
    """Newton's starting point for ``z_{n+1}``: the trapezoidal rule's z_{n+1} with ``zdd_{n+1}``
    extrapolated linearly, ``z + dt zd + dt^2/2 zdd + dt^2/4 (zdd - zdd_previous)``
    (:mod:`observer.natural.step_prediction`, which the compiled kernels share; without
    ``zdd_previous``, at the first step, ``zdd_{n+1} ~ zdd``). Its error, ``dt^4/4`` times the
    fourth derivative, is what the first Newton correction removes; the smaller it is, the
    fewer iterations reach the tolerance.
    """
    dw_step = extrapolated_dw_step(zdd, zdd_previous)
    return predicted_positions(z, zd, zdd, 0.0 if dw_step is None else dw_step, dt)


def extrapolated_dw_step(dw: np.ndarray, dw_previous: np.ndarray | None) -> np.ndarray | None:
    """``dw_step = dw - dw_previous``, the change of dw the linear extrapolation predicts over the
    next step (:mod:`observer.natural.step_prediction`); None (no change) without ``dw_previous``."""
    return None if dw_previous is None else dw - dw_previous


class NewtonResult(NamedTuple):
    """What :func:`newton` returns: ``converged, n_iter, x`` and the contraction it observed."""

    converged: bool
    n_iter: int
    x: np.ndarray
    rate: float | None     # the last ratio of two corrections (None after a single correction)


#: the smallest contraction :func:`first_contraction` takes from an observed rate, for a model
#: run: its Newton leftovers add up open loop over the run
MODEL_CONTRACTION_FLOOR = 0.1
#: the same for an observer whose measurement corrects every step (continuous): it pulls each
#: step's leftover back within a few steps (the settled K C dt is about 0.44 on the car), so
#: the leftovers do not add up and the observed rate (0.001 to 0.01 on the car) is taken as
#: it is, down to 0.001
OBSERVER_CONTRACTION_FLOOR = 0.001
#: the same for an observer of discrete samples a few steps apart, whose leftovers add up
#: open loop between two samples: 0.01 (on the ``esc`` set, 0.001 made 1.38 instead of 1.48
#: Newton iterations per step for the same CPU time; paired one-off runs)
DISCRETE_OBSERVER_CONTRACTION_FLOOR = 0.01


def first_contraction(rate: float | None, floor: float = MODEL_CONTRACTION_FLOOR) -> float:
    """The contraction to assume at the first correction of a step, from the last one observed.

    As Hairer and Wanner's RADAU5 does, the previous step's rate raised to the power 0.8,
    here with the rate taken as at least ``floor``: between ``floor^0.8`` and 1/2, 1/2
    without one. A first correction then stops Newton when it is within
    ``(1 - theta) / theta`` tolerances: about 5 for the model (floor 0.1), which keeps it on
    the solution at a 10^4 times smaller tolerance; about 250 for an observer of continuous
    measurements (floor :data:`OBSERVER_CONTRACTION_FLOOR`) and 39 for one of discrete
    samples (:data:`DISCRETE_OBSERVER_CONTRACTION_FLOOR`), whose leftovers the measurement
    corrects (tests/test_integrator_convergence.py holds the model's and the continuous one).
    """
    if rate is None:
        return 0.5
    return min(0.5, max(rate, floor) ** 0.8)


def newton(
    residual: Callable[[np.ndarray], np.ndarray],
    solve: Callable[[np.ndarray], np.ndarray],
    x0: np.ndarray,
    tol: float | np.ndarray,
    max_iter: int,
    contraction_limit: float = 0.5,
    first_theta: float = 0.5,
) -> NewtonResult:
    """Newton-Raphson with a given linear solve of the (approximate) tangent.

    With an approximate tangent the iteration contracts linearly, ``|e_k| ~ theta |e_{k-1}|``,
    so the error left after the correction ``dx_k`` is about ``theta / (1 - theta) |dx_k|``
    (Hairer and Wanner's stopping rule for simplified Newton, :func:`~observer.natural.newton_rule.newton_verdict`),
    ``theta`` being the ratio of the last two corrections. Converged when that estimate is
    within ``tol`` in every component (a scalar or one tolerance per component). After the first correction, whose
    rate this step has not seen yet, ``theta = first_theta``: the caller's estimate from
    its last step (:func:`first_contraction`), or 1/2, i.e. the correction itself within
    ``tol`` (which is also always enough: ``tol`` may be the roundoff floor, where
    corrections no longer contract). Gives up early when a correction, measured in units of
    ``tol``, does not shrink by ``contraction_limit`` (the tangent is then stale).

    Returns
    -------
    NewtonResult
        ``converged, n_iter, x`` and the last observed rate.
    """
    x = x0.copy()
    previous = np.inf
    observed = None
    for it in range(1, max_iter + 1):
        dx = solve(-residual(x))
        if not np.all(np.isfinite(dx)):
            return NewtonResult(False, it, x, observed)
        x = x + dx
        size = float(np.max(np.abs(dx) / tol))
        verdict, rate = newton_verdict(it, size, previous, first_theta, contraction_limit)
        if rate >= 0.0:
            observed = rate
        if verdict != CONTINUE:
            return NewtonResult(verdict == CONVERGED, it, x, observed)
        previous = size
    return NewtonResult(False, max_iter, x, observed)


class Prediction(NamedTuple):
    """The model's prediction of ``t_{n+1}`` from a :class:`StepStart` (Eqs. 14-15)."""

    z: np.ndarray            # prediction of z (Newton's start, predict_positions)
    w: np.ndarray            # 2/dt z- - zhat: the trapezoidal w at z- without correction
    q_guess: np.ndarray      # seed of the position problems
    zhat: np.ndarray         # Eq. (15): 2/dt z_n + zd_n
    what: np.ndarray         # Eq. (15): 2/dt w_n + dw_n


@dataclass(frozen=True)
class StepStart:
    """Where a step starts: ``t_n``, its kinematics, ``z, dz/dt, w, dw/dt``, and the change of
    dw predicted over the step, ``dw_{n+1} - dw_n`` (None: none; :mod:`observer.natural.step_prediction`).

    For the model ``zd = w``; for an observer ``zd = w - K1 Delta`` (Eq. 13).
    """

    t: float
    state: KinematicState
    z: np.ndarray
    zd: np.ndarray
    w: np.ndarray
    dw: np.ndarray
    dw_step: np.ndarray | None = None

    def predict(self, dt: float, iz: np.ndarray) -> Prediction:
        """The predictions of z and q (Newton's starts; ``iz``: the independent coordinates
        in q) and the history terms of Eq. (15)."""
        s = self.state
        qdd = s.r @ self.dw + s.c
        z = predicted_positions(self.z, self.zd, self.dw, 0.0 if self.dw_step is None else self.dw_step, dt)
        zhat = 2.0 / dt * self.z + self.zd
        return Prediction(z=z, w=2.0 / dt * z - zhat, q_guess=predicted_configuration(s.q, s.qd, qdd, s.r, iz, z, dt),
                          zhat=zhat, what=2.0 / dt * self.w + self.dw)


@dataclass(frozen=True)
class Correction:
    """The Kalman terms of one step: gains and the measurement linearized at the prediction.

    ``k1, k2``: the gain's position and velocity rows ``(n_i, m)`` for the m channels used;
    ``c1, c2``: ``dh/dz`` and ``dh/dw`` ``(m, n_i)`` (``c2=None``: no velocity dependence);
    ``d0``: ``h(x-) - C1 z- - C2 w- - y`` ``(m,)`` (module docstring). ``m = 0``: the model.
    """

    k1: np.ndarray
    k2: np.ndarray
    c1: np.ndarray
    c2: np.ndarray | None
    d0: np.ndarray

    @classmethod
    def none(cls, ni: int) -> Correction:
        """No channel: the model's own step (one instance per size: its arrays are empty)."""
        return _no_correction(ni)

    @property
    def channels(self) -> int:
        return self.d0.size

    @cached_property
    def k1c1(self) -> np.ndarray:
        return self.k1 @ self.c1

    @cached_property
    def k2c1(self) -> np.ndarray:
        return self.k2 @ self.c1

    @cached_property
    def _lu_l(self) -> LUFactor | None:
        """``L = I - K1 C2`` factored, or None where C2 is absent."""
        if self.c2 is None or not self.channels:
            return None
        return LUFactor(np.eye(self.k1.shape[0]) - self.k1 @ self.c2)

    def e_matrix(self, dt: float) -> np.ndarray:
        """``E = L^{-1} (K1 C1 + 2/dt K1 C2)``, so that ``dw/dz = G = 2/dt I + E``."""
        if self._lu_l is None:
            return self.k1c1
        return self._lu_l.solve(self.k1c1 + 2.0 / dt * (self.k1 @ self.c2))

    def velocities(self, z: np.ndarray, zhat: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """``w(z)`` of Eq. (16) and ``Delta`` there."""
        if not self.channels:
            return 2.0 / dt * z - zhat, self.d0
        if self._lu_l is None:
            delta = self.d0 + self.c1 @ z
            return 2.0 / dt * z - zhat + self.k1 @ delta, delta
        w = self._lu_l.solve(2.0 / dt * z - zhat + self.k1 @ (self.d0 + self.c1 @ z))
        return w, self.d0 + self.c1 @ z + self.c2 @ w

    def delta(self, z: np.ndarray, w: np.ndarray) -> np.ndarray:
        """``Delta(z, w) = d0 + C1 z + C2 w``."""
        out = self.d0 + self.c1 @ z
        return out if self.c2 is None else out + self.c2 @ w


@lru_cache(maxsize=None)
def _no_correction(ni: int) -> Correction:
    """:meth:`Correction.none` for ``ni`` independent coordinates, built once."""
    return Correction(np.zeros((ni, 0)), np.zeros((ni, 0)), np.zeros((0, ni)), None, np.zeros(0))


class TangentBlocks(NamedTuple):
    """The force part of the tangent: ``R^T K R = -dQbar/dz`` and ``R^T C R = -dQbar/dw``.

    Anything with ``rkr`` and ``rcr`` attributes serves (an EKF passes its whole
    linearization, and gets it back in :attr:`StepResult.tangent` when refreshed).
    """

    rkr: np.ndarray
    rcr: np.ndarray


class StepResult(NamedTuple):
    """The end of a step at ``t`` and what it cost (immutable; a named tuple, made once per
    step: a frozen dataclass of these fields cost 2.8 us to build, this 0.7 us)."""

    t: float
    state: KinematicState
    z: np.ndarray
    zd: np.ndarray              # dz/dt = w - K1 Delta
    w: np.ndarray
    dw: np.ndarray
    iterations: int
    residual_evaluations: int
    factorizations: int
    tangent: TangentBlocks      # the blocks used at the end (refreshed if Newton stalled)
    refreshed: bool
    newton_rate: float | None = None   # the last contraction Newton observed (for the next step's first_theta)


class StepEquations:
    """Eqs. (16)-(20) of one step as functions of the unknown ``z_{n+1}`` (module docstring).

    Evaluating them changes nothing but this object's own record of the last trial point
    and its counts; :func:`trapezoidal_step` solves them.
    """

    def __init__(self, kinematics: MatrixR, start: StepStart, t: float, dt: float, correction: Correction,
                 prediction: Prediction | None = None, predicted_state: KinematicState | None = None) -> None:
        self.kinematics, self.t, self.dt, self.correction = kinematics, t, dt, correction
        self.prediction = start.predict(dt, kinematics.iz) if prediction is None else prediction
        self._first = predicted_state
        ni = start.z.size
        self._eye = np.eye(ni)
        self.e = correction.e_matrix(dt)
        gain_part = 0.5 * dt * self.e + 0.25 * dt**2 * correction.k2c1
        if correction.c2 is not None and correction.channels:
            gain_part = gain_part + 0.25 * dt**2 * (correction.k2 @ correction.c2) @ (2.0 / dt * self._eye + self.e)
        self.gain_part = gain_part
        self.last: tuple = ()
        self.residual_evaluations = 0
        self.factorizations = 0

    def trial(self, z: np.ndarray) -> tuple[KinematicState, np.ndarray, np.ndarray]:
        """Kinematics at ``z`` with ``w(z)`` of Eq. (16), and ``Delta`` there."""
        pred = self.prediction
        w, delta = self.correction.velocities(z, pred.zhat, self.dt)
        if self._first is not None and np.array_equal(z, pred.z):   # the prediction's configuration
            return self.kinematics.with_velocity(self._first, w), w, delta
        return self.kinematics.kinematics(pred.q_guess, z, w, self.t), w, delta

    def residual(self, z: np.ndarray) -> np.ndarray:
        """``g(z)`` of Eqs. (18)-(19); keeps the trial point."""
        self.residual_evaluations += 1
        state, w, delta = self.trial(z)
        dw = 2.0 / self.dt * w - self.prediction.what                 # Eq. (17)
        mbar, qbar = self.kinematics.projected(state)
        self.last = (z, state, mbar)
        out = mbar @ dw - qbar
        if self.correction.channels:
            out = out + mbar @ (self.correction.k2 @ delta)
        return 0.25 * self.dt**2 * out

    def force_part(self, blocks: TangentBlocks) -> np.ndarray:
        """``dt^2/4 (R^T K R + R^T C R G)`` of Eq. (20)."""
        return 0.25 * self.dt**2 * (blocks.rkr + blocks.rcr @ (2.0 / self.dt * self._eye + self.e))

    def tangent(self, mbar: np.ndarray, force_part: np.ndarray) -> np.ndarray:
        """Eq. (20) with the Mbar of a trial point."""
        return mbar + mbar @ self.gain_part + force_part

    def solver(self, blocks: TangentBlocks) -> Callable[[np.ndarray], np.ndarray]:
        """The linear solve of Eq. (20) at the last trial point's own Mbar."""
        force_part = self.force_part(blocks)

        def solve(rhs: np.ndarray) -> np.ndarray:
            self.factorizations += 1
            return LUFactor(self.tangent(self.last[2], force_part)).solve(rhs)

        return solve


def trapezoidal_step(
    kinematics: MatrixR,
    start: StepStart,
    t: float,
    dt: float,
    correction: Correction,
    tangent: TangentBlocks | None,
    refresh_tangent: Callable[[KinematicState], TangentBlocks],
    acceleration_tol: float = DEFAULT_ACCELERATION_TOL,
    max_iter: int = 60,
    prediction: Prediction | None = None,
    predicted_state: KinematicState | None = None,
    step_label: str = "",
    first_theta: float = 0.5,
) -> StepResult:
    """Solve Eq. (19) for ``z`` at ``t = t_n + dt`` (module docstring); nothing is mutated.

    Parameters
    ----------
    kinematics
        The matrix-R solvers.
    start
        The state at ``t_n``.
    t, dt
        The step's end and length.
    correction
        The Kalman terms (:meth:`Correction.none` for the model).
    tangent
        The force part of the tangent, or None to evaluate it at the prediction.
    refresh_tangent
        Evaluates the force part at a kinematic state (when Newton stalls, once).
    acceleration_tol, max_iter
        Newton tolerance on the accelerations (:func:`position_tolerance`) and cap per try.
    prediction, predicted_state
        ``start.predict(dt, iz)`` and the kinematics at its ``(z, w)``, where the caller has
        them already (an observer evaluates its sensors there); the first trial point
        then reuses its configuration.
    step_label
        Added to the error message (e.g. the step number).
    first_theta
        Newton's contraction estimate at the first correction (:func:`first_contraction`
        of the caller's last step).

    Raises
    ------
    NewtonError
        Not converged with a refreshed tangent either, or a non-finite state; names t.
    """
    eqs = StepEquations(kinematics, start, t, dt, correction, prediction, predicted_state)
    pred = eqs.prediction
    tol = position_tolerance(acceleration_tol, dt, pred.z)
    refreshed = tangent is None
    blocks = refresh_tangent(eqs.trial(pred.z)[0]) if tangent is None else tangent
    total = 0
    for attempt in range(2):
        if attempt == 1:
            if refreshed:
                break
            blocks, refreshed = refresh_tangent(eqs.trial(pred.z)[0]), True
        converged, iterations, z, rate = newton(eqs.residual, eqs.solver(blocks), pred.z, tol, max_iter,
                                                contraction_limit=STEP_CONTRACTION_LIMIT, first_theta=first_theta)
        total += iterations
        if converged:
            break
    if not converged:
        raise NewtonError(f"Newton-Raphson did not converge at t = {t:.6f} s{step_label} after {total} "
                          f"iterations, the last {iterations} with a fresh tangent")
    w, delta = correction.velocities(z, pred.zhat, dt)
    dw = 2.0 / dt * w - pred.what
    # the converged z is the last trial point plus a correction below tol: move that
    # point's kinematics to it to first order instead of solving them again
    z_last, state_last, _ = eqs.last
    state = kinematics.with_velocity(state_last, w, z - z_last)
    if not (np.all(np.isfinite(state.q)) and np.all(np.isfinite(w))):
        raise NewtonError(f"non-finite state at t = {t:.6f} s{step_label}")
    zd = w - correction.k1 @ delta if correction.channels else w
    return StepResult(t, state, z, zd, w, dw, total, eqs.residual_evaluations, eqs.factorizations, blocks,
                      refreshed, rate)


def two_size_step(
    kinematics: MatrixR,
    start: StepStart,
    t: float,
    dt: float,
    correction: Correction,
    acceleration_tol: float = DEFAULT_ACCELERATION_TOL,
    max_iter: int = 60,
    fd_step: float = 1e-7,
    step_label: str = "",
    first_theta: float = 0.5,
) -> StepResult:
    """The 2 n_i formulation: the trapezoidal rule on both sets of Eq. (13), unknowns (z, w).

    Residual ``r1 = z - z_n - dt/2 (zd_n + w - K1 Delta)``,
    ``r2 = w - w_n - dt/2 (dw_n + Mbar^{-1} (Qbar - Mbar K2 Delta))`` with
    ``Delta = Delta(z, w)`` of :class:`Correction`, solved by Newton with a
    forward-difference Jacobian of size 2 n_i (formed again at the last iterate if it
    stalls). The tolerance on w is the acceleration tolerance times dt/2 (a leftover in w
    is one of ``2/dt`` times it in dw, Eq. 15).
    """
    ni = start.z.size
    pred = start.predict(dt, kinematics.iz)
    count = {"residuals": 0, "factorizations": 0}

    def accel(z: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, KinematicState]:
        state = kinematics.kinematics(pred.q_guess, z, w, t)
        mbar, qbar = kinematics.projected(state)
        dw = LUFactor(mbar).solve(qbar)
        if correction.channels:
            dw = dw - correction.k2 @ correction.delta(z, w)
        return dw, state

    def residual(x: np.ndarray) -> np.ndarray:
        count["residuals"] += 1
        z, w = x[:ni], x[ni:]
        dw, _ = accel(z, w)
        zd = w - correction.k1 @ correction.delta(z, w) if correction.channels else w
        return np.concatenate([z - start.z - 0.5 * dt * (start.zd + zd), w - start.w - 0.5 * dt * (start.dw + dw)])

    # Newton's start for w: the Taylor step of the observer's own w. The trapezoidal
    # ``2/dt z- - zhat`` carries the last step's correction ``K1 Delta`` through zd_n; in
    # the start transient, where that correction is large, Newton from there failed
    w0 = start.w + dt * start.dw
    x = np.concatenate([pred.z, w0])
    tol = np.concatenate([position_tolerance(acceleration_tol, dt, pred.z),
                          np.maximum(0.5 * acceleration_tol * dt, ROUNDOFF * np.abs(w0))])
    total = 0
    for _attempt in range(2):   # the second with the Jacobian at the last iterate
        r0 = residual(x)
        jac = np.empty((2 * ni, 2 * ni))
        for j in range(2 * ni):
            dx = np.zeros(2 * ni)
            dx[j] = fd_step
            jac[:, j] = (residual(x + dx) - r0) / fd_step
        count["factorizations"] += 1
        converged, iterations, x, rate = newton(residual, LUFactor(jac).solve, x, tol, max_iter,
                                                contraction_limit=STEP_CONTRACTION_LIMIT,
                                                first_theta=first_theta)
        total += iterations
        if converged:
            break
    if not converged:
        raise NewtonError(f"2n_i Newton-Raphson did not converge at t = {t:.6f} s{step_label}")
    z, w = x[:ni], x[ni:]
    dw, state = accel(z, w)
    if not (np.all(np.isfinite(state.q)) and np.all(np.isfinite(w))):
        raise NewtonError(f"non-finite 2n_i state at t = {t:.6f} s{step_label}")
    zd = w - correction.k1 @ correction.delta(z, w) if correction.channels else w
    empty = TangentBlocks(np.zeros((ni, ni)), np.zeros((ni, ni)))
    return StepResult(t, state, z, zd, w, dw, total, count["residuals"], count["factorizations"], empty, False, rate)
