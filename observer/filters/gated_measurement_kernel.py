"""The measurement part of an EKF update in one compiled call (the compiled path): continuous
(:func:`gated_measurement`) and discrete (:func:`gated_discrete_measurement`).

What :meth:`observer.filters.ekf.EKFObserver._update` does between the sensors' stack and
the trapezoidal step, with :func:`observer.filters.filter_interface.innovation`,
:meth:`~observer.sensors.measurement.StackedMeasurement.rows` and
:func:`observer.filters.riccati_kernels.measurement_step`, in the same order. With
``C = [C1 C2]`` over the channels of the sample and ``P- = F P F^T + Q_d``::

    present      the channels with a finite value
    nu = y - h,  S = C P- C^T + R_d,  standardized = nu / sqrt(diag S)     over ``present``
    accepted     |standardized| <= bound           (bound = inf: no gate)
    nis          nu_A^T S_AA^{-1} nu_A             over the accepted channels A (LU solve)
    P, K, s      measurement_step over the used channels U = present[A], Xi = R_d,UU dt,
                 Delta = h_U - y_U
    d0           h_U - C1_U z- - C2_U w- - y_U     (:class:`~observer.trapezoidal.Correction`)

Tests hold the compiled observer equal to the reference (``tests/test_compiled_kinematics.py``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

import observer.kernel_cache  # noqa: F401  (the stamp over every kernel source, before the first njit)
from observer.filters.riccati_kernels import measurement_step
from observer.natural.compiled.dense_kernels import (
    cholesky_solve_matrix, lu_factor, lu_solve, matmul, matvec, take_rows,
)


@njit(cache=True)
def _dot(x, y):
    """``x . y`` by a loop (a vector ``@`` costs its own compilation of BLAS's dot)."""
    out = 0.0
    for i in range(x.size):
        out += x[i] * y[i]
    return out


@njit(cache=True)
def _present(y):
    """The indices of the finite channels of ``y``."""
    count = 0
    for i in range(y.size):
        if np.isfinite(y[i]):
            count += 1
    present = np.empty(count, dtype=np.int64)
    count = 0
    for i in range(y.size):
        if np.isfinite(y[i]):
            present[count] = i
            count += 1
    return present


@njit(cache=True)
def _gate(y, h, s, present, bound):
    """``nu = y - h``, ``nu / sqrt(diag S)`` and the gate over the ``present`` channels; returns
    ``nu, standardized, accepted`` and the accepted ones as positions in ``present`` and as channels."""
    count = present.size
    nu, standardized = np.empty(count), np.empty(count)
    accepted = np.empty(count, dtype=np.bool_)
    n_acc = 0
    for a in range(count):
        nu[a] = y[present[a]] - h[present[a]]
        standardized[a] = nu[a] / math.sqrt(s[a, a])
        accepted[a] = abs(standardized[a]) <= bound
        n_acc += accepted[a]
    acc, used = np.empty(n_acc, dtype=np.int64), np.empty(n_acc, dtype=np.int64)
    n_acc = 0
    for a in range(count):
        if accepted[a]:
            acc[n_acc], used[n_acc] = a, present[a]
            n_acc += 1
    return nu, standardized, accepted, acc, used


@njit(cache=True)
def _block(m, index):
    out = np.empty((index.size, index.size))
    for a in range(index.size):
        for b in range(index.size):
            out[a, b] = m[index[a], index[b]]
    return out


@njit(cache=True)
def gated_measurement(p, p_minus, f, q_d, y, h, c1, c2, use_c2, r_d, z_pred, w_pred, bound, dt,
                      max_gain_step, max_rate, max_acceleration, max_coupling):
    """The innovation, its gate and the Riccati step of one update (module docstring).

    ``c1``, ``c2``: ``dh/dz``, ``dh/dw`` of every channel of the sample (``c2`` read if
    ``use_c2``), ``r_d`` their per-sample covariance, ``z_pred``, ``w_pred`` the prediction.

    Returns
    -------
    present, nu, s, standardized, accepted, nis
        The innovation over the present channels (:class:`~observer.filters.filter_interface.Innovation`).
    used
        The channels used (indices into the sample).
    p_new, gain, scale, d0, ok
        As :func:`~observer.filters.riccati_kernels.measurement_step` over the used
        channels, and ``d0`` there (``ok`` False: a covariance was not positive definite).
    """
    m, nz = y.size, z_pred.size
    present = _present(y)
    c = np.zeros((m, 2 * nz))
    c[:, :nz] = c1
    if use_c2:
        c[:, nz:] = c2
    cp = take_rows(c, present)
    s = matmul(cp, np.ascontiguousarray(matmul(cp, p_minus).T)) + _block(r_d, present)   # C P- C^T + R_d
    nu, standardized, accepted, acc, used = _gate(y, h, s, present, bound)
    n_acc = acc.size
    nis = 0.0
    if n_acc:
        nu_a = np.empty(n_acc)
        for a in range(n_acc):
            nu_a[a] = nu[acc[a]]
        lu, piv, ok = lu_factor(_block(s, acc))
        if ok:
            nis = _dot(nu_a, lu_solve(lu, piv, nu_a))
        else:
            nis = np.inf
    cu, c2u = take_rows(c, used), take_rows(c2, used) if use_c2 else np.zeros((n_acc, nz))
    c1u = take_rows(c1, used)
    delta = np.empty(n_acc)
    d0 = np.empty(n_acc)
    for a in range(n_acc):
        delta[a] = h[used[a]] - y[used[a]]
    for a in range(n_acc):
        acc_d = h[used[a]]
        acc_d -= _dot(c1u[a], z_pred)
        d0[a] = acc_d - y[used[a]]
        if use_c2:
            d0[a] -= _dot(c2u[a], w_pred)
    if n_acc == 0:
        return present, nu, s, standardized, accepted, nis, used, p_minus.copy(), np.zeros((p.shape[0], 0)), \
            1.0, d0, True
    xi = _block(r_d, used) * dt
    p_new, gain, scale, ok = measurement_step(p, f, q_d, cu, xi, delta, c2u, use_c2, nz, dt, max_gain_step,
                                              max_rate, max_acceleration, max_coupling)
    return present, nu, s, standardized, accepted, nis, used, p_new, gain, scale, d0, ok


@njit(cache=True)
def gated_discrete_measurement(p_minus, y, h, c, r_d, bound):
    """A discrete update's innovation, gate and Kalman update (the discrete observer's,
    :meth:`~observer.filters.ekf.EKFObserver._discrete_update`), in the same order::

        S = C P- C^T + R_d over the present channels, nu = y - h, standardized, accepted, nis
        K = P- C_U^T S_UU^{-1},   dx = K (y_U - h_U),
        P = (I - K C_U) P- (I - K C_U)^T + K R_UU K^T           (Joseph form)

    over the used channels U; ``c`` is C of every channel of the sample (state size columns).

    Returns
    -------
    present, nu, s, standardized, accepted, nis, used, gain, dx, p_update, ok
        ``ok`` False: ``S_UU`` is not positive definite.
    """
    size = p_minus.shape[0]
    present = _present(y)
    cp = take_rows(c, present)
    pc = np.ascontiguousarray(matmul(cp, p_minus).T)                   # P- C^T (P- symmetric)
    s = matmul(cp, pc) + _block(r_d, present)
    nu, standardized, accepted, acc, used = _gate(y, h, s, present, bound)
    n_acc = acc.size
    nis = 0.0
    gain, dx, p_update = np.zeros((size, n_acc)), np.zeros(size), p_minus.copy()
    if n_acc == 0:
        return present, nu, s, standardized, accepted, nis, used, gain, dx, p_update, True
    s_aa = _block(s, acc)
    nu_a = np.empty(n_acc)
    for a in range(n_acc):
        nu_a[a] = nu[acc[a]]
    lu, piv, ok = lu_factor(s_aa)
    nis = _dot(nu_a, lu_solve(lu, piv, nu_a)) if ok else np.inf
    cu = take_rows(c, used)
    kt, ok = cholesky_solve_matrix(s_aa, np.ascontiguousarray(matmul(cu, p_minus)))     # S^-1 C P- = K^T
    if not ok:
        return present, nu, s, standardized, accepted, nis, used, gain, dx, p_update, False
    gain = np.ascontiguousarray(kt.T)
    dx = matvec(gain, nu_a)
    ikc = np.eye(size) - matmul(gain, cu)
    p_update = ikc @ p_minus @ np.ascontiguousarray(ikc.T) + gain @ _block(r_d, used) @ kt
    return present, nu, s, standardized, accepted, nis, used, gain, dx, p_update, True
