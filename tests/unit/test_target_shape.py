"""Target-person shape from keypoints and silhouettes (solvers.target.shape), on synthetic turnarounds."""

import logging
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from solvers.body.camera import R_CAM_FROM_BODY, intrinsics, project
from solvers.body.kinematic_jacobian import attached_positions
from solvers.body.kinematics import forward_kinematics
from solvers.body.landmarks import makehuman_correspondence
from solvers.body.skeleton import N_JOINTS, PARENTS, joint_index
from solvers.errors import SolverInputError, TrackingError
from solvers.optim.linalg import solve_sparse_damped
from solvers.target import correspond as tcorr
from solvers.target import data as tdata
from solvers.target import initial as tinit
from solvers.target import label_swaps as tswap
from solvers.target import lm as tlm
from solvers.target import prepare as tprep
from solvers.target import problem as tprob
from solvers.target import shape as ts
from solvers.target import silhouette as tsil
from solvers.target.multiview import procrustes
from tests.helpers.targets import render_target_view

log = logging.getLogger(__name__)

#: The person: short-ish gender, heavier, tall (2.05 m), other macros at their defaults.
TRUE_SHAPE = np.array([0.2, 0.5, 0.5, 0.7, 0.8, 0.5])
SIZE = (360, 480)  # image pixels (W, H)
MASK_SCALE = 0.5
#: Few frames and linearisations: the tests stay within about a minute on two shared cores.
#: a_pose() jitters every joint of every frame independently (0.04 rad): not a held pose, although
#: hold_pose="auto" takes it for one (2.5 px keypoint error held against 0.2 px per frame at a 324 px
#: person; IoU then 0.855 instead of 0.97), so these tests fit a pose per frame; the held mode has its own.
FAST = tdata.TargetSettings(
    contour_points=150, keypoint_iterations=8, pose_iterations=4, iterations=10, hold_pose="never"
)


def a_pose(rng, yaw=0.0):
    """(24, 3) an A-pose (arms 50° down) with 0.04 rad of random joint jitter, turned by yaw about Y."""
    p = rng.normal(0.0, 0.04, (N_JOINTS, 3))
    p[0] = [0.0, yaw, 0.0]
    p[joint_index("left_shoulder")] += [0.0, 0.0, -np.radians(50.0)]
    p[joint_index("right_shoulder")] += [0.0, 0.0, np.radians(50.0)]
    return p


def held_turnaround(rest, n, seed):
    """One A-pose (its jitter from ``seed``) turning 360° in ``n`` equal steps, 3.2 m in front of the camera.

    Returns:
        yaw (n,) radians, pose (n, 24, 3) axis-angle, trans (n, 3) metres.
    """
    yaw = 2.0 * np.pi * np.arange(n) / n
    pose = np.stack([a_pose(np.random.default_rng(seed), y) for y in yaw])
    return yaw, pose, np.tile([0.0, -rest.joints[0, 1], -3.2], (n, 1))


def render_view(model, rest, pose, trans, T_cam_from_world=None, *, seed=0, noise_px=1.0):  # noqa: N803
    """A TargetView of the posed body: projected landmarks (+ noise) and rendered masks at MASK_SCALE."""
    k = intrinsics(SIZE[0], SIZE[1], 520.0)
    return render_target_view(
        model, rest, pose, trans, k, SIZE, MASK_SCALE,
        rng=np.random.default_rng(seed), noise_px=noise_px, T_cam_from_world=T_cam_from_world,
    )  # fmt: skip


def turnaround(model, n_frames=12, seed=0):
    """An A-pose turnaround 3.2 m in front of an uncalibrated camera: 360° in n_frames steps."""
    rng = np.random.default_rng(seed)
    rest = model.rest(TRUE_SHAPE)
    pose = np.stack([a_pose(rng, 2.0 * np.pi * k / n_frames) for k in range(n_frames)])
    trans = np.tile([0.0, -rest.joints[0, 1], -3.2], (n_frames, 1))
    return render_view(model, rest, pose, trans, seed=seed + 1), rest


def look_at(centre, forward, down):
    """(4, 4) T_cam_from_world of a camera at ``centre`` (metres) looking along ``forward``."""
    z, y = np.asarray(forward, float), np.asarray(down, float)
    r = np.stack([np.cross(y, z), y, z])
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = r, -r @ np.asarray(centre, float)
    return out


def vertex_error_mm(model, shape, rest_true, *, with_scale=False):
    """Mean rest-vertex distance after rigid (or similarity) alignment, millimetres."""
    v = model.rest(shape).vertices
    sim = procrustes(v, rest_true.vertices, with_scale=with_scale)
    return 1000.0 * float(np.mean(np.linalg.norm(sim.apply(v) - rest_true.vertices, axis=1)))


# ------------------------------------------------------------------------------------ silhouettes


def test_render_fills_the_pixel_centres_inside_and_unions_overlaps():
    k = np.eye(3)
    verts = np.array([[10.0, 10.0, 1.0], [20.0, 10.0, 1.0], [20.0, 20.0, 1.0], [10.0, 20.0, 1.0]])
    # both windings and a duplicated, overlapping triangle: the union, not the parity, is drawn
    faces = np.array([[0, 1, 2], [0, 3, 2], [0, 2, 1]])
    m = tsil.render_silhouette(verts, faces, k, (32, 24))
    assert m.shape == (24, 32) and m.dtype == np.uint8
    assert np.count_nonzero(m) == 100  # pixel centres 10.5 .. 19.5 in x and y
    assert np.all(m[10:20, 10:20] == 255)


def test_render_closed_mesh_culling_gives_the_same_silhouette(makehuman):
    rest = makehuman.rest()
    v = makehuman.pose(rest, a_pose(np.random.default_rng(0), 0.7), [0.0, 0.0, -3.0]).vertices[0]
    k = np.diag([MASK_SCALE, MASK_SCALE, 1.0]) @ intrinsics(*SIZE, 520.0)
    args = (v @ R_CAM_FROM_BODY.T, makehuman.faces, k, (180, 240))
    a, b = tsil.render_silhouette(*args), tsil.render_silhouette(*args, closed=True)
    assert np.array_equal(a, b) and np.count_nonzero(a) > 1000


def test_iou_and_signed_distance():
    a = np.zeros((20, 20), dtype=np.uint8)
    a[5:15, 5:15] = 255
    b = np.zeros_like(a)
    b[5:15, 10:20] = 255
    assert tsil.silhouette_iou(a, a) == 1.0
    assert tsil.silhouette_iou(a, b) == pytest.approx(50 / 150)
    assert tsil.silhouette_iou(np.zeros_like(a), np.zeros_like(a)) == 1.0
    with pytest.raises(SolverInputError, match="differ in shape"):
        tsil.silhouette_iou(a, a[:10])
    d = tsil.signed_distance(a)
    assert d[10, 10] < 0 < d[0, 0]
    assert d[10, 4] == pytest.approx(0.5) and d[10, 5] == pytest.approx(-0.5)  # boundary half-way


def test_select_frames_spreads_and_takes_the_best_of_each_bin():
    scores = np.array([0.0, 0.5, 0.9, 0.1, 0.0, 0.8, 0.7, 0.2, 0.0, 0.3])
    assert tprep.select_frames(scores, 3).tolist() == [2, 5, 9]
    assert tprep.select_frames(scores, 100).tolist() == [1, 2, 3, 5, 6, 7, 9]
    assert tprep.select_frames(np.zeros(5), 3).size == 0


# ------------------------------------------------------------------------------------ derivatives


def _two_block_problem(makehuman, settings, *, pairs=None, twist=0.0, seed=11, pose_noise=0.05):
    """Two pose blocks (one mono: a scaled block; one calibrated), with the optional twist and temporal terms.

    Returns the context, a state x near the rendered poses, and the generator that drew them.
    """
    rng = np.random.default_rng(seed)
    rest = makehuman.rest(TRUE_SHAPE)
    pose_mono = a_pose(rng, 0.5)[None]
    trans_mono = np.array([[0.0, -rest.joints[0, 1], -3.2]])
    mono = render_view(makehuman, rest, pose_mono, trans_mono)
    t_cam = look_at([0.0, -4.0, 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0])
    pose_w = a_pose(rng)[None]
    pose_w[0, 0] = (Rotation.from_rotvec([0, 0, 0.4]) * Rotation.from_rotvec([np.pi / 2, 0, 0])).as_rotvec()
    trans_w = np.array([[0.0, 0.0, 1.05]]) - rest.joints[0]
    calib = render_view(makehuman, rest, pose_w, trans_w, t_cam)
    lms = tprob.landmark_templates(makehuman, makehuman.rest())
    units = [
        tcorr.make_unit(mono, 0, 0, 0, tcorr.view_transform(mono), lms, settings),
        tcorr.make_unit(calib, 1, 0, 1, t_cam, lms, settings),
    ]
    scaled = np.array([True, False])
    centre = np.zeros((2, 3))
    tw_j, tw_a = tprob.twist_axes(makehuman.rest(), twist)
    ctx = tcorr.SolveContext(
        units, lms, tcorr.contour_mesh(makehuman), makehuman, 2, settings, np.full(6, 0.5), 1.9, 0.001,
        scaled, centre, 1.8, tw_j, tw_a, pairs, None,
    )  # fmt: skip
    beta = np.array([0.3, 0.4, 0.6, 0.65, 0.7, 0.35])
    pose = np.concatenate([pose_mono, pose_w]) + rng.normal(0.0, pose_noise, (2, N_JOINTS, 3))
    trans = np.concatenate([trans_mono, trans_w]) + rng.normal(0.0, 0.02, (2, 3))
    x = tprob.pack(beta, pose, tprob.block_parameters(trans, makehuman.rest(beta), scaled, centre, 1.8))
    return ctx, x, rng


def test_jacobian_matches_finite_differences_and_sparsity(makehuman):
    """Two pose blocks: one seen by an uncalibrated camera (scaled block), one by a calibrated camera."""
    st = tdata.TargetSettings(contour_points=60)
    ctx, x, rng = _two_block_problem(makehuman, st, seed=7, pose_noise=0.03)
    prob = tcorr.build_problem(x, ctx, np.ones(6, dtype=bool), True)
    assert prob.kp_points.size > 30 and prob.a_points.size > 100 and prob.b_points.size > 100
    jac = tprob.jacobian(x, prob)
    num = np.zeros_like(jac)
    cols = np.concatenate([np.arange(6), 6 + rng.choice(x.size - 6, 60, replace=False)])
    for i in cols:
        e = 1e-4 if i < 6 else 1e-6
        xp, xm = x.copy(), x.copy()
        xp[i] += e
        xm[i] -= e
        num[:, i] = (tprob.residuals(xp, prob) - tprob.residuals(xm, prob)) / (2 * e)
    jac, num = jac[:, cols], num[:, cols]
    scale = np.abs(num).max()
    pose_err = np.abs(jac[:, 6:] - num[:, 6:])
    # exact in the pose, except where a finite-difference pair straddles a distance-field cell edge
    assert np.mean(pose_err < 1e-5 * scale) > 0.999
    # β: the rest body's derivative is a forward difference with a 0.01 step
    np.testing.assert_allclose(jac[:, :6], num[:, :6], atol=5e-3 * scale)
    assert not np.any(np.abs(num[~tprob.jacobian_sparsity(prob)[:, cols]]) > 1e-9)


# ------------------------------------------------------------------------------------ known answers


@pytest.fixture(scope="module")
def turnaround_12(makehuman):
    return turnaround(makehuman, 12)


@pytest.fixture(scope="module")
def fit_with_height(makehuman, turnaround_12):
    view, rest = turnaround_12
    return ts.fit_target_shape(makehuman, [view], height_m=rest.standing_height, settings=FAST)


def test_turnaround_with_the_height_given(makehuman, turnaround_12, fit_with_height):
    _, rest = turnaround_12
    fit = fit_with_height
    err = vertex_error_mm(makehuman, fit.shape, rest)
    baseline = vertex_error_mm(makehuman, makehuman.solve_height(rest.standing_height).shape, rest)
    log.info(
        "height given: shape %s, vertex error %.1f mm (default macros %.1f mm)", fit.shape, err, baseline
    )
    assert abs(fit.height_m - rest.standing_height) < 0.01
    assert err < 0.6 * baseline  # measured 2.6-4 mm against 8.5 mm
    assert abs(fit.shape[3] - TRUE_SHAPE[3]) < abs(0.5 - TRUE_SHAPE[3])  # weight moves towards the truth
    assert fit.silhouette_iou >= 0.9
    assert fit.keypoint_rms_px < 4.0
    (vf,) = fit.views
    assert vf.frames.tolist() == list(range(12))
    assert vf.pose.shape == (12, N_JOINTS, 3) and vf.trans.shape == (12, 3)
    assert np.all(vf.silhouette_iou_frames >= 0.85)
    assert fit.offsets is None
    # At most FAST's keypoint + pose + shape iterations (no principal-point rounds: one uncalibrated view).
    assert 0 < fit.iterations <= FAST.keypoint_iterations + FAST.pose_iterations + FAST.iterations
    # The stages are timed one after the other inside the total.
    stages = {"select", "init", "keypoints", "pose", "shape", "metrics"}
    assert set(fit.timings_s) == {*stages, "total"}
    assert sum(fit.timings_s[k] for k in stages) <= fit.timings_s["total"]


def test_fitted_poses_reproduce_the_views(makehuman, turnaround_12, fit_with_height):
    """The returned poses, translations and camera transform re-render the observed masks."""
    view, _ = turnaround_12
    vf = fit_with_height.views[0]
    rest = makehuman.rest(fit_with_height.shape)
    verts = makehuman.pose(rest, vf.pose, vf.trans).vertices
    k_mask = np.diag([MASK_SCALE, MASK_SCALE, 1.0]) @ view.k_matrix
    for i, f in enumerate(vf.frames):
        v_cam = verts[i] @ vf.T_cam_from_fit[:3, :3].T + vf.T_cam_from_fit[:3, 3]
        m = tsil.render_silhouette(v_cam, makehuman.faces, k_mask, view.masks.shape[2:0:-1])
        assert tsil.silhouette_iou(m, view.masks[f]) == pytest.approx(vf.silhouette_iou_frames[i], abs=1e-9)


def test_turnaround_without_the_height_recovers_the_shape_up_to_scale(makehuman):
    """One uncalibrated camera sees the body only up to scale (see the module docstring)."""
    view, rest = turnaround(makehuman, 8, seed=3)
    fit = ts.fit_target_shape(makehuman, [view], settings=FAST)
    err = vertex_error_mm(makehuman, fit.shape, rest, with_scale=True)
    log.info(
        "no height, 1 view: height error %.1f cm, similarity-aligned %.1f mm",
        100 * (fit.height_m - rest.standing_height),
        err,
    )
    assert fit.silhouette_iou >= 0.9
    assert err < 6.0
    assert abs(fit.height_m - rest.standing_height) < 0.2
    # no world landmarks in this view: the size is the images' guess, and the fit says so
    assert fit.height_source == "unmeasured" and "is a guess" in fit.warnings[0]


def test_two_calibrated_views_without_the_height(makehuman):
    rng = np.random.default_rng(3)
    rest = makehuman.rest(TRUE_SHAPE)
    n = 6
    pose = np.stack([a_pose(rng) for _ in range(n)])
    for k in range(n):  # world Z up: the body's Y up turned onto Z, then about Z
        turn = Rotation.from_rotvec([0.0, 0.0, np.radians(60.0 * k + 10.0)])
        pose[k, 0] = (turn * Rotation.from_rotvec([np.pi / 2, 0.0, 0.0])).as_rotvec()
    trans = np.array([0.0, 0.0, 1.05]) - rest.joints[0] + rng.normal(0.0, 0.1, (n, 3)) * [1.0, 1.0, 0.0]
    cams = (
        look_at([0.0, -4.0, 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]),
        look_at([4.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]),
    )
    views = [render_view(makehuman, rest, pose, trans, t, seed=s) for s, t in enumerate(cams)]
    fit = ts.fit_target_shape(makehuman, views, settings=FAST)
    err = vertex_error_mm(makehuman, fit.shape, rest)
    log.info(
        "2 views: height error %.2f cm, vertex error %.1f mm",
        100 * (fit.height_m - rest.standing_height),
        err,
    )
    assert abs(fit.height_m - rest.standing_height) <= 0.03
    assert fit.height_source == "views" and fit.warnings == ()
    assert err < 5.0
    assert all(v.silhouette_iou >= 0.9 for v in fit.views)
    # synchronised: one pose per frame, in the world, shared by both views
    np.testing.assert_array_equal(fit.views[0].pose, fit.views[1].pose)
    assert np.max(np.linalg.norm(fit.views[0].trans - trans, axis=1)) < 0.05
    np.testing.assert_allclose(fit.views[1].T_cam_from_fit, cams[1])


# ------------------------------------------------------------------------------------ bad input


@pytest.fixture(scope="module")
def small_view(makehuman):
    view, _ = turnaround(makehuman, 3)
    return view


def _with(view, **changes):
    fields = {f: getattr(view, f) for f in view.__dataclass_fields__}
    fields.update(changes)
    return tdata.TargetView(**fields)


def test_bad_input_is_named(makehuman, small_view):
    v = small_view
    with pytest.raises(SolverInputError, match="at least one TargetView"):
        ts.fit_target_shape(makehuman, [])
    with pytest.raises(TrackingError, match="not tracked in any frame"):
        ts.fit_target_shape(makehuman, [_with(v, valid=np.zeros(3, dtype=bool))])
    with pytest.raises(TrackingError, match="mask of the tracked frames is empty"):
        ts.fit_target_shape(makehuman, [_with(v, masks=np.zeros_like(v.masks))])
    with pytest.raises(
        SolverInputError, match=r"view 0: keypoints has shape \(3, 17, 2\), expected \(3, 33, 2\)"
    ):
        ts.fit_target_shape(makehuman, [_with(v, keypoints=v.keypoints[:, :17])])
    with pytest.raises(SolverInputError, match="visibility has shape"):
        ts.fit_target_shape(makehuman, [_with(v, visibility=v.visibility[:2])])
    with pytest.raises(SolverInputError, match="pass the scale the masks were made at"):
        ts.fit_target_shape(makehuman, [_with(v, mask_scale=1.0)])
    with pytest.raises(SolverInputError, match="T_cam_from_world on every view"):
        ts.fit_target_shape(makehuman, [v, v], synchronized=True)
    with pytest.raises(SolverInputError, match="unknown macro"):
        ts.fit_target_shape(makehuman, [v], settings=tdata.TargetSettings(fit_macros=("heigth",)))
    with pytest.raises(SolverInputError, match="outside the range this body reaches"):
        ts.fit_target_shape(makehuman, [v], height_m=3.5)


def test_too_few_visible_landmarks_is_a_tracking_error(makehuman, small_view):
    vis = small_view.visibility.copy()
    vis[:, 11:] = 0.0  # only the face is seen
    with pytest.raises(TrackingError, match=">= 8 landmarks"):
        ts.fit_target_shape(makehuman, [_with(small_view, visibility=vis)])


def test_view_from_a_pose_track(small_view):
    """Lost frames of a track are not valid; keypoints, visibility, masks and world landmarks carry over."""
    from types import SimpleNamespace

    lost = np.array([False, True, False])
    world = np.random.default_rng(0).normal(0.0, 0.3, (3, 33, 3))
    track = SimpleNamespace(
        keypoints_2d=small_view.keypoints,
        visibility=small_view.visibility,
        masks=small_view.masks,
        mask_scale=MASK_SCALE,
        image_size=SIZE,
        lost=lost,
        world=world,
    )
    v = tdata.TargetView.from_track(track, small_view.k_matrix)
    assert v.T_cam_from_world is None and v.n_frames == 3
    np.testing.assert_array_equal(v.valid, ~lost)
    np.testing.assert_array_equal(v.masks, small_view.masks)
    np.testing.assert_array_equal(v.world, world)


# ------------------------------------------------------------------------------------ left/right label swaps


def _heading_deg(pose):
    """(n,) heading of the root about the body's up axis, degrees in (-180, 180]."""
    facing = Rotation.from_rotvec(pose[:, 0]).apply([0.0, 0.0, 1.0])
    return np.degrees(np.arctan2(facing[:, 0], facing[:, 2]))


def _projected_landmarks(model, rest, pose, trans):
    """(n, 33, 2) BlazePose landmarks of the posed body in an uncalibrated camera, no noise."""
    fk = forward_kinematics(PARENTS, rest.joints, pose, trans)
    q = attached_positions(fk, makehuman_correspondence(model, rest).points) @ R_CAM_FROM_BODY.T
    return project(intrinsics(SIZE[0], SIZE[1], 520.0), q)


def _swap_labels(keypoints, frames, *, upper=True, lower=True):
    """Keypoints with BlazePose's left/right labels exchanged in ``frames`` (as it does on back views)."""
    out = keypoints.copy()
    idx = np.arange(33)
    part = np.where(idx >= tswap.FIRST_LOWER_LANDMARK, lower, upper)
    perm = np.where(part, tswap.MIRROR_LANDMARKS, idx)
    out[frames] = out[frames][:, perm]
    return out


def test_mirror_landmarks_pair_left_with_right():
    from solvers.body.landmarks import LANDMARK_NAMES

    for i, j in enumerate(tswap.MIRROR_LANDMARKS):
        assert tswap.MIRROR_LANDMARKS[j] == i
        assert LANDMARK_NAMES[j] == LANDMARK_NAMES[i].replace("left", "@").replace("right", "left").replace(
            "@", "right"
        )


def test_label_swaps_of_the_back_views_are_found(makehuman):
    """Known answer (regression for #5): a 36-frame turnaround, labels swapped as BlazePose does."""
    rng = np.random.default_rng(5)
    rest = makehuman.rest(TRUE_SHAPE)
    n = 36
    yaw, pose, trans = held_turnaround(rest, n, 5)  # one A-pose, turning smoothly
    kp = _projected_landmarks(makehuman, rest, pose, trans) + rng.normal(0.0, 1.0, (n, 33, 2))
    vis = np.ones((n, 33))
    back = np.flatnonzero(np.abs(np.degrees(yaw) - 180.0) < 40.0)  # 150°..210°: frames 15..21
    observed = _swap_labels(kp, back)
    observed = _swap_labels(observed, [back[0] - 1], upper=False)  # the legs swap a frame early
    observed = _swap_labels(observed, [27])  # and one stray frame (270° + 0: side-on, harmless)
    sw = tswap.resolve_label_swaps(observed, vis)
    want = np.zeros(n, dtype=bool)
    want[back] = True
    np.testing.assert_array_equal(sw.upper[:27] | sw.upper[28:].any(), want[:27])
    want_lower = want.copy()
    want_lower[back[0] - 1] = True
    np.testing.assert_array_equal(sw.lower[:27], want_lower[:27])
    assert not sw.upper[28:].any() and not sw.lower[28:].any()
    fixed, fixed_vis = sw.apply(observed, vis)
    # exchanged back: the observed keypoints equal the true labelling again (frame 27 is side-on)
    keep = np.setdiff1d(np.arange(n), [27])
    np.testing.assert_allclose(fixed[keep], kp[keep])
    np.testing.assert_array_equal(fixed_vis, vis)
    # a lost frame in the middle of the back views does not break the chain
    valid = np.ones(n, dtype=bool)
    valid[back[2]] = False
    sw2 = tswap.resolve_label_swaps(observed, vis, valid)
    assert not sw2.upper[back[2]] and sw2.upper[np.setdiff1d(back, back[2])].all()


def test_front_facing_and_crossing_legs_are_left_alone(makehuman):
    """No swap where there is none: a body swaying ±40° in front of the camera, and legs that cross."""
    rng = np.random.default_rng(6)
    rest = makehuman.rest(TRUE_SHAPE)
    n = 40
    yaw = np.radians(40.0) * np.sin(np.linspace(0.0, 4.0 * np.pi, n))
    pose = np.stack([a_pose(np.random.default_rng(6), y) for y in yaw])
    # the legs swing across each other (hip adduction) and back
    cross = np.radians(25.0) * np.sin(np.linspace(0.0, 2.0 * np.pi, n))
    pose[:, joint_index("left_hip"), 2] += cross
    pose[:, joint_index("right_hip"), 2] += cross
    trans = np.tile([0.0, -rest.joints[0, 1], -3.2], (n, 1))
    kp = _projected_landmarks(makehuman, rest, pose, trans) + rng.normal(0.0, 1.0, (n, 33, 2))
    sw = tswap.resolve_label_swaps(kp, np.ones((n, 33)))
    assert sw.n_swapped == 0
    fixed, _ = sw.apply(kp, np.ones((n, 33)))
    np.testing.assert_array_equal(fixed, kp)
    assert np.all(sw.jitter < 0.08)
    with pytest.raises(SolverInputError, match="resolve_label_swaps needs"):
        tswap.resolve_label_swaps(kp[:, :17], np.ones((n, 33)))


def test_choose_hypotheses_follows_the_heading():
    """Two readings per frame (+θ and −θ) that fit alike: continuity picks the path through the turn."""
    truth = np.radians(np.arange(0.0, 100.0, 10.0))  # turning 0° -> 90°
    heading = np.stack([truth, -truth])
    cost = np.zeros_like(heading)
    cost[1, 1:9:2] = -0.5  # the wrong side fits a little better in four frames,
    cost[0, 2:10:2] = -0.5  # the right side in the other five (frame 0: both are 0°)
    frames = np.arange(truth.size)
    greedy = tinit.choose_hypotheses(cost, heading, frames, 0.0)
    assert greedy[1:9:2].tolist() == [1, 1, 1, 1] and greedy[2:10:2].tolist() == [0, 0, 0, 0]
    pick = tinit.choose_hypotheses(cost, heading, frames, 20.0)
    assert np.all(pick[1:] == 0)


def test_back_views_with_swapped_labels_fit_the_right_heading(makehuman):
    """Regression for #5: BlazePose's swapped labels on the back views no longer turn the body round."""
    rest = makehuman.rest(TRUE_SHAPE)
    n = 12
    yaw, pose, trans = held_turnaround(rest, n, 8)
    view = render_view(makehuman, rest, pose, trans, seed=9)
    back = [5, 6, 7]  # 150°, 180°, 210°
    swapped = _with(view, keypoints=_swap_labels(view.keypoints, back))
    fit = ts.fit_target_shape(makehuman, [swapped], height_m=rest.standing_height, settings=FAST)
    (vf,) = fit.views
    assert vf.label_swaps is not None
    assert np.flatnonzero(vf.label_swaps.upper).tolist() == back
    assert np.flatnonzero(vf.label_swaps.lower).tolist() == back
    err = (_heading_deg(vf.pose) - np.degrees(yaw[vf.frames]) + 180.0) % 360.0 - 180.0
    log.info("headings after the swap fix, error per frame: %s", np.round(err, 1))
    assert np.all(np.abs(err) < 30.0)
    assert fit.silhouette_iou >= 0.9


# ---------------------------------------------------------------------- held poses, twist, temporal (#5)


def test_twist_and_temporal_rows_match_finite_differences_and_sparsity(makehuman):
    st = tdata.TargetSettings(contour_points=40)
    pairs = tprob.temporal_pairs([np.array([0, 1])], [np.array([3, 7])], 2.0, 5.0)
    ctx, x, _ = _two_block_problem(makehuman, st, pairs=pairs, twist=4.0)
    prob = tcorr.build_problem(x, ctx, np.ones(6, dtype=bool), True)
    n_tw = len(tdata.TWIST_JOINTS)
    assert prob.twist_joints.size == n_tw and prob.pair_a.size == 69 + 3
    r = tprob.residuals(x, prob)
    jac = tprob.jacobian(x, prob)
    assert jac.shape == (r.size, x.size)
    # the new rows: twist prior (after the 2 x 69 pose-prior rows) and the temporal rows at the end
    n_sh = 6 + 1  # shape prior and height row
    tw_rows = np.arange(r.size - 72 - n_sh - 2 * n_tw, r.size - 72 - n_sh)
    tm_rows = np.arange(r.size - 72, r.size)
    rng = np.random.default_rng(2)
    cols = np.concatenate([6 + rng.choice(x.size - 6, 80, replace=False), [6 + 75 + 6, 6 + 75 + 30, 6 + 3]])
    for i in cols:
        e = 1e-6
        xp, xm = x.copy(), x.copy()
        xp[i] += e
        xm[i] -= e
        num = (tprob.residuals(xp, prob) - tprob.residuals(xm, prob)) / (2 * e)
        np.testing.assert_allclose(jac[tw_rows, i], num[tw_rows], atol=1e-7)
        np.testing.assert_allclose(jac[tm_rows, i], num[tm_rows], atol=1e-7)
        assert not np.any(np.abs(num[~tprob.jacobian_sparsity(prob)[:, i]]) > 1e-9)
    # known values: a twist row is sqrt(λ) d_j · ω_j, a temporal row sqrt(λ / gap) (x_later − x_earlier)
    _, pose, tau = tprob.unpack(x, 2)
    j = joint_index("left_elbow")
    t = int(np.flatnonzero(prob.twist_joints == j)[0])
    d = makehuman.rest().joints[joint_index("left_wrist")] - makehuman.rest().joints[j]
    assert r[tw_rows[t]] == pytest.approx(2.0 * pose[0, j] @ d / np.linalg.norm(d))
    assert r[tm_rows[0]] == pytest.approx(np.sqrt(2.0 / 4.0) * (pose[1, 1, 0] - pose[0, 1, 0]))
    assert r[tm_rows[-1]] == pytest.approx(np.sqrt(5.0 / 4.0) * (tau[1, 2] - tau[0, 2]))


def test_temporal_pairs_weigh_by_the_frame_gap():
    a, b, s = tprob.temporal_pairs([np.array([2, 3, 4])], [np.array([0, 1, 5])], 3.0, 0.0)
    assert a.size == 2 * 69 and np.all(a - b == 75)
    np.testing.assert_allclose(s[:69], np.sqrt(3.0))
    np.testing.assert_allclose(s[69:], np.sqrt(3.0 / 4.0))
    assert b[0] == 6 + 75 * 2 + 6  # ω_1 of block 2
    a, b, s = tprob.temporal_pairs([np.array([0])], [np.array([0])], 3.0, 1.0)
    assert a.size == 0
    a, _, _ = tprob.temporal_pairs(
        [np.array([0, 1]), np.array([2, 3])], [np.arange(2), np.arange(2)], 0.0, 1.0
    )
    assert a.tolist() == [6 + 75, 7 + 75, 8 + 75, 6 + 225, 7 + 225, 8 + 225]


def test_coupled_solver_without_coupling_equals_the_schur_step():
    """The sparse solve of the whole system gives the Schur-complement step when nothing couples blocks."""
    rng = np.random.default_rng(4)
    n_blocks = 3
    jac = rng.normal(size=(400, 6 + 75 * n_blocks))
    jac[:, 6:] *= rng.random(400)[:, None] < 0.5
    h = jac.T @ jac
    g = rng.normal(size=h.shape[0])
    blocks = [slice(6 + 75 * b, 6 + 75 * (b + 1)) for b in range(n_blocks)]
    hxx = np.stack([h[s, s] for s in blocks])
    hxb = np.stack([h[s, :6] for s in blocks])
    gx = np.stack([g[s] for s in blocks])
    free = np.array([True, True, False, True, True, True])
    damp_x, damp_b = np.full((n_blocks, 75), 0.1), np.full(6, 0.2)
    hb, hx = tlm._solve_step(hxx, hxb, h[:6, :6], gx, g[:6], damp_x, damp_b, free)
    empty = tprob.ShapeProblem.__new__(tprob.ShapeProblem)
    for name in ("pair_a", "pair_b"):
        object.__setattr__(empty, name, np.zeros(0, dtype=np.int64))
    object.__setattr__(empty, "pair_scale", np.zeros(0))
    hz, gz, _ = tlm._coupled_system(hxx, hxb, h[:6, :6], gx, g[:6], empty, np.zeros(h.shape[0]), None)
    keep = np.zeros_like(h, dtype=bool)  # the block-arrow pattern: β rows/columns and each block's own
    keep[:6], keep[:, :6] = True, True
    for sl in blocks:
        keep[sl, sl] = True
    np.testing.assert_allclose(hz.toarray(), np.where(keep, h, 0.0), atol=1e-9)
    active = np.ones(gz.size, dtype=bool)
    active[:6] = free
    step = solve_sparse_damped(hz, gz, np.concatenate([damp_b, damp_x.ravel()]), active)
    np.testing.assert_allclose(step[:6], hb, atol=1e-9)
    np.testing.assert_allclose(step[6:], hx.ravel(), atol=1e-9)


def test_tie_map_shares_the_limbs_of_held_groups_only():
    tie = ts._tie_map(3, [np.array([0, 1]), np.array([2])], [True, False])
    blocks = tie[6:].reshape(3, 75)
    assert tie[:6].tolist() == list(range(6))
    np.testing.assert_array_equal(blocks[0, 6:], blocks[1, 6:])  # limbs shared in the held group
    assert len(set(blocks[0, :6]) & set(blocks[1, :6])) == 0  # each frame keeps its root
    assert len(set(blocks[2]) & set(blocks[0])) == 0
    assert tie.max() + 1 == 6 + 69 + 2 * 6 + 75


@pytest.mark.parametrize("hold", ["always", "auto"])
def test_turnaround_with_a_held_pose_shares_one_limb_pose(makehuman, hold):
    """Known answer (#5): a held A-pose turning round is fitted with one limb pose, close to the truth."""
    rest = makehuman.rest(TRUE_SHAPE)
    n = 12
    yaw, pose, trans = held_turnaround(rest, n, 12)
    view = render_view(makehuman, rest, pose, trans, seed=13)
    st = replace(FAST, hold_pose=hold, twist_prior=1.0)
    fit = ts.fit_target_shape(makehuman, [view], height_m=rest.standing_height, settings=st)
    (vf,) = fit.views
    assert vf.held_pose
    np.testing.assert_array_equal(vf.pose[1:, 1:], np.broadcast_to(vf.pose[0, 1:], vf.pose[1:, 1:].shape))
    err = (_heading_deg(vf.pose) - np.degrees(yaw[vf.frames]) + 180.0) % 360.0 - 180.0
    assert np.all(np.abs(err) < 15.0)
    arms = [joint_index(n) for n in ("left_shoulder", "right_shoulder", "left_elbow", "right_elbow")]
    ang = np.degrees(
        (Rotation.from_rotvec(vf.pose[0, arms]).inv() * Rotation.from_rotvec(pose[0, arms])).magnitude()
    )
    log.info("held pose: heading errors %s, arm joint errors %s deg", np.round(err, 1), np.round(ang, 1))
    assert np.all(ang < 20.0)
    assert fit.silhouette_iou >= 0.9
    assert vertex_error_mm(makehuman, fit.shape, rest) < 6.0


def test_moving_limbs_keep_a_pose_per_frame_and_bad_modes_are_named(makehuman, small_view):
    rest = makehuman.rest(TRUE_SHAPE)
    n = 6
    pose = np.stack([a_pose(np.random.default_rng(14), 0.3) for _ in range(n)])
    pose[:, joint_index("left_shoulder"), 2] += np.radians([0.0, 70.0, 0.0, 70.0, 0.0, 70.0])
    pose[:, joint_index("right_hip"), 0] -= np.radians([0.0, 0.0, 40.0, 40.0, 0.0, 0.0])
    trans = np.tile([0.0, -rest.joints[0, 1], -3.2], (n, 1))
    view = render_view(makehuman, rest, pose, trans, seed=15)
    st = replace(FAST, hold_pose="auto", temporal=0.5, iterations=4, pose_iterations=2)
    fit = ts.fit_target_shape(makehuman, [view], height_m=rest.standing_height, settings=st)
    (vf,) = fit.views
    assert not vf.held_pose
    lifted = vf.pose[1::2, joint_index("left_shoulder"), 2] - vf.pose[0::2, joint_index("left_shoulder"), 2]
    assert np.all(np.degrees(lifted) > 40.0)  # the smoothness term does not flatten the motion
    assert fit.silhouette_iou >= 0.85
    with pytest.raises(SolverInputError, match="hold_pose 'sometimes' is not one of auto, always, never"):
        ts.fit_target_shape(makehuman, [small_view], settings=tdata.TargetSettings(hold_pose="sometimes"))
    with pytest.raises(SolverInputError, match="must be >= 0"):
        ts.fit_target_shape(makehuman, [small_view], settings=tdata.TargetSettings(temporal=-1.0))
