"""Clip-level source-motion estimate on synthetic ground truth (MakeHuman body, known camera)."""

import numpy as np
import pytest

from solvers.body.camera import R_CAM_FROM_BODY, intrinsics, project
from solvers.body.kinematic_jacobian import attached_positions
from solvers.body.kinematics import forward_kinematics
from solvers.body.landmarks import makehuman_correspondence
from solvers.body.poses import demo_motion
from solvers.body.skeleton import PARENTS
from solvers.source.motion_estimation import (
    EstimateSettings,
    Observations,
    estimate_motion,
    jitter,
    smooth_motion,
)
from tests.helpers.motions import synthetic_clip


@pytest.mark.slow
def test_estimate_recovers_joints_floor_and_camera(makehuman):
    rest, corr, k, obs, fk_true, _, _ = synthetic_clip(makehuman)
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


HIDDEN = (14, 16, 18, 20, 22)  # BlazePose: right elbow, wrist, pinky, index, thumb


def _hidden_arm(makehuman, n_frames=16, seed=2):
    """Seen from behind, the right arm hangs in front of the torso: its elbow and wrist have visibility 0.

    BlazePose still guesses hidden landmarks: the 2D and world points of the hidden ones are the truth with
    larger noise (3 cm, 25 px); the others as in :func:`tests.helpers.motions.synthetic_clip`.
    """
    rng = np.random.default_rng(seed)
    rest = makehuman.rest()
    corr = makehuman_correspondence(makehuman, rest)
    pose = np.zeros((n_frames, 24, 3))
    t = np.linspace(0.0, 1.0, n_frames)
    pose[:, 0] = [0.0, np.pi - 0.3, 0.0]  # back to the camera, turned 17°
    pose[:, 16, 2] = -1.25 + 0.1 * np.sin(2 * np.pi * t)  # left arm (+X) hangs at the side
    pose[:, 17, 2] = 1.3  # right arm hangs ...
    pose[:, 17, 1] = -0.5  # ... swung forward, in front of the torso
    pose[:, 19, 1] = -0.6 - 0.2 * t  # right elbow bent
    pose[:, 18, 1] = 0.2
    trans = np.tile([0.1, 0.3, -4.0], (n_frames, 1))
    fk = forward_kinematics(PARENTS, rest.joints, pose, trans)
    cam = attached_positions(fk, corr.points) @ R_CAM_FROM_BODY.T
    k = intrinsics(960, 540, 900.0)
    noise_px = np.full(33, 1.0)
    noise_px[list(HIDDEN)] = 25.0
    kp = project(k, cam) + rng.normal(0, 1, (*cam.shape[:2], 2)) * noise_px[None, :, None]
    hips = 0.5 * (cam[:, 23] + cam[:, 24])
    noise_m = np.full(33, 0.01)
    noise_m[list(HIDDEN)] = 0.03
    world = 0.92 * (cam - hips[:, None]) + rng.normal(0, 1, cam.shape) * noise_m[None, :, None]
    vis = np.full(cam.shape[:2], 0.95)
    vis[:, list(HIDDEN)] = 0.0
    obs = Observations(keypoints=kp, visibility=vis, world=world, valid=np.ones(n_frames, bool), fps=24.0)
    return rest, corr, k, obs, fk


@pytest.mark.slow
def test_a_hidden_arm_follows_the_world_landmarks_not_the_t_pose(makehuman):
    """Known answer: the hidden right elbow and wrist land near the truth (today's T-pose pull: > 30 cm)."""
    rest, corr, k, obs, fk_true = _hidden_arm(makehuman)
    est = estimate_motion(obs, corr, rest, k, EstimateSettings(window=8, overlap=2))
    fk = forward_kinematics(PARENTS, rest.joints, est.pose, est.trans)
    rel = fk.joints - fk.joints[:, :1]
    rel_true = fk_true.joints - fk_true.joints[:, :1]
    for j in (19, 21):  # right elbow, right wrist
        err = np.linalg.norm(rel[:, j] - rel_true[:, j], axis=-1)
        assert np.median(err) < 0.08, (j, np.median(err))
    # The hidden upper arm hangs (its direction within 25° of the truth), not out at shoulder height.
    arm = rel[:, 19] - rel[:, 17]
    arm_true = rel_true[:, 19] - rel_true[:, 17]
    cos = np.sum(arm * arm_true, axis=-1) / np.linalg.norm(arm, axis=-1) / np.linalg.norm(arm_true, axis=-1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 25.0


@pytest.mark.slow
def test_a_short_occlusion_carries_the_arm_from_where_it_was_seen(makehuman):
    """Known answer: the arm is seen, then hidden for 6 frames where the network's guess holds it sideways."""
    rest, corr, k, obs, fk_true = _hidden_arm(makehuman)
    vis = np.full(obs.visibility.shape, 0.95)
    gone = slice(5, 11)
    vis[gone, list(HIDDEN)] = 0.0
    world = obs.world.copy()
    shoulder = world[:, 12]
    out = np.array([-1.0, 0.0, 0.0])  # camera-aligned: the arm out to the image's left, at shoulder height
    for i, lm in enumerate((14, 16, 18, 20, 22)):
        world[gone, lm] = shoulder[gone] + out * (0.28 if i == 0 else 0.52)
    obs = type(obs)(keypoints=obs.keypoints, visibility=vis, world=world, valid=obs.valid, fps=obs.fps)
    errs = {}
    for carry in (0.0, 0.5):
        est = estimate_motion(obs, corr, rest, k, EstimateSettings(window=8, overlap=2, carry_s=carry))
        fk = forward_kinematics(PARENTS, rest.joints, est.raw_pose, est.raw_trans)
        rel = fk.joints - fk.joints[:, :1]
        rel_true = fk_true.joints - fk_true.joints[:, :1]
        errs[carry] = float(np.median(np.linalg.norm(rel[gone, 21] - rel_true[gone, 21], axis=-1)))
    assert errs[0.5] < 0.08, errs  # the wrist, carried through the occlusion
    assert errs[0.0] > 2 * errs[0.5], errs  # without the carry it follows the bad guess


def test_direction_targets_keep_the_guess_at_the_floor_and_carry_it_through_a_gap(makehuman):
    """Known answer on the hidden-arm clip: seen pairs untouched, hidden ones at the floor weight (never 0).

    Inside a short gap the carried direction (the seen one, the torso being still) replaces the guess.
    """
    from solvers.source.motion_estimation import direction_targets, torso_frames

    _, corr, _, obs, _ = _hidden_arm(makehuman)
    st = EstimateSettings()
    tg = direction_targets(obs, corr, st)
    pairs = [tuple(p) for p in corr.pairs]
    forearm = pairs.index((14, 16))
    seen = pairs.index((13, 15))
    assert np.all(tg.hidden[:, forearm]) and not np.any(tg.hidden[:, seen])
    np.testing.assert_allclose(tg.weights[:, forearm], st.hidden_direction_weight)
    np.testing.assert_allclose(tg.weights[:, seen], 0.95)
    assert np.all(tg.carried == 0.0)  # never seen: nothing to carry
    rot = torso_frames(obs.world)
    np.testing.assert_allclose(
        rot @ np.swapaxes(rot, 1, 2), np.broadcast_to(np.eye(3), rot.shape), atol=1e-12
    )
    # Seen in frames 0-4 and 7-15, hidden in 5-6 with a wrong guess: the targets there follow the seen ones.
    vis = np.full(obs.visibility.shape, 0.95)
    vis[5:7, 16] = 0.0
    world = obs.world.copy()
    world[5:7, 16] = world[5:7, 14] + [0.0, -0.26, 0.0]  # the guess: the forearm straight up (y down)
    gap = Observations(keypoints=obs.keypoints, visibility=vis, world=world, valid=obs.valid, fps=obs.fps)
    tg = direction_targets(gap, corr, st)
    d = obs.world[:, 16] - obs.world[:, 14]
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    cos = np.sum(tg.directions[5:7, forearm] * d[5:7], axis=-1)
    # The guess is ~180° off; the carried target within the seen frames' noise (3 cm on a 26 cm forearm).
    assert np.all(cos > np.cos(np.radians(30.0))), np.degrees(np.arccos(cos))
    assert np.all(tg.carried[5:7, forearm] > 0.95) and np.all(tg.carried[:5, forearm] == 0.0)


def test_label_swaps_undo_the_detectors_own_left_right_swap(makehuman):
    """Known answer: the arms' labels swapped in frames 6-8 are found and given back; a turn is kept."""
    from solvers.source.motion_estimation import MIRROR, label_swaps, unswap_labels

    assert np.array_equal(MIRROR[MIRROR], np.arange(33)) and MIRROR[15] == 16 and MIRROR[0] == 0
    obs = synthetic_clip(makehuman, n_frames=16)[3]
    assert not label_swaps(obs).any()  # a clean track: nothing to undo
    upper = np.arange(23)
    kp, vis, world = obs.keypoints.copy(), obs.visibility.copy(), obs.world.copy()
    for arr in (kp, vis, world):
        arr[6:9, upper] = arr[6:9][:, MIRROR[upper]]
    vis[6:9, 16] = 0.4  # the swapped wrist's visibility goes along with its label
    swapped = Observations(keypoints=kp, visibility=vis, world=world, valid=obs.valid, fps=obs.fps)
    found = label_swaps(swapped)
    assert found[6:9, 0].all() and found[:, 0].sum() == 3 and not found[:, 1].any()
    back = unswap_labels(swapped, found)
    np.testing.assert_array_equal(back.keypoints, obs.keypoints)
    np.testing.assert_array_equal(back.world, obs.world)
    assert back.visibility[6, 15] == 0.4
    # A person turning round by 180° over the clip keeps the detector's labels.
    angle = np.linspace(0.0, np.pi, 16)
    c, s_ = np.cos(angle)[:, None], np.sin(angle)[:, None]
    w = obs.world
    turned = np.stack([c * w[..., 0] + s_ * w[..., 2], w[..., 1], -s_ * w[..., 0] + c * w[..., 2]], axis=-1)
    turning = Observations(keypoints=obs.keypoints, visibility=obs.visibility, world=turned,
                           valid=obs.valid, fps=obs.fps)  # fmt: skip
    assert not label_swaps(turning).any()
