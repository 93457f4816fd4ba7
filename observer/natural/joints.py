"""Joints between natural-coordinate bodies, as stacks of quadratic constraints.

Each builder adds equations to a :class:`~observer.natural.constraints.QuadraticConstraints`
stack and returns their row numbers. Points and directions are
:class:`~observer.natural.coordinates.Linear3` expressions (``body.point(X)``, ``body.vector(V)``,
or constants for the ground). In natural coordinates a joint is often expressed by
SHARING coordinates instead (a wheel shares its centre and spin axis with its knuckle,
the rack shares the chassis axes); these builders are for bodies that do not share.

* spherical: ``a - b = 0`` (3 equations);
* parallel axes: ``u . n1 = u . n2 = 0`` with ``n1, n2`` normal to the other body's axis
  (2 equations);
* revolute: spherical + parallel axes (5);
* cylindrical: point on line, ``(p - r) . n1 = (p - r) . n2 = 0``, + parallel axes (4);
* prismatic: cylindrical + no relative rotation about the axis, ``w . n1 = w0 . n1`` (5);
* distance (massless link): :meth:`QuadraticConstraints.distance` (1).
"""

from __future__ import annotations

import numpy as np

from observer.natural.constraints import QuadraticConstraints
from observer.natural.coordinates import Linear3, constant

_E = np.eye(3)


def spherical(quad: QuadraticConstraints, label: str, a: Linear3, b: Linear3) -> list[int]:
    """Shared point: ``a - b = 0``."""
    return [quad.dot(f"{label} ({'xyz'[k]})", a - b, constant(_E[k]), 0.0) for k in range(3)]


def parallel(quad: QuadraticConstraints, label: str, u: Linear3, n1: Linear3, n2: Linear3) -> list[int]:
    """Axis ``u`` of one body along the axis normal to ``n1`` and ``n2`` of the other."""
    return [quad.dot(f"{label} (axis . n1)", u, n1, 0.0), quad.dot(f"{label} (axis . n2)", u, n2, 0.0)]


def revolute(quad: QuadraticConstraints, label: str, a: Linear3, b: Linear3,
             u: Linear3, n1: Linear3, n2: Linear3) -> list[int]:
    """Shared point ``a = b`` and axis ``u`` normal to ``n1``, ``n2``."""
    return spherical(quad, label, a, b) + parallel(quad, label, u, n1, n2)


def cylindrical(quad: QuadraticConstraints, label: str, p: Linear3, r: Linear3,
                u: Linear3, n1: Linear3, n2: Linear3) -> list[int]:
    """Point ``p`` on the line through ``r`` normal to ``n1`` and ``n2``; axis ``u`` along it."""
    on_line = [quad.dot(f"{label} (on line . n1)", p - r, n1, 0.0),
               quad.dot(f"{label} (on line . n2)", p - r, n2, 0.0)]
    return on_line + parallel(quad, label, u, n1, n2)


def prismatic(quad: QuadraticConstraints, label: str, p: Linear3, r: Linear3,
              u: Linear3, n1: Linear3, n2: Linear3, w: Linear3, value: float) -> list[int]:
    """Cylindrical, plus ``w . n1 = value`` locking the rotation about the axis.

    ``w`` is a direction of the sliding body normal to its axis ``u``; ``value`` its
    design projection on ``n1`` (choose ``w`` and ``n1`` far from orthogonal).
    """
    return cylindrical(quad, label, p, r, u, n1, n2) + [quad.dot(f"{label} (no spin)", w, n1, value)]
