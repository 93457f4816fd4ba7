"""Joint builders: degrees of freedom and the motions they leave free."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from observer.natural import joints
from observer.natural.coordinates import constant
from observer.natural.multibody import MultibodySystem

E = np.eye(3)


def _body_on_ground(kind: str, seed: int = 3):
    """A body at a random pose, joined to the ground at the point A along the axis U."""
    rng = np.random.default_rng(seed)
    rotation = Rotation.random(random_state=rng).as_matrix()
    origin = rng.normal(size=3)
    system = MultibodySystem()
    body = system.add_body("b", origin, rotation, 1.0)
    system.start_constraints()
    system.add_rigid_conditions(body)
    quad = system.quadratic
    # joint frame: body-local axis (1, 0, 0); ground axis = where it points now
    axis_global = rotation[:, 0]
    n1 = np.cross(axis_global, [0.3, 0.5, 0.81])
    n1 /= np.linalg.norm(n1)
    n2 = np.cross(axis_global, n1)
    point_local = np.array([0.2, -0.1, 0.4])
    point_global = origin + rotation @ point_local
    p, u = body.point(point_local), body.vector((1.0, 0.0, 0.0))
    c_point, c_n1, c_n2 = constant(point_global), constant(n1), constant(n2)
    if kind == "spherical":
        joints.spherical(quad, "j", p, c_point)
    elif kind == "revolute":
        joints.revolute(quad, "j", p, c_point, u, c_n1, c_n2)
    elif kind == "cylindrical":
        joints.cylindrical(quad, "j", p, c_point, u, c_n1, c_n2)
    elif kind == "prismatic":
        w = body.vector((0.0, 1.0, 0.0))
        joints.prismatic(quad, "j", p, c_point, u, c_n1, c_n2, w, float(rotation[:, 1] @ n1))
    system.build()
    q = system.coordinates.initial_vector()
    return system, q, body, point_local, point_global, axis_global


def _null_space(system, q):
    jac = system.phi_q(q)
    _, s, vt = np.linalg.svd(jac)
    rank = int(np.sum(s > 1e-10 * s[0]))
    return vt[rank:].T, rank


@pytest.mark.parametrize("kind, dof", [("spherical", 3), ("revolute", 1), ("cylindrical", 2), ("prismatic", 1)])
def test_degrees_of_freedom_and_no_redundancy(kind, dof):
    system, q, *_ = _body_on_ground(kind)
    assert np.abs(system.phi(q, 0.0)).max() < 1e-12
    null, rank = _null_space(system, q)
    assert null.shape[1] == dof
    assert rank == system.constraint_count      # every equation independent


@pytest.mark.parametrize("kind", ["spherical", "revolute", "cylindrical", "prismatic"])
def test_free_motions_are_the_joints(kind):
    """Each admissible velocity is a rigid motion with the joint's kinematics."""
    system, q, body, point_local, point_global, axis = _body_on_ground(kind)
    null, _ = _null_space(system, q)
    for k in range(null.shape[1]):
        qd = null[:, k]
        omega = body.angular_velocity(q, qd)
        v_point = body.point(point_local).rate(qd)
        if kind in ("spherical", "revolute"):
            assert np.linalg.norm(v_point) < 1e-10                # the joint point stays
        if kind in ("revolute", "cylindrical"):
            assert np.linalg.norm(np.cross(omega, axis)) < 1e-10 * max(1.0, np.linalg.norm(omega))
        if kind in ("cylindrical", "prismatic"):
            assert np.linalg.norm(np.cross(v_point, axis)) < 1e-10  # slides along the axis only
        if kind == "prismatic":
            assert np.linalg.norm(omega) < 1e-10
