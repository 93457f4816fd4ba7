"""Compiled constraint equations and the block LU of ``Phi_d`` (numba, cached on disk).

The same equations as :mod:`observer.natural.constraints`, on the arrays of
:class:`~observer.natural.compiled.layout.SystemArrays` (``sa``):

* quadratic rows in factored form (:mod:`observer.natural.compiled.layout`):
  ``Phi_k = sum f (a . b) + sum 1/2 v q_i q_j + offset_k - f_k(t)``; for each term
  ``(c, s)`` of a, ``Phi_q[k, s:s+3] += f c b`` (and the same for b), ``Phi_q[k, i] += v q_j``
  per scalar term; ``dPhi_q/dt qd + Phi_tt = sum 2 f (da/dt . db/dt) + sum v qd_i qd_j - f''_k``;
* angle rows: ``Phi = (u.a) sin(theta) + (u.b) cos(theta)``, its gradient
  ``(a s + b c)^T U + (u s)^T A + (u c)^T B`` plus ``(u.a) c - (u.b) s`` on theta, and
  ``qd^T Phi_qq qd`` (the formula of :meth:`~observer.natural.constraints.AngleConstraints.acceleration_term`);
* ``Phi_d`` factored block by block in the block triangular order
  (:mod:`observer.natural.block_triangular`): a dense LU with partial pivoting of each
  diagonal block, the couplings below them kept as entries; solved by block forward
  substitution. A factorization is ``(lu, piv, lower)``: the blocks' LU, their pivots and
  the coupling values of the same matrix.

``drive`` holds ``f_k(t)`` (or its first or second derivative) of each driver row, in the
order of ``sa.driver_rows``.

``phi``, ``phi_q`` and ``acceleration_term`` evaluate every expression once
(:func:`expressions_at`) and read the dot products' factors from that table; the gradient's
small helper is inlined into ``phi_q`` (``inline='always'``). A compiled call that takes
arrays passes each of them with a reference count: one call per expression cost about 7 us
of ``phi``'s 9.5 (2.5 us now) and 8 of ``phi_q``'s 13 on the car.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def expression_rate(ex, e, qd, out):
    """``out = sum_t coef[t] qd[start[t]:start[t]+3]``: expression e's time derivative (no constant)."""
    out[0] = out[1] = out[2] = 0.0
    for t in range(ex.ptr[e], ex.ptr[e + 1]):
        s, c = ex.start[t], ex.coef[t]
        out[0] += c * qd[s]
        out[1] += c * qd[s + 1]
        out[2] += c * qd[s + 2]


@njit(cache=True)
def expression_value(ex, e, q, out):
    """``out = sum_t coef[t] q[start[t]:start[t]+3] + const[e]`` (:class:`~observer.natural.compiled.layout.Expressions`)."""
    expression_rate(ex, e, q, out)
    out[0] += ex.const[e, 0]
    out[1] += ex.const[e, 1]
    out[2] += ex.const[e, 2]


@njit(cache=True)
def angle_vectors(ex, e3, q, x, u, a, b, ud, ad, bd):
    """An angle row's ``u, a, b`` at q and their rates along x (``e3``: the three expression ids)."""
    expression_value(ex, e3[0], q, u)
    expression_value(ex, e3[1], q, a)
    expression_value(ex, e3[2], q, b)
    expression_rate(ex, e3[0], x, ud)
    expression_rate(ex, e3[1], x, ad)
    expression_rate(ex, e3[2], x, bd)


@njit(cache=True)
def expressions_at(ex, x, with_constant):
    """Every expression's ``sum_t coef[t] x[start[t]:start[t]+3]`` (``+ const`` if
    ``with_constant``: its value at q; without, its rate along x), one row each (n_expr, 3)."""
    count = ex.ptr.size - 1
    out = np.empty((count, 3))
    for e in range(count):
        v0 = v1 = v2 = 0.0
        if with_constant:
            v0, v1, v2 = ex.const[e, 0], ex.const[e, 1], ex.const[e, 2]
        for t in range(ex.ptr[e], ex.ptr[e + 1]):
            s, c = ex.start[t], ex.coef[t]
            v0 += c * x[s]
            v1 += c * x[s + 1]
            v2 += c * x[s + 2]
        out[e, 0], out[e, 1], out[e, 2] = v0, v1, v2
    return out


@njit(cache=True, inline='always')
def row_dot(v, i, j):
    """``v[i] . v[j]`` of two rows of an :func:`expressions_at` table."""
    return v[i, 0] * v[j, 0] + v[i, 1] * v[j, 1] + v[i, 2] * v[j, 2]


@njit(cache=True)
def dot3(x, y):
    """``x . y`` of two 3-vectors."""
    return x[0] * y[0] + x[1] * y[1] + x[2] * y[2]


@njit(cache=True)
def phi(sa, q, drive, out):
    """``Phi(q, t)`` into ``out`` (m,)."""
    ex = sa.expressions
    dot_row, dot_a, dot_b, dot_factor = sa.dot_row, sa.dot_a, sa.dot_b, sa.dot_factor
    scalar_row, scalar_i, scalar_j, scalar_v = sa.scalar_row, sa.scalar_i, sa.scalar_j, sa.scalar_v
    driver_rows, angle_expr, angle_theta = sa.driver_rows, sa.angle_expr, sa.angle_theta
    mq = sa.m_quadratic
    out[:mq] = sa.quad_offset
    v = expressions_at(ex, q, True)
    for t in range(dot_row.size):
        out[dot_row[t]] += dot_factor[t] * row_dot(v, dot_a[t], dot_b[t])
    for t in range(scalar_row.size):
        out[scalar_row[t]] += 0.5 * scalar_v[t] * q[scalar_i[t]] * q[scalar_j[t]]
    for k in range(driver_rows.size):
        out[driver_rows[k]] -= drive[k]
    for k in range(angle_theta.size):
        iu, ia, ib = angle_expr[k, 0], angle_expr[k, 1], angle_expr[k, 2]
        th = q[angle_theta[k]]
        out[mq + k] = row_dot(v, iu, ia) * math.sin(th) + row_dot(v, iu, ib) * math.cos(th)


@njit(cache=True, inline='always')
def _add_gradient(ex, e, row, weight, vector, jac):
    """``jac[row, s:s+3] += weight c vector`` for every term ``(c, s)`` of expression e."""
    for t in range(ex.ptr[e], ex.ptr[e + 1]):
        st, c = ex.start[t], weight * ex.coef[t]
        jac[row, st] += c * vector[0]
        jac[row, st + 1] += c * vector[1]
        jac[row, st + 2] += c * vector[2]


@njit(cache=True)
def phi_q(sa, q, jac):
    """``Phi_q`` (dense, m x n) into ``jac``."""
    ex = sa.expressions
    dot_row, dot_a, dot_b, dot_factor = sa.dot_row, sa.dot_a, sa.dot_b, sa.dot_factor
    scalar_row, scalar_i, scalar_j, scalar_v = sa.scalar_row, sa.scalar_i, sa.scalar_j, sa.scalar_v
    angle_expr, angle_theta = sa.angle_expr, sa.angle_theta
    mq = sa.m_quadratic
    jac[:, :] = 0.0
    v = expressions_at(ex, q, True)
    for t in range(dot_row.size):
        _add_gradient(ex, dot_a[t], dot_row[t], dot_factor[t], v[dot_b[t]], jac)
        _add_gradient(ex, dot_b[t], dot_row[t], dot_factor[t], v[dot_a[t]], jac)
    for t in range(scalar_row.size):
        jac[scalar_row[t], scalar_i[t]] += scalar_v[t] * q[scalar_j[t]]
    wu, wa, wb = np.empty(3), np.empty(3), np.empty(3)
    for k in range(angle_theta.size):
        u, a, b = v[angle_expr[k, 0]], v[angle_expr[k, 1]], v[angle_expr[k, 2]]
        th = q[angle_theta[k]]
        s, c = math.sin(th), math.cos(th)
        for x in range(3):
            wu[x] = a[x] * s + b[x] * c
            wa[x] = u[x] * s
            wb[x] = u[x] * c
        row = mq + k
        _add_gradient(ex, angle_expr[k, 0], row, 1.0, wu, jac)
        _add_gradient(ex, angle_expr[k, 1], row, 1.0, wa, jac)
        _add_gradient(ex, angle_expr[k, 2], row, 1.0, wb, jac)
        jac[row, angle_theta[k]] += dot3(u, a) * c - dot3(u, b) * s


@njit(cache=True)
def acceleration_term(sa, q, qd, drive_acc, out):
    """``dPhi_q/dt qd + Phi_tt`` into ``out``: ``Phi_q qdd = -out``."""
    ex = sa.expressions
    dot_row, dot_a, dot_b, dot_factor = sa.dot_row, sa.dot_a, sa.dot_b, sa.dot_factor
    scalar_row, scalar_i, scalar_j, scalar_v = sa.scalar_row, sa.scalar_i, sa.scalar_j, sa.scalar_v
    driver_rows, angle_expr, angle_theta = sa.driver_rows, sa.angle_expr, sa.angle_theta
    mq = sa.m_quadratic
    out[:] = 0.0
    u, a, b = np.empty(3), np.empty(3), np.empty(3)
    ud, ad, bd = np.empty(3), np.empty(3), np.empty(3)
    rates = expressions_at(ex, qd, False)
    for t in range(dot_row.size):
        out[dot_row[t]] += 2.0 * dot_factor[t] * row_dot(rates, dot_a[t], dot_b[t])
    for t in range(scalar_row.size):
        out[scalar_row[t]] += scalar_v[t] * qd[scalar_i[t]] * qd[scalar_j[t]]
    for k in range(driver_rows.size):
        out[driver_rows[k]] -= drive_acc[k]
    for k in range(angle_theta.size):
        angle_vectors(ex, angle_expr[k], q, qd, u, a, b, ud, ad, bd)
        th = q[angle_theta[k]]
        s, c = math.sin(th), math.cos(th)
        w = qd[angle_theta[k]]
        out[mq + k] = (-w * w * (dot3(u, a) * s + dot3(u, b) * c)
                       + 2.0 * w * (c * (dot3(ud, a) + dot3(u, ad)) - s * (dot3(ud, b) + dot3(u, bd)))
                       + 2.0 * (s * dot3(ud, ad) + c * dot3(ud, bd)))


@njit(cache=True)
def seed_angles(sa, q):
    """Put u and w on the branch theta names (:meth:`~observer.natural.constraints.AngleConstraints.seed`)."""
    angle_expr = sa.angle_expr
    angle_theta = sa.angle_theta
    expressions = sa.expressions
    seed_coef = sa.seed_coef
    seed_start = sa.seed_start
    ex = expressions
    a, b = np.empty(3), np.empty(3)
    for k in range(angle_theta.size):
        expression_value(ex, angle_expr[k, 1], q, a)
        expression_value(ex, angle_expr[k, 2], q, b)
        th = q[angle_theta[k]]
        s, c = math.sin(th), math.cos(th)
        if seed_start[k, 0] >= 0:
            st, coef = seed_start[k, 0], seed_coef[k, 0]
            for x in range(3):
                q[st + x] = (c * a[x] - s * b[x]) / coef
        if seed_start[k, 1] >= 0:
            st, coef = seed_start[k, 1], seed_coef[k, 1]
            for x in range(3):
                q[st + x] = (s * a[x] + c * b[x]) / coef


@njit(cache=True)
def factor_blocks(sa, jac, lu, piv, lower):
    """Factor ``Phi_d`` of the dense ``Phi_q`` ``jac`` block by block; returns -1, or the
    permuted index of the first exactly zero pivot (the matrix is singular)."""
    block_data = sa.block_data
    block_offsets = sa.block_offsets
    col_order = sa.col_order
    id = sa.id
    lower_row = sa.lower_row
    lower_src_col = sa.lower_src_col
    lower_src_row = sa.lower_src_row
    row_order = sa.row_order
    off, data = block_offsets, block_data
    for bk in range(off.size - 1):
        o, size, base = off[bk], off[bk + 1] - off[bk], data[bk]
        # the block as a 2-D view of its stretch of lu (row-major, as solve_blocks reads it):
        # two-index addressing took the factorization from 9.1 to 7.5 us on the car
        block = lu[base:base + size * size].reshape((size, size))
        for i in range(size):
            row = row_order[o + i]
            for j in range(size):
                block[i, j] = jac[row, id[col_order[o + j]]]
        for k in range(size):
            p, big = k, abs(block[k, k])
            for i in range(k + 1, size):
                v = abs(block[i, k])
                if v > big:
                    p, big = i, v
            piv[o + k] = p
            if p != k:
                for j in range(size):
                    tmp = block[k, j]
                    block[k, j] = block[p, j]
                    block[p, j] = tmp
            pivot = block[k, k]
            if pivot == 0.0:
                return o + k
            for i in range(k + 1, size):
                f = block[i, k] / pivot
                block[i, k] = f
                if f != 0.0:
                    for j in range(k + 1, size):
                        block[i, j] -= f * block[k, j]
    for t in range(lower_row.size):
        lower[t] = jac[lower_src_row[t], lower_src_col[t]]
    return -1


@njit(cache=True)
def solve_blocks(sa, lu, piv, lower, rhs, x):
    """``x = Phi_d^{-1} rhs`` by block forward substitution; rhs by constraint row, x by ``id`` position.

    ``rhs`` and ``x`` are (m, k): k right-hand sides at once.
    """
    solve_leading_blocks(sa, lu, piv, lower, rhs, x, sa.block_offsets.size - 1)


@njit(cache=True)
def solve_leading_blocks(sa, lu, piv, lower, rhs, x, blocks):
    """:func:`solve_blocks` for the unknowns of the first ``blocks`` diagonal blocks only.

    In block triangular order those unknowns depend on the rows of their own blocks alone,
    so they are the same, to the last bit, as in the whole solve; ``rhs`` is read on those
    rows, ``x`` written on those unknowns (the rest of it is left as it was).
    """
    block_data = sa.block_data
    block_offsets = sa.block_offsets
    col_order = sa.col_order
    lower_col = sa.lower_col
    lower_row = sa.lower_row
    row_order = sa.row_order
    off, data = block_offsets, block_data
    nd, ncol = rhs.shape[0], rhs.shape[1]
    y = np.empty((nd, ncol))
    p = 0
    for bk in range(blocks):
        o, size, base = off[bk], off[bk + 1] - off[bk], data[bk]
        for i in range(size):
            row = row_order[o + i]
            for col in range(ncol):
                y[o + i, col] = rhs[row, col]
            while p < lower_row.size and lower_row[p] == o + i:
                v, j = lower[p], lower_col[p]
                for col in range(ncol):
                    y[o + i, col] -= v * y[j, col]
                p += 1
        for k in range(size):           # row interchanges of the block, in order
            pk = piv[o + k]
            if pk != k:
                for col in range(ncol):
                    tmp = y[o + k, col]
                    y[o + k, col] = y[o + pk, col]
                    y[o + pk, col] = tmp
        for i in range(size):           # L (unit diagonal)
            for j in range(i):
                f = lu[base + i * size + j]
                if f != 0.0:
                    for col in range(ncol):
                        y[o + i, col] -= f * y[o + j, col]
        for i in range(size - 1, -1, -1):   # U
            for j in range(i + 1, size):
                f = lu[base + i * size + j]
                if f != 0.0:
                    for col in range(ncol):
                        y[o + i, col] -= f * y[o + j, col]
            d = lu[base + i * size + i]
            for col in range(ncol):
                y[o + i, col] /= d
    for j in range(off[blocks]):
        for col in range(ncol):
            x[col_order[j], col] = y[j, col]


@njit(cache=True)
def solve_blocks_vector(sa, lu, piv, lower, rhs):
    """:func:`solve_blocks` for one right-hand side (a vector), returned by ``id`` position."""
    off, data = sa.block_offsets, sa.block_data
    row_order, col_order, lower_row, lower_col = sa.row_order, sa.col_order, sa.lower_row, sa.lower_col
    nd = rhs.size
    y = np.empty(nd)
    p = 0
    for bk in range(off.size - 1):
        o, size, base = off[bk], off[bk + 1] - off[bk], data[bk]
        for i in range(size):
            acc = rhs[row_order[o + i]]
            while p < lower_row.size and lower_row[p] == o + i:
                acc -= lower[p] * y[lower_col[p]]
                p += 1
            y[o + i] = acc
        for k in range(size):
            pk = piv[o + k]
            if pk != k:
                tmp = y[o + k]
                y[o + k] = y[o + pk]
                y[o + pk] = tmp
        for i in range(size):
            acc = y[o + i]
            for j in range(i):
                acc -= lu[base + i * size + j] * y[o + j]
            y[o + i] = acc
        for i in range(size - 1, -1, -1):
            acc = y[o + i]
            for j in range(i + 1, size):
                acc -= lu[base + i * size + j] * y[o + j]
            y[o + i] = acc / lu[base + i * size + i]
    x = np.empty(nd)
    for j in range(nd):
        x[col_order[j]] = y[j]
    return x
