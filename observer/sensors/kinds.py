"""Sensor kinds on natural coordinates, each with its output and exact partials.

Notation: a body's basis is ``(r0, v1, v2, v3)`` (coordinate blocks of q), ``A = [v1 v2 v3]``;
a body-fixed point is the linear expression ``r_P = C_P q + c_P``
(:class:`~observer.natural.coordinates.Linear3`), so ``dr_P/dt = C_P qd`` and
``d2r_P/dt2 = C_P qdd``. Every kind gives ``h`` and ``(h_q, h_qd, h_qdd)``; the chain to
C1, C2 is :func:`observer.sensors.measurement.sensor_jacobians`.

==========================  =====  ==========================================================
kind                        level  h
==========================  =====  ==========================================================
CoordinateSensor            0      ``q[index]`` (the paper's sensors: independent coordinates)
CoordinateRateSensor        1      ``qd[index]`` (e.g. a wheel's spin rate ``dtheta/dt``)
PointPositionSensor         0      ``r_P`` in the ground frame (GNSS antenna)
PointVelocitySensor         1      ``dr_P/dt`` in the ground frame
BodyGyro                    1      body angular velocity in body axes:
                                   ``(v3 . dv2/dt, v1 . dv3/dt, v2 . dv1/dt)``
BodyAccelerometer           2      specific force in body axes, ``A^T (d2r_P/dt2 - g)``
ProjectedDisplacementSensor 0      ``(r_a - r_b) . d`` with d a body vector (a rack's travel)
==========================  =====  ==========================================================

The gyro's components are those of the skew matrix ``A^T dA/dt`` (exact on an orthonormal
basis, i.e. on the constraint manifold).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from observer.natural.bodies import NaturalBody
from observer.natural.coordinates import Linear3
from observer.natural.matrix_r import MatrixR
from observer.sensors.measurement import Sensor, SensorInfo
from observer.sensors.product_terms import QD, QDD, Q, ProductTerm, linear_term, unit


def _selection(index: tuple[int, ...], n: int) -> np.ndarray:
    out = np.zeros((len(index), n))
    out[np.arange(len(index)), list(index)] = 1.0
    return out


def _constant(a: np.ndarray) -> np.ndarray:
    """``a`` made read-only: a constant partial built once and handed out to every caller."""
    a.setflags(write=False)
    return a


def _check_size(info: SensorInfo, size: int, what: str) -> None:
    if info.size != size:
        raise ValueError(f"sensor {info.name!r}: {what} gives {size} channels, info names {info.size}")


@dataclass(frozen=True)
class CoordinateSensor:
    """``h = q[index]``."""

    info: SensorInfo
    index: tuple[int, ...]
    n: int
    level: int = 0

    def __post_init__(self) -> None:
        _check_size(self.info, len(self.index), "index")

    @cached_property
    def _h_q(self) -> np.ndarray:
        return _constant(_selection(self.index, self.n))

    def output(self, q, qd, qdd) -> np.ndarray:
        return q[list(self.index)]

    def partials(self, q, qd, qdd):
        return self._h_q, None, None

    def product_terms(self) -> tuple[ProductTerm, ...]:
        """``e_i . q`` per channel (:mod:`observer.sensors.product_terms`)."""
        return tuple(linear_term(k, unit(self.n, i), 0.0, Q) for k, i in enumerate(self.index))


@dataclass(frozen=True)
class CoordinateRateSensor:
    """``h = qd[index]``."""

    info: SensorInfo
    index: tuple[int, ...]
    n: int
    level: int = 1

    def __post_init__(self) -> None:
        _check_size(self.info, len(self.index), "index")

    @cached_property
    def _partials(self) -> tuple[np.ndarray, np.ndarray, None]:
        return _constant(np.zeros((len(self.index), self.n))), _constant(_selection(self.index, self.n)), None

    def output(self, q, qd, qdd) -> np.ndarray:
        return qd[list(self.index)]

    def partials(self, q, qd, qdd):
        return self._partials

    def product_terms(self) -> tuple[ProductTerm, ...]:
        """``e_i . qd`` per channel."""
        return tuple(linear_term(k, unit(self.n, i), 0.0, QD) for k, i in enumerate(self.index))


@dataclass(frozen=True)
class PointPositionSensor:
    """``h = r_P = C_P q + c_P`` (ground frame)."""

    info: SensorInfo
    point: Linear3
    n: int
    level: int = 0

    def __post_init__(self) -> None:
        _check_size(self.info, 3, "a point")

    def output(self, q, qd, qdd) -> np.ndarray:
        return self.point.value(q)

    def partials(self, q, qd, qdd):
        return self.point.matrix(self.n), None, None

    def product_terms(self) -> tuple[ProductTerm, ...]:
        """``C_P[k] . q + c_P[k]`` per component."""
        c_p = self.point.matrix(self.n)
        return tuple(linear_term(k, c_p[k], self.point.const[k], Q) for k in range(3))


@dataclass(frozen=True)
class PointVelocitySensor:
    """``h = dr_P/dt = C_P qd`` (ground frame)."""

    info: SensorInfo
    point: Linear3
    n: int
    level: int = 1

    def __post_init__(self) -> None:
        _check_size(self.info, 3, "a point")

    def output(self, q, qd, qdd) -> np.ndarray:
        return self.point.rate(qd)

    def partials(self, q, qd, qdd):
        return np.zeros((3, self.n)), self.point.matrix(self.n), None

    def product_terms(self) -> tuple[ProductTerm, ...]:
        """``C_P[k] . qd`` per component."""
        c_p = self.point.matrix(self.n)
        return tuple(linear_term(k, c_p[k], 0.0, QD) for k in range(3))


def _block(q: np.ndarray, start: int) -> np.ndarray:
    return q[start:start + 3]


@dataclass(frozen=True)
class BodyGyro:
    """Body angular velocity in body axes: ``(v3 . dv2/dt, v1 . dv3/dt, v2 . dv1/dt)``."""

    info: SensorInfo
    body: NaturalBody
    n: int
    level: int = 1

    #: (axis whose rate is read, axis it is projected on) per component
    _PAIRS = ((1, 2), (2, 0), (0, 1))

    def __post_init__(self) -> None:
        _check_size(self.info, 3, "a gyro")

    def output(self, q, qd, qdd) -> np.ndarray:
        ax = self.body.axes
        return np.array([_block(q, ax[j]) @ _block(qd, ax[i]) for i, j in self._PAIRS])

    def partials(self, q, qd, qdd):
        ax = self.body.axes
        h_q, h_qd = np.zeros((3, self.n)), np.zeros((3, self.n))
        for k, (i, j) in enumerate(self._PAIRS):
            h_q[k, ax[j]:ax[j] + 3] += _block(qd, ax[i])
            h_qd[k, ax[i]:ax[i] + 3] += _block(q, ax[j])
        return h_q, h_qd, None

    def product_terms(self) -> tuple[ProductTerm, ...]:
        """``sum_x q[v_j + x] qd[v_i + x]`` per component (x over the three Cartesian components)."""
        ax, n = self.body.axes, self.n
        return tuple(ProductTerm(k, unit(n, ax[j] + x), 0.0, Q, unit(n, ax[i] + x), 0.0, QD)
                     for k, (i, j) in enumerate(self._PAIRS) for x in range(3))


@dataclass(frozen=True)
class BodyAccelerometer:
    """Specific force at a body point in body axes: ``f_k = v_k . (C_P qdd - g)``.

    ``gravity`` is the ground-frame vector g (``(0, 0, -9.81)``): at rest ``f = -A^T g``,
    +9.81 along a vertical body z axis.
    """

    info: SensorInfo
    body: NaturalBody
    local_point: tuple[float, float, float]
    gravity: tuple[float, float, float]
    n: int
    level: int = 2

    def __post_init__(self) -> None:
        _check_size(self.info, 3, "an accelerometer")

    @cached_property
    def point(self) -> Linear3:
        """``r_P = C_P q + c_P`` (the body and the point are fixed: built once)."""
        return self.body.point(self.local_point)

    @cached_property
    def _point_matrix(self) -> np.ndarray:
        """``C_P`` (3 x n), constant."""
        return _constant(self.point.matrix(self.n))

    def output(self, q, qd, qdd) -> np.ndarray:
        rel = self.point.rate(qdd) - np.asarray(self.gravity)
        return np.array([_block(q, s) @ rel for s in self.body.axes])

    def partials(self, q, qd, qdd):
        rel = self.point.rate(qdd) - np.asarray(self.gravity)
        c_p = self._point_matrix
        h_q, h_qdd = np.zeros((3, self.n)), np.zeros((3, self.n))
        for k, s in enumerate(self.body.axes):
            h_q[k, s:s + 3] += rel
            h_qdd[k] = _block(q, s) @ c_p
        return h_q, np.zeros((3, self.n)), h_qdd

    def product_terms(self) -> tuple[ProductTerm, ...]:
        """``sum_x q[v_k + x] (C_P[x] . qdd - g_x)`` per component."""
        c_p, n = self._point_matrix, self.n
        return tuple(ProductTerm(k, unit(n, s + x), 0.0, Q, np.array(c_p[x]), -float(self.gravity[x]), QDD)
                     for k, s in enumerate(self.body.axes) for x in range(3))


@dataclass(frozen=True)
class ProjectedDisplacementSensor:
    """``h = (r_a - r_b) . d``: the travel of a point along a body direction (a rack)."""

    info: SensorInfo
    a: Linear3
    b: Linear3
    direction: Linear3
    n: int
    level: int = 0

    def __post_init__(self) -> None:
        _check_size(self.info, 1, "a displacement")

    def output(self, q, qd, qdd) -> np.ndarray:
        return np.array([(self.a.value(q) - self.b.value(q)) @ self.direction.value(q)])

    def partials(self, q, qd, qdd):
        rel = self.a.value(q) - self.b.value(q)
        h_q = self.direction.value(q) @ (self.a - self.b).matrix(self.n) + rel @ self.direction.matrix(self.n)
        return h_q[None, :], None, None

    def product_terms(self) -> tuple[ProductTerm, ...]:
        """``sum_x ((a - b)[x] . q + (a0 - b0)[x]) (d[x] . q + d0[x])``."""
        rel, n = self.a - self.b, self.n
        m_rel, m_dir = rel.matrix(n), self.direction.matrix(n)
        return tuple(ProductTerm(0, m_rel[x], float(rel.const[x]), Q, m_dir[x], float(self.direction.const[x]), Q)
                     for x in range(3))


def coordinate_sensor(kinematics: MatrixR, name: str, names: Sequence[str] | None, sample_covariance: np.ndarray
                      ) -> Sensor:
    """The paper's sensors: every independent coordinate, ``h = z`` (Eq. 11), with a full
    per-sample covariance; channel names ``z[i]`` by default."""
    ni = kinematics.n_independent
    channels = tuple(f"z[{i}]" for i in range(ni)) if names is None else tuple(str(x) for x in names)
    if len(channels) != ni:
        raise ValueError(f"{len(channels)} channel names given for {ni} channels")
    cov = np.asarray(sample_covariance, dtype=float)
    info = SensorInfo(name, channels, ("-",) * ni, tuple(np.sqrt(np.diag(cov))), None, cov)
    return CoordinateSensor(info, tuple(int(i) for i in kinematics.iz), kinematics.system.n)
