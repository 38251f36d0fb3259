"""Target-person shape from keypoints and silhouettes (solvers.target_shape), on synthetic turnarounds."""

import logging

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from solvers import target_shape as ts
from solvers.camera import R_CAM_FROM_BODY, intrinsics, project
from solvers.errors import SolverInputError, TrackingError
from solvers.kinematic_jacobian import attached_positions
from solvers.kinematics import forward_kinematics
from solvers.landmarks import makehuman_correspondence
from solvers.multiview import procrustes
from solvers.skeleton import N_JOINTS, PARENTS, joint_index

log = logging.getLogger(__name__)

#: The person: short-ish gender, heavier, tall (2.05 m), other macros at their defaults.
TRUE_SHAPE = np.array([0.2, 0.5, 0.5, 0.7, 0.8, 0.5])
SIZE = (360, 480)  # image pixels (W, H)
MASK_SCALE = 0.5
#: Few frames and linearisations: the tests stay within about a minute on two shared cores.
FAST = ts.TargetSettings(contour_points=150, keypoint_iterations=8, pose_iterations=4, iterations=10)


def a_pose(rng, yaw=0.0):
    """(24, 3) an A-pose (arms 50° down) with 0.04 rad of random joint jitter, turned by yaw about Y."""
    p = rng.normal(0.0, 0.04, (N_JOINTS, 3))
    p[0] = [0.0, yaw, 0.0]
    p[joint_index("left_shoulder")] += [0.0, 0.0, -np.radians(50.0)]
    p[joint_index("right_shoulder")] += [0.0, 0.0, np.radians(50.0)]
    return p


def render_view(model, rest, pose, trans, T_cam_from_world=None, *, seed=0, noise_px=1.0):  # noqa: N803
    """A TargetView of the posed body: projected landmarks (+ noise) and rendered masks at MASK_SCALE."""
    rng = np.random.default_rng(seed)
    n = pose.shape[0]
    fk = forward_kinematics(PARENTS, rest.joints, pose, trans)
    landmarks = attached_positions(fk, makehuman_correspondence(model, rest).points)
    verts = model.pose(rest, pose, trans).vertices
    if T_cam_from_world is None:
        r, t = R_CAM_FROM_BODY, np.zeros(3)
    else:
        r, t = T_cam_from_world[:3, :3], T_cam_from_world[:3, 3]
    k = intrinsics(SIZE[0], SIZE[1], 520.0)
    keypoints = project(k, landmarks @ r.T + t) + rng.normal(0.0, noise_px, (n, 33, 2))
    k_mask = np.diag([MASK_SCALE, MASK_SCALE, 1.0]) @ k
    mask_size = (round(SIZE[0] * MASK_SCALE), round(SIZE[1] * MASK_SCALE))
    masks = np.stack([ts.render_silhouette(v @ r.T + t, model.faces, k_mask, mask_size) for v in verts])
    return ts.TargetView(
        k_matrix=k,
        T_cam_from_world=T_cam_from_world,
        keypoints=keypoints,
        visibility=np.ones((n, 33)),
        masks=masks,
        mask_scale=MASK_SCALE,
        image_size=SIZE,
        valid=np.ones(n, dtype=bool),
    )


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
    m = ts.render_silhouette(verts, faces, k, (32, 24))
    assert m.shape == (24, 32) and m.dtype == np.uint8
    assert np.count_nonzero(m) == 100  # pixel centres 10.5 .. 19.5 in x and y
    assert np.all(m[10:20, 10:20] == 255)


def test_render_closed_mesh_culling_gives_the_same_silhouette(makehuman):
    rest = makehuman.rest()
    v = makehuman.pose(rest, a_pose(np.random.default_rng(0), 0.7), [0.0, 0.0, -3.0]).vertices[0]
    k = np.diag([MASK_SCALE, MASK_SCALE, 1.0]) @ intrinsics(*SIZE, 520.0)
    args = (v @ R_CAM_FROM_BODY.T, makehuman.faces, k, (180, 240))
    a, b = ts.render_silhouette(*args), ts.render_silhouette(*args, closed=True)
    assert np.array_equal(a, b) and np.count_nonzero(a) > 1000


def test_iou_and_signed_distance():
    a = np.zeros((20, 20), dtype=np.uint8)
    a[5:15, 5:15] = 255
    b = np.zeros_like(a)
    b[5:15, 10:20] = 255
    assert ts.silhouette_iou(a, a) == 1.0
    assert ts.silhouette_iou(a, b) == pytest.approx(50 / 150)
    assert ts.silhouette_iou(np.zeros_like(a), np.zeros_like(a)) == 1.0
    with pytest.raises(SolverInputError, match="differ in shape"):
        ts.silhouette_iou(a, a[:10])
    d = ts.signed_distance(a)
    assert d[10, 10] < 0 < d[0, 0]
    assert d[10, 4] == pytest.approx(0.5) and d[10, 5] == pytest.approx(-0.5)  # boundary half-way


def test_select_frames_spreads_and_takes_the_best_of_each_bin():
    scores = np.array([0.0, 0.5, 0.9, 0.1, 0.0, 0.8, 0.7, 0.2, 0.0, 0.3])
    assert ts.select_frames(scores, 3).tolist() == [2, 5, 9]
    assert ts.select_frames(scores, 100).tolist() == [1, 2, 3, 5, 6, 7, 9]
    assert ts.select_frames(np.zeros(5), 3).size == 0


# ------------------------------------------------------------------------------------ derivatives


def test_jacobian_matches_finite_differences_and_sparsity(makehuman):
    """Two pose blocks: one seen by an uncalibrated camera (scaled block), one by a calibrated camera."""
    rng = np.random.default_rng(7)
    rest = makehuman.rest(TRUE_SHAPE)
    pose_mono = a_pose(rng, 0.5)[None]
    trans_mono = np.array([[0.0, -rest.joints[0, 1], -3.2]])
    mono = render_view(makehuman, rest, pose_mono, trans_mono)
    t_cam = look_at([0.0, -4.0, 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0])
    pose_w = a_pose(rng)[None]
    pose_w[0, 0] = (Rotation.from_rotvec([0, 0, 0.4]) * Rotation.from_rotvec([np.pi / 2, 0, 0])).as_rotvec()
    trans_w = np.array([[0.0, 0.0, 1.05]]) - rest.joints[0]
    calib = render_view(makehuman, rest, pose_w, trans_w, t_cam)
    st = ts.TargetSettings(contour_points=60)
    lms = ts._landmarks(makehuman, makehuman.rest())
    units = [
        ts._make_unit(mono, 0, 0, 0, ts._view_transform(mono), lms, st),
        ts._make_unit(calib, 1, 0, 1, t_cam, lms, st),
    ]
    scaled = np.array([True, False])
    centre = np.zeros((2, 3))
    beta = np.array([0.3, 0.4, 0.6, 0.65, 0.7, 0.35])  # away from the macro rule's kinks at 0.5
    ctx = ts._Context(
        units, lms, ts._mesh(makehuman), makehuman, 2, st, np.full(6, 0.5), 1.9, scaled, centre, 1.8
    )
    pose = np.concatenate([pose_mono, pose_w]) + rng.normal(0.0, 0.03, (2, N_JOINTS, 3))
    rest_b = makehuman.rest(beta)
    trans = np.concatenate([trans_mono, trans_w]) + rng.normal(0.0, 0.02, (2, 3))
    x = ts.pack(beta, pose, ts._block_parameters(trans, rest_b, scaled, centre, 1.8))
    prob = ts._build_problem(x, ctx, np.ones(6, dtype=bool), True)
    assert prob.kp_points.size > 30 and prob.a_points.size > 100 and prob.b_points.size > 100
    jac = ts.jacobian(x, prob)
    num = np.zeros_like(jac)
    cols = np.concatenate([np.arange(6), 6 + rng.choice(x.size - 6, 60, replace=False)])
    for i in cols:
        e = 1e-4 if i < 6 else 1e-6
        xp, xm = x.copy(), x.copy()
        xp[i] += e
        xm[i] -= e
        num[:, i] = (ts.residuals(xp, prob) - ts.residuals(xm, prob)) / (2 * e)
    jac, num = jac[:, cols], num[:, cols]
    scale = np.abs(num).max()
    pose_err = np.abs(jac[:, 6:] - num[:, 6:])
    # exact in the pose, except where a finite-difference pair straddles a distance-field cell edge
    assert np.mean(pose_err < 1e-5 * scale) > 0.999
    # β: the rest body's derivative is a forward difference with a 0.01 step
    np.testing.assert_allclose(jac[:, :6], num[:, :6], atol=5e-3 * scale)
    assert not np.any(np.abs(num[~ts.jacobian_sparsity(prob)[:, cols]]) > 1e-9)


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
    assert fit.offsets is None and fit.iterations > 0 and fit.timings_s["total"] > 0


def test_fitted_poses_reproduce_the_views(makehuman, turnaround_12, fit_with_height):
    """The returned poses, translations and camera transform re-render the observed masks."""
    view, _ = turnaround_12
    vf = fit_with_height.views[0]
    rest = makehuman.rest(fit_with_height.shape)
    verts = makehuman.pose(rest, vf.pose, vf.trans).vertices
    k_mask = np.diag([MASK_SCALE, MASK_SCALE, 1.0]) @ view.k_matrix
    for i, f in enumerate(vf.frames):
        v_cam = verts[i] @ vf.T_cam_from_fit[:3, :3].T + vf.T_cam_from_fit[:3, 3]
        m = ts.render_silhouette(v_cam, makehuman.faces, k_mask, view.masks.shape[2:0:-1])
        assert ts.silhouette_iou(m, view.masks[f]) == pytest.approx(vf.silhouette_iou_frames[i], abs=1e-9)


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
    return ts.TargetView(**fields)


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
        ts.fit_target_shape(makehuman, [v], settings=ts.TargetSettings(fit_macros=("heigth",)))
    with pytest.raises(SolverInputError, match="outside the range this body reaches"):
        ts.fit_target_shape(makehuman, [v], height_m=3.5)


def test_too_few_visible_landmarks_is_a_tracking_error(makehuman, small_view):
    vis = small_view.visibility.copy()
    vis[:, 11:] = 0.0  # only the face is seen
    with pytest.raises(TrackingError, match=">= 8 landmarks"):
        ts.fit_target_shape(makehuman, [_with(small_view, visibility=vis)])


def test_view_from_a_pose_track(small_view):
    """Lost frames of a track are not valid; keypoints, visibility and masks carry over."""
    from types import SimpleNamespace

    lost = np.array([False, True, False])
    track = SimpleNamespace(
        keypoints_2d=small_view.keypoints,
        visibility=small_view.visibility,
        masks=small_view.masks,
        mask_scale=MASK_SCALE,
        image_size=SIZE,
        lost=lost,
    )
    v = ts.TargetView.from_track(track, small_view.k_matrix)
    assert v.T_cam_from_world is None and v.n_frames == 3
    np.testing.assert_array_equal(v.valid, ~lost)
    np.testing.assert_array_equal(v.masks, small_view.masks)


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
    part = np.where(idx >= ts.FIRST_LOWER_LANDMARK, lower, upper)
    perm = np.where(part, ts.MIRROR_LANDMARKS, idx)
    out[frames] = out[frames][:, perm]
    return out


def test_mirror_landmarks_pair_left_with_right():
    from solvers.landmarks import LANDMARK_NAMES

    for i, j in enumerate(ts.MIRROR_LANDMARKS):
        assert ts.MIRROR_LANDMARKS[j] == i
        assert LANDMARK_NAMES[j] == LANDMARK_NAMES[i].replace("left", "@").replace("right", "left").replace(
            "@", "right"
        )


def test_label_swaps_of_the_back_views_are_found(makehuman):
    """Known answer (regression for #5): a 36-frame turnaround, labels swapped as BlazePose does."""
    rng = np.random.default_rng(5)
    rest = makehuman.rest(TRUE_SHAPE)
    n = 36
    yaw = 2.0 * np.pi * np.arange(n) / n
    pose = np.stack([a_pose(np.random.default_rng(5), y) for y in yaw])  # one A-pose, turning smoothly
    trans = np.tile([0.0, -rest.joints[0, 1], -3.2], (n, 1))
    kp = _projected_landmarks(makehuman, rest, pose, trans) + rng.normal(0.0, 1.0, (n, 33, 2))
    vis = np.ones((n, 33))
    back = np.flatnonzero(np.abs(np.degrees(yaw) - 180.0) < 40.0)  # 150°..210°: frames 15..21
    observed = _swap_labels(kp, back)
    observed = _swap_labels(observed, [back[0] - 1], upper=False)  # the legs swap a frame early
    observed = _swap_labels(observed, [27])  # and one stray frame (270° + 0: side-on, harmless)
    sw = ts.resolve_label_swaps(observed, vis)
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
    sw2 = ts.resolve_label_swaps(observed, vis, valid)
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
    sw = ts.resolve_label_swaps(kp, np.ones((n, 33)))
    assert sw.n_swapped == 0
    fixed, _ = sw.apply(kp, np.ones((n, 33)))
    np.testing.assert_array_equal(fixed, kp)
    assert np.all(sw.jitter < 0.08)
    with pytest.raises(SolverInputError, match="resolve_label_swaps needs"):
        ts.resolve_label_swaps(kp[:, :17], np.ones((n, 33)))


def test_choose_hypotheses_follows_the_heading():
    """Two readings per frame (+θ and −θ) that fit alike: continuity picks the path through the turn."""
    truth = np.radians(np.arange(0.0, 100.0, 10.0))  # turning 0° -> 90°
    heading = np.stack([truth, -truth])
    cost = np.zeros_like(heading)
    cost[1, 1:9:2] = -0.5  # the wrong side fits a little better in four frames,
    cost[0, 2:10:2] = -0.5  # the right side in the other five (frame 0: both are 0°)
    frames = np.arange(truth.size)
    greedy = ts.choose_hypotheses(cost, heading, frames, 0.0)
    assert greedy[1:9:2].tolist() == [1, 1, 1, 1] and greedy[2:10:2].tolist() == [0, 0, 0, 0]
    pick = ts.choose_hypotheses(cost, heading, frames, 20.0)
    assert np.all(pick[1:] == 0)


def test_back_views_with_swapped_labels_fit_the_right_heading(makehuman):
    """Regression for #5: BlazePose's swapped labels on the back views no longer turn the body round."""
    rest = makehuman.rest(TRUE_SHAPE)
    n = 12
    yaw = 2.0 * np.pi * np.arange(n) / n
    pose = np.stack([a_pose(np.random.default_rng(8), y) for y in yaw])
    trans = np.tile([0.0, -rest.joints[0, 1], -3.2], (n, 1))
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
