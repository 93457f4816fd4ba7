"""A multibody system in natural coordinates: Eq. (3) of the paper.

``M qdd + Phi_q^T lambda = Q``, ``Phi(q, t) = 0``, with M the constant mass matrix of the
bodies, Phi the stacked quadratic and angle constraints, and Q the applied forces of the
force elements (gravity, springs, dampers, bars, tires, torques).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from observer.natural.bodies import NaturalBody
from observer.natural.constraints import AngleConstraints, QuadraticConstraints
from observer.natural.coordinates import CoordinateVector, block
from observer.natural.force_batches import batch_force_elements


class ForceElement(Protocol):
    """Anything that adds generalized forces ``Q(q, qd, t)``."""

    def add_to(self, qforce: np.ndarray, q: np.ndarray, qd: np.ndarray, t: float) -> None: ...


@dataclass
class MultibodySystem:
    """Coordinates, bodies, constraints and forces; build once, then evaluate."""

    coordinates: CoordinateVector = field(default_factory=CoordinateVector)
    bodies: list[NaturalBody] = field(default_factory=list)
    forces: list[ForceElement] = field(default_factory=list)
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    quadratic: QuadraticConstraints | None = None
    angles: AngleConstraints | None = None

    def add_body(self, name: str, origin, rotation, mass: float, com_local=(0.0, 0.0, 0.0),
                 inertia_com_local=((1.0, 0, 0), (0, 1.0, 0), (0, 0, 1.0))) -> NaturalBody:
        """A body with its own basis: origin point and the columns of ``rotation``."""
        a = np.asarray(rotation, dtype=float)
        o = self.coordinates.add_vector(f"{name}.r0", origin)
        axes = tuple(self.coordinates.add_vector(f"{name}.v{k + 1}", a[:, k]) for k in range(3))
        body = NaturalBody(name, o, axes, mass, tuple(com_local), tuple(map(tuple, inertia_com_local)))
        self.bodies.append(body)
        return body

    def add_rigid_conditions(self, body: NaturalBody) -> None:
        """The six unit and orthogonality conditions of a body's basis vectors."""
        v = [block(s) for s in body.axes]
        for i in range(3):
            self.quadratic.dot(f"{body.name}: |v{i + 1}| = 1", v[i], v[i], 1.0)
        for i, j in ((0, 1), (1, 2), (0, 2)):
            self.quadratic.dot(f"{body.name}: v{i + 1}.v{j + 1} = 0", v[i], v[j], 0.0)

    def start_constraints(self) -> None:
        """Fix the coordinate count and open the constraint stacks."""
        n = self.coordinates.size
        self.quadratic = QuadraticConstraints(n)
        self.angles = AngleConstraints(n)

    def build(self) -> None:
        """Freeze: sparse constraint matrices, constant mass matrix and gravity forces."""
        n = self.coordinates.size
        if self.quadratic is None:
            self.start_constraints()
        self.quadratic.build()
        self.mass = np.zeros((n, n))
        eye = np.eye(3)
        self.gravity_force = np.zeros(n)
        g = np.asarray(self.gravity, dtype=float)
        for body in self.bodies:
            blocks = body.mass_blocks()
            for i, si in enumerate(body.blocks):
                for j, sj in enumerate(body.blocks):
                    self.mass[si:si + 3, sj:sj + 3] += blocks[i, j] * eye
                # gravity: the body's weight at its CoM, M_body @ [g, 0, 0, 0]
                self.gravity_force[si:si + 3] += blocks[i, 0] * g
        self._batch_forces()

    @property
    def n(self) -> int:
        return self.coordinates.size

    @property
    def constraint_count(self) -> int:
        return self.quadratic.size + self.angles.size

    @property
    def constraint_labels(self) -> list[str]:
        return self.quadratic.labels + self.angles.labels

    def phi(self, q: np.ndarray, t: float) -> np.ndarray:
        """Phi(q, t)."""
        return np.concatenate([self.quadratic.phi(q, t), self.angles.phi(q)])

    def phi_q(self, q: np.ndarray) -> np.ndarray:
        """Phi_q (dense)."""
        return np.vstack([self.quadratic.jacobian(q), self.angles.jacobian(q)])

    def phi_t(self, t: float) -> np.ndarray:
        """dPhi/dt at fixed q."""
        return np.concatenate([self.quadratic.phi_t(t), np.zeros(self.angles.size)])

    def acceleration_term(self, q: np.ndarray, qd: np.ndarray, t: float) -> np.ndarray:
        """``dPhi_q/dt qd + Phi_tt``: ``Phi_q qdd = -acceleration_term``."""
        return np.concatenate([
            self.quadratic.acceleration_term(qd, t), self.angles.acceleration_term(q, qd)
        ])

    def hessian_product(self, q: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``Phi_qq[x, Y]`` (``(m, k)``): the derivative of ``Phi_q x`` along each column of Y."""
        return np.vstack([self.quadratic.hessian_product(x, y), self.angles.hessian_product(q, x, y)])

    def acceleration_term_derivative(self, q: np.ndarray, qd: np.ndarray, t: float, y: np.ndarray) -> np.ndarray:
        """``d/dq [dPhi_q/dt qd] Y`` at fixed qd: third derivatives of Phi (``(m, k)``).

        Zero for the quadratic constraints (their Hessians are constant); for the angle
        constraints by the complex step ``Im T(q + i h y_j) / h`` with ``h = 1e-30``, which
        has no subtractive cancellation and is exact to round-off for this analytic T.
        """
        y = np.asarray(y)
        out = np.zeros((self.constraint_count, y.shape[1]))
        if self.angles.size:
            h = 1e-30
            rows = slice(self.quadratic.size, None)
            for j in range(y.shape[1]):
                out[rows, j] = self.angles.acceleration_term(q + 1j * h * y[:, j], qd).imag / h
        return out

    def applied_forces(self, q: np.ndarray, qd: np.ndarray, t: float) -> np.ndarray:
        """Q(q, qd, t): gravity plus every force element (springs and tires in batches)."""
        if self._batched_from != len(self.forces):   # an element was added after build()
            self._batch_forces()
        qforce = self.gravity_force.copy()
        for element in self._batched:
            element.add_to(qforce, q, qd, t)
        return qforce

    def applied_forces_one_by_one(self, q: np.ndarray, qd: np.ndarray, t: float) -> np.ndarray:
        """Q(q, qd, t) summed element by element: the reference for the batched sum."""
        qforce = self.gravity_force.copy()
        for element in self.forces:
            element.add_to(qforce, q, qd, t)
        return qforce

    def _batch_forces(self) -> None:
        self._batched = batch_force_elements(self.forces, self.n)
        self._batched_from = len(self.forces)
