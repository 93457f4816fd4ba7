"""Compiled exact kinematic sensitivities: :mod:`observer.natural.sensitivities` in numba.

With ``B(x, Y) = Phi_qq[x, Y]`` (:func:`hessian_product`) and ``T_q Y`` the q-derivative of
``dPhi_q/dt qd`` at fixed qd along the columns of Y (:func:`acceleration_term_derivative`),
on the dependent rows ``id`` (the rows on ``iz`` are zero)::

    Phi_d V[id]   = -B(qd, R)                                  V   = dqd/dz  at fixed w
    Phi_d W_w[id] = -2 B(qd, R)                                W_w = dqdd/dw at fixed zdd
    Phi_d W_z[id] = -[B(qdd, R) + T_q R + 2 B(qd, V)]          W_z = dqdd/dz at fixed zdd, w

The two first right-hand sides differ by the factor 2 only, so ``W_w = 2 V`` (exactly, in
floating point too: the factor 2 commutes with every rounding of the solve).

Both products are sparse rows applied to Y, ``out[k, :] += sum_i g_i Y[i, :]``, on the
arrays of :class:`~observer.natural.compiled.layout.SystemArrays` (``sa``):

* quadratic rows, ``Phi_k = sum f (a . b) + sum 1/2 v q_i q_j + offset_k - f_k(t)``: the
  Hessian is constant, ``B_k(x, Y) = sum f (A x . B Y + B x . A Y) + sum v x_i Y_j``, i.e.
  the weight ``f c (B x)`` on the block ``s`` of every term ``(c, s)`` of a (and ``f c (A x)``
  on those of b), and ``v x_i`` on coordinate j of every scalar term; ``T_q = 0``;
* angle rows, ``Phi = (u.a) s + (u.b) c`` with ``s, c = sin, cos(theta)``: with
  ``ud, ad, bd, w`` the rates of ``u, a, b, theta`` along x (along qd for ``T_q``), the
  weights on ``U Y, A Y, B Y`` and ``Y[theta]`` of
  :meth:`~observer.natural.constraints.AngleConstraints.hessian_product` ::

      g_u = w (c a - s b) + s ad + c bd,   g_a = w c u + s ud,   g_b = -w s u + c ud,
      g_theta = -w (u.a s + u.b c) + c (ud.a + u.ad) - s (ud.b + u.bd)

  and of the derivative of :meth:`~observer.natural.constraints.AngleConstraints.acceleration_term`
  ``T = -w^2 (u.a s + u.b c) + 2 w [c (ud.a + u.ad) - s (ud.b + u.bd)] + 2 (s ud.ad + c ud.bd)``
  along Y (u, a, b, s, c move; ud, ad, bd, w are held)::

      g_u = -w^2 (s a + c b) + 2 w (c ad - s bd),   g_a = -w^2 s u + 2 w c ud,
      g_b = -w^2 c u - 2 w s ud,
      g_theta = -w^2 (u.a c - u.b s) - 2 w [s (ud.a + u.ad) + c (ud.b + u.bd)] + 2 (c ud.ad - s ud.bd)

  (the reference takes this derivative by a complex step; here it is written out).

The products read the expressions' rates from one table (:func:`~observer.natural.compiled.constraint_kernels.expressions_at`)
and inline their row helpers: a compiled call per expression passes its arrays with a
reference count, which costs about as much as the arithmetic of a row.

The solves use the block factorization ``(lu, piv, lower)`` of ``Phi_d`` at q that the
compiled kinematic state holds (:class:`~observer.natural.compiled.kinematics.BlockFactor`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

import observer.kernel_cache  # noqa: F401  (the stamp over every kernel source, before the first njit)
from observer.natural.compiled.constraint_kernels import (
    dot3, angle_vectors, expressions_at, solve_leading_blocks,
)


@njit(cache=True, inline='always')
def _add_expression_row(ex, e, row, g, scale, y, out):
    """``out[row, :] += scale g . (E Y)``: the rate of expression e along each column of Y, weighted by g."""
    ncol = y.shape[1]
    for t in range(ex.ptr[e], ex.ptr[e + 1]):
        s, c = ex.start[t], scale * ex.coef[t]
        g0, g1, g2 = c * g[0], c * g[1], c * g[2]
        for j in range(ncol):
            out[row, j] += g0 * y[s, j] + g1 * y[s + 1, j] + g2 * y[s + 2, j]


@njit(cache=True, inline='always')
def _add_coordinate_row(row, i, g, y, out):
    """``out[row, :] += g Y[i, :]``."""
    for j in range(y.shape[1]):
        out[row, j] += g * y[i, j]


@njit(cache=True)
def _add_angle_row(ex, e3, row, th, gu, ga, gb, gth, scale, y, out):
    """``out[row] += scale (g_u . U Y + g_a . A Y + g_b . B Y + g_theta Y[theta])`` of an angle row."""
    _add_expression_row(ex, e3[0], row, gu, scale, y, out)
    _add_expression_row(ex, e3[1], row, ga, scale, y, out)
    _add_expression_row(ex, e3[2], row, gb, scale, y, out)
    _add_coordinate_row(row, th, scale * gth, y, out)


@njit(cache=True)
def hessian_product_into(sa, q, x, y, scale, out, rows):
    """``out += scale Phi_qq[x, Y]`` on the constraint rows marked in ``rows`` (``out`` (m, k)
    by constraint row, ``Y`` (n, k)); see the module docstring.

    Parameters
    ----------
    sa : CompiledSystem
    q : (n,) configuration (the angle rows' Hessian depends on it)
    x : (n,) first argument of the bilinear form
    y : (n, k) its second argument, column by column
    scale : float
    out : (m, k) array, added to
    rows : (m,) bool, the rows to make (the others are left as they are)
    """
    ex = sa.expressions
    dot_row, dot_a, dot_b, dot_factor = sa.dot_row, sa.dot_a, sa.dot_b, sa.dot_factor
    scalar_row, scalar_i, scalar_j, scalar_v = sa.scalar_row, sa.scalar_i, sa.scalar_j, sa.scalar_v
    angle_expr, angle_theta = sa.angle_expr, sa.angle_theta
    mq = sa.m_quadratic
    u, a, b = np.empty(3), np.empty(3), np.empty(3)
    ud, ad, bd = np.empty(3), np.empty(3), np.empty(3)
    gu, ga, gb = np.empty(3), np.empty(3), np.empty(3)
    rates = expressions_at(ex, x, False)      # every expression's rate along x, once
    for t in range(dot_row.size):
        if not rows[dot_row[t]]:
            continue
        f = scale * dot_factor[t]
        _add_expression_row(ex, dot_a[t], dot_row[t], rates[dot_b[t]], f, y, out)
        _add_expression_row(ex, dot_b[t], dot_row[t], rates[dot_a[t]], f, y, out)
    for t in range(scalar_row.size):
        if rows[scalar_row[t]]:
            _add_coordinate_row(scalar_row[t], scalar_j[t], scale * scalar_v[t] * x[scalar_i[t]], y, out)
    for k in range(angle_theta.size):
        if not rows[mq + k]:
            continue
        angle_vectors(ex, angle_expr[k], q, x, u, a, b, ud, ad, bd)
        th = angle_theta[k]
        s, c = math.sin(q[th]), math.cos(q[th])
        w = x[th]
        for i in range(3):
            gu[i] = w * (c * a[i] - s * b[i]) + s * ad[i] + c * bd[i]
            ga[i] = w * c * u[i] + s * ud[i]
            gb[i] = -w * s * u[i] + c * ud[i]
        gth = (-w * (dot3(u, a) * s + dot3(u, b) * c) + c * (dot3(ud, a) + dot3(u, ad))
               - s * (dot3(ud, b) + dot3(u, bd)))
        _add_angle_row(ex, angle_expr[k], mq + k, th, gu, ga, gb, gth, scale, y, out)


@njit(cache=True)
def hessian_product(sa, q, x, y):
    """``Phi_qq[x, Y]``, (m, k): as :meth:`~observer.natural.multibody.MultibodySystem.hessian_product`.

    Row ``k``, column ``j``: the derivative of ``Phi_q[k] x`` along ``Y[:, j]`` (module docstring).
    """
    out = np.zeros((_row_count(sa), y.shape[1]))
    hessian_product_into(sa, q, x, y, 1.0, out, every_row(sa))
    return out


@njit(cache=True)
def acceleration_term_derivative_into(sa, q, qd, y, scale, out, rows):
    """``out += scale T_q Y``: ``d/dq [dPhi_q/dt qd] Y`` at fixed qd (angle rows only; the quadratic
    rows' term does not depend on q), on the rows marked in ``rows``. Formulas in the module docstring."""
    ex = sa.expressions
    angle_expr, angle_theta = sa.angle_expr, sa.angle_theta
    mq = sa.m_quadratic
    u, a, b = np.empty(3), np.empty(3), np.empty(3)
    ud, ad, bd = np.empty(3), np.empty(3), np.empty(3)
    gu, ga, gb = np.empty(3), np.empty(3), np.empty(3)
    for k in range(angle_theta.size):
        if not rows[mq + k]:
            continue
        angle_vectors(ex, angle_expr[k], q, qd, u, a, b, ud, ad, bd)
        th = angle_theta[k]
        s, c = math.sin(q[th]), math.cos(q[th])
        w = qd[th]
        w2 = w * w
        for i in range(3):
            gu[i] = -w2 * (s * a[i] + c * b[i]) + 2.0 * w * (c * ad[i] - s * bd[i])
            ga[i] = -w2 * s * u[i] + 2.0 * w * c * ud[i]
            gb[i] = -w2 * c * u[i] - 2.0 * w * s * ud[i]
        gth = (-w2 * (dot3(u, a) * c - dot3(u, b) * s)
               - 2.0 * w * (s * (dot3(ud, a) + dot3(u, ad)) + c * (dot3(ud, b) + dot3(u, bd)))
               + 2.0 * (c * dot3(ud, ad) - s * dot3(ud, bd)))
        _add_angle_row(ex, angle_expr[k], mq + k, th, gu, ga, gb, gth, scale, y, out)


@njit(cache=True)
def acceleration_term_derivative(sa, q, qd, y):
    """``T_q Y`` (m, k): as :meth:`~observer.natural.multibody.MultibodySystem.acceleration_term_derivative`
    (zero on the quadratic rows), written out instead of the reference's complex step."""
    out = np.zeros((_row_count(sa), y.shape[1]))
    acceleration_term_derivative_into(sa, q, qd, y, 1.0, out, every_row(sa))
    return out


@njit(cache=True)
def _row_count(sa):
    """The constraint rows of Phi (quadratic, then angle rows)."""
    return sa.m_quadratic + sa.angle_theta.size


@njit(cache=True)
def every_row(sa):
    """The row mask of every constraint row."""
    return np.ones(_row_count(sa), dtype=np.bool_)


@njit(cache=True)
def _dependent_rows(sa, lu, piv, lower, rhs, blocks):
    """The (n, k) matrix with rows ``id`` ``Phi_d^{-1} rhs`` on the unknowns of the first
    ``blocks`` blocks of Phi_d's block triangular order, and zero elsewhere."""
    id = sa.id
    x = np.zeros_like(rhs)
    solve_leading_blocks(sa, lu, piv, lower, rhs, x, blocks)
    out = np.zeros((sa.n, rhs.shape[1]))
    for k in range(id.size):
        for j in range(rhs.shape[1]):
            out[id[k], j] = x[k, j]
    return out


@njit(cache=True)
def velocity_sensitivity(sa, q, qd, r, lu, piv, lower):
    """``V = dqd/dz`` at fixed independent velocities w: ``Phi_d V[id] = -B(qd, R)``, ``V[iz] = 0``.

    Parameters
    ----------
    sa : CompiledSystem
    q, qd : (n,) a consistent configuration and velocity
    r : (n, n_i) R at q
    lu, piv, lower : the block factorization of ``Phi_d`` at q (``state.factor``)

    Returns
    -------
    V : (n, n_i), as :func:`observer.natural.sensitivities.velocity_sensitivity`
    """
    return leading_velocity_sensitivity(sa, q, qd, r, lu, piv, lower, sa.block_offsets.size - 1, every_row(sa))


@njit(cache=True)
def leading_velocity_sensitivity(sa, q, qd, r, lu, piv, lower, blocks, rows):
    """:func:`velocity_sensitivity` on the dependent coordinates of the first ``blocks``
    blocks of Phi_d's block triangular order, zero on the others; ``rows`` marks the
    constraint rows of those blocks. Those rows of V are the whole V's to the last bit
    (:func:`~observer.natural.compiled.constraint_kernels.solve_leading_blocks`; the rows
    of a block read the coordinates of its own and earlier blocks only)."""
    rhs = np.zeros((sa.id.size, r.shape[1]))
    hessian_product_into(sa, q, qd, r, -1.0, rhs, rows)
    return _dependent_rows(sa, lu, piv, lower, rhs, blocks)


@njit(cache=True)
def acceleration_sensitivities(sa, q, qd, qdd, r, v, lu, piv, lower):
    """``W_z = dqdd/dz`` (fixed w, zdd) and ``W_w = dqdd/dw`` (fixed zdd).

    ``Phi_d W_z[id] = -[B(qdd, R) + T_q R + 2 B(qd, V)]`` and ``W_w = 2 V`` (module
    docstring), rows ``iz`` zero. No time argument: the drivers are ``f(t)``, so Phi_t and
    Phi_tt do not depend on q.

    Parameters
    ----------
    sa : CompiledSystem
    q, qd : (n,) a consistent configuration and velocity
    qdd : (n,) ``R zdd + c`` at the accelerations zdd held
    r : (n, n_i) R at q
    v : (n, n_i) :func:`velocity_sensitivity` at the same state
    lu, piv, lower : the block factorization of ``Phi_d`` at q

    Returns
    -------
    W_z, W_w : (n, n_i) each, as :func:`observer.natural.sensitivities.acceleration_sensitivities`
    """
    return leading_acceleration_sensitivities(sa, q, qd, qdd, r, v, lu, piv, lower, sa.block_offsets.size - 1,
                                              every_row(sa))


@njit(cache=True)
def leading_acceleration_sensitivities(sa, q, qd, qdd, r, v, lu, piv, lower, blocks, rows):
    """:func:`acceleration_sensitivities` on the dependent coordinates of the first ``blocks``
    blocks only (as :func:`leading_velocity_sensitivity`; ``v`` must hold at least those rows)."""
    rhs = np.zeros((sa.id.size, r.shape[1]))
    hessian_product_into(sa, q, qdd, r, -1.0, rhs, rows)
    hessian_product_into(sa, q, qd, v, -2.0, rhs, rows)
    acceleration_term_derivative_into(sa, q, qd, r, -1.0, rhs, rows)
    w_z = _dependent_rows(sa, lu, piv, lower, rhs, blocks)
    return w_z, 2.0 * v


@njit(cache=True)
def kinematic_sensitivities(sa, q, qd, qdd, r, lu, piv, lower):
    """``V, W_z, W_w`` in one call: :func:`velocity_sensitivity`, then :func:`acceleration_sensitivities`."""
    v = velocity_sensitivity(sa, q, qd, r, lu, piv, lower)
    w_z, w_w = acceleration_sensitivities(sa, q, qd, qdd, r, v, lu, piv, lower)
    return v, w_z, w_w
