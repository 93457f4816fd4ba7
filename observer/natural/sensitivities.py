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

import numpy as np

from observer.natural.matrix_r import KinematicState, MatrixR


def velocity_sensitivity(kinematics: MatrixR, state: KinematicState) -> np.ndarray:
    """``V = dqd/dz`` at fixed independent velocities w, ``(n, n_i)``
    (:meth:`~observer.natural.matrix_r.MatrixR.velocity_sensitivity`: compiled on the compiled path)."""
    return kinematics.velocity_sensitivity(state)


def acceleration_sensitivities(kinematics: MatrixR, state: KinematicState, zdd: np.ndarray,
                               v: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``W_z = dqdd/dz`` (fixed w, zdd) and ``W_w = dqdd/dw`` (fixed zdd), each ``(n, n_i)``
    (:meth:`~observer.natural.matrix_r.MatrixR.acceleration_sensitivities`).

    ``v``: :func:`velocity_sensitivity` at the same state, if already computed.
    """
    return kinematics.acceleration_sensitivities(state, zdd, v)
