"""Compiled matrix-R kinematics (paper Eqs. 3-6) on :class:`~observer.natural.compiled.layout.SystemArrays`.

The algorithms of :class:`observer.natural.matrix_r.MatrixR`, step for step, so that the
two agree to rounding:

* :func:`solve_position`: Newton-Raphson on ``Phi(q, t) = 0`` for the dependent
  coordinates at fixed z, starting with a given factorization (modified Newton) and
  factoring anew whenever an iteration contracts the residual by less than a factor 4;
* :func:`velocity_problem`: ``R[id] = -Phi_d^{-1} Phi_z``, ``S[id] = -Phi_d^{-1} Phi_t``,
  ``qd = R zd + S`` (Eq. 4), with the factorization of ``Phi_d`` at q;
* :func:`acceleration_offset`: ``c[id] = -Phi_d^{-1} (dPhi_q/dt qd + Phi_tt)`` (Eq. 5);
* :func:`project`: ``Mbar = R^T M R``, ``Qbar = R^T (Q - M c)`` (Eq. 6) with M sparse.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from observer.natural.compiled.dense_kernels import cholesky_factor_solve, cholesky_lower, matmul
from observer.natural.compiled.force_kernels import applied_forces
from observer.natural.compiled.constraint_kernels import (
    acceleration_term, factor_blocks, phi, phi_q, seed_angles, solve_blocks, solve_blocks_vector,
)

#: solve_position's status codes
CONVERGED, NOT_CONVERGED, SINGULAR = 0, 1, 2

#: the velocity problem solves its right-hand sides in a multiple of this many columns
#: (eight doubles, one AVX-512 register): on the car 15 -> 16 columns took its block
#: solve from 14.0 to 10.4 us (in-loop, one-off timing; the same values to the bit)
RHS_WIDTH = 8


@njit(cache=True)
def solve_position(sa, q_guess, z, drive, lu, piv, lower, have_factor, tol, max_iter):
    """``q`` with ``q[iz] = z`` and ``Phi(q, t) = 0`` (module docstring).

    ``lu, piv, lower``: the factorization to start with (used only if ``have_factor``);
    it is not changed (a refactorization goes to copies).

    Returns
    -------
    status, iterations, factorizations, q, phi at q (for the error message)
    """
    id, iz, n = sa.id, sa.iz, sa.n
    q = q_guess.copy()
    for k in range(iz.size):
        q[iz[k]] = z[k]
    seed_angles(sa, q)
    m, nd = id.size, id.size
    res = np.empty(m)
    jac = np.empty((m, n))
    flu, fpiv, flower = lu, piv, lower
    factored = have_factor
    own = False
    factorizations = 0
    previous = np.inf
    for it in range(max_iter + 1):
        phi(sa, q, drive, res)
        err = 0.0
        finite = True
        for k in range(m):
            v = abs(res[k])
            if not np.isfinite(v):
                finite = False
            elif v > err:
                err = v
        if finite and err < tol:
            return CONVERGED, it, factorizations, q, res
        if not finite or it == max_iter:
            break
        if err > 0.25 * previous:
            factored = False      # poor contraction: full Newton from here on
        if not factored:
            if not own:
                flu, fpiv, flower = lu.copy(), piv.copy(), lower.copy()
                own = True
            phi_q(sa, q, jac)
            factorizations += 1
            if factor_blocks(sa, jac, flu, fpiv, flower) >= 0:
                return SINGULAR, it, factorizations, q, res
            factored = True
        dx = solve_blocks_vector(sa, flu, fpiv, flower, -res)
        for k in range(nd):
            q[id[k]] += dx[k]
        previous = err
    return NOT_CONVERGED, max_iter, factorizations, q, res


@njit(cache=True)
def velocity_problem(sa, q, zd, drive_rate, lu, piv, lower):
    """Factor ``Phi_d`` at q into ``lu, piv, lower``; R and ``qd = R zd + S`` (Eq. 4).

    Returns
    -------
    singular pivot (-1 if none), R (n, n_i), qd
    """
    driver_rows, id, iz, n = sa.driver_rows, sa.id, sa.iz, sa.n
    n, ni, nd = n, iz.size, id.size
    jac = np.empty((nd, n))
    phi_q(sa, q, jac)
    r = np.zeros((n, ni))
    qd = np.zeros(n)
    bad = factor_blocks(sa, jac, lu, piv, lower)
    if bad >= 0:
        return bad, r, qd
    # the n_i + 1 right-hand sides in a multiple of RHS_WIDTH columns (the rest zero): the
    # solve's row operations then run without a scalar remainder (each column sees the same
    # operations either way)
    width = -(-(ni + 1) // RHS_WIDTH) * RHS_WIDTH
    rhs = np.zeros((nd, width))
    for k in range(nd):
        for j in range(ni):
            rhs[k, j] = -jac[k, iz[j]]
    for k in range(driver_rows.size):
        rhs[driver_rows[k], ni] = drive_rate[k]      # -Phi_t = +df/dt
    sol = np.empty((nd, width))
    solve_blocks(sa, lu, piv, lower, rhs, sol)
    for j in range(ni):
        r[iz[j], j] = 1.0
    for k in range(nd):
        for j in range(ni):
            r[id[k], j] = sol[k, j]
    for i in range(n):
        acc = 0.0
        for j in range(ni):
            acc += r[i, j] * zd[j]
        qd[i] = acc
    for k in range(nd):
        qd[id[k]] += sol[k, ni]
    return -1, r, qd


@njit(cache=True)
def acceleration_offset(sa, q, qd, drive_acc, lu, piv, lower):
    """``c`` of Eq. (5): zero on ``iz``, ``-Phi_d^{-1} (dPhi_q/dt qd + Phi_tt)`` on ``id``."""
    id, n = sa.id, sa.n
    nd = id.size
    term = np.empty(nd)
    acceleration_term(sa, q, qd, drive_acc, term)
    sol = solve_blocks_vector(sa, lu, piv, lower, -term)
    c = np.zeros(n)
    for k in range(nd):
        c[id[k]] = sol[k]
    return c


@njit(cache=True)
def moved_velocity(sa, q, qd, r, zd, dz):
    """``with_velocity``: ``q + R dz`` and ``qd + R (zd - qd[iz])`` at the same R and S."""
    iz, n = sa.iz, sa.n
    n, ni = n, iz.size
    q_new = q.copy()
    qd_new = qd.copy()
    for i in range(n):
        a, b = 0.0, 0.0
        for j in range(ni):
            a += r[i, j] * dz[j]
            b += r[i, j] * (zd[j] - qd[iz[j]])
        q_new[i] += a
        qd_new[i] += b
    return q_new, qd_new


@njit(cache=True)
def mass_times_vector(sa, x):
    """``M x`` (M in compressed sparse rows)."""
    mass_idx, mass_ptr, mass_val, n = sa.mass_idx, sa.mass_ptr, sa.mass_val, sa.n
    out = np.zeros(n)
    for i in range(n):
        acc = 0.0
        for t in range(mass_ptr[i], mass_ptr[i + 1]):
            acc += mass_val[t] * x[mass_idx[t]]
        out[i] = acc
    return out


@njit(cache=True)
def mass_times_matrix(sa, x):
    """``M X`` for the columns of X."""
    mass_idx, mass_ptr, mass_val, n = sa.mass_idx, sa.mass_ptr, sa.mass_val, sa.n
    ncol = x.shape[1]
    out = np.zeros((n, ncol))
    for i in range(n):
        for t in range(mass_ptr[i], mass_ptr[i + 1]):
            j, v = mass_idx[t], mass_val[t]
            for col in range(ncol):
                out[i, col] += v * x[j, col]
    return out


@njit(cache=True)
def project(sa, r, c, qforce):
    """Eq. (6): ``Mbar = R^T M R`` and ``Qbar = R^T (Q - M c)``."""
    mbar = matmul(np.ascontiguousarray(r.T), mass_times_matrix(sa, r))    # the zeros of R skipped
    return mbar, projected_forces(sa, r, c, qforce)


@njit(cache=True)
def projected_forces(sa, r, c, qforce):
    """``Qbar = R^T (Q - M c)`` of Eq. (6) alone (R, and so Mbar, unchanged)."""
    mc = mass_times_vector(sa, c)
    n, ni = r.shape
    qbar = np.zeros(ni)
    for i in range(n):
        f = qforce[i] - mc[i]
        for a in range(ni):
            ria = r[i, a]
            if ria != 0.0:
                qbar[a] += ria * f
    return qbar


@njit(cache=True)
def positions_and_velocities(sa, q_guess, z, zd, drive, drive_rate, lu, piv, lower, have_factor, tol, max_iter):
    """The position and velocity problems at ``(z, zd, t)``: :func:`kinematics` without ``c``.

    Returns ``status, position iterations, factorizations, q, qd, R``, the new
    factorization ``lu, piv, lower`` at q and the last position residual ``res``.
    """
    status, it, factorizations, q, res = solve_position(sa, q_guess, z, drive, lu, piv, lower, have_factor,
                                                         tol, max_iter)
    new_lu, new_piv, new_lower = np.empty_like(lu), np.empty_like(piv), np.empty_like(lower)
    if status != CONVERGED:
        return status, it, factorizations, q, np.zeros(sa.n), np.zeros((sa.n, sa.iz.size)), \
            new_lu, new_piv, new_lower, res
    bad, r, qd = velocity_problem(sa, q, zd, drive_rate, new_lu, new_piv, new_lower)
    if bad >= 0:
        return SINGULAR, it, factorizations + 1, q, qd, r, new_lu, new_piv, new_lower, res
    return CONVERGED, it, factorizations + 1, q, qd, r, new_lu, new_piv, new_lower, res


@njit(cache=True)
def kinematics(sa, q_guess, z, zd, drive, drive_rate, drive_acc, lu, piv, lower, have_factor, tol, max_iter):
    """Position, velocity and acceleration problems at ``(z, zd, t)``, as :meth:`MatrixR.kinematics`.

    ``lu, piv, lower``: the last converged factorization (the position problem starts
    from it). Returns ``status, position iterations, factorizations, q, qd, c, R`` and the
    new factorization ``lu, piv, lower`` at q (status :data:`SINGULAR` for a singular
    ``Phi_d`` at q; then ``res`` is empty), and the last position residual ``res``.
    """
    status, it, factorizations, q, qd, r, new_lu, new_piv, new_lower, res = positions_and_velocities(
        sa, q_guess, z, zd, drive, drive_rate, lu, piv, lower, have_factor, tol, max_iter)
    if status != CONVERGED:
        return status, it, factorizations, q, qd, np.zeros(sa.n), r, new_lu, new_piv, new_lower, res
    c = acceleration_offset(sa, q, qd, drive_acc, new_lu, new_piv, new_lower)
    return CONVERGED, it, factorizations, q, qd, c, r, new_lu, new_piv, new_lower, res


@njit(cache=True)
def accelerations_at(sa, r, c, q, qd, inputs):
    """Eq. (6): ``zdd = Mbar^{-1} Qbar`` and Mbar; ``ok`` False where Mbar is not positive definite."""
    zdd, mbar, _, ok = _factored_accelerations_at(sa, r, c, q, qd, inputs)
    return zdd, mbar, ok


@njit(cache=True)
def _factored_accelerations_at(sa, r, c, q, qd, inputs):
    """:func:`accelerations_at` and the lower Cholesky factor of Mbar it solved with."""
    mbar, qbar = project(sa, r, c, applied_forces(sa, inputs, q, qd))
    low, ok = cholesky_lower(mbar)
    if not ok:
        return qbar.copy(), mbar, low, False
    return cholesky_factor_solve(low, np.ascontiguousarray(qbar).reshape(qbar.size, 1)).ravel(), mbar, low, True


@njit(cache=True)
def jacobian_of_accelerations(sa, q, qd, c, r, lu, piv, lower, drive_rate, drive_acc, inputs, eps, j0, j1):
    """``Mbar`` and the columns ``j0:j1`` of the forward differences ``dzdd/dz``, ``dzdd/dw``
    at a kinematic state (:meth:`observer.filters.ekf.EKFObserver._jacobian_of_f`, step for step).

    A z-column moves the configuration along R, ``q + eps R e_j``, and solves the velocity
    and acceleration problems there (no position problem); a w-column keeps q, R and the
    factorization. Returns ``mbar, dz, dw, ok`` (``dz``, ``dw``: ni x (j1 - j0)).
    """
    n, ni = sa.n, sa.iz.size
    iz = sa.iz
    w = np.empty(ni)
    for k in range(ni):
        w[k] = qd[iz[k]]
    zdd0, mbar, low, ok = _factored_accelerations_at(sa, r, c, q, qd, inputs)   # a w-column keeps R: Mbar, low
    dz, dw = np.empty((ni, j1 - j0)), np.empty((ni, j1 - j0))
    if not ok:
        return mbar, dz, dw, False
    flu, fpiv, flower = np.empty_like(lu), np.empty_like(piv), np.empty_like(lower)
    zero = np.zeros(ni)
    for j in range(j0, j1):
        moved = q + eps * r[:, j]
        bad, r_m, qd_m = velocity_problem(sa, moved, w, drive_rate, flu, fpiv, flower)
        if bad >= 0:
            return mbar, dz, dw, False
        c_m = acceleration_offset(sa, moved, qd_m, drive_acc, flu, fpiv, flower)
        zdd, _, ok = accelerations_at(sa, r_m, c_m, moved, qd_m, inputs)
        if not ok:
            return mbar, dz, dw, False
        dz[:, j - j0] = (zdd - zdd0) / eps
        e = w.copy()
        e[j] = w[j] + eps
        q_v, qd_v = moved_velocity(sa, q, qd, r, e, zero)
        c_v = acceleration_offset(sa, q, qd_v, drive_acc, lu, piv, lower)
        qbar = projected_forces(sa, r, c_v, applied_forces(sa, inputs, q, qd_v))
        zdd = cholesky_factor_solve(low, np.ascontiguousarray(qbar).reshape(ni, 1)).ravel()
        dw[:, j - j0] = (zdd - zdd0) / eps
    return mbar, dz, dw, True
