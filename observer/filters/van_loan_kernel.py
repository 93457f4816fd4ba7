"""The Lyapunov flow over a step, ``F = exp(A tau)`` and ``Q_d = int_0^tau exp(A s) Theta exp(A^T s) ds``,
in compiled code (the EKF's refresh on the compiled path).

:class:`~observer.filters.riccati.LyapunovTransition` takes both from the exponential of
Van Loan's block matrix, of size 4 n_i. Here the pair ``(F_h, Q_h)`` is taken at a small
``h = tau / 2^s`` and doubled ``s`` times::

    start (h, with |A|_1 h <= 1/5):
        F_h = sum_k G_k,       G_0 = I,         G_k = (h / k) A G_{k-1}
        Q_h = sum_k T_k,       T_0 = h Theta,   T_k = h / (k + 1) (A T_{k-1} + (A T_{k-1})^T)
    doubling (the flow over 2h is the flow over h twice):
        Q_2h = Q_h + F_h Q_h F_h^T,     F_2h = F_h F_h

``T_k = h^{k+1} / (k+1)! L^k(Theta)`` with ``L(X) = A X + X A^T`` is the Taylor series of
``int_0^h exp(A s) Theta exp(A^T s) ds``; both series stop where a term is below 1e-17 of the
sum (with ``|A h| <= 1/5`` and ``|L h| <= 2/5``: 11 and 13 terms at most, the truncation
below rounding). Every product is of size 2 n_i, three per doubling, instead of 4 n_i: on
the car (9 doublings) 53 + 35 us against 161 us for the block exponential (one-off timing).
``tests/test_riccati.py`` holds the result against Van Loan's.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

import observer.kernel_cache  # noqa: F401  (the stamp over every kernel source, before the first njit)
from observer.filters.riccati_kernels import max_row_sum

#: the largest |A|_1 h of the series' start
START_NORM = 0.2


@njit(cache=True)
def _max_abs(a):
    out = 0.0
    for v in a.flat:
        out = max(out, abs(v))
    return out


@njit(cache=True)
def transition_start(a, theta, tau):
    """``(F_h, Q_h, s)``: the pair at ``h = tau / 2^s`` (module docstring), ``s`` the doublings to make."""
    n = a.shape[0]
    norm = max_row_sum(a.T) * tau     # |A|_1 tau (a.T as the gain limit passes it: one compilation)
    s = 0 if norm <= START_NORM else int(math.ceil(math.log2(norm / START_NORM)))
    h = tau / 2.0**s
    a = np.ascontiguousarray(a)
    f = np.eye(n)
    g = np.eye(n)
    for k in range(1, 40):
        g = (h / k) * (a @ g)
        f += g
        if _max_abs(g) <= 1e-17 * _max_abs(f):
            break
    t = h * np.ascontiguousarray(theta)
    q = t.copy()
    for k in range(1, 40):
        at = a @ t
        t = (h / (k + 1)) * (at + at.T)
        q += t
        if _max_abs(t) <= 1e-17 * _max_abs(q):
            break
    return f, q, s


@njit(cache=True)
def transition_doublings(f, q, s):
    """``(F, Q_d)`` after ``s`` doublings of the pair ``(F_h, Q_h)``; Q_d symmetrized."""
    f, q = np.ascontiguousarray(f), np.ascontiguousarray(q)
    for _ in range(s):
        q = q + f @ q @ np.ascontiguousarray(f.T)
        f = f @ f
    return f, np.ascontiguousarray(0.5 * (q + q.T))


@njit(cache=True)
def lyapunov_transition(a, theta, tau):
    """``(F, Q_d)`` over ``tau``: :func:`transition_start`, then its doublings."""
    f, q, s = transition_start(a, theta, tau)
    return transition_doublings(f, q, s)
