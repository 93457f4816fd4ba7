"""Rigid bodies in natural coordinates: a basis point and three unit vectors.

A body's basis ``(r0, v1, v2, v3)`` is four coordinate blocks of q (any of them may be
shared with another body: a wheel shares its centre and spin axis with its knuckle). A
body-fixed point with local coordinates ``X = (X1, X2, X3)`` is ``r = r0 + sum X_i v_i``.

Mass matrix (constant, 12 x 12 over the basis): with the body's mass m, centre of mass c
and second moments ``J_ij = int rho x_i x_j dV`` about r0 (local axes),
``M = kron([[m, m c^T], [m c, J]], I_3)``; ``J = 1/2 tr(I_0) 1 - I_0`` with ``I_0`` the
inertia tensor about r0 (Steiner from the CoM).

Generalized forces: a force F at local point X gives ``Q[r0] += F, Q[v_i] += X_i F``; a
torque T (an orthonormal basis has ``omega = 1/2 sum v_i x dv_i/dt``) gives
``Q[v_i] += 1/2 T x v_i`` by virtual power.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from observer.natural.coordinates import Linear3


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` for 3-vectors (numpy.cross costs ten times more on this size)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0))


@dataclass(frozen=True)
class NaturalBody:
    """A rigid body on the basis ``(origin, axes[0], axes[1], axes[2])`` of q blocks."""

    name: str
    origin: int
    axes: tuple[int, int, int]
    mass: float
    com_local: tuple[float, float, float]
    inertia_com_local: tuple[tuple[float, float, float], ...]

    @property
    def blocks(self) -> tuple[int, int, int, int]:
        return (self.origin, *self.axes)

    def point(self, local) -> Linear3:
        """A body-fixed point from its local coordinates."""
        x = np.asarray(local, dtype=float)
        terms = [(1.0, self.origin)] + [(float(x[i]), self.axes[i]) for i in range(3) if x[i] != 0.0]
        return Linear3(tuple(terms))

    def vector(self, local) -> Linear3:
        """A body-fixed direction from its local components."""
        x = np.asarray(local, dtype=float)
        return Linear3(tuple((float(x[i]), self.axes[i]) for i in range(3) if x[i] != 0.0))

    def mass_blocks(self) -> np.ndarray:
        """The 4 x 4 matrix ``[[m, m c^T], [m c, J]]`` (Kronecker factor of M)."""
        m = self.mass
        c = np.asarray(self.com_local, dtype=float)
        i_com = np.asarray(self.inertia_com_local, dtype=float)
        i_origin = i_com + m * (c @ c * np.eye(3) - np.outer(c, c))
        j = 0.5 * np.trace(i_origin) * np.eye(3) - i_origin
        out = np.empty((4, 4))
        out[0, 0] = m
        out[0, 1:] = m * c
        out[1:, 0] = m * c
        out[1:, 1:] = j
        return out

    def angular_velocity(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """``omega = 1/2 sum v_i x dv_i/dt`` (exact on an orthonormal basis)."""
        w = np.zeros(3)
        for s in self.axes:
            w += cross3(q[s:s + 3], qd[s:s + 3])
        return 0.5 * w

    def add_force(self, qforce: np.ndarray, force: np.ndarray, local) -> None:
        """Add the generalized force of ``force`` applied at the local point ``local``."""
        qforce[self.origin:self.origin + 3] += force
        for s, x in zip(self.axes, local):
            if x != 0.0:
                qforce[s:s + 3] += x * force

    def add_torque(self, qforce: np.ndarray, q: np.ndarray, torque: np.ndarray) -> None:
        """Add the generalized force of a torque (ground-frame vector)."""
        for s in self.axes:
            qforce[s:s + 3] += 0.5 * cross3(torque, q[s:s + 3])
