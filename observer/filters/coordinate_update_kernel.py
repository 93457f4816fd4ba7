"""EKF updates in one compiled call: a continuous update of coordinate sensors (the paper's),
and a discrete update's prediction (the model's step and P-).

:meth:`observer.filters.ekf.EKFObserver._update` on the compiled path makes four compiled
calls with Python between them: the kinematics at the prediction, the sensors there, the
gated measurement (:mod:`observer.filters.gated_measurement_kernel`) and the trapezoidal
step (:mod:`observer.natural.compiled.step_kernel`). Where every sensor of the sample reads
coordinates, ``h = q[index]`` and ``C1 = R[index]`` (``C2 = 0``;
:class:`~observer.sensors.kinds.CoordinateSensor`), :func:`coordinate_update` makes the
same calls in the same order inside one kernel::

    prediction       z- = z + dt zd + dt^2/2 dw + dt^2/4 dw_step,   w- = 2/dt z- - zhat,
                     q_T = q + dt qd + dt^2/2 (R dw + c),  q- = q_T + R (z- - q_T[iz])
                                                                             (StepStart.predict)
    kinematics       q, qd, R at (z-, w-) from q- and the last factorization   (Eqs. 3-4; no c:
                     the step's first trial point makes its own, at its own w)
    P-               F P F^T + Q_d                                           (the Lyapunov flow)
    measurement      innovation, gate, Riccati step, gain, correction limit, d0 at x-
    step             Eq. (19) by Newton-Raphson with K1, K2 of the used channels

and reports a status. Anything but the usual update (no kinematic solution at the
prediction, every channel rejected, a covariance not positive definite, a Newton-Raphson
that did not converge) is :data:`GENERAL_PATH`: the observer then makes the update on its
general path, from the same state (nothing here has changed it), with its notes and retries.
:func:`model_step_update` is the model's step of :func:`step_kernel` with ``P-`` beside it.
"""

from __future__ import annotations

import numpy as np
from numba import njit

import observer.kernel_cache  # noqa: F401  (the stamp over every kernel source, before the first njit)
from observer.filters.gated_measurement_kernel import gated_measurement
from observer.natural.compiled import kinematic_kernels as kk
from observer.natural.compiled.dense_kernels import is_positive_definite, matvec
from observer.natural.compiled.step_kernel import (
    CONVERGED, _predicted_configuration, _predicted_positions, linearized_dw_step_from, step_kernel,
)

#: coordinate_update's status codes
DONE, GENERAL_PATH = 0, 1


@njit(cache=True)
def coordinate_update(cs, t, dt, drive, drive_rate, drive_acc, inputs,
                      q_s, qd_s, c_s, r_s, z_s, zd_s, w_s, dw_s, dw_step,
                      l_lu, l_piv, l_lower, has_last,
                      index, y, r_d, p, f, q_d, rkr, rcr, bound,
                      max_gain_step, max_rate, max_acceleration, max_coupling,
                      acc_tol, max_iter, contraction, pos_tol, pos_max_iter, first_theta):
    """One update (module docstring).

    ``index``: the coordinate of each channel of the sample ``y`` (NaN: missing), ``r_d``
    their per-sample covariance; the rest as :func:`gated_measurement` and :func:`step_kernel`.

    Returns
    -------
    status, (position iterations, factorizations) of the prediction's kinematics, the
    innovation ``(present, nu, s, standardized, accepted, nis)``, ``used``, ``p_new``,
    ``scale``, the step kernel's output (whose last factorization is the prediction's
    where no trial point after the first solved its kinematics) and whether ``p_new`` is
    positive definite (:func:`~observer.natural.compiled.dense_kernels.is_positive_definite`,
    the observer's test of a new P, made here; False where the update is not done).
    """
    ni = z_s.size
    yes, no = _flags(ni)
    # ---- prediction (StepStart.predict, the arithmetic of the step kernel's own)
    qdd = matvec(r_s, dw_s) + c_s
    zp = _predicted_positions(z_s, zd_s, dw_s, dw_step, dt)
    zhat = 2.0 / dt * z_s + zd_s
    wp = 2.0 / dt * zp - zhat
    q_guess = _predicted_configuration(q_s, qd_s, qdd, r_s, cs.iz, zp, dt)
    # (the step's first trial point takes q, qd and R from here and makes its own c, at its own w)
    status, pit, nfac, q_p, qd_p, r_p, lu_p, piv_p, lower_p, _ = kk.positions_and_velocities(
        cs, q_guess, zp, wp, drive, drive_rate, l_lu, l_piv, l_lower, has_last, pos_tol, pos_max_iter)
    prior_counts = np.array([pit, nfac], dtype=np.int64)
    # ---- P- and the sensors at the prediction
    p_minus = f @ p @ np.ascontiguousarray(f.T) + q_d
    p_minus = np.ascontiguousarray(0.5 * (p_minus + p_minus.T))
    m = index.size
    h, c1 = np.empty(m), np.empty((m, ni))
    for a in range(m):
        h[a] = q_p[index[a]]
        c1[a] = r_p[index[a]]
    present, nu, s, standardized, accepted, nis, used, p_new, gain, scale, d0, ok = gated_measurement(
        p, p_minus, f, q_d, y, h, c1, c1, no, r_d, zp, wp, bound, dt, max_gain_step, max_rate,
        max_acceleration, max_coupling)
    innovation = (present, nu, s, standardized, accepted, nis)
    no_step = step_kernel_empty(ni)
    if status != kk.CONVERGED or not ok or used.size == 0:
        return GENERAL_PATH, prior_counts, innovation, used, p_new, scale, no_step, False
    # ---- the step with the Kalman terms of the used channels
    k1, k2 = np.ascontiguousarray(gain[:ni]), np.ascontiguousarray(gain[ni:2 * ni])
    c1u = np.empty((used.size, ni))
    for a in range(used.size):
        c1u[a] = c1[used[a]]
    out = step_kernel(cs, t, dt, drive, drive_rate, drive_acc, inputs,
                      q_s, qd_s, c_s, r_s, z_s, zd_s, w_s, dw_s, dw_step,
                      k1, k2, c1u, np.zeros((used.size, ni)), no, d0, rkr, rcr,
                      yes, q_p, qd_p, r_p, lu_p, piv_p, lower_p,
                      lu_p, piv_p, lower_p, yes,
                      acc_tol, max_iter, contraction, pos_tol, pos_max_iter, first_theta)
    if out[0] != CONVERGED:
        return GENERAL_PATH, prior_counts, innovation, used, p_new, scale, out, False
    return DONE, prior_counts, innovation, used, p_new, scale, out, is_positive_definite(p_new)


@njit(cache=True)
def _flags(n):
    """``True, False`` as run-time booleans (``n >= 0``): a literal True or False passed on
    makes numba compile the callee once more, for that literal."""
    return n >= 0, n < 0


@njit(cache=True)
def step_kernel_empty(ni):
    """A step kernel's output where no step was made (the types of :func:`step_kernel`'s)."""
    z = np.zeros(ni)
    n0 = np.zeros(0)
    return (CONVERGED, np.zeros(6, dtype=np.int64), z, z, z, z, n0, n0, n0, np.zeros((0, ni)), n0,
            np.zeros(0, dtype=np.int64), n0, False, n0, -1.0)


@njit(cache=True)
def model_step_update(cs, t, dt, drive, drive_rate, drive_acc, inputs,
                      q_s, qd_s, c_s, r_s, z_s, zd_s, w_s, dw_s, dw_step,
                      l_lu, l_piv, l_lower, has_last, p, f, q_d, rkr, rcr,
                      acc_tol, max_iter, contraction, pos_tol, pos_max_iter, first_theta,
                      linearized, last_z, last_w, last_dw, has_last_step, a_wz, a_ww, j_inverse):
    """The model's own step and ``P- = F P F^T + Q_d`` in one call (a discrete update's
    prediction, :meth:`~observer.filters.ekf.EKFObserver._discrete_update`).

    ``linearized``: the step's ``dw_step`` is the linearized prediction's, made here from the
    step's start, the last step ``(last_z, last_w, last_dw)`` (read if ``has_last_step``)
    and ``a_wz, a_ww, j_inverse`` (:func:`~observer.natural.compiled.step_kernel.linearized_dw_step_from`,
    as the observer makes it on the general path); else ``dw_step`` as given.

    Returns ``status`` (:data:`GENERAL_PATH` where Newton did not converge), ``P-``, the
    step kernel's output and whether ``P-`` is positive definite
    (:func:`~observer.natural.compiled.dense_kernels.is_positive_definite`, made here; False
    where the step is not done).
    """
    ni = z_s.size
    _, no = _flags(ni)
    if linearized:
        dw_step = linearized_dw_step_from(z_s, zd_s, w_s, dw_s, last_z, last_w, last_dw, has_last_step, dt,
                                          a_wz, a_ww, j_inverse)
    p_minus = f @ p @ np.ascontiguousarray(f.T) + q_d
    p_minus = np.ascontiguousarray(0.5 * (p_minus + p_minus.T))
    none = np.zeros((ni, 0))
    out = step_kernel(cs, t, dt, drive, drive_rate, drive_acc, inputs,
                      q_s, qd_s, c_s, r_s, z_s, zd_s, w_s, dw_s, dw_step,
                      none, none, np.zeros((0, ni)), np.zeros((0, ni)), no, np.zeros(0), rkr, rcr,
                      no, q_s, qd_s, r_s, np.zeros_like(l_lu), np.zeros_like(l_piv), np.zeros_like(l_lower),
                      l_lu, l_piv, l_lower, has_last,
                      acc_tol, max_iter, contraction, pos_tol, pos_max_iter, first_theta)
    if out[0] != CONVERGED:
        return GENERAL_PATH, p_minus, out, False
    return DONE, p_minus, out, is_positive_definite(p_minus)
