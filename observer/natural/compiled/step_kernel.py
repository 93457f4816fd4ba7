"""The trapezoidal step of Eqs. (13)-(20) as one compiled kernel (numba).

:func:`step_kernel` is :func:`observer.trapezoidal.trapezoidal_step` on the arrays of a
:class:`~observer.natural.compiled.layout.CompiledSystem`: the prediction (Eqs. 14-15),
the Kalman terms of the step (``L = I - K1 C2``, ``E``, the gain part of Eq. 20),
Newton-Raphson on ``g(z)`` of Eq. (19) with each trial point's kinematics, projection and
tangent factorization, the stopping rule of :func:`observer.trapezoidal.newton`, and the
move of the last trial point's kinematics to the converged z. The Python side
(:func:`observer.compiled_trapezoidal.compiled_trapezoidal_step`) turns its status codes
into the reference's errors and refreshes the tangent when Newton stalls.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from observer.natural import newton_rule, step_prediction
from observer.natural.compiled import kinematic_kernels as kk
from observer.natural.compiled.dense_kernels import lu_factor, lu_solve, lu_solve_matrix, matmul, matvec
from observer.natural.compiled.force_kernels import applied_forces

# the reference's stopping rule, compiled from its own source (cached as part of step_kernel)
_newton_verdict = njit(newton_rule.newton_verdict)
# the reference's predictions of z_{n+1} and of q there, compiled from their own source
_predicted_positions = njit(step_prediction.predicted_positions)
_predicted_configuration = njit(step_prediction.predicted_configuration)
_linearized_dw_step = njit(step_prediction.linearized_dw_step)
_unexplained_dw_change = njit(step_prediction.unexplained_dw_change)

#: a position correction below ROUNDOFF |z| is rounding noise (observer.trapezoidal.ROUNDOFF)
ROUNDOFF = 16.0 * np.finfo(float).eps
#: the default Newton tolerance on the leftover accelerations (observer.trapezoidal)
DEFAULT_ACCELERATION_TOL = 1e-4

#: step_kernel's status codes
CONVERGED, STALLED, POSITION_FAILED, SINGULAR_PHI, SINGULAR_TANGENT, NON_FINITE = 0, 1, 2, 3, 4, 5

#: the reference's limit on the contraction of a Newton correction before it gives up
CONTRACTION_LIMIT = 0.8


@njit(cache=True)
def _velocities(z, zhat, dt, k1, c1, c2, d0, use_c2, lu_l, piv_l):
    """``w(z)`` of Eq. (16) and ``Delta`` there (:meth:`Correction.velocities`)."""
    if d0.size == 0:
        return 2.0 / dt * z - zhat, d0.copy()
    if not use_c2:
        delta = d0 + matvec(c1, z)
        return 2.0 / dt * z - zhat + matvec(k1, delta), delta
    w = lu_solve(lu_l, piv_l, 2.0 / dt * z - zhat + matvec(k1, d0 + matvec(c1, z)))
    return w, d0 + matvec(c1, z) + matvec(c2, w)


@njit(cache=True)
def linearized_dw_step_from(z, zd, w, dw, last_z, last_w, last_dw, has_last, dt, a_wz, a_ww, j_inverse):
    """The linearized prediction's ``dw_step`` (:mod:`observer.natural.step_prediction`), with
    the drift over the last step ``(last_z, last_w, last_dw) -> (z, w, dw)`` if ``has_last``."""
    drift = _unexplained_dw_change(last_z, last_w, last_dw, z, w, dw, a_wz, a_ww) if has_last else np.zeros(z.size)
    return _linearized_dw_step(zd, w, dw, dt, a_wz, a_ww, j_inverse, drift)


@njit(cache=True)
def step_kernel(cs, t, dt, drive, drive_rate, drive_acc, inputs,
                q_s, qd_s, c_s, r_s, z_s, zd_s, w_s, dw_s, dw_step,
                k1, k2, c1, c2, use_c2, d0, rkr, rcr,
                has_first, f_q, f_qd, f_r, f_lu, f_piv, f_lower,
                l_lu, l_piv, l_lower, has_last,
                acc_tol, max_iter, contraction, pos_tol, pos_max_iter, first_theta):
    """One trapezoidal step (module docstring); see :func:`compiled_trapezoidal_step` for the results.

    The last element of the result is the contraction Newton observed (-1: a single correction).
    """
    ni = z_s.size
    m = d0.size
    eye = np.eye(ni)
    # ---- prediction (StepStart.predict)
    qdd = matvec(r_s, dw_s) + c_s
    zp = _predicted_positions(z_s, zd_s, dw_s, dw_step, dt)
    zhat = 2.0 / dt * z_s + zd_s
    q_guess = _predicted_configuration(q_s, qd_s, qdd, r_s, cs.iz, zp, dt)
    what = 2.0 / dt * w_s + dw_s
    # ---- Kalman terms (Correction, StepEquations)
    k1c1 = matmul(k1, c1)
    k2c1 = matmul(k2, c1)
    use_l = use_c2 and m > 0
    lu_l, piv_l = np.zeros((ni, ni)), np.zeros(ni, dtype=np.int64)
    counts = np.zeros(6, dtype=np.int64)   # residuals, tangent LUs, position solves and iterations, Phi_d LUs, iters
    empty_state = (np.zeros(cs.n), np.zeros(cs.n), np.zeros(cs.n), np.zeros((cs.n, ni)))
    if use_l:
        lu_l, piv_l, ok = lu_factor(eye - matmul(k1, c2))
        if not ok:
            return (SINGULAR_TANGENT, counts, zp, zp, zp, zp) + empty_state + (l_lu, l_piv, l_lower, has_last,
                                                                              np.zeros(0), -1.0)
        e = lu_solve_matrix(lu_l, piv_l, k1c1 + 2.0 / dt * matmul(k1, c2))
    else:
        e = k1c1
    gain_part = 0.5 * dt * e + 0.25 * dt**2 * k2c1
    if use_l:
        gain_part = gain_part + 0.25 * dt**2 * matmul(matmul(k2, c2), 2.0 / dt * eye + e)
    force_part = 0.25 * dt**2 * (rkr + matmul(rcr, 2.0 / dt * eye + e))
    tol = np.maximum(0.25 * acc_tol * dt**2, ROUNDOFF * np.abs(zp))
    # ---- Newton-Raphson on g(z) (newton() of observer.trapezoidal)
    last_z = zp.copy()
    last_q, last_qd, last_c, last_r = empty_state
    last_lu, last_piv, last_lower = f_lu, f_piv, f_lower
    last_mbar = np.zeros((ni, ni))
    x = zp.copy()
    previous = np.inf
    observed = -1.0
    converged = False
    for it in range(1, max_iter + 1):
        counts[5] = it
        # residual(x): the trial point's kinematics
        counts[0] += 1
        w, delta = _velocities(x, zhat, dt, k1, c1, c2, d0, use_c2, lu_l, piv_l)
        if has_first and np.array_equal(x, zp):
            q_t, qd_t = kk.moved_velocity(cs, f_q, f_qd, f_r, w, np.zeros(ni))   # q_t = f_q (dz = 0)
            c_t = kk.acceleration_offset(cs, q_t, qd_t, drive_acc, f_lu, f_piv, f_lower)
            r_t, lu_t, piv_t, lower_t = f_r, f_lu, f_piv, f_lower
        else:
            counts[2] += 1
            status, pit, nfac, q_t, qd_t, c_t, r_t, lu_t, piv_t, lower_t, pres = kk.kinematics(
                cs, q_guess, x, w, drive, drive_rate, drive_acc, l_lu, l_piv, l_lower, has_last, pos_tol,
                pos_max_iter)
            counts[4] += nfac
            if status != kk.CONVERGED:
                code = POSITION_FAILED if status == kk.NOT_CONVERGED else SINGULAR_PHI
                return (code, counts, x, x, x, x, q_t, qd_t, c_t, r_t, l_lu, l_piv, l_lower, has_last, pres, observed)
            counts[3] += pit
            l_lu, l_piv, l_lower, has_last = lu_t, piv_t, lower_t, True
        dw = 2.0 / dt * w - what
        mbar, qbar = kk.project(cs, r_t, c_t, applied_forces(cs, inputs, q_t, qd_t))
        res = matvec(mbar, dw) - qbar
        if m:
            res = res + matvec(mbar, matvec(k2, delta))
        res = 0.25 * dt**2 * res
        last_z, last_q, last_qd, last_c, last_r = x.copy(), q_t, qd_t, c_t, r_t
        last_lu, last_piv, last_lower, last_mbar = lu_t, piv_t, lower_t, mbar
        # solve(-res) with the tangent of Eq. (20) at this trial point's Mbar
        counts[1] += 1
        lu, piv, ok = lu_factor(mbar + matmul(mbar, gain_part) + force_part)
        if not ok:
            return (SINGULAR_TANGENT, counts, x, x, x, x, last_q, last_qd, last_c, last_r, l_lu, l_piv, l_lower,
                    has_last, np.zeros(0), observed)
        dx = lu_solve(lu, piv, -res)
        if not np.all(np.isfinite(dx)):
            break
        x = x + dx
        size = np.max(np.abs(dx) / tol)
        verdict, rate = _newton_verdict(it, size, previous, first_theta, contraction)
        if rate >= 0.0:
            observed = rate
        if verdict == newton_rule.CONVERGED:
            converged = True
            break
        if verdict == newton_rule.STALLED:
            break
        previous = size
    if not converged:
        return (STALLED, counts, x, x, x, x, last_q, last_qd, last_c, last_r, l_lu, l_piv, l_lower, has_last,
                np.zeros(0), observed)
    # ---- the end of the step
    w, delta = _velocities(x, zhat, dt, k1, c1, c2, d0, use_c2, lu_l, piv_l)
    dw = 2.0 / dt * w - what
    q_new, qd_new = kk.moved_velocity(cs, last_q, last_qd, last_r, w, x - last_z)
    c_new = kk.acceleration_offset(cs, q_new, qd_new, drive_acc, last_lu, last_piv, last_lower)
    if not (np.all(np.isfinite(q_new)) and np.all(np.isfinite(w))):
        return (NON_FINITE, counts, x, x, x, x, q_new, qd_new, c_new, last_r, l_lu, l_piv, l_lower, has_last,
                np.zeros(0), observed)
    zd = w - matvec(k1, delta) if m else w
    return (CONVERGED, counts, x, zd, w, dw, q_new, qd_new, c_new, last_r, l_lu, l_piv, l_lower, has_last,
            np.concatenate((last_lu, last_piv.astype(np.float64), last_lower)), observed)


@njit(cache=True)
def model_step_into(cs, t, dt, drive, drive_rate, drive_acc, inputs, q_s, qd_s, c_s, r_s, z_s, zd_s, dw_s, dw_step,
                    rkr, rcr, l_lu, l_piv, l_lower, has_last, acc_tol, max_iter, contraction, pos_tol, pos_max_iter,
                    first_theta, i, rec_z, rec_zd, rec_zdd, rec_q, rec_qd, rec_c, rec_r, s_lu, s_piv, s_lower):
    """The model's step from ``t - dt`` (no Kalman terms, ``w = zd``) as :func:`step_kernel`
    makes it, with its results written in place instead of returned (a run of model steps,
    :meth:`observer.integrator.TrapezoidalIntegrator.advance`).

    Where the step converged: row ``i`` of ``rec_*`` takes its ``z, zd, dw`` and ``q, qd, c, R``;
    ``s_lu, s_piv, s_lower`` its state's factorization of ``Phi_d``; ``l_lu, l_piv, l_lower``
    the kinematics' last factorization, if the step made one. Nothing is written otherwise.

    Returns
    -------
    status, counts (those of :func:`step_kernel`), the contraction Newton observed (-1: none),
    and whether the kinematics now have a last factorization
    """
    ni = z_s.size
    no = ni < 0                     # a run-time False (a literal would compile step_kernel again)
    none_k, none_c = np.zeros((ni, 0)), np.zeros((0, ni))
    out = step_kernel(cs, t, dt, drive, drive_rate, drive_acc, inputs, q_s, qd_s, c_s, r_s, z_s, zd_s, zd_s, dw_s,
                      dw_step, none_k, none_k, none_c, none_c, no, np.zeros(0), rkr, rcr,
                      no, q_s, qd_s, r_s, l_lu, l_piv, l_lower, l_lu, l_piv, l_lower, has_last,
                      acc_tol, max_iter, contraction, pos_tol, pos_max_iter, first_theta)
    status, counts, z, zd, _, dw, q, qd, c, r, lu, piv, lower, have, extra, observed = out
    if status != CONVERGED:
        return status, counts, observed, has_last
    rec_z[i], rec_zd[i], rec_zdd[i] = z, zd, dw
    rec_q[i], rec_qd[i], rec_c[i], rec_r[i] = q, qd, c, r
    l_lu[:], l_piv[:], l_lower[:] = lu, piv, lower
    nlu, npiv = s_lu.size, s_piv.size
    s_lu[:] = extra[:nlu]
    for k in range(npiv):
        s_piv[k] = np.int64(extra[nlu + k])
    s_lower[:] = extra[nlu + npiv:]
    return status, counts, observed, have


def warm_up_step(cs, q, qd, c, r, z, drive, inputs, factor) -> None:
    """Run :func:`step_kernel` once (a model step of 1 ms from ``q``, zero inputs) to compile it."""
    ni = r.shape[1]
    zeros, eye = np.zeros(ni), np.eye(ni)
    no = np.zeros((ni, 0))
    step_kernel(cs, 0.0, 1e-3, drive, drive, drive, inputs, q, qd, c, r, z, zeros, zeros, zeros, zeros,
                no, no, np.zeros((0, ni)), np.zeros((0, ni)), False, np.zeros(0), eye, eye,
                False, q, qd, r, factor.lu, factor.piv, factor.lower, factor.lu, factor.piv, factor.lower, False,
                DEFAULT_ACCELERATION_TOL, 1, CONTRACTION_LIMIT, 1e-11, 1, 0.5)
    records = [np.zeros((1,) + np.shape(x)) for x in (z, z, z, q, qd, c, r)]
    lu, piv, lower = factor.lu.copy(), factor.piv.copy(), factor.lower.copy()
    model_step_into(cs, 0.0, 1e-3, drive, drive, drive, inputs, q, qd, c, r, z, zeros, zeros, zeros, eye, eye,
                    lu, piv, lower, False, DEFAULT_ACCELERATION_TOL, 1, CONTRACTION_LIMIT, 1e-11, 1, 0.5,
                    0, *records, lu.copy(), piv.copy(), lower.copy())
