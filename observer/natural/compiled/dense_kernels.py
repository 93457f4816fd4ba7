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
    """``A^{-1} B`` for the columns of B."""
    out = np.empty_like(b)
    for col in range(b.shape[1]):
        out[:, col] = lu_solve(lu, piv, np.ascontiguousarray(b[:, col]))
    return out


@njit(cache=True)
def cholesky_solve(a, b):
    """``A^{-1} b`` for symmetric positive-definite A (upper Cholesky factor); returns ``x, ok``."""
    n = a.shape[0]
    u = np.zeros((n, n))
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= u[k, j] * u[k, j]
        if not s > 0.0:
            return np.zeros(n), False
        d = math.sqrt(s)
        u[j, j] = d
        for i in range(j + 1, n):
            s = a[j, i]
            for k in range(j):
                s -= u[k, j] * u[k, i]
            u[j, i] = s / d
    x = b.copy()
    for i in range(n):          # U^T y = b
        acc = x[i]
        for k in range(i):
            acc -= u[k, i] * x[k]
        x[i] = acc / u[i, i]
    for i in range(n - 1, -1, -1):   # U x = y
        acc = x[i]
        for k in range(i + 1, n):
            acc -= u[i, k] * x[k]
        x[i] = acc / u[i, i]
    return x, True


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
