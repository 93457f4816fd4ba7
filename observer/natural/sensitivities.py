"""How q, qd and qdd move with the independent coordinates: exact first derivatives.

On the constraint manifold ``Phi(q, t) = 0`` of a :class:`~observer.natural.matrix_r.MatrixR`
system, with ``q = q(z)``, ``qd = R w + S`` and ``qdd = R zdd + c`` (Eqs. 4-5), a sensor
``h(q, qd, qdd)`` has (``A21 = dzdd/dz``, ``A22 = dzdd/dw`` of the model, Eq. 9)::

    dh/dz = h_q R + h_qd V + h_qdd (W_z + R A21),     dh/dw = h_qd R + h_qdd (W_w + R A22)

``dq/dz = R``; V, W_z, W_w follow from differentiating the velocity and acceleration
constraints with the independent rates held (their rows on z are zero). With
``B(x, y) = Phi_qq[x, y]`` (:meth:`~observer.natural.multibody.MultibodySystem.hessian_product`)
and ``T_q`` the q-derivative of ``dPhi_q/dt qd`` at fixed qd::

    Phi_d V[id]   = -B(qd, R)                                  V   = dqd/dz  at fixed w
    Phi_d W_w[id] = -2 B(qd, R)                                W_w = dqdd/dw at fixed zdd
    Phi_d W_z[id] = -[B(qdd, R) + T_q R + 2 B(qd, V)]          W_z = dqdd/dz at fixed zdd, w

(Phi_t does not depend on q in this library: drivers are ``f(t)``.) Each costs one product
with the constraint Hessians and a solve with the factorization of ``Phi_d`` that the
kinematic state already holds; nothing is differenced, so the results are exact to
round-off (``tests/test_sensors.py`` holds them against finite differences of the
kinematic problems).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:     # matrix_r offers these functions as methods: no import at run time
    from observer.natural.matrix_r import KinematicState, MatrixR


def _dependent_rows(kinematics: MatrixR, state: KinematicState, rhs: np.ndarray) -> np.ndarray:
    """The full ``(n, k)`` matrix with rows id ``Phi_d^{-1} rhs`` and rows iz zero."""
    if state.factor is None:
        raise ValueError("sensitivities need a state from MatrixR.kinematics() or at_configuration()")
    out = np.zeros((kinematics.system.n, rhs.shape[1]))
    out[kinematics.id] = kinematics._solve(state.factor, rhs)
    return out


def velocity_sensitivity(kinematics: MatrixR, state: KinematicState) -> np.ndarray:
    """``V = dqd/dz`` at fixed independent velocities w, ``(n, n_i)``."""
    b = kinematics.system.hessian_product(state.q, state.qd, state.r)
    return _dependent_rows(kinematics, state, -b)


def acceleration_sensitivities(kinematics: MatrixR, state: KinematicState, zdd: np.ndarray,
                               v: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``W_z = dqdd/dz`` (fixed w, zdd) and ``W_w = dqdd/dw`` (fixed zdd), each ``(n, n_i)``.

    ``v``: :func:`velocity_sensitivity` at the same state, if already computed.
    """
    system = kinematics.system
    q, qd, r = state.q, state.qd, state.r
    if v is None:
        v = velocity_sensitivity(kinematics, state)
    qdd = r @ zdd + state.c
    w_w = _dependent_rows(kinematics, state, -2.0 * system.hessian_product(q, qd, r))
    rhs = (system.hessian_product(q, qdd, r) + system.acceleration_term_derivative(q, qd, state.t, r)
           + 2.0 * system.hessian_product(q, qd, v))
    return _dependent_rows(kinematics, state, -rhs), w_w
