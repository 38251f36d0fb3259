"""Clip-level source-motion estimate on synthetic ground truth (MakeHuman body, known camera)."""

import numpy as np
import pytest

from solvers.camera import R_CAM_FROM_BODY, intrinsics, project
from solvers.kinematic_jacobian import attached_positions
from solvers.kinematics import forward_kinematics
from solvers.landmarks import makehuman_correspondence
from solvers.motion_estimation import EstimateSettings, Observations, estimate_motion, jitter, smooth_motion
from solvers.poses import demo_motion
from solvers.skeleton import PARENTS

LEGS = [1, 2, 4, 5, 7, 8, 10, 11]


def _synthetic(makehuman, n_frames=24, noise_px=1.0, seed=0):
    """The demo motion's upper body on planted feet, 4.5 m in front of a camera 0.3 m below the pelvis."""
    rng = np.random.default_rng(seed)
    rest = makehuman.rest()
    corr = makehuman_correspondence(makehuman, rest)
    pose = demo_motion(n_frames).pose.copy()
    pose[:, LEGS] = 0.0
    pose[:, 3] = 0.0
    pose[:, 0] = [0.0, 0.5, 0.0]  # turned 29° from the camera
    trans = np.tile([0.2, 0.3, -4.5], (n_frames, 1))
    fk = forward_kinematics(PARENTS, rest.joints, pose, trans)
    cam = attached_positions(fk, corr.points) @ R_CAM_FROM_BODY.T
    k = intrinsics(960, 540, 900.0)
    kp = project(k, cam) + rng.normal(0, noise_px, (*cam.shape[:2], 2))
    hips = 0.5 * (cam[:, 23] + cam[:, 24])
    world = 0.92 * (cam - hips[:, None]) + rng.normal(0, 0.01, cam.shape)  # BlazePose-like: small, noisy
    obs = Observations(keypoints=kp, visibility=np.full(cam.shape[:2], 0.95), world=world,
                       valid=np.ones(n_frames, bool), fps=24.0)  # fmt: skip
    return rest, corr, k, obs, fk, pose, trans


@pytest.mark.slow
def test_estimate_recovers_joints_floor_and_camera(makehuman):
    rest, corr, k, obs, fk_true, _, _ = _synthetic(makehuman)
    est = estimate_motion(obs, corr, rest, k, EstimateSettings(window=12, overlap=4))
    fk = forward_kinematics(PARENTS, rest.joints, est.pose, est.trans)
    err = np.linalg.norm((fk.joints - fk.joints[:, :1]) - (fk_true.joints - fk_true.joints[:, :1]), axis=-1)
    assert np.median(err) < 0.03, np.median(err)  # root-aligned MPJPE, metres
    assert np.linalg.norm(fk.joints[:, 0] - fk_true.joints[:, 0], axis=-1).mean() < 0.15  # global root
    # The floor: the fit frame's up is +Y here (upright camera), and the true soles lie on it.
    assert est.floor.normal_fit @ np.array([0.0, 1.0, 0.0]) > 0.99
    soles_true = np.array([[x, rest.vertices[:, 1].min() + 0.3, -4.5] for x in (0.1, 0.3)])
    assert np.abs(soles_true @ est.floor.normal_fit - est.floor.offset).max() < 0.03
    # World frame: Z up, the first frame's pelvis above the origin, the camera looking roughly horizontally.
    t = est.T_world_from_fit
    pelvis_w = t[:3, :3] @ fk.joints[0, 0] + t[:3, 3]
    assert abs(pelvis_w[0]) < 1e-6 and abs(pelvis_w[1]) < 1e-6 and 0.7 < pelvis_w[2] < 1.2
    cam_forward_w = est.T_world_from_cam[:3, :3] @ np.array([0.0, 0.0, 1.0])
    assert abs(cam_forward_w[2]) < 0.1
    assert est.jitter_after <= est.jitter_before


def test_smoothing_removes_jitter_and_keeps_the_motion(makehuman):
    rng = np.random.default_rng(1)
    rest = makehuman.rest()
    motion = demo_motion(30)
    noisy = motion.pose + rng.normal(0, 0.03, motion.pose.shape)
    fk_clean = forward_kinematics(PARENTS, rest.joints, motion.pose, motion.trans)
    fk_noisy = forward_kinematics(PARENTS, rest.joints, noisy, motion.trans)
    pose, trans = smooth_motion(rest, noisy, motion.trans)
    fk = forward_kinematics(PARENTS, rest.joints, pose, trans)
    assert jitter(fk.joints, 24) < 0.5 * jitter(fk_noisy.joints, 24)
    before = np.linalg.norm(fk_noisy.joints - fk_clean.joints, axis=-1).mean()
    after = np.linalg.norm(fk.joints - fk_clean.joints, axis=-1).mean()
    assert after < before
