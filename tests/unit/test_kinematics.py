"""Known-answer tests of the vectorised FK and linear blend skinning (synthetic skeletons)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from solvers.body.kinematics import (
    forward_kinematics,
    linear_blend_skinning,
    quaternion_to_rotvec,
    rotvec_to_matrix,
    rotvec_to_quaternion,
    skinning_matrix,
)
from solvers.body.skeleton import JOINT_NAMES, PARENTS, check_parents, joint_index
from solvers.errors import SolverInputError
from tests.helpers.rigs import random_skeleton


def _mesh(rng, rest, n=400):
    """Random vertices, each weighted to up to 4 random joints."""
    verts = rest[rng.integers(0, 24, n)] + rng.normal(0.0, 0.05, (n, 3))
    idx = np.stack([rng.choice(24, 4, replace=False) for _ in range(n)])
    w = rng.random((n, 4))
    w[:, 2:] *= rng.random((n, 1)) < 0.5
    return verts, idx, w / w.sum(axis=1, keepdims=True)


def _random_fk(seed, n, pose_sd, trans_sd):
    """A random skeleton, ``n`` frames of random pose and root translation, and their FK."""
    rng = np.random.default_rng(seed)
    rest = random_skeleton(rng)
    pose = rng.normal(0.0, pose_sd, (n, 24, 3))
    trans = rng.normal(0.0, trans_sd, (n, 3))
    return rest, pose, trans, forward_kinematics(PARENTS, rest, pose, trans)


def test_rest_pose_is_exact():
    rng = np.random.default_rng(0)
    rest = random_skeleton(rng)
    verts, idx, w = _mesh(rng, rest)
    fk = forward_kinematics(PARENTS, rest, np.zeros((3, 24, 3)), np.zeros((3, 3)))
    assert np.array_equal(fk.joints, np.broadcast_to(rest, (3, 24, 3)))
    assert np.array_equal(fk.rotations, np.broadcast_to(np.eye(3), (3, 24, 3, 3)))
    out = linear_blend_skinning(verts, skinning_matrix(idx, w, 24), fk.skinning)
    np.testing.assert_allclose(out, np.broadcast_to(verts, out.shape), atol=1e-15)


def test_random_pose_keeps_bone_lengths_and_translation():
    rest, _, trans, fk = _random_fk(1, 50, 1.0, 2.0)
    child = np.arange(1, 24)
    rest_len = np.linalg.norm(rest[child] - rest[PARENTS[child]], axis=-1)
    posed_len = np.linalg.norm(fk.joints[:, child] - fk.joints[:, PARENTS[child]], axis=-1)
    np.testing.assert_allclose(posed_len, np.broadcast_to(rest_len, posed_len.shape), rtol=1e-12)
    np.testing.assert_allclose(fk.joints[:, 0], rest[0] + trans, atol=1e-12)
    # Rotations stay orthonormal.
    eye = np.einsum("fjab,fjcb->fjac", fk.rotations, fk.rotations)
    np.testing.assert_allclose(eye, np.broadcast_to(np.eye(3), eye.shape), atol=1e-12)


def test_fk_matches_per_frame_chain_of_4x4_matrices():
    rest, pose, trans, fk = _random_fk(2, 4, 0.8, 1.0)
    for f in range(4):
        g = [None] * 24
        for j in range(24):
            m = np.eye(4)
            m[:3, :3] = Rotation.from_rotvec(pose[f, j]).as_matrix()
            m[:3, 3] = rest[j] - (rest[PARENTS[j]] if j else -trans[f])
            g[j] = m if j == 0 else g[PARENTS[j]] @ m
        np.testing.assert_allclose(np.stack(g)[:, :3, 3], fk.joints[f], atol=1e-12)


def test_single_joint_rotation_matches_analytic_rotation():
    """Rotating only the left knee moves every vertex skinned to the shin/foot rigidly about the knee."""
    rng = np.random.default_rng(3)
    rest = random_skeleton(rng)
    knee = joint_index("left_knee")
    below = [knee, joint_index("left_ankle"), joint_index("left_foot")]
    n = 300
    owner = rng.integers(0, 24, n)
    verts = rest[owner] + rng.normal(0.0, 0.05, (n, 3))
    idx = np.stack([owner, (owner + 1) % 24, (owner + 2) % 24, (owner + 3) % 24], axis=1)
    w = np.zeros((n, 4))
    w[:, 0] = 1.0
    w_mat = skinning_matrix(idx, w, 24)
    axis_angle = np.array([0.7, -0.2, 0.4])
    pose = np.zeros((1, 24, 3))
    pose[0, knee] = axis_angle
    fk = forward_kinematics(PARENTS, rest, pose)
    out = linear_blend_skinning(verts, w_mat, fk.skinning)[0]
    r = Rotation.from_rotvec(axis_angle).as_matrix()
    moved = np.isin(owner, below)
    np.testing.assert_allclose(out[moved], (verts[moved] - rest[knee]) @ r.T + rest[knee], atol=1e-12)
    np.testing.assert_allclose(out[~moved], verts[~moved], atol=1e-12)
    # A vertex split 50/50 between a rotated and a fixed joint lands at the mean of both images.
    half = skinning_matrix(np.array([[knee, 0, 1, 2]]), np.array([[0.5, 0.5, 0.0, 0.0]]), 24)
    p = rest[knee] + np.array([[0.1, -0.2, 0.05]])
    got = linear_blend_skinning(p, half, fk.skinning)[0, 0]
    np.testing.assert_allclose(got, 0.5 * ((p[0] - rest[knee]) @ r.T + rest[knee]) + 0.5 * p[0], atol=1e-12)


@pytest.mark.parametrize("chunk", [1, 7, 64])
def test_skinning_chunks_agree(chunk):
    rng = np.random.default_rng(4)
    rest = random_skeleton(rng)
    verts, idx, w = _mesh(rng, rest, 50)
    fk = forward_kinematics(PARENTS, rest, rng.normal(0, 1, (20, 24, 3)), rng.normal(0, 1, (20, 3)))
    w_mat = skinning_matrix(idx, w, 24)
    ref = np.stack([linear_blend_skinning(verts, w_mat, fk.skinning[f : f + 1])[0] for f in range(20)])
    np.testing.assert_allclose(linear_blend_skinning(verts, w_mat, fk.skinning, chunk=chunk), ref, atol=1e-12)
    # Dense weights give the same result as sparse ones.
    np.testing.assert_allclose(linear_blend_skinning(verts, w_mat.toarray(), fk.skinning), ref, atol=1e-12)


def test_quaternions_round_trip_and_are_sign_continuous():
    rng = np.random.default_rng(5)
    # A slowly turning joint whose axis-angle wraps past pi.
    angles = np.linspace(0.0, 3.0 * np.pi, 200)
    rv = np.zeros((200, 24, 3))
    rv[:, 5, 2] = angles
    rv[:, 7] = rng.normal(0, 1, (200, 3))
    q = rotvec_to_quaternion(rv)
    assert q.shape == (200, 24, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
    assert np.all(np.sum(q[1:, 5] * q[:-1, 5], axis=-1) > 0.0)
    np.testing.assert_allclose(rotvec_to_matrix(quaternion_to_rotvec(q)), rotvec_to_matrix(rv), atol=1e-10)
    # Blender order: w first.
    np.testing.assert_allclose(
        rotvec_to_quaternion(np.array([0.0, 0.0, np.pi / 2])), [np.sqrt(0.5), 0, 0, np.sqrt(0.5)]
    )


def test_bad_input_is_a_solver_input_error():
    rest = np.zeros((24, 3))
    with pytest.raises(SolverInputError, match=r"\(F, 24, 3\)"):
        forward_kinematics(PARENTS, rest, np.zeros((5, 23, 3)))
    with pytest.raises(SolverInputError, match="finite"):
        forward_kinematics(PARENTS, rest, np.full((1, 24, 3), np.nan))
    with pytest.raises(SolverInputError, match="root translation"):
        forward_kinematics(PARENTS, rest, np.zeros((2, 24, 3)), np.zeros((3, 3)))
    with pytest.raises(SolverInputError, match="parent"):
        check_parents([-1, 2, 0])
    with pytest.raises(SolverInputError, match="available: pelvis"):
        joint_index("LeftFoot")
    assert len(JOINT_NAMES) == 24
