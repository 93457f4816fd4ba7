"""A discrete update's sample in one compiled call: the sensors, the Kalman update and the
corrected state's kinematics.

:meth:`observer.filters.ekf.EKFObserver._discrete_update` on the compiled path makes the
model's step and ``P-`` in one call (:func:`~observer.filters.coordinate_update_kernel.model_step_update`)
and then, for a sample, seven more with Python between them. Where every sensor of the
sample has a product table (:mod:`observer.sensors.product_terms`), :func:`sample_update`
makes the same steps in the same order inside one kernel, at the model's step ``x- = (z-, w-)``
(its state ``q, qd, c, R`` and the factorization of ``Phi_d`` there)::

    sensors          h, h_q, h_qd, h_qdd of every channel         (evaluate_products, at
                     qdd = R zdd- + c where a sensor reads accelerations)
    sensitivities    V = dqd/dz (level >= 1), W_z, W_w (level 2)   (sensitivity_kernels), on
                     the leading blocks of Phi_d that hold the coordinates the sensors read
                     in qd and qdd (the chain rule reads no others)
    chain rule       C1 = h_q R + h_qd V + h_qdd (W_z + R A21),
                     C2 = h_qd R + h_qdd (W_w + R A22)               (sensors.measurement), over
                     the coordinates each partial reads (their columns, :func:`_chain_rule`)
    offsets          h += b on the channels with an estimated offset; C = [C1 C2 C_b]
    Kalman update    innovation, gate, K, dx, Joseph-form P          (gated_discrete_measurement)
    corrected state  z = z- + dx_z, w = w- + dx_w; the position problem from q + R (z - z-)
                     with the kinematics' last factorization, Eqs. (4)-(5), zdd by Eq. (6)

and reports a status. Anything but the usual update (``S`` of the used channels not
positive definite, no kinematic solution at the corrected z, a singular ``Phi_d`` or
``Mbar`` there, a value that is not finite) is :data:`GENERAL_PATH`: the observer then makes
the sample's update on its general path from the same step (nothing here has changed it),
with its notes and errors. Every channel rejected is :data:`DONE` with no corrected state.
"""

from __future__ import annotations

import numpy as np
from numba import njit

import observer.kernel_cache  # noqa: F401  (the stamp over every kernel source, before the first njit)
from observer.filters.coordinate_update_kernel import DONE, GENERAL_PATH
from observer.filters.gated_measurement_kernel import gated_discrete_measurement
from observer.natural.compiled import kinematic_kernels as kk
from observer.natural.compiled import sensitivity_kernels as sk
from observer.natural.compiled.dense_kernels import matmul, take_rows
from observer.sensors.product_terms import evaluate_products

__all__ = ["DONE", "GENERAL_PATH", "sample_update"]


@njit(cache=True)
def _all_finite(x):
    for i in range(x.size):
        if not np.isfinite(x[i]):
            return False
    return True


@njit(cache=True)
def _add_partial_rows(g, read, x, out):
    """``out += g[:, read] x``: ``g`` (m, n) a partial, ``x`` (len(read), n_i) the rows of the
    coordinates ``read`` of R, V or W."""
    for a in range(read.size):
        j = read[a]
        for i in range(g.shape[0]):
            gij = g[i, j]
            if gij != 0.0:
                for k in range(x.shape[1]):
                    out[i, k] += gij * x[a, k]


@njit(cache=True)
def _chain_rule(partials, level, read_q, read_qd, read_qdd, r, v, w_z, w_w, a21, a22):
    """``C1 = h_q R + h_qd V + h_qdd (W_z + R A21)``, ``C2 = h_qd R + h_qdd (W_w + R A22)`` over
    the coordinates each partial reads (``partials``: :func:`evaluate_products`' (3, m, n);
    ``v`` read at level >= 1, ``w_z``, ``w_w`` at level 2): the rows of R, V, W they reach,
    where the dense products would run over every coordinate."""
    m, ni = partials.shape[1], r.shape[1]
    c1, c2 = np.zeros((m, ni)), np.zeros((m, ni))
    _add_partial_rows(partials[0], read_q, take_rows(r, read_q), c1)
    if level >= 1:
        _add_partial_rows(partials[1], read_qd, take_rows(v, read_qd), c1)
        _add_partial_rows(partials[1], read_qd, take_rows(r, read_qd), c2)
    if level >= 2:
        r2 = take_rows(r, read_qdd)
        _add_partial_rows(partials[2], read_qdd, take_rows(w_z, read_qdd) + matmul(r2, a21), c1)
        _add_partial_rows(partials[2], read_qdd, take_rows(w_w, read_qdd) + matmul(r2, a22), c2)
    return c1, c2


@njit(cache=True)
def sample_update(cs, t_drive, t_rate, t_acc, inputs,
                  q, qd, c, r, lu, piv, lower, z, w, zdd, a21, a22,
                  channel, a, a0, alpha, b, b0, beta, m, level, read_q, read_qd, read_qdd, blocks, rows,
                  bias_col, offsets, first_offset,
                  y, r_d, p_minus, bound,
                  l_lu, l_piv, l_lower, has_last, pos_tol, pos_max_iter):
    """One sample's update at the model's step (module docstring).

    Parameters
    ----------
    cs : CompiledSystem
    t_drive, t_rate, t_acc, inputs
        The drivers' ``f, df/dt, d2f/dt2`` and the force elements' inputs at the sample's time.
    q, qd, c, r, lu, piv, lower
        The model's step: its state and the block factorization of ``Phi_d`` there.
    z, w, zdd
        Its independent positions, velocities and accelerations ``x- = (z-, w-)``, ``zdd-``.
    a21, a22
        ``dzdd/dz``, ``dzdd/dw`` of the filter's linearization (contiguous).
    channel, a, a0, alpha, b, b0, beta, m
        The sample's product table (:class:`~observer.sensors.product_terms.ProductTable`).
    level
        The highest level of the sample's sensors (0: h(q), 1: h(q, qd), 2: h(q, qd, qdd)).
    read_q, read_qd, read_qdd
        The coordinates the partials ``h_q``, ``h_qd``, ``h_qdd`` can be nonzero on
        (:func:`~observer.sensors.product_terms.read_coordinates`).
    blocks, rows
        The leading blocks of Phi_d's block triangular order that hold the dependent
        coordinates the sensors read in qd and qdd, and their constraint rows
        (:meth:`~observer.natural.compiled.kinematics.CompiledMatrixR.leading_blocks`): V and
        W are made there only, the same there to the last bit as in whole.
    bias_col, offsets, first_offset
        The state column of each channel's estimated offset (-1: none), the offsets ``b``
        and the column of ``b[0]``.
    y, r_d, p_minus, bound
        The sample (NaN: missing), its per-sample covariance, ``P-`` and the gate.
    l_lu, l_piv, l_lower, has_last
        The kinematics' last factorization (where the position problem starts).
    pos_tol, pos_max_iter
        The position problem's tolerance and iteration limit.

    Returns
    -------
    status
        :data:`DONE` or :data:`GENERAL_PATH`.
    present, nu, s, standardized, accepted, nis, used
        The innovation and the channels used (:func:`gated_discrete_measurement`).
    dx, p_new
        The correction of the state and the symmetrized Joseph-form P.
    it, factorizations, q_new, qd_new, c_new, r_new, lu_new, piv_new, lower_new, zdd_new
        The corrected state's position iterations, factorizations, kinematics,
        factorization and accelerations (zeros where no channel was used).
    """
    n, ni = q.size, z.size
    # ---- sensors and C at x- (stack_measurement, chain_rule, EKFObserver._bias_of and _c)
    qdd = r @ zdd + c if level >= 2 else np.zeros(n)
    h, partials = evaluate_products(channel, a, a0, alpha, b, b0, beta, m, q, qd, qdd)
    none = np.zeros((0, 0))
    v, w_z, w_w = none, none, none
    if level >= 1:
        v = sk.leading_velocity_sensitivity(cs, q, qd, r, lu, piv, lower, blocks, rows)
        if level >= 2:
            w_z, w_w = sk.leading_acceleration_sensitivities(cs, q, qd, qdd, r, v, lu, piv, lower, blocks, rows)
    c1, c2 = _chain_rule(partials, level, read_q, read_qd, read_qdd, r, v, w_z, w_w, a21, a22)
    size = p_minus.shape[0]
    c_all = np.zeros((m, size))
    c_all[:, :ni] = c1
    c_all[:, ni:2 * ni] = c2
    for i in range(m):
        if bias_col[i] >= 0:
            h[i] += offsets[bias_col[i] - first_offset]
            c_all[i, bias_col[i]] = 1.0
    # ---- the Kalman update over the channels the gate accepts
    present, nu, s, standardized, accepted, nis, used, _, dx, p_upd, ok = gated_discrete_measurement(
        p_minus, y, h, c_all, r_d, bound)
    p_new = 0.5 * (p_upd + p_upd.T)
    it, factorizations = 0, 0
    q_new, qd_new, c_new, r_new, zdd_new = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros((n, ni)), np.zeros(ni)
    lu_new, piv_new, lower_new = np.zeros_like(l_lu), np.zeros_like(l_piv), np.zeros_like(l_lower)
    status = DONE if ok else GENERAL_PATH
    if ok and used.size:
        # ---- the corrected state: the position problem from x- moved onto z along R
        z_new, w_new = z + dx[:ni], w + dx[ni:2 * ni]
        q_guess = q + r @ (z_new - z)
        kin, it, factorizations, q_new, qd_new, c_new, r_new, lu_new, piv_new, lower_new, _ = kk.kinematics(
            cs, q_guess, z_new, w_new, t_drive, t_rate, t_acc, l_lu, l_piv, l_lower, has_last, pos_tol, pos_max_iter)
        if kin != kk.CONVERGED:
            status = GENERAL_PATH
        else:
            zdd_new, _, ok = kk.accelerations_at(cs, r_new, c_new, q_new, qd_new, inputs)
            if not (ok and _all_finite(q_new) and _all_finite(zdd_new)):
                status = GENERAL_PATH
    return (status, present, nu, s, standardized, accepted, nis, used, dx, p_new,
            it, factorizations, q_new, qd_new, c_new, r_new, lu_new, piv_new, lower_new, zdd_new)
