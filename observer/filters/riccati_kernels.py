"""The continuous EKF's measurement step in compiled code: Riccati step, gain, correction limit.

What :meth:`observer.filters.ekf.EKFObserver._measurement` does with
:func:`observer.filters.riccati.riccati_step` and :func:`~observer.filters.riccati.kalman_gain`,
in one call, in the same order::

    for up to 4 attempts:
        P  = M(dt/2) L M(dt/2) P        M: P - P C^T (C P C^T + Xi / (s tau))^{-1} C P,   L: F P F^T + Q_d
        K  = P C^T (Xi / s)^{-1}
        excess = max(dt rho(C K) / max_gain_step, |K_z Delta|_inf / max_rate,
                     |K_w Delta|_inf / max_acceleration, rho(K_z C2) / max_coupling)
        stop if excess <= 1 + 1e-6, else s = s / excess

with ``rho`` the spectral radius, bounded first by the largest row sum (the eigenvalues
only where the bound does not decide). ``C K = C P C^T (Xi/s)^{-1}`` has the eigenvalues of
the symmetric ``L^{-1} C P C^T L^{-T}`` (``Xi/s = L L^T``): a symmetric eigenvalue problem
instead of the general one of the reference (the same radius to rounding). The symmetric
positive-definite solves go through a Cholesky factorization, as scipy's ``assume_a="pos"``
does.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

import observer.kernel_cache  # noqa: F401  (the stamp over every kernel source, before the first njit)
from observer.natural.compiled.dense_kernels import cholesky_factor_solve, cholesky_lower, lower_solve, matmul, matvec


@njit(cache=True)
def max_row_sum(m):
    """The largest absolute row sum, a bound on the spectral radius."""
    bound = 0.0
    for i in range(m.shape[0]):
        row = 0.0
        for j in range(m.shape[1]):
            row += abs(m[i, j])
        bound = max(bound, row)
    return bound


@njit(cache=True)
def gain_step_radius(cpc, xi, low, limit):
    """Spectral radius of ``C P C^T Xi^{-1}`` (``cpc = C P C^T``, ``low`` the lower Cholesky
    factor of Xi), or an upper bound of it no larger than ``limit``.

    The row-sum bound first, as the reference; then, since the eigenvalues are those of
    the pencil ``(C P C^T, Xi)`` (Xi positive definite), ``radius <= limit`` exactly when
    ``limit Xi - C P C^T`` is positive semi-definite: one Cholesky factorization decides
    it, and ``limit`` is returned as the bound. Only a radius beyond ``limit`` (the
    correction limit acts, and needs its value) takes the eigenvalue problem.
    """
    # the row-sum bound of C K first, as the reference
    ck = cholesky_factor_solve(low, np.ascontiguousarray(cpc)).T     # (Xi^{-1} C P C^T)^T = C P C^T Xi^{-1}
    bound = max_row_sum(ck)
    if bound <= limit or bound == 0.0:
        return bound
    if limit > 0.0 and limit < np.inf and cholesky_lower(_symmetric(limit * xi - cpc))[1]:
        return limit
    m = lower_solve(low, np.ascontiguousarray(lower_solve(low, np.ascontiguousarray(cpc)).T))
    return min(bound, np.max(np.abs(np.linalg.eigvalsh(_symmetric(m)))))


@njit(cache=True)
def _symmetric(m):
    return np.ascontiguousarray(0.5 * (m + m.T))


@njit(cache=True)
def measurement_flow(p, c, xi, tau):
    """Exact solution of ``dP/dt = -P C^T Xi^{-1} C P`` over ``tau``; ``ok`` False if S is not SPD.

    ``P - P C^T S^{-1} C P`` with ``S = C P C^T + Xi / tau = L L^T`` as ``P - H^T H``,
    ``H = L^{-1} C P`` (P symmetric): the products with C skip its zeros (the paper's C
    selects coordinates), and ``H^T H`` is formed along the rows of H.
    """
    g = matmul(c, p)                                   # C P
    s = matmul(c, np.ascontiguousarray(g.T)) + xi / tau
    low, ok = cholesky_lower(s)
    if not ok:
        return p.copy(), False
    h = lower_solve(low, g)
    n = p.shape[0]
    hth = np.zeros((n, n))
    for k in range(h.shape[0]):            # H^T H by rows of H: the inner loop runs along a row
        for i in range(n):
            f = h[k, i]
            for j in range(n):
                hth[i, j] += f * h[k, j]
    out = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            out[i, j] = 0.5 * (p[i, j] + p[j, i]) - hth[i, j]
    return out, True


@njit(cache=True)
def spectral_radius(m, limit):
    """``max |eig(m)|``, or its largest-row-sum bound where the bound is within ``limit``."""
    if m.size == 0:
        return 0.0
    bound = max_row_sum(m)
    if bound <= limit or bound == 0.0:
        return bound
    return min(bound, np.max(np.abs(np.linalg.eigvals(m.astype(np.complex128)))))


@njit(cache=True)
def measurement_step(p, f, q_d, c, xi, delta, c2, use_c2, nz, dt, max_gain_step, max_rate, max_acceleration,
                     max_coupling):
    """The Riccati step, the gain and the correction limit (module docstring).

    ``c`` the used channels' rows of ``C`` (m x state size), ``xi = R_d dt``, ``delta =
    h(x-) - y``, ``c2`` their ``dh/dw`` (used if ``use_c2``), ``nz`` the number of positions.

    Returns
    -------
    p_new, gain, scale, ok (False: a covariance was not positive definite)
    """
    scale = 1.0
    p_new, gain = p.copy(), np.zeros((p.shape[0], c.shape[0]))
    ft = np.ascontiguousarray(f.T)
    for attempt in range(4):
        xs = xi / scale
        q, ok = measurement_flow(p, c, xs, 0.5 * dt)
        if not ok:
            return p_new, gain, scale, False
        q = _symmetric(f @ q @ ft + q_d)
        p_new, ok = measurement_flow(q, c, xs, 0.5 * dt)
        if not ok:
            return p_new, gain, scale, False
        cp = matmul(c, p_new)
        low, ok = cholesky_lower(xs)
        if not ok:
            return p_new, gain, scale, False
        kt = cholesky_factor_solve(low, cp)
        gain = np.ascontiguousarray(kt.T)
        kz, kw = np.ascontiguousarray(gain[:nz]), np.ascontiguousarray(gain[nz:2 * nz])
        cpc = matmul(c, np.ascontiguousarray(cp.T))
        excess = max(dt * gain_step_radius(cpc, xs, low, max_gain_step / dt) / max_gain_step,
                     np.max(np.abs(matvec(kz, delta))) / max_rate if delta.size else 0.0,
                     np.max(np.abs(matvec(kw, delta))) / max_acceleration if delta.size else 0.0)
        if use_c2:
            excess = max(excess, spectral_radius(np.ascontiguousarray(kz) @ c2, max_coupling) / max_coupling)
        if excess <= 1.0 + 1e-6 or attempt == 3:
            break
        scale /= excess
    return p_new, gain, scale, True
