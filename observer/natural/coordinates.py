"""Natural coordinates: the coordinate vector q and linear expressions in it.

In natural coordinates (García de Jalón and Bayo, the paper's ref. [4]) a rigid body is
described by points and unit vectors whose Cartesian components are the coordinates;
relative coordinates (distances, angles) may be added as scalars. Any body-fixed point or
vector is then a LINEAR combination of the body's basis::

    r = r0 + X v1 + Y v2 + Z v3

so that all rigid-body and joint constraints are quadratic in q, and the mass matrix is
constant. :class:`Linear3` is such a 3-vector expression ``sum_k c_k q[s_k:s_k+3] + c0``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Linear3:
    """A 3-vector linear in q: ``sum(coef * q[start:start+3]) + const``."""

    terms: tuple[tuple[float, int], ...]
    const: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        # evaluation as one gather and one small product: coef @ q[index]
        index = np.array([[s, s + 1, s + 2] for _, s in self.terms], dtype=int).reshape(-1, 3)
        object.__setattr__(self, "_index", index)
        object.__setattr__(self, "_coef", np.array([c for c, _ in self.terms], dtype=float))
        object.__setattr__(self, "_const", np.array(self.const, dtype=float))

    def __add__(self, other: Linear3) -> Linear3:
        return Linear3(self.terms + other.terms, tuple(np.add(self.const, other.const)))

    def __sub__(self, other: Linear3) -> Linear3:
        return self + other.scaled(-1.0)

    def scaled(self, factor: float) -> Linear3:
        """``factor * self``."""
        return Linear3(tuple((factor * c, s) for c, s in self.terms), tuple(factor * np.asarray(self.const)))

    def matrix(self, n: int) -> np.ndarray:
        """``(3, n)`` matrix C with ``self = C q + const``."""
        c = np.zeros((3, n))
        for coef, start in self.terms:
            c[:, start:start + 3] += coef * np.eye(3)
        return c

    def value(self, q: np.ndarray) -> np.ndarray:
        """Evaluate at q."""
        return self._coef @ q[self._index] + self._const

    def rate(self, qd: np.ndarray) -> np.ndarray:
        """Time derivative for the coordinate velocities qd (constants drop out)."""
        return self._coef @ qd[self._index]


def block(start: int) -> Linear3:
    """The coordinate block ``q[start:start+3]`` as an expression."""
    return Linear3(((1.0, start),))


def constant(vector) -> Linear3:
    """A constant vector (a ground point) as an expression."""
    v = np.asarray(vector, dtype=float)
    return Linear3((), (float(v[0]), float(v[1]), float(v[2])))


@dataclass
class CoordinateVector:
    """Registry of named coordinates with their initial (design) values."""

    names: list[str] = field(default_factory=list)
    initial: list[float] = field(default_factory=list)

    @property
    def size(self) -> int:
        return len(self.names)

    def add_vector(self, name: str, value) -> int:
        """Register a point or unit vector (3 coordinates); returns its start index."""
        start = self.size
        v = np.asarray(value, dtype=float)
        if v.shape != (3,):
            raise ValueError(f"coordinate '{name}' needs 3 components, got {v.shape}")
        for axis, comp in zip("xyz", v):
            self.names.append(f"{name}.{axis}")
            self.initial.append(float(comp))
        return start

    def add_scalar(self, name: str, value: float) -> int:
        """Register a relative coordinate (distance, angle); returns its index."""
        self.names.append(name)
        self.initial.append(float(value))
        return self.size - 1

    def index(self, name: str) -> int:
        """Index of a coordinate by its full name (``chassis.p1.x`` or ``d_fl``)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no coordinate named {name!r}") from None

    def initial_vector(self) -> np.ndarray:
        return np.array(self.initial, dtype=float)
