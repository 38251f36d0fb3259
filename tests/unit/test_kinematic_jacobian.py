"""Analytic FK Jacobians against central finite differences (style.md §2), at random states."""

import numpy as np
import pytest

from solvers.body.kinematic_jacobian import (
    AttachedPoints,
    attached_positions,
    orientation_jacobian,
    point_jacobian,
    so3_left_jacobian,
)
from solvers.body.kinematics import forward_kinematics, rotvec_to_matrix
from solvers.body.skeleton import PARENTS, joint_index
from tests.helpers.rigs import random_skeleton


def _flat(pose, trans):
    return np.concatenate([trans, pose.reshape(-1)])


def _unflat(x):
    return x[3:].reshape(24, 3), x[:3]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_point_jacobian_matches_finite_differences(seed):
    rng = np.random.default_rng(seed)
    rest = random_skeleton(rng)
    pose = rng.normal(0.0, 0.8, (1, 24, 3))
    pose[0, 5] = 1e-7  # a joint at (almost) zero rotation exercises the series branch
    trans = rng.normal(0.0, 1.0, (1, 3))
    pts = AttachedPoints(
        joints=np.array([0, 4, 15, 20, 23, 10, 7]),
        offsets=rng.normal(0.0, 0.05, (7, 3)) * np.array([[0], [1], [1], [1], [0], [1], [1]]),
        names=tuple("abcdefg"),
    )

    def f(x):
        p, t = _unflat(x)
        return attached_positions(forward_kinematics(PARENTS, rest, p[None], t[None]), pts)[0].ravel()

    x0 = _flat(pose[0], trans[0])
    fk = forward_kinematics(PARENTS, rest, pose, trans)
    jac = point_jacobian(PARENTS, pose, fk, pts)[0].reshape(-1, x0.size)
    h = 1e-6
    num = np.stack([(f(x0 + h * e) - f(x0 - h * e)) / (2 * h) for e in np.eye(x0.size)], axis=1)
    np.testing.assert_allclose(jac, num, atol=2e-7)
    # Structure: a point never depends on joints outside its chain.
    foot = pts.names.index("f")
    lh = joint_index("left_hand")
    assert np.all(jac[3 * foot : 3 * foot + 3, 3 + 3 * lh : 6 + 3 * lh] == 0.0)


def test_orientation_jacobian_matches_finite_differences():
    rng = np.random.default_rng(5)
    rest = random_skeleton(rng)
    pose = rng.normal(0.0, 0.8, (1, 24, 3))
    trans = np.zeros((1, 3))
    joint = joint_index("right_hand")

    def f(x):
        p, t = _unflat(x)
        return forward_kinematics(PARENTS, rest, p[None], t[None]).rotations[0, joint].ravel()

    x0 = _flat(pose[0], trans[0])
    fk = forward_kinematics(PARENTS, rest, pose, trans)
    jac = orientation_jacobian(PARENTS, pose, fk, joint)[0]
    h = 1e-6
    num = np.stack([(f(x0 + h * e) - f(x0 - h * e)) / (2 * h) for e in np.eye(x0.size)], axis=1)
    np.testing.assert_allclose(jac, num, atol=2e-7)


def test_left_jacobian_is_the_exp_map_derivative():
    rng = np.random.default_rng(6)
    for w in [rng.normal(0, 1, 3), np.array([1e-6, -2e-6, 0.0]), np.array([0.0, 3.0, 0.0])]:
        r = rotvec_to_matrix(w)
        jl = so3_left_jacobian(w)
        h = 1e-6
        for i in range(3):
            e = np.eye(3)[i]
            d = (rotvec_to_matrix(w + h * e) - rotvec_to_matrix(w - h * e)) / (2 * h)
            omega = d @ r.T  # should be [J_l e_i]_x
            np.testing.assert_allclose(omega, -omega.T, atol=1e-8)
            np.testing.assert_allclose([omega[2, 1], omega[0, 2], omega[1, 0]], jl[:, i], atol=1e-8)
