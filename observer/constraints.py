"""Constraint equations Phi(q, t) = 0 in natural coordinates, with analytic derivatives.

Two kinds, evaluated as stacks:

* :class:`QuadraticConstraints`: every equation is a quadratic form
  ``Phi_k = 1/2 q^T H_k q + b_k^T q + c_k - f_k(t)`` (rigid-body unit and orthogonality
  conditions, shared points, distances, point-on-line, distance coordinates, rheonomic
  drivers). Stored as one sparse matrix ``Hs`` of shape ``(m n, n)``, so that
  ``Phi_q = (Hs q).reshape(m, n) + B`` and the velocity-dependent acceleration term
  ``dPhi_q/dt qd = rowsum((Hs qd).reshape(m, n) * qd)`` cost one sparse product each.
* :class:`AngleConstraints`: the relative angle ``theta`` of a wheel frame ``u`` about a
  knuckle axis, between knuckle vectors ``a`` and ``b``:
  ``Phi = (u.a) sin(theta) + (u.b) cos(theta)``, zero for ``u = cos(theta) a - sin(theta) b``,
  with ``dPhi/dtheta = 1`` at the solution (well conditioned at every angle).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from observer.coordinates import Linear3

TimeFunction = Callable[[float], tuple[float, float, float]]  # f, df/dt, d2f/dt2


@dataclass
class QuadraticConstraints:
    """Builder and evaluator of a stack of quadratic constraint equations."""

    n: int
    labels: list[str] = field(default_factory=list)
    _h: list[tuple[int, int, int, float]] = field(default_factory=list)  # (row, i, j, value)
    _b: list[tuple[int, int, float]] = field(default_factory=list)
    _c: list[float] = field(default_factory=list)
    _drivers: dict[int, TimeFunction] = field(default_factory=dict)
    _built: bool = False

    # ------------------------------------------------------------------ building
    def _new_row(self, label: str) -> int:
        if self._built:
            raise RuntimeError("constraints already built")
        self.labels.append(label)
        self._c.append(0.0)
        return len(self.labels) - 1

    def _add_qq(self, row: int, i: int, j: int, coef: float) -> None:
        """Add ``coef q_i q_j`` to equation ``row`` (H symmetric, 1/2 q^T H q)."""
        if i == j:
            self._h.append((row, i, i, 2.0 * coef))
        else:
            self._h.append((row, i, j, coef))
            self._h.append((row, j, i, coef))

    def _add_dot(self, row: int, a: Linear3, b: Linear3, factor: float = 1.0) -> None:
        """Add ``factor * a . b`` to equation ``row``."""
        for ca, sa in a.terms:
            for cb, sb in b.terms:
                for k in range(3):
                    self._add_qq(row, sa + k, sb + k, factor * ca * cb)
            for k in range(3):
                if b.const[k] != 0.0:
                    self._b.append((row, sa + k, factor * ca * b.const[k]))
        for cb, sb in b.terms:
            for k in range(3):
                if a.const[k] != 0.0:
                    self._b.append((row, sb + k, factor * cb * a.const[k]))
        self._c[row] += factor * float(np.dot(a.const, b.const))

    def dot(self, label: str, a: Linear3, b: Linear3, value: float) -> int:
        """``a . b - value = 0`` (unit vector: a = b, value 1; orthogonality: value 0)."""
        row = self._new_row(label)
        self._add_dot(row, a, b)
        self._c[row] -= value
        return row

    def distance(self, label: str, a: Linear3, b: Linear3, length: float) -> int:
        """``|a - b|^2 - length^2 = 0`` (a massless link between two points)."""
        d = a - b
        return self.dot(label, d, d, length * length)

    def distance_coordinate(self, label: str, a: Linear3, b: Linear3, index: int) -> int:
        """``|a - b|^2 - q_index^2 = 0``: q_index is the distance between a and b."""
        row = self.dot(label, a - b, a - b, 0.0)
        self._add_qq(row, index, index, -1.0)
        return row

    def driver(self, label: str, a: Linear3, b: Linear3, function: TimeFunction) -> int:
        """Rheonomic ``a . b - f(t) = 0``; ``function(t)`` returns f, df/dt, d2f/dt2."""
        row = self.dot(label, a, b, 0.0)
        self._drivers[row] = function
        return row

    def build(self) -> None:
        """Freeze the stack into sparse matrices."""
        m, n = len(self.labels), self.n
        if self._h:
            rows, i, j, v = (np.array(x) for x in zip(*self._h))
            self.hs = sp.csr_matrix((v.astype(float), (rows * n + i, j)), shape=(m * n, n))
        else:
            self.hs = sp.csr_matrix((m * n, n))
        if self._b:
            rows, i, v = (np.array(x) for x in zip(*self._b))
            self.b = sp.csr_matrix((v.astype(float), (rows, i)), shape=(m, n)).toarray()
        else:
            self.b = np.zeros((m, n))
        self.c = np.array(self._c, dtype=float)
        self._driver_rows = np.array(sorted(self._drivers), dtype=int)
        self._built = True

    # --------------------------------------------------------------- evaluation
    @property
    def size(self) -> int:
        return len(self.labels)

    def _hq(self, q: np.ndarray) -> np.ndarray:
        return (self.hs @ q).reshape(self.size, self.n)

    def _drive(self, t: float, which: int) -> np.ndarray:
        out = np.zeros(self.size)
        for row in self._driver_rows:
            out[row] = self._drivers[row](t)[which]
        return out

    def phi(self, q: np.ndarray, t: float) -> np.ndarray:
        """Phi(q, t)."""
        return 0.5 * (self._hq(q) @ q) + self.b @ q + self.c - self._drive(t, 0)

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Phi_q, dense ``(m, n)``."""
        return self._hq(q) + self.b

    def phi_t(self, t: float) -> np.ndarray:
        """dPhi/dt at fixed q."""
        return -self._drive(t, 1)

    def acceleration_term(self, qd: np.ndarray, t: float) -> np.ndarray:
        """``d(Phi_q)/dt qd + Phi_tt``: what ``Phi_q qdd`` must cancel (no Phi_qt here)."""
        return self._hq(qd) @ qd - self._drive(t, 2)


@dataclass(frozen=True)
class _Angle:
    label: str
    u: Linear3    # the turning (wheel) vector
    a: Linear3    # reference vectors of the carrier (knuckle), a x b along the axis
    b: Linear3
    theta: int    # index of the angle coordinate
    w: Linear3 | None = None   # the turning body's other vector: sin(theta) a + cos(theta) b


def _set_block(q: np.ndarray, expr: Linear3, value: np.ndarray) -> None:
    """Set the single coordinate block of ``expr = coef * q[s:s+3]`` so that it equals value."""
    if len(expr.terms) == 1 and not any(expr.const):
        coef, start = expr.terms[0]
        q[start:start + 3] = value / coef


def _add(row: np.ndarray, expr: Linear3, value: np.ndarray) -> None:
    for coef, start in expr.terms:
        row[start:start + 3] += coef * value


@dataclass
class AngleConstraints:
    """Relative-angle coordinates: ``(u.a) sin(theta) + (u.b) cos(theta) = 0``.

    ``u``, ``a`` and ``b`` are linear expressions (``a``, ``b`` may be constant ground
    vectors); the zero is ``u = cos(theta) a - sin(theta) b``: a rotation by theta about
    ``b x a``.
    """

    n: int
    items: list[_Angle] = field(default_factory=list)

    def add(self, label: str, u: Linear3, a: Linear3, b: Linear3, theta: int, w: Linear3 | None = None) -> None:
        """``u`` turns by ``theta`` from ``a`` towards ``-b``; ``w`` (optional) from ``b`` towards ``a``."""
        self.items.append(_Angle(label, u, a, b, theta, w))

    def seed(self, q: np.ndarray) -> None:
        """Put u (and w) on the branch that theta names: ``u = cos a - sin b``, ``w = sin a + cos b``.

        The equation alone is also solved by ``-u``; seeding the position problem's guess
        from the angle keeps Newton-Raphson on the right branch for any angle.
        """
        for x in self.items:
            a, b = x.a.value(q), x.b.value(q)
            s, c = np.sin(q[x.theta]), np.cos(q[x.theta])
            _set_block(q, x.u, c * a - s * b)
            if x.w is not None:
                _set_block(q, x.w, s * a + c * b)

    @property
    def size(self) -> int:
        return len(self.items)

    @property
    def labels(self) -> list[str]:
        return [x.label for x in self.items]

    def phi(self, q: np.ndarray) -> np.ndarray:
        out = np.empty(self.size)
        for k, x in enumerate(self.items):
            u, a, b = x.u.value(q), x.a.value(q), x.b.value(q)
            s, c = np.sin(q[x.theta]), np.cos(q[x.theta])
            out[k] = (u @ a) * s + (u @ b) * c
        return out

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        jac = np.zeros((self.size, self.n))
        for k, x in enumerate(self.items):
            u, a, b = x.u.value(q), x.a.value(q), x.b.value(q)
            s, c = np.sin(q[x.theta]), np.cos(q[x.theta])
            _add(jac[k], x.u, a * s + b * c)
            _add(jac[k], x.a, u * s)
            _add(jac[k], x.b, u * c)
            jac[k, x.theta] += (u @ a) * c - (u @ b) * s
        return jac

    def acceleration_term(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """``qd^T Phi_qq qd`` for each equation."""
        out = np.empty(self.size)
        for k, x in enumerate(self.items):
            u, a, b = x.u.value(q), x.a.value(q), x.b.value(q)
            ud, ad, bd = x.u.rate(qd), x.a.rate(qd), x.b.rate(qd)
            s, c = np.sin(q[x.theta]), np.cos(q[x.theta])
            w = qd[x.theta]
            out[k] = (
                -w * w * ((u @ a) * s + (u @ b) * c)
                + 2.0 * w * (c * (ud @ a + u @ ad) - s * (ud @ b + u @ bd))
                + 2.0 * (s * (ud @ ad) + c * (ud @ bd))
            )
        return out
