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

from observer.natural.coordinates import Linear3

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
    # the same equations in factored form, for the compiled path: Phi_k = sum factor a.b
    # + sum 1/2 v q_i q_j (scalar terms) + offset_k - f_k(t)
    _dots: list[tuple[int, Linear3, Linear3, float]] = field(default_factory=list)
    _scalar: list[tuple[int, int, int, float]] = field(default_factory=list)
    _offsets: list[tuple[int, float]] = field(default_factory=list)

    # ------------------------------------------------------------------ building
    def _new_row(self, label: str) -> int:
        if self._built:
            raise RuntimeError("constraints already built")
        self.labels.append(label)
        self._c.append(0.0)
        return len(self.labels) - 1

    def _add_qq(self, row: int, i: int, j: int, coef: float, scalar: bool = True) -> None:
        """Add ``coef q_i q_j`` to equation ``row`` (H symmetric, 1/2 q^T H q).

        ``scalar``: a term of its own (recorded in ``_scalar``), not part of a dot product.
        """
        terms = [(row, i, i, 2.0 * coef)] if i == j else [(row, i, j, coef), (row, j, i, coef)]
        self._h += terms
        if scalar:
            self._scalar += terms

    def _add_dot(self, row: int, a: Linear3, b: Linear3, factor: float = 1.0) -> None:
        """Add ``factor * a . b`` to equation ``row``."""
        self._dots.append((row, a, b, factor))
        for ca, sa in a.terms:
            for cb, sb in b.terms:
                for k in range(3):
                    self._add_qq(row, sa + k, sb + k, factor * ca * cb, scalar=False)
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
        self._offsets.append((row, -float(value)))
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
        self._driver_rows = tuple(sorted(self._drivers))
        self._drive_t: float | None = None
        self._drive_values = np.zeros((3, m))
        self._built = True

    # --------------------------------------------------------------- evaluation
    @property
    def size(self) -> int:
        return len(self.labels)

    def _hq(self, q: np.ndarray) -> np.ndarray:
        return (self.hs @ q).reshape(self.size, self.n)

    def _drive(self, t: float, which: int) -> np.ndarray:
        """``f(t)``, ``df/dt`` or ``d2f/dt2`` of every row (zero off the drivers).

        The drivers are evaluated once per distinct t: a Newton iteration and the
        velocity and acceleration problems ask for the same instant several times.
        """
        if t != self._drive_t:
            values = np.zeros((3, self.size))
            values[:, self.driver_rows] = self.driver_values(t)
            self._drive_t, self._drive_values = t, values
        return self._drive_values[which]

    @property
    def driver_rows(self) -> np.ndarray:
        """The rows of the drivers, ascending (the columns of :meth:`driver_values`)."""
        return np.array(self._driver_rows, dtype=np.int64)

    def driver_values(self, t: float) -> np.ndarray:
        """``f(t), df/dt, d2f/dt2`` (rows) of each driver, in row order (columns): ``(3, drivers)``."""
        values = np.empty((3, len(self._driver_rows)))
        for column, row in enumerate(self._driver_rows):
            values[0, column], values[1, column], values[2, column] = self._drivers[row](t)
        return values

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

    def hessian_product(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``Phi_qq[x, Y]``: row k, column j is ``x^T H_k Y[:, j]`` (``(m, k)``), exact."""
        return self._hq(x) @ y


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


@dataclass
class AngleConstraints:
    """Relative-angle coordinates: ``(u.a) sin(theta) + (u.b) cos(theta) = 0``.

    ``u``, ``a`` and ``b`` are linear expressions (``a``, ``b`` may be constant ground
    vectors); the zero is ``u = cos(theta) a - sin(theta) b``: a rotation by theta about
    ``b x a``.
    """

    n: int
    items: list[_Angle] = field(default_factory=list)
    _stack: _AngleEvaluator | None = field(default=None, init=False, repr=False)

    def add(self, label: str, u: Linear3, a: Linear3, b: Linear3, theta: int, w: Linear3 | None = None) -> None:
        """``u`` turns by ``theta`` from ``a`` towards ``-b``; ``w`` (optional) from ``b`` towards ``a``."""
        self.items.append(_Angle(label, u, a, b, theta, w))

    def seed(self, q: np.ndarray) -> None:
        """Put u (and w) on the branch that theta names: ``u = cos a - sin b``, ``w = sin a + cos b``.

        The equation alone is also solved by ``-u``; seeding the position problem's guess
        from the angle keeps Newton-Raphson on the right branch for any angle.
        """
        if not self.items:
            return
        ev = self._evaluator()
        a, b = ev.values(ev.a, q), ev.values(ev.b, q)
        s, c = np.sin(q[ev.theta]), np.cos(q[ev.theta])
        u_new = c[:, None] * a - s[:, None] * b
        w_new = s[:, None] * a + c[:, None] * b
        for k, x in enumerate(self.items):
            _set_block(q, x.u, u_new[k])
            if x.w is not None:
                _set_block(q, x.w, w_new[k])

    @property
    def size(self) -> int:
        return len(self.items)

    @property
    def labels(self) -> list[str]:
        return [x.label for x in self.items]

    def _evaluator(self) -> _AngleEvaluator:
        if self._stack is None or self._stack.count != self.size:
            self._stack = _AngleEvaluator.of(self.items, self.n)
        return self._stack

    def phi(self, q: np.ndarray) -> np.ndarray:
        if not self.items:
            return np.zeros(0)
        ev = self._evaluator()
        u, a, b = ev.values(ev.u, q), ev.values(ev.a, q), ev.values(ev.b, q)
        s, c = np.sin(q[ev.theta]), np.cos(q[ev.theta])
        return _dot(u, a) * s + _dot(u, b) * c

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Rows ``(a s + b c)^T U + (u s)^T A + (u c)^T B``, plus ``dPhi/dtheta`` on theta."""
        jac = np.zeros((self.size, self.n))
        if not self.items:
            return jac
        ev = self._evaluator()
        u, a, b = ev.values(ev.u, q), ev.values(ev.a, q), ev.values(ev.b, q)
        s, c = np.sin(q[ev.theta]), np.cos(q[ev.theta])
        weights = np.hstack([a * s[:, None] + b * c[:, None], u * s[:, None], u * c[:, None]])
        jac += np.einsum("ki,kin->kn", weights, ev.uab)
        jac[np.arange(self.size), ev.theta] += _dot(u, a) * c - _dot(u, b) * s
        return jac

    def acceleration_term(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """``qd^T Phi_qq qd`` for each equation."""
        if not self.items:
            return np.zeros(0)
        ev = self._evaluator()
        u, a, b = ev.values(ev.u, q), ev.values(ev.a, q), ev.values(ev.b, q)
        ud, ad, bd = ev.rates(ev.u, qd), ev.rates(ev.a, qd), ev.rates(ev.b, qd)
        s, c = np.sin(q[ev.theta]), np.cos(q[ev.theta])
        w = qd[ev.theta]
        return (
            -w * w * (_dot(u, a) * s + _dot(u, b) * c)
            + 2.0 * w * (c * (_dot(ud, a) + _dot(u, ad)) - s * (_dot(ud, b) + _dot(u, bd)))
            + 2.0 * (s * _dot(ud, ad) + c * _dot(ud, bd))
        )


    def hessian_product(self, q: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``Phi_qq[x, Y]``: the symmetric bilinear form whose diagonal is :meth:`acceleration_term`.

        With ``ud = U x``, ``ad = A x``, ``bd = B x``, ``w = x[theta]`` (and the same from
        each column of Y, marked ``'``)::

            B = -w w' (u.a s + u.b c) + c [w (ud'.a + u.ad') + w' (ud.a + u.ad)]
                - s [w (ud'.b + u.bd') + w' (ud.b + u.bd)] + s (ud.ad' + ud'.ad) + c (ud.bd' + ud'.bd)

        ``(count, k)`` for Y of shape ``(n, k)``.
        """
        y = np.asarray(y)
        if not self.items:
            return np.zeros((0, y.shape[1]))
        ev = self._evaluator()
        u, a, b = ev.values(ev.u, q), ev.values(ev.a, q), ev.values(ev.b, q)
        ud, ad, bd = ev.rates(ev.u, x), ev.rates(ev.a, x), ev.rates(ev.b, x)
        uy, ay, by = (np.einsum("kin,nj->kij", m.matrix, y) for m in (ev.u, ev.a, ev.b))   # (count, 3, k)
        s, c = np.sin(q[ev.theta])[:, None], np.cos(q[ev.theta])[:, None]
        w, wy = x[ev.theta][:, None], y[ev.theta]

        def dot_y(v: np.ndarray, vy: np.ndarray) -> np.ndarray:   # v (count, 3) . vy (count, 3, k)
            return np.einsum("ki,kij->kj", v, vy)

        ua, ub = _dot(u, a)[:, None], _dot(u, b)[:, None]
        return (-w * wy * (ua * s + ub * c)
                + c * (w * (dot_y(a, uy) + dot_y(u, ay)) + wy * (_dot(ud, a) + _dot(u, ad))[:, None])
                - s * (w * (dot_y(b, uy) + dot_y(u, by)) + wy * (_dot(ud, b) + _dot(u, bd))[:, None])
                + s * (dot_y(ud, ay) + dot_y(ad, uy)) + c * (dot_y(ud, by) + dot_y(bd, uy)))


def _dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Row-wise dot product of two ``(k, 3)`` arrays."""
    return np.einsum("ki,ki->k", x, y)


@dataclass(frozen=True)
class _Stacked:
    """k linear 3-vector expressions as one matrix: ``values = (flat @ q).reshape(k, 3) + const``."""

    matrix: np.ndarray   # (k, 3, n)
    flat: np.ndarray     # (3 k, n)
    const: np.ndarray    # (k, 3)

    @classmethod
    def of(cls, exprs: list[Linear3], n: int) -> _Stacked:
        matrix = np.array([e.matrix(n) for e in exprs])
        return cls(matrix, matrix.reshape(-1, n), np.array([e.const for e in exprs], dtype=float))


@dataclass(frozen=True)
class _AngleEvaluator:
    """The u, a, b expressions of every angle equation, stacked for vectorized evaluation."""

    count: int
    u: _Stacked
    a: _Stacked
    b: _Stacked
    theta: np.ndarray
    uab: np.ndarray      # (k, 9, n): the matrices of u, a and b side by side

    @classmethod
    def of(cls, items: list[_Angle], n: int) -> _AngleEvaluator:
        u, a, b = (_Stacked.of([getattr(x, name) for x in items], n) for name in "uab")
        return cls(len(items), u, a, b, np.array([x.theta for x in items], dtype=int),
                   np.concatenate([u.matrix, a.matrix, b.matrix], axis=1))

    def values(self, stacked: _Stacked, q: np.ndarray) -> np.ndarray:
        return (stacked.flat @ q).reshape(self.count, 3) + stacked.const

    def rates(self, stacked: _Stacked, qd: np.ndarray) -> np.ndarray:
        return (stacked.flat @ qd).reshape(self.count, 3)
