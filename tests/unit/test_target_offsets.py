"""Free-form vertex offsets fitted to silhouettes (solvers.target.offsets), on a synthetic skirt."""

from dataclasses import replace

import numpy as np
import pytest

from solvers.body.body_model import RestBody
from solvers.body.camera import R_CAM_FROM_BODY, intrinsics, project
from solvers.body.kinematic_jacobian import attached_positions
from solvers.body.kinematics import forward_kinematics
from solvers.body.landmarks import makehuman_correspondence
from solvers.body.skeleton import N_JOINTS, PARENTS, joint_index
from solvers.errors import SolverInputError
from solvers.target import data as tdata
from solvers.target import offsets as to
from solvers.target import shape as ts
from solvers.target import silhouette as tsil

#: The person of test_target_shape: short-ish gender, heavier, tall, other macros at their defaults.
SHAPE = np.array([0.2, 0.5, 0.5, 0.7, 0.8, 0.5])
SIZE = (360, 480)  # image pixels (W, H)
MASK_SCALE = 0.5
T_CAM_FROM_FIT = np.eye(4)
T_CAM_FROM_FIT[:3, :3] = R_CAM_FROM_BODY


def skirt(rest, amplitude=0.04):
    """(V,) metres: a smooth, left/right symmetric offset round the hips and thighs (a skirt)."""
    v = rest.vertices
    hip, knee = rest.joints[joint_index("left_hip"), 1], rest.joints[joint_index("left_knee"), 1]
    top, bottom = hip + 0.12, knee + 0.12
    w = np.clip(np.minimum((top - v[:, 1]) / 0.1, (v[:, 1] - bottom) / 0.15), 0.0, 1.0)
    w = (0.5 - 0.5 * np.cos(np.pi * w)) * np.clip((0.3 - np.abs(v[:, 0])) / 0.08, 0.0, 1.0)
    return amplitude * w


def a_pose(rng, yaw):
    """(24, 3) an A-pose (arms 50° down) with 0.04 rad of joint jitter, turned by yaw about Y."""
    p = rng.normal(0.0, 0.04, (N_JOINTS, 3))
    p[0] = [0.0, yaw, 0.0]
    p[joint_index("left_shoulder")] += [0.0, 0.0, -np.radians(50.0)]
    p[joint_index("right_shoulder")] += [0.0, 0.0, np.radians(50.0)]
    return p


def scene(model, d_true, n_frames=4, seed=0):
    """One uncalibrated view of a turnaround of the body with offsets d_true, and the true ViewFit."""
    rng = np.random.default_rng(seed)
    rest = model.rest(SHAPE)
    normals = to.vertex_normals(rest.vertices, model.faces)
    rest_true = RestBody(rest.shape, rest.vertices + d_true[:, None] * normals, rest.joints)
    pose = np.stack([a_pose(rng, 2.0 * np.pi * k / n_frames + 0.3) for k in range(n_frames)])
    trans = np.tile([0.0, -rest.joints[0, 1], -3.2], (n_frames, 1))
    k = intrinsics(SIZE[0], SIZE[1], 520.0)
    k_mask = np.diag([MASK_SCALE, MASK_SCALE, 1.0]) @ k
    size = (round(SIZE[0] * MASK_SCALE), round(SIZE[1] * MASK_SCALE))
    posed = model.pose(rest_true, pose, trans).vertices
    masks = np.stack(
        [tsil.render_silhouette(p @ R_CAM_FROM_BODY.T, model.faces, k_mask, size) for p in posed]
    )
    fk = forward_kinematics(PARENTS, rest_true.joints, pose, trans)
    landmarks = attached_positions(fk, makehuman_correspondence(model, rest_true).points)
    view = tdata.TargetView(
        k_matrix=k,
        T_cam_from_world=None,
        keypoints=project(k, landmarks @ R_CAM_FROM_BODY.T),
        visibility=np.ones((n_frames, 33)),
        masks=masks,
        mask_scale=MASK_SCALE,
        image_size=SIZE,
        valid=np.ones(n_frames, dtype=bool),
    )
    fit = tdata.ViewFit(
        frames=np.arange(n_frames),
        pose=pose,
        trans=trans,
        T_cam_from_fit=T_CAM_FROM_FIT,
        silhouette_iou=float("nan"),
        silhouette_iou_frames=np.full(n_frames, np.nan),
        keypoint_rms_px=float("nan"),
    )
    return view, fit


@pytest.fixture(scope="module")
def skirt_scene(makehuman):
    d_true = skirt(makehuman.rest(SHAPE))
    view, fit = scene(makehuman, d_true)
    return d_true, view, fit


# ------------------------------------------------------------------------------------ structure


def test_offsets_are_exactly_linear_under_skinning(makehuman):
    rest = makehuman.rest(SHAPE)
    n = to.vertex_normals(rest.vertices, makehuman.faces)
    d = np.random.default_rng(1).normal(0.0, 0.02, rest.vertices.shape[0])
    pose = a_pose(np.random.default_rng(2), 0.7)[None]
    moved = RestBody(rest.shape, rest.vertices + d[:, None] * n, rest.joints)
    fk = forward_kinematics(PARENTS, rest.joints, pose, np.zeros((1, 3)))
    blended = np.einsum("vj,jab->vab", makehuman.weights.toarray(), fk.rotations[0])
    expected = makehuman.pose(rest, pose).vertices[0] + d[:, None] * np.einsum("vab,vb->va", blended, n)
    assert np.allclose(makehuman.pose(moved, pose).vertices[0], expected, atol=1e-9)


def test_normals_point_outwards_and_the_mesh_pairs_left_with_right(makehuman):
    rest = makehuman.rest(SHAPE)
    v = rest.vertices
    n = to.vertex_normals(v, makehuman.faces)
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    # the torso's normals point away from the spine axis
    torso = (np.abs(v[:, 0]) < 0.1) & (np.abs(v[:, 1] - rest.joints[joint_index("spine2"), 1]) < 0.1)
    radial = v[torso] - np.array([0.0, 0.0, rest.joints[joint_index("spine2"), 2]])
    radial[:, 1] = 0.0
    assert np.mean(np.sum(n[torso] * radial, axis=1) > 0) > 0.95
    a, b = to.mirror_pairs(v)
    assert a.size > 0.45 * v.shape[0] and np.all(a < b)
    assert np.allclose(v[a] * [-1, 1, 1], v[b], atol=0.005)
    lap = to.mesh_laplacian(v.shape[0], makehuman.quads)
    assert np.allclose(lap @ np.ones(v.shape[0]), 0.0) and np.allclose(lap.diagonal(), 1.0)
    free = to.free_vertices(makehuman)
    hand = np.asarray(makehuman.weights[:, joint_index("left_hand")].toarray()).reshape(-1) > 0.9
    assert not np.isin(np.flatnonzero(hand), free).any() and free.size > 0.6 * v.shape[0]


def _problem(makehuman, view, fit, x_scale=0.01, seed=3):
    rest = makehuman.rest(SHAPE)
    st = to.OffsetSettings(contour_points=60)
    setup = to._setup(makehuman, rest, [view], [fit], st)
    x = np.random.default_rng(seed).normal(0.0, x_scale, setup.free.size)
    return to._build_problem(to._scatter(x, setup.free, rest.vertices.shape[0]), setup, st), x


def test_jacobian_matches_finite_differences_and_sparsity(makehuman, skirt_scene):
    _, view, fit = skirt_scene
    view = replace(view, masks=view.masks[:2], valid=view.valid[:2], keypoints=view.keypoints[:2])
    fit = replace(fit, frames=fit.frames[:2], pose=fit.pose[:2], trans=fit.trans[:2])
    prob, x = _problem(makehuman, view, fit)
    jac = to.jacobian(x, prob).toarray()
    pattern = to.jacobian_sparsity(prob).toarray()
    r0 = to.residuals(x, prob)
    assert jac.shape == pattern.shape == (r0.size, x.size)
    assert prob.n_contour_rows > 100
    # columns: 40 vertices on the contours (the data rows) and 20 others; central differences
    col = np.full(prob.n_vertices, -1)
    col[prob.free] = np.arange(prob.free.size)
    seen = np.unique(col[np.concatenate([prob.a_vertex, prob.b_vertex])])
    rng = np.random.default_rng(4)
    cols = np.concatenate(
        [rng.choice(seen[seen >= 0], 40, replace=False), rng.choice(x.size, 20, replace=False)]
    )
    h = 1e-6
    n_data = 0
    for c in cols:
        e = np.zeros_like(x)
        e[c] = h
        fd = (to.residuals(x + e, prob) - to.residuals(x - e, prob)) / (2 * h)
        assert np.allclose(fd, jac[:, c], rtol=1e-4, atol=1e-5 * max(1.0, np.abs(fd).max())), c
        assert not np.any((np.abs(fd) > 1e-8) & ~pattern[:, c]), c
        n_data += np.count_nonzero(np.abs(fd[: prob.n_contour_rows]) > 1e-3)
    assert n_data >= 40  # the contour rows' derivatives were compared, not only the regularisers'

    with pytest.raises(SolverInputError, match="free-vertex offsets"):
        to.residuals(x[:-1], prob)


# ------------------------------------------------------------------------------------ known answers


def test_a_skirt_is_recovered(makehuman, skirt_scene):
    d_true, view, fit = skirt_scene
    res = to.fit_offsets(makehuman, SHAPE, [view], [fit])
    assert res.accepted and res.iterations == to.OffsetSettings().iterations
    assert res.iou_before[0] < 0.95 and res.iou_after[0] > res.iou_before[0] + 0.03
    assert res.offsets.shape == (d_true.size, 3)
    assert np.allclose(res.offsets, res.normal_offsets[:, None] * res.normals)
    # on the vertices on the true body's outlines the recovered field follows the truth
    prob, _ = _problem(makehuman, view, fit, x_scale=0.0)
    outline = np.unique(np.concatenate([prob.a_vertex, prob.b_vertex]))
    d = res.normal_offsets
    assert np.corrcoef(d[outline], d_true[outline])[0, 1] > 0.85
    assert np.corrcoef(d, d_true)[0, 1] > 0.85
    assert np.mean(d[d_true > 0.02]) > 0.02  # most of the 4 cm
    assert np.abs(d[d_true == 0]).mean() < 0.002
    assert -0.05 - 1e-12 <= d.min() and d.max() <= 0.15 + 1e-12
    assert len(res.iou_frames) == 1 and res.iou_frames[0].shape == (4,)


def test_masks_of_the_plain_body_give_no_offsets(makehuman):
    view, fit = scene(makehuman, np.zeros(makehuman.rest(SHAPE).vertices.shape[0]))
    res = to.fit_offsets(makehuman, SHAPE, [view], [fit])
    assert not res.accepted  # the raw fit (below) lowers the IoU a little: dropped
    assert res.iou_after[0] == res.iou_before[0] > 0.99
    assert not np.any(res.normal_offsets)
    raw = to.fit_offsets(
        makehuman, SHAPE, [view], [fit], settings=to.OffsetSettings(require_improvement=False)
    )
    assert raw.accepted and raw.iou_after[0] > 0.98
    assert np.sqrt(np.mean(raw.normal_offsets**2)) < 0.0015 and raw.max_offset_m < 0.01


def test_fit_target_shape_returns_the_offsets_and_the_final_iou(makehuman, skirt_scene):
    d_true, view, _ = skirt_scene
    settings = tdata.TargetSettings(
        contour_points=150, keypoint_iterations=6, pose_iterations=3, iterations=4, hold_pose="never",
        offsets=True, offset_iterations=6,
    )  # fmt: skip
    fit = ts.fit_target_shape(makehuman, [view], height_m=float(makehuman.rest(SHAPE).standing_height),
                              settings=settings)  # fmt: skip
    assert fit.offsets is not None and fit.offsets.shape == (d_true.size, 3)
    assert "offsets" in fit.timings_s
    # the reported IoU is that of the body with the offsets, and better than without
    rest = makehuman.rest(fit.shape)
    vf = fit.views[0]
    k_mask = np.diag([MASK_SCALE, MASK_SCALE, 1.0]) @ view.k_matrix
    size = view.masks.shape[2], view.masks.shape[1]
    ious = []
    for verts in (rest.vertices, rest.vertices + fit.offsets):
        posed = makehuman.pose(RestBody(rest.shape, verts, rest.joints), vf.pose, vf.trans).vertices
        cam = posed @ vf.T_cam_from_fit[:3, :3].T + vf.T_cam_from_fit[:3, 3]
        ious.append(
            np.mean(
                [
                    tsil.silhouette_iou(
                        tsil.render_silhouette(c, makehuman.faces, k_mask, size), view.masks[f]
                    )
                    for c, f in zip(cam, vf.frames, strict=True)
                ]
            )
        )
    assert vf.silhouette_iou == pytest.approx(ious[1], abs=1e-9)
    assert ious[1] > ious[0] + 0.02
    normals = to.vertex_normals(rest.vertices, makehuman.faces)
    assert np.mean(np.sum(fit.offsets * normals, axis=1)[d_true > 0.02]) > 0.015


def test_bad_input_is_named(makehuman, skirt_scene):
    _, view, fit = skirt_scene
    with pytest.raises(SolverInputError, match="one ViewFit per TargetView"):
        to.fit_offsets(makehuman, SHAPE, [view, view], [fit])
    with pytest.raises(SolverInputError, match="unknown joint"):
        to.fit_offsets(makehuman, SHAPE, [view], [fit], settings=to.OffsetSettings(fixed_joints=("toe",)))
    with pytest.raises(SolverInputError, match="do not match"):
        to.fit_offsets(makehuman, SHAPE, [view], [replace(fit, pose=fit.pose[:2])])
    with pytest.raises(SolverInputError, match=">= 0"):
        to.fit_offsets(makehuman, SHAPE, [view], [fit], settings=to.OffsetSettings(laplacian=-1.0))
