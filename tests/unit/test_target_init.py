"""The triangulated start of the calibrated multi-view target fit (solvers.target.shape, issue #5)."""

import logging
import time
from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation
from test_target_shape import FAST, TRUE_SHAPE, look_at, render_view

from solvers.body.kinematic_jacobian import attached_positions
from solvers.body.kinematics import forward_kinematics
from solvers.body.landmarks import makehuman_correspondence
from solvers.body.skeleton import N_JOINTS, PARENTS, joint_index, pose_bounds
from solvers.target import initial as tinit
from solvers.target import shape as ts

log = logging.getLogger(__name__)


def far_pose(k):
    """(24, 3) a pose far from the A-pose (one arm up, one forward, a leg kicked out, a knee bent) at frame k.

    The frames change smoothly (the left/right label resolver assumes a video).
    """
    p = np.zeros((N_JOINTS, 3))
    s = 1.0 + 0.1 * k
    p[joint_index("left_shoulder")] = [0.0, 0.0, np.radians(40.0)]  # arm raised above the shoulder
    p[joint_index("right_shoulder")] = [0.0, -np.radians(80.0), 0.0]  # arm swung forward
    p[joint_index("right_elbow")] = [0.0, -np.radians(70.0), 0.0]
    p[joint_index("left_hip")] = [-np.radians(50.0), 0.0, s * np.radians(25.0)]  # leg forward and out
    p[joint_index("left_knee")] = [np.radians(60.0), 0.0, 0.0]
    p[joint_index("right_hip")] = [np.radians(20.0), 0.0, -np.radians(10.0)]
    p[joint_index("spine1")] = [np.radians(15.0), 0.0, 0.0]
    # world Z up: the body's Y up turned onto Z, then a heading about Z
    turn = Rotation.from_rotvec([0.0, 0.0, np.radians(15.0 * k + 20.0)])
    p[0] = (turn * Rotation.from_rotvec([np.pi / 2, 0.0, 0.0])).as_rotvec()
    return np.clip(p, pose_bounds()[..., 0], pose_bounds()[..., 1])


def three_cameras():
    return (
        look_at([0.0, -4.0, 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]),
        look_at([3.5, 2.0, 1.2], [-np.sqrt(0.75), -0.5, 0.0], [0.0, 0.0, -1.0]),
        look_at([-3.5, 2.0, 1.2], [np.sqrt(0.75), -0.5, 0.0], [0.0, 0.0, -1.0]),
    )


def posed_scene(makehuman, n):
    rest = makehuman.rest(TRUE_SHAPE)
    pose = np.stack([far_pose(k) for k in range(n)])
    trans = np.tile(np.array([0.0, 0.0, 1.05]) - rest.joints[0], (n, 1))
    return rest, pose, trans


def test_pose_from_points_recovers_a_pose_far_from_the_a_pose(makehuman):
    rest, pose, trans = posed_scene(makehuman, 4)
    corr = makehuman_correspondence(makehuman, rest)
    targets = attached_positions(forward_kinematics(PARENTS, rest.joints, pose, trans), corr.points)
    rng = np.random.default_rng(0)
    noisy = targets + rng.normal(0.0, 0.005, targets.shape)
    noisy[0, 15] = np.nan  # a wrist not triangulated
    noisy[1, 27] += [0.4, 0.0, 0.0]  # an ankle triangulated from swapped labels
    torso = np.flatnonzero(np.isin(np.arange(33), tinit.TORSO_LANDMARKS))
    fit = tinit.pose_from_points(
        rest, corr.points, noisy, corr.trust[None].repeat(4, 0), torso, bounds=pose_bounds()
    )
    assert fit.ok.all()
    got = forward_kinematics(PARENTS, rest.joints, fit.pose, fit.trans).joints
    true = forward_kinematics(PARENTS, rest.joints, pose, trans).joints
    err = np.linalg.norm(got - true, axis=-1)
    log.info("joint error %.1f mm median, %.1f mm max", 1000 * np.median(err), 1000 * err.max())
    assert np.median(err) < 0.01 and err[[0, 2, 3]].max() < 0.05
    assert err[1].max() < 0.15  # the 0.4 m outlier pulls its foot by 11 cm, not by 40
    # too few torso points: not fitted, left at zero
    few = noisy.copy()
    few[2, list(tinit.TORSO_LANDMARKS[:2])] = np.nan
    few[2, list(tinit.TORSO_LANDMARKS[2:3])] = np.nan
    fit = tinit.pose_from_points(rest, corr.points, few, corr.trust[None].repeat(4, 0), torso)
    assert fit.ok.tolist() == [True, True, False, True] and np.isnan(fit.rms_m[2])
    assert not np.any(fit.pose[2])


def test_three_calibrated_views_of_a_far_pose_are_fitted_from_the_triangulation(makehuman):
    """Known answer: a body far from the A-pose seen by 3 synchronised cameras (regression for #5)."""
    rest, pose, trans = posed_scene(makehuman, 3)
    views = [render_view(makehuman, rest, pose, trans, t, seed=s) for s, t in enumerate(three_cameras())]
    true = forward_kinematics(PARENTS, rest.joints, pose, trans).joints
    start_only = replace(FAST, max_frames=3, keypoint_iterations=0, pose_iterations=0, iterations=0)
    runs = {
        "one-view start": replace(start_only, init_triangulated=False),
        "triangulated start": start_only,
        "fit": replace(FAST, max_frames=3),
    }
    out = {}
    for name, st in runs.items():
        t0 = time.perf_counter()
        fit = ts.fit_target_shape(makehuman, views, height_m=rest.standing_height, settings=st)
        fitted_rest = makehuman.rest(fit.shape)
        got = forward_kinematics(PARENTS, fitted_rest.joints, fit.views[0].pose, fit.views[0].trans).joints
        e = np.linalg.norm(got - true, axis=-1)
        out[name] = (float(np.median(e)), float(np.max(e)), min(v.silhouette_iou for v in fit.views))
        log.info(
            "%s: joint error %.1f mm median, %.1f max, views' IoU %s, keypoints %s px, %.1f s",
            name,
            1000 * out[name][0],
            1000 * out[name][1],
            [round(v.silhouette_iou, 3) for v in fit.views],
            [round(v.keypoint_rms_px, 2) for v in fit.views],
            time.perf_counter() - t0,
        )
    med, worst, _ = out["triangulated start"]
    assert med < 0.02 and worst < 0.06
    assert med < 0.5 * out["one-view start"][0] and worst < 0.5 * out["one-view start"][1]
    med, worst, iou = out["fit"]
    assert med < 0.015 and worst < 0.04 and iou > 0.95


def test_a_calibrated_view_off_by_a_constant_image_offset_gets_its_principal_point_back(makehuman):
    """One of 3 calibrations has its principal point 9 px left and 6 px low (regression for #5).

    On the Pose2Sim views two cameras were 9-15 px off; one body in the world cannot explain that.
    """
    rest, pose, trans = posed_scene(makehuman, 3)
    views = [render_view(makehuman, rest, pose, trans, t, seed=s) for s, t in enumerate(three_cameras())]
    k_wrong = views[1].k_matrix.copy()
    k_wrong[:2, 2] += [-9.0, 6.0]
    views[1] = replace(views[1], k_matrix=k_wrong)
    st = replace(FAST, max_frames=3)
    fit = ts.fit_target_shape(makehuman, views, height_m=rest.standing_height, settings=st)
    plain = ts.fit_target_shape(
        makehuman, views, height_m=rest.standing_height, settings=replace(st, refine_principal_point=False)
    )
    shifts = np.array([v.principal_shift_px for v in fit.views])
    ious = [[round(v.silhouette_iou, 3) for v in f.views] for f in (fit, plain)]
    log.info("shifts %s; IoU %s, without %s", shifts.round(2).tolist(), *ious)
    # Only part of a shift is observable: one common to all views is the body moving up or turning, and
    # with three cameras round the person any sideways shifts are the body moving across the floor. The
    # vertical shift of view 1 against the others is not: measured −5.9 px of the −6.
    assert abs((shifts[1, 1] - 0.5 * (shifts[0, 1] + shifts[2, 1])) - (-6.0)) < 1.5
    assert not np.any([v.principal_shift_px for v in plain.views])
    assert min(v.silhouette_iou for v in fit.views) > 0.95  # measured 0.957-0.961; without 0.695-0.855
    assert fit.views[1].silhouette_iou > plain.views[1].silhouette_iou + 0.2
    assert max(v.keypoint_rms_px for v in fit.views) < 0.5 * plain.views[1].keypoint_rms_px
    # two views: never refined (a shift there trades with the body's position)
    two = ts.fit_target_shape(makehuman, views[:2], height_m=rest.standing_height, settings=st)
    assert not np.any([v.principal_shift_px for v in two.views])
