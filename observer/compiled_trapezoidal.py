"""The trapezoidal step of :mod:`observer.trapezoidal` as one compiled call.

:func:`compiled_trapezoidal_step` has the contract of
:func:`observer.trapezoidal.trapezoidal_step` (the same equations, Eqs. 13-20, the same
Newton-Raphson and stopping rule, the same retry with a refreshed tangent, the same
errors) for a :class:`~observer.natural.compiled.kinematics.CompiledMatrixR`; the
prediction, the Kalman terms, every trial point's kinematics and projection, the tangent's
factorizations and the last move of the kinematics to the converged z run inside
:func:`observer.natural.compiled.step_kernel.step_kernel`. Only the refresh of the tangent's force part (a stall, rare) and the
errors go back to Python. Tests hold it equal to the reference step.

:class:`ModelSteps` makes its first try alone, for a run of model steps
(:meth:`observer.integrator.TrapezoidalIntegrator.advance`), written in place into the
run's records.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache

import numpy as np

from observer.natural.compiled.kinematics import BlockFactor, CompiledMatrixR
from observer.natural.compiled.step_kernel import (
    CONTRACTION_LIMIT, CONVERGED, NON_FINITE, POSITION_FAILED, SINGULAR_PHI, SINGULAR_TANGENT, model_step_into,
    step_kernel,
)
from observer.natural.matrix_r import KinematicState, MatrixR
from observer.trapezoidal import (
    DEFAULT_ACCELERATION_TOL, Correction, NewtonError, Prediction, StepResult, StepStart, TangentBlocks,
    trapezoidal_step,
)


def compiled_trapezoidal_step(
    kinematics: CompiledMatrixR,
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
    """:func:`observer.trapezoidal.trapezoidal_step` in one compiled call (module docstring)."""
    k = kinematics
    ni = start.z.size
    drive, rate, acc, inputs = k._inputs_at(t)
    s = start.state
    dw_step = np.zeros(ni) if start.dw_step is None else start.dw_step
    m = correction.channels
    use_c2 = correction.c2 is not None
    kalman = _kalman_arguments(correction, ni) if m else _no_kalman_arguments(ni)
    first = predicted_state
    has_first = first is not None and isinstance(first.factor, BlockFactor)
    if has_first:
        f_args = (first.q, first.qd, first.r, first.factor.lu, first.factor.piv, first.factor.lower)
    else:
        none = k._no_factor
        f_args = (s.q, s.qd, s.r, none.lu, none.piv, none.lower)
    refreshed = tangent is None
    if tangent is None:
        tangent = refresh_tangent(_trial_state(k, start, t, dt, correction, prediction, predicted_state))
    total = 0
    counts_total = np.zeros(6, dtype=np.int64)
    for attempt in range(2):
        if attempt == 1:
            if refreshed:
                break
            tangent, refreshed = refresh_tangent(_trial_state(k, start, t, dt, correction, prediction,
                                                              predicted_state)), True
        last = k._last_factor if isinstance(k._last_factor, BlockFactor) else k._no_factor
        out = step_kernel(
            k.compiled, float(t), float(dt), drive, rate, acc, inputs,
            s.q, s.qd, s.c, s.r, _f(start.z), _f(start.zd), _f(start.w), _f(start.dw), _f(dw_step),
            *kalman[:4], use_c2, kalman[4], _m(tangent.rkr, ni, ni), _m(tangent.rcr, ni, ni),
            has_first, *f_args, last.lu, last.piv, last.lower, isinstance(k._last_factor, BlockFactor),
            float(acceleration_tol), int(max_iter), CONTRACTION_LIMIT, k.tol, k.max_iter, float(first_theta))
        status, counts, z, zd, w, dw, q, qd, c, r, l_lu, l_piv, l_lower, has_last, extra, observed = out
        record_kernel_attempt(k, out)
        counts_total += counts
        total += int(counts[5])
        if status == POSITION_FAILED:
            k.raise_position_error(t, extra, z)
        if status == SINGULAR_PHI:
            raise np.linalg.LinAlgError(f"Phi_d is singular at t = {t:.6f} s{step_label}")
        if status == SINGULAR_TANGENT:
            raise np.linalg.LinAlgError(f"the tangent of Eq. (20) or I - K1 C2 is singular at t = {t:.6f} s"
                                        f"{step_label}")
        if status == NON_FINITE:
            raise NewtonError(f"non-finite state at t = {t:.6f} s{step_label}")
        if status == CONVERGED:
            break
    if status != CONVERGED:
        raise NewtonError(f"Newton-Raphson did not converge at t = {t:.6f} s{step_label} after {total} "
                          f"iterations, the last {int(counts[5])} with a fresh tangent")
    return converged_step_result(k, t, out, tangent, refreshed, total, counts_total)


class ModelSteps:
    """A run of the model's steps on compiled kinematics (no Kalman terms, ``w = zd``), each
    written by the step kernel into the rows of ``records``
    (:func:`~observer.natural.compiled.step_kernel.model_step_into`): no arrays are returned
    per step, and the kinematic state and its factorizations become objects only in
    :meth:`settle`. The kinematics' last factorization is held in buffers meanwhile.

    ``records``: the run's :class:`~observer.integrator.StepRecords` arrays (``z, zd, zdd,
    q, qd, c, r``, rows by step), written in place.
    """

    def __init__(self, kinematics: CompiledMatrixR, records: tuple[np.ndarray, ...]) -> None:
        self.kinematics = kinematics
        self.records = records
        self.state_factor = tuple(np.empty_like(x) for x in (kinematics._no_factor.lu, kinematics._no_factor.piv,
                                                              kinematics._no_factor.lower))
        self.take_last_factor()

    def take_last_factor(self) -> None:
        """Start from the kinematics' own last factorization (after a step made elsewhere)."""
        k = self.kinematics
        self.has_last = isinstance(k._last_factor, BlockFactor)
        last = k._last_factor if self.has_last else k._no_factor
        self.last_factor = (last.lu.copy(), last.piv.copy(), last.lower.copy())

    def first_try(self, i: int, t: float, dt: float, start: tuple, dw_step: np.ndarray | None, tangent: TangentBlocks,
                  acceleration_tol: float, max_iter: int, first_theta: float) -> tuple[list[int], float] | None:
        """The step from ``t - dt`` as :func:`compiled_trapezoidal_step` makes its first try with
        ``tangent``, into row ``i``: its counts (those of the step kernel) and the contraction
        Newton observed (-1: none), or None where that try did not converge (nothing is
        written then, and the caller makes the step with :func:`compiled_trapezoidal_step`
        from the same start, which tries again identically and raises the step's errors).

        ``start``: ``(q, qd, c, R, z, zd, dw)`` at ``t - dt`` (rows of ``records`` may be given);
        ``tangent``: blocks of ``n_i x n_i`` C-contiguous float arrays (not copied).
        """
        k = self.kinematics
        drive, rate, acc, inputs = k._inputs_at(t)
        q, qd, c, r, z, zd, dw = start
        status, counts, observed, self.has_last = model_step_into(
            k.compiled, float(t), float(dt), drive, rate, acc, inputs, q, qd, c, r, z, zd, dw,
            np.zeros(z.size) if dw_step is None else dw_step, tangent.rkr, tangent.rcr, *self.last_factor,
            self.has_last, float(acceleration_tol), int(max_iter), CONTRACTION_LIMIT, k.tol, k.max_iter,
            float(first_theta), i, *self.records, *self.state_factor)
        if status != CONVERGED:
            return None
        counts = counts.tolist()
        count_kinematics(k, counts)
        return counts, observed

    def settle(self, t: float, i: int) -> KinematicState:
        """The kinematic state of row ``i`` (made at ``t`` by :meth:`first_try`) with its
        factorization, as copies; the kinematics keep the last factorization as theirs."""
        k = self.kinematics
        if self.has_last:
            k._last_factor = BlockFactor(k.compiled, *(x.copy() for x in self.last_factor))
        _, _, _, q, qd, c, r = self.records
        factor = BlockFactor(k.compiled, *(x.copy() for x in self.state_factor))
        return KinematicState(t, q[i].copy(), qd[i].copy(), c[i].copy(), r[i].copy(), 0, factor)


def record_kernel_attempt(k: CompiledMatrixR, out: tuple) -> None:
    """The kinematics' bookkeeping of one :func:`step_kernel` call: its last factorization
    and its counters (position solves and iterations, factorizations)."""
    _keep_last_factor(k, out)
    count_kinematics(k, out[1].tolist())


def _keep_last_factor(k: CompiledMatrixR, out: tuple) -> None:
    """The kinematics keep a :func:`step_kernel` call's last factorization of ``Phi_d``, if it made one."""
    l_lu, l_piv, l_lower, has_last = out[10], out[11], out[12], out[13]
    if has_last:
        k._last_factor = BlockFactor(k.compiled, l_lu, l_piv, l_lower)


def count_kinematics(k: CompiledMatrixR, counts: list[int]) -> None:
    """The kinematics' counters take a :func:`step_kernel` call's position solves and
    iterations and its factorizations of ``Phi_d`` (``counts``: its counts, as a list)."""
    _, _, solves, position_iterations, factorizations, _ = counts
    k.counters["position_solves"] += solves
    k.counters["position_iterations"] += position_iterations
    k.counters["factorizations"] += factorizations


def converged_step_result(k: CompiledMatrixR, t: float, out: tuple, tangent: TangentBlocks, refreshed: bool,
                          total: int, counts_total: np.ndarray) -> StepResult:
    """The :class:`StepResult` of a converged :func:`step_kernel` call (``total`` Newton
    iterations and ``counts_total`` over the attempts of the step)."""
    _, _, z, zd, w, dw, _, _, _, _, _, _, _, _, _, observed = out
    return StepResult(t, _kernel_state(k, t, out), z, zd, w, dw, total, int(counts_total[0]), int(counts_total[1]),
                      tangent, refreshed, None if observed < 0.0 else float(observed))


def _kernel_state(k: CompiledMatrixR, t: float, out: tuple) -> KinematicState:
    """The kinematic state a converged :func:`step_kernel` call arrived at, with the
    factorization of ``Phi_d`` there (packed in the output's ``extra``)."""
    q, qd, c, r, extra = out[6], out[7], out[8], out[9], out[14]
    nlu, npiv = k.arrays.block_data[-1], k.arrays.id.size
    factor = BlockFactor(k.compiled, extra[:nlu], extra[nlu:nlu + npiv].astype(np.int64), extra[nlu + npiv:])
    return KinematicState(t, q, qd, c, r, 0, factor)


def _trial_state(k: CompiledMatrixR, start: StepStart, t: float, dt: float, correction: Correction,
                 prediction: Prediction | None, predicted_state: KinematicState | None) -> KinematicState:
    """The kinematics at the prediction with ``w(z-)`` (StepEquations.trial at ``pred.z``)."""
    pred = start.predict(dt, k.iz) if prediction is None else prediction
    w, _ = correction.velocities(pred.z, pred.zhat, dt)
    if predicted_state is not None:
        return k.with_velocity(predicted_state, w)
    return k.kinematics(pred.q_guess, pred.z, w, t)


def _kalman_arguments(correction: Correction, ni: int) -> tuple[np.ndarray, ...]:
    """``k1, k2, c1, c2, d0`` as the step kernel takes them (``c2`` zero where absent)."""
    m = correction.channels
    c2 = correction.c2 if correction.c2 is not None else np.zeros((m, ni))
    return (_m(correction.k1, ni, m), _m(correction.k2, ni, m), _m(correction.c1, m, ni), _m(c2, m, ni),
            _f(correction.d0))


@lru_cache(maxsize=None)
def _no_kalman_arguments(ni: int) -> tuple[np.ndarray, ...]:
    """:func:`_kalman_arguments` of :meth:`Correction.none` (empty arrays), built once per size."""
    return _kalman_arguments(Correction.none(ni), ni)


def _f(x) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=float)


def _m(x, rows: int, cols: int) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(x, dtype=float).reshape(rows, cols))


def model_steps(kinematics: MatrixR, records: tuple[np.ndarray, ...]) -> ModelSteps | None:
    """:class:`ModelSteps` into ``records`` for compiled kinematics, None for the reference path."""
    return ModelSteps(kinematics, records) if isinstance(kinematics, CompiledMatrixR) else None


def step_function(kinematics: MatrixR) -> Callable[..., StepResult]:
    """The trapezoidal step for ``kinematics``: :func:`compiled_trapezoidal_step` on the
    compiled path, :func:`observer.trapezoidal.trapezoidal_step` otherwise (same arguments)."""
    return compiled_trapezoidal_step if isinstance(kinematics, CompiledMatrixR) else trapezoidal_step
