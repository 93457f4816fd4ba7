"""Newton's starting points for a trapezoidal step: the trapezoidal z_{n+1} with dw_{n+1}
predicted, and the configuration there.

Pure functions on arrays, with no numba in them, so that the reference step
(:func:`observer.trapezoidal.predict_positions`, :meth:`observer.trapezoidal.StepStart.predict`)
and the compiled kernels (:mod:`observer.natural.compiled.step_kernel`,
:mod:`observer.filters.coordinate_update_kernel`, which compile :func:`predicted_positions`
and :func:`predicted_configuration`) start alike. ``dw_step`` is the caller's: the
observer computes it with these functions, compiled on the compiled path
(:func:`observer.natural.compiled.step_kernel.linearized_dw_step_from`).

Newton-Raphson converges to the trapezoidal rule's z_{n+1}, not to the exact z(t_{n+1}).
The rule (Eqs. 14-17) on ``dz/dt = w`` and ``dw/dt``, with ``zd = w`` (the model; an
observer's ``zd`` carries its correction), gives it as::

    z_{n+1} = z_n + dt zd_n + dt^2/4 (dw_n + dw_{n+1})

so the prediction needs only ``dw_{n+1} = dw_n + dw_step``; the caller predicts the change
``dw_step`` over the step::

    z- = z_n + dt zd_n + dt^2/2 dw_n + dt^2/4 dw_step

**Extrapolated** (the model, the continuous observer): ``dw_step = dw_n - dw_{n-1}``, the
linear extrapolation ``dw_{n+1} ~ 2 dw_n - dw_{n-1}``. Its error is ``dt^2/4`` times that of
the extrapolation, ``dt^4/4 d^4z/dt^4``. A Taylor step of the exact solution to third order
(``dt^2/6`` in place of ``dt^2/4``) is as close to z(t_{n+1}) but misses the trapezoidal
z_{n+1} by the rule's local error, ``dt^3/12 d^3z/dt^3``. On the car's model, over 0.3-2 s
of the maneuver, the first Newton correction was 3.5 tolerances (median) with the Taylor
step against 0.07 here; over the first 3 s, 1.30 Newton iterations per step against 1.00;
over the whole maneuver 1.45 against 1.11 (``python -m studies.benchmark``). Without
``dw_{n-1}`` (the first step) ``dw_step = 0``.

**Linearized** (the model's steps of a discrete observer, :func:`linearized_dw_step`): the
rule applied to the model linearized at the step's start, ``dw' = dw_n + A_wz dz + A_ww dw
+ b`` with ``A_wz = dzdd/dz``, ``A_ww = dzdd/dw`` the blocks of Eq. (9) and ``b`` the change
of dw that A does not explain (the inputs' drift, :func:`unexplained_dw_change`). With
``dz = z_{n+1} - z_n`` and ``dw = w_{n+1} - w_n`` from Eqs. (14)-(16) it is linear in
``dw_step``::

    J dw_step = A_wz (dt zd_n + dt^2/2 dw_n) + A_ww (zd_n - w_n + dt dw_n) + b,
    J = I - dt^2/4 A_wz - dt/2 A_ww                               (J^{-1}: linearized_model)

exact for a linear model with inputs linear in time. The extrapolation is the case A = 0.
A discrete update moves the state off the model's slow manifold: the car's four wheel
spins relax at about -700 1/s (tau 1.4 ms), which the rule damps by 0.46 per step at 1 ms.
The extrapolation does not see that decay, and the first Newton corrections after each
update took about 10 steps to fall below the accept threshold (the update period). On the
esc set, over the maneuver's first 4 s on the prototype's data, this took 2.18 Newton
iterations per step to 1.35 (2.00 with ``b = 0``). The continuous observer's step carries
its Kalman terms, whose linearization is ``A - K C``, not A: there the same formula took
1.23 iterations per step to 2.03, and it keeps the extrapolation.

The position problem at z- starts from the Taylor step of q, moved onto z- along R::

    q_T = q_n + dt qd_n + dt^2/2 qdd_n,        q- = q_T + R_n (z- - q_T[iz])

``q_T[iz]`` is the Taylor step of z with ``w``, where z- steps with ``zd`` (an observer's
carries ``-K1 Delta``) and its own dw term: the dependent coordinates of q_T alone sit
``R (z- - q_T[iz])`` off the solution, to first order. On the paper's observer at 3 s of
the maneuver that was 8.8e-6 in the residual of Phi (4 position iterations to 1e-11) against
about 1e-15 with the move (none).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


def predicted_positions(z, zd, dw, dw_step, dt: float):
    """``z-`` of the module docstring, with ``dw_{n+1} = dw + dw_step``."""
    return z + dt * zd + 0.5 * dt**2 * dw + 0.25 * dt**2 * dw_step


class LinearizedModel(NamedTuple):
    """What the linearized prediction reads of a linearization: ``A_wz``, ``A_ww`` (contiguous)
    and ``J^{-1}`` (module docstring); built once per linearization by :func:`linearized_model`."""

    a_wz: np.ndarray
    a_ww: np.ndarray
    j_inverse: np.ndarray


def linearized_model(a_wz: np.ndarray, a_ww: np.ndarray, dt: float) -> LinearizedModel:
    """``A_wz``, ``A_ww`` and ``J^{-1} = (I - dt^2/4 A_wz - dt/2 A_ww)^{-1}`` (module docstring)."""
    a_wz, a_ww = np.ascontiguousarray(a_wz, dtype=float), np.ascontiguousarray(a_ww, dtype=float)
    j = np.eye(a_wz.shape[0]) - 0.25 * dt**2 * a_wz - 0.5 * dt * a_ww
    return LinearizedModel(a_wz, a_ww, np.ascontiguousarray(np.linalg.inv(j)))


def linearized_dw_step(zd, w, dw, dt: float, a_wz, a_ww, j_inverse, drift):
    """``dw_step`` of the linearized model (module docstring) from the step's start ``zd, w, dw``
    and the drift ``b`` (zeros: none)."""
    rhs = a_wz @ (dt * zd + 0.5 * dt**2 * dw) + a_ww @ (zd - w + dt * dw) + drift
    return j_inverse @ rhs


def unexplained_dw_change(z, w, dw, z_next, w_next, dw_next, a_wz, a_ww):
    """``b = (dw_next - dw) - A_wz (z_next - z) - A_ww (w_next - w)``: the change of dw over a
    step of the model that its linearization does not explain (the inputs' drift over a step)."""
    return (dw_next - dw) - a_wz @ (z_next - z) - a_ww @ (w_next - w)


def predicted_configuration(q, qd, qdd, r, iz, z_predicted, dt: float):
    """``q-`` of the module docstring: where the position problem at ``z_predicted`` starts."""
    taylor = q + dt * qd + 0.5 * dt**2 * qdd
    return taylor + r @ (z_predicted - taylor[iz])
