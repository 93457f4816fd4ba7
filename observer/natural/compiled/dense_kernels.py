"""Small dense factorizations in compiled code (the tangent of Eq. 20, ``I - K1 C2``, Mbar).

The same algorithms as LAPACK's unblocked ``getf2``/``getrs`` (LU with partial pivoting,
row interchanges recorded) and ``potf2``/``potrs`` (Cholesky), written out for sizes where a
call into LAPACK costs more than the arithmetic (n = 14 for the car).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def lu_factor(a):
    """``P A = L U`` of a copy of A; returns ``lu, piv, ok`` (``ok`` False at an exactly zero pivot)."""
    n = a.shape[0]
    lu = a.copy()
    piv = np.empty(n, dtype=np.int64)
    for k in range(n):
        p, big = k, abs(lu[k, k])
        for i in range(k + 1, n):
            v = abs(lu[i, k])
            if v > big:
                p, big = i, v
        piv[k] = p
        if p != k:
            for j in range(n):
                tmp = lu[k, j]
                lu[k, j] = lu[p, j]
                lu[p, j] = tmp
        pivot = lu[k, k]
        if pivot == 0.0:
            return lu, piv, False
        for i in range(k + 1, n):
            f = lu[i, k] / pivot
            lu[i, k] = f
            if f != 0.0:
                for j in range(k + 1, n):
                    lu[i, j] -= f * lu[k, j]
    return lu, piv, True


@njit(cache=True)
def lu_solve(lu, piv, b):
    """``A^{-1} b`` from :func:`lu_factor` (b a vector)."""
    n = lu.shape[0]
    x = b.copy()
    for k in range(n):
        p = piv[k]
        if p != k:
            tmp = x[k]
            x[k] = x[p]
            x[p] = tmp
    for i in range(n):
        acc = x[i]
        for j in range(i):
            acc -= lu[i, j] * x[j]
        x[i] = acc
    for i in range(n - 1, -1, -1):
        acc = x[i]
        for j in range(i + 1, n):
            acc -= lu[i, j] * x[j]
        x[i] = acc / lu[i, i]
    return x


@njit(cache=True)
def lu_solve_matrix(lu, piv, b):
    """``A^{-1} B`` for the columns of B (each entry sees the operations of :func:`lu_solve`
    in the same order)."""
    n, ncol = lu.shape[0], b.shape[1]
    x = b.copy()
    for k in range(n):
        p = piv[k]
        if p != k:
            for col in range(ncol):
                tmp = x[k, col]
                x[k, col] = x[p, col]
                x[p, col] = tmp
    substitute_rows(lu, x, True, False, True)      # L, unit diagonal
    substitute_rows(lu, x, False, False, False)    # U
    return x


@njit(cache=True)
def substitute_rows(t, x, forward, transposed, unit):
    """``x <- T^{-1} x`` in place for triangular T, row by row (the inner loops run along the
    rows of x, so that they vectorize): ``forward`` for a lower T (else upper), T read as its
    transpose if ``transposed`` (an upper ``L^T`` from a lower L), and a unit diagonal if
    ``unit``. Each entry sees ``x_i - sum_j T_ij x_j`` in the order of j, then the division."""
    n, ncol = t.shape[0], x.shape[1]
    for step in range(n):
        i = step if forward else n - 1 - step
        j0, j1 = (0, i) if forward else (i + 1, n)
        for j in range(j0, j1):
            f = t[j, i] if transposed else t[i, j]
            for col in range(ncol):
                x[i, col] -= f * x[j, col]
        if not unit:
            d = t[i, i]
            for col in range(ncol):
                x[i, col] /= d


@njit(cache=True)
def cholesky_lower(a):
    """Lower Cholesky factor of symmetric positive-definite A; ``ok`` False if it is not."""
    n = a.shape[0]
    low = np.zeros((n, n))
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= low[j, k] * low[j, k]
        if not s > 0.0:
            return low, False
        d = math.sqrt(s)
        low[j, j] = d
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s -= low[i, k] * low[j, k]
            low[i, j] = s / d
    return low, True


@njit(cache=True)
def is_positive_definite(a):
    """Whether A (symmetric, its lower triangle read) is finite and has a Cholesky factor."""
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            if not np.isfinite(a[i, j]):
                return False
    return cholesky_lower(a)[1]


@njit(cache=True)
def cholesky_solve_matrix(a, b):
    """``A^{-1} B`` for symmetric positive-definite A; ``ok`` False if it is not."""
    low, ok = cholesky_lower(a)
    if not ok:
        return b.copy(), False
    return cholesky_factor_solve(low, b), True


@njit(cache=True)
def cholesky_factor_solve(low, b):
    """``A^{-1} B`` from the lower Cholesky factor L of A: ``L^{-1}``, then ``L^{-T}``."""
    x = lower_solve(low, b)
    substitute_rows(low, x, False, True, False)
    return x


@njit(cache=True)
def lower_solve(low, b):
    """``L^{-1} B`` for lower triangular L."""
    x = b.copy()
    substitute_rows(low, x, True, False, False)
    return x


@njit(cache=True)
def cholesky_solve(a, b):
    """``A^{-1} b`` for symmetric positive-definite A and a vector b; returns ``x, ok``."""
    x, ok = cholesky_solve_matrix(a, np.ascontiguousarray(b).reshape(b.size, 1))
    return x.ravel(), ok


@njit(cache=True)
def matvec(a, x):
    """``A x`` by loops (any sizes, zero included)."""
    out = np.zeros(a.shape[0])
    for i in range(a.shape[0]):
        acc = 0.0
        for j in range(a.shape[1]):
            acc += a[i, j] * x[j]
        out[i] = acc
    return out


@njit(cache=True)
def take_rows(m, index):
    """``M[index]`` (rows, in the order of ``index``) as a new C array."""
    out = np.empty((index.size, m.shape[1]))
    for a in range(index.size):
        out[a] = m[index[a]]
    return out


@njit(cache=True)
def matmul(a, b):
    """``A B`` by loops (any sizes, zero included)."""
    n, k, m = a.shape[0], a.shape[1], b.shape[1]
    out = np.zeros((n, m))
    for i in range(n):
        for p in range(k):
            f = a[i, p]
            if f != 0.0:
                for j in range(m):
                    out[i, j] += f * b[p, j]
    return out
