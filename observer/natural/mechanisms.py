"""Small mechanisms with known answers, built with the natural-coordinate library.

* :func:`pendulum`: a bar swinging about a ground-fixed horizontal axis; independent
  coordinate: its angle (a relative-angle coordinate);
* :func:`four_bar`: a planar four-bar, a crank-rocker (crank, coupler, rocker, with a
  spring-damper, as in the paper's refs. [2, 3]), modelled spatially with revolute joints,
  which makes one constraint redundant (the rank-robust path of
  :class:`~observer.natural.matrix_r.MatrixR`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from observer.natural.bodies import NaturalBody
from observer.natural.coordinates import block, constant
from observer.natural.forces import PointSpringDamper
from observer.natural.joints import spherical
from observer.natural.matrix_r import MatrixR
from observer.natural.multibody import MultibodySystem

EX, EY, EZ = np.eye(3)


def _add_bar(system: MultibodySystem, name: str, origin, angle: float, length: float, mass: float) -> NaturalBody:
    """A slender bar in the x-z plane: basis at one end, v1 along it, v2 = y."""
    c, s = np.cos(angle), np.sin(angle)
    v1 = np.array([c, 0.0, s])
    v3 = np.cross(v1, EY)
    coords = system.coordinates
    o = coords.add_vector(f"{name}.r0", origin)
    a1 = coords.add_vector(f"{name}.v1", v1)
    a2 = coords.add_vector(f"{name}.v2", EY)
    a3 = coords.add_vector(f"{name}.v3", v3)
    j = mass * length**2 / 12.0
    body = NaturalBody(name, o, (a1, a2, a3), mass, (0.5 * length, 0.0, 0.0),
                       ((1e-6 * j, 0, 0), (0, j, 0), (0, 0, j)))
    system.bodies.append(body)
    return body


def _axis_y(system: MultibodySystem, body: NaturalBody) -> None:
    """v2 stays along the ground y axis (with |v2| = 1: two equations)."""
    v2 = block(body.axes[1])
    system.quadratic.dot(f"{body.name}: v2.x = 0", v2, constant(EX), 0.0)
    system.quadratic.dot(f"{body.name}: v2.z = 0", v2, constant(EZ), 0.0)


@dataclass(frozen=True)
class Mechanism:
    system: MultibodySystem
    kinematics: MatrixR
    bodies: dict[str, NaturalBody]


def pendulum(length: float = 1.0, mass: float = 2.0, angle0: float = -0.5, g: float = 9.81) -> Mechanism:
    """A bar pinned at the origin, angle from +x about +y... measured as ``theta``.

    With the bar's axis ``v1 = cos(theta) e_x - sin(theta) e_z`` the independent coordinate
    theta is the angle below the horizontal (gravity along -z).
    """
    system = MultibodySystem(gravity=(0.0, 0.0, -g))
    bar = _add_bar(system, "bar", (0.0, 0.0, 0.0), -angle0, length, mass)
    theta = system.coordinates.add_scalar("theta", angle0)
    system.start_constraints()
    system.add_rigid_conditions(bar)
    _axis_y(system, bar)
    spherical(system.quadratic, "pivot", bar.point((0, 0, 0)), constant((0, 0, 0)))
    system.angles.add("theta", block(bar.axes[0]), constant(EX), constant(EZ), theta, w=block(bar.axes[2]))
    system.build()
    return Mechanism(system, MatrixR(system, (theta,)), {"bar": bar})


def four_bar(spring: bool = True) -> Mechanism:
    """A Grashof crank-rocker: ground 2 m, crank 1 m, rocker 1.5 m, coupler 1.80 m (set by
    the design pose: crank vertical, rocker at 100 deg), so the crank turns fully without a
    singular position; crank angle as independent coordinate; a spring-damper from the
    ground to the coupler's midpoint, unstretched at the design pose."""
    system = MultibodySystem(gravity=(0.0, 0.0, -9.81))
    a0, b0 = np.array([0.0, 0.0, 0.0]), np.array([2.0, 0.0, 0.0])
    crank_angle, rocker_angle, rocker_length = np.pi / 2, np.radians(100.0), 1.5
    a = a0 + np.array([np.cos(crank_angle), 0, np.sin(crank_angle)])
    b = b0 + rocker_length * np.array([np.cos(rocker_angle), 0.0, np.sin(rocker_angle)])
    coupler_length = float(np.linalg.norm(b - a))
    coupler_angle = float(np.arctan2(b[2] - a[2], b[0] - a[0]))
    crank = _add_bar(system, "crank", a0, crank_angle, 1.0, 1.0)
    coupler = _add_bar(system, "coupler", a, coupler_angle, coupler_length, 2.0)
    rocker = _add_bar(system, "rocker", b0, rocker_angle, rocker_length, 1.5)
    theta = system.coordinates.add_scalar("theta", crank_angle)
    system.start_constraints()
    for body in (crank, coupler, rocker):
        system.add_rigid_conditions(body)
        _axis_y(system, body)
    spherical(system.quadratic, "A0", crank.point((0, 0, 0)), constant(a0))
    spherical(system.quadratic, "B0", rocker.point((0, 0, 0)), constant(b0))
    spherical(system.quadratic, "A", coupler.point((0, 0, 0)), crank.point((1.0, 0, 0)))
    spherical(system.quadratic, "B", coupler.point((coupler_length, 0, 0)), rocker.point((rocker_length, 0, 0)))
    # crank angle measured from +x towards +z: v1 = cos(theta) e_x + sin(theta) e_z
    system.angles.add("theta", block(crank.axes[0]), constant(EX), constant(-EZ), theta,
                      w=block(crank.axes[2]).scaled(-1.0))
    if spring:
        anchor = np.array([1.0, 0.0, -1.0])
        middle = 0.5 * (a + b)
        system.forces.append(PointSpringDamper(
            coupler.point((0.5 * coupler_length, 0, 0)), constant(anchor), stiffness=400.0, damping=2.0,
            preload=0.0, length0=float(np.linalg.norm(middle - anchor))))
    system.build()
    return Mechanism(system, MatrixR(system, (theta,)), {"crank": crank, "coupler": coupler, "rocker": rocker})
