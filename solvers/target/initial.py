"""Initial poses of the target shape fit: per-frame keypoint fits (yaw hypotheses), triangulated starts.

No bpy. Frames and units as in :mod:`solvers.target.shape`.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from ..arrays import BoolArray, FloatArray, IntArray
from ..body.body_model import RestBody
from ..body.camera import R_CAM_FROM_BODY, project
from ..body.kinematic_jacobian import (
    AttachedPoints,
    attached_positions,
    point_jacobian,
)
from ..body.kinematics import FKResult, forward_kinematics
from ..body.makehuman import MakeHumanBody
from ..body.skeleton import N_JOINTS, PARENTS, joint_index, pose_bounds
from ..errors import SolverInputError
from ..source.motion_fit import LMSettings, fit_frames, initial_translation
from ..source.motion_problem import D, FitWeights, WindowProblem
from .correspond import ObservationUnit, make_unit, rigid_transform
from .data import TargetSettings, TargetView
from .multiview import triangulate_robust
from .problem import LandmarkTemplates, rest_array, twist_axes

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PoseGroup:
    """Views sharing one pose per selected frame (a synchronised group, or a single view)."""

    views: tuple[int, ...]
    frames: IntArray
    T_cam_from_fit: tuple[FloatArray, ...]  # per view of the group


def attached_landmarks(lms: LandmarkTemplates, rest: RestBody) -> AttachedPoints:
    """The used landmarks as points attached to their joints (body space offsets of ``rest``, metres)."""
    r = rest_array(rest)[lms.source] + lms.delta
    return AttachedPoints(
        joints=lms.joint, offsets=r - rest.joints[lms.joint], names=tuple(map(str, lms.ids))
    )


def _a_pose_guess(yaw: float) -> FloatArray:
    pose = np.zeros((N_JOINTS, 3))
    pose[0] = [0.0, yaw, 0.0]
    pose[joint_index("left_shoulder")] = [0.0, 0.0, -np.radians(45.0)]
    pose[joint_index("right_shoulder")] = [0.0, 0.0, np.radians(45.0)]
    return pose


def _init_view_frames(
    v: TargetView, frames: IntArray, lms: LandmarkTemplates, rest: RestBody, st: TargetSettings
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Keypoints-only per-frame fit in the camera's own fit frame, best of several headings.

    Returns pose (n, 24, 3), trans (n, 3) in that frame (``q_cam = R_CAM_FROM_BODY p``), and the per-frame
    robust keypoint cost (n,).
    """
    n, h = frames.size, max(1, st.yaw_hypotheses)
    pts = attached_landmarks(lms, rest)
    vis = np.asarray(v.visibility, dtype=np.float64)[frames][:, lms.ids]
    kw = np.where(vis >= st.min_visibility, vis, 0.0) * lms.trust[None]
    kp = np.asarray(v.keypoints, dtype=np.float64)[frames][:, lms.ids]
    kw_h, kp_h = np.tile(kw, (h, 1)), np.tile(kp, (h, 1, 1))
    yaws = 2.0 * np.pi * np.arange(h) / h
    pose0 = np.stack([_a_pose_guess(float(y)) for y in yaws for _ in range(n)])
    prior = np.broadcast_to(_a_pose_guess(0.0), pose0.shape).copy()
    prob = WindowProblem(
        rest_joints=rest.joints,
        points=pts,
        k_matrix=np.asarray(v.k_matrix, dtype=np.float64),
        keypoints=kp_h,
        keypoint_weights=kw_h,
        bones=np.array([[0, 1]], dtype=np.int64),
        directions=np.tile([[[1.0, 0.0, 0.0]]], (n * h, 1, 1)),
        direction_weights=np.zeros((n * h, 1)),
        prior_pose=prior,
        weights=FitWeights(direction=0.0, pose_prior=st.init_pose_prior, sigma_px=st.sigma_keypoint_px),
        pose_bounds=pose_bounds() if st.joint_limits else None,
    )
    res = fit_frames(
        prob,
        pose0,
        initial_translation(prob, pose0),
        robust_scale_px=st.robust_keypoint * st.sigma_keypoint_px,
        lm_settings=LMSettings(max_iterations=st.init_iterations),
    )
    fk = forward_kinematics(PARENTS, rest.joints, res.pose, res.trans)
    uv = project(v.k_matrix, attached_positions(fk, pts) @ R_CAM_FROM_BODY.T)
    e2 = np.sum((uv - kp_h) ** 2, axis=-1) / st.sigma_keypoint_px**2
    c2 = st.robust_keypoint**2
    cost = np.sum(kw_h * c2 * np.log1p(e2 / c2), axis=1).reshape(h, n)
    facing = Rotation.from_rotvec(res.pose[:, 0]).apply([0.0, 0.0, 1.0])  # body +Z in the fit frame
    heading = np.arctan2(facing[:, 0], facing[:, 2]).reshape(h, n)
    best = choose_hypotheses(cost, heading, frames, st.init_heading_smoothness)
    pick = best * n + np.arange(n)
    return res.pose[pick], res.trans[pick], cost[best, np.arange(n)]


def choose_hypotheses(
    cost: npt.ArrayLike, heading: npt.ArrayLike, frames: npt.ArrayLike, smoothness: float
) -> IntArray:
    """Per frame, one of H fitted hypotheses: low fit cost along a heading that changes smoothly.

    Minimises ``Σ_k cost[i_k, k] + smoothness Σ_k Δ_k² / (f_{k+1} − f_k)`` over the choices i_k by
    dynamic programming, Δ_k the heading change between consecutive chosen hypotheses, wrapped to
    (−π, π]. A nearly flat body (an A-pose seen from the front or the back) fits its keypoints almost
    equally well turned by +θ or −θ; the heading's continuity through the clip picks the side.

    Args:
        cost: (H, n) float, each hypothesis's fit cost per frame (unitless).
        heading: (H, n) float, radians, each hypothesis's heading about the vertical.
        frames: (n,) int increasing frame indices.
        smoothness: weight per radian² per frame; 0 picks each frame's cheapest hypothesis.

    Returns:
        (n,) int64 hypothesis index per frame.
    """
    c = np.asarray(cost, dtype=np.float64)
    hd = np.asarray(heading, dtype=np.float64)
    f = np.asarray(frames, dtype=np.float64)
    h, n = c.shape
    if smoothness <= 0 or n < 2 or h < 2:
        return np.asarray(np.argmin(c, axis=0), dtype=np.int64)
    gap = np.maximum(np.diff(f), 1.0)
    total = c[:, 0].copy()
    back = np.zeros((n, h), dtype=np.int64)
    for k in range(1, n):
        dh = np.angle(np.exp(1j * (hd[None, :, k] - hd[:, None, k - 1])))  # (from, to)
        step = total[:, None] + smoothness * dh**2 / gap[k - 1]
        back[k] = np.argmin(step, axis=0)
        total = step[back[k], np.arange(h)] + c[:, k]
    out = np.zeros(n, dtype=np.int64)
    out[-1] = int(np.argmin(total))
    for k in range(n - 1, 0, -1):
        out[k - 1] = back[k, out[k]]
    return out


def _to_fit_frame(
    pose: FloatArray,
    trans: FloatArray,
    rest: RestBody,
    T_fit_from_mono: FloatArray,  # noqa: N803
) -> None:
    """Re-express root poses from a camera's mono fit frame in another frame (in place)."""
    r, t = T_fit_from_mono[:3, :3], T_fit_from_mono[:3, 3]
    root = Rotation.from_matrix(r @ Rotation.from_rotvec(pose[:, 0]).as_matrix()).as_rotvec()
    j0 = rest.joints[0]
    trans[:] = (j0 + trans) @ r.T + t - j0
    pose[:, 0] = root


def linear_translation(
    units: list[ObservationUnit], lms: LandmarkTemplates, rest: RestBody, pose: FloatArray, trans: FloatArray
) -> None:
    """Root translations that best reproject the keypoints over all of a block's views (linear, in place)."""
    pts = attached_landmarks(lms, rest)
    fk = forward_kinematics(PARENTS, rest.joints, pose)
    p0 = attached_positions(fk, pts)  # (B, P, 3) at zero translation
    rows: dict[int, list[tuple[FloatArray, FloatArray]]] = {}
    for un in units:
        ok = un.kp_weight > 0
        if ok.sum() < 2:
            continue
        xn = np.linalg.solve(un.k_matrix, np.concatenate([un.kp[ok], np.ones((int(ok.sum()), 1))], 1).T).T
        x, y = xn[:, 0], xn[:, 1]
        r, tc = un.R_cam_from_fit, un.t_cam_from_fit
        q = p0[un.block, ok] @ r.T + tc
        ax = r[0][None] - x[:, None] * r[2][None]
        ay = r[1][None] - y[:, None] * r[2][None]
        sw = np.sqrt(un.kp_weight[ok])
        a = np.concatenate([ax, ay]) * np.tile(sw, 2)[:, None]
        b = np.concatenate([x * q[:, 2] - q[:, 0], y * q[:, 2] - q[:, 1]]) * np.tile(sw, 2)
        rows.setdefault(un.block, []).append((a, b))
    for blk, parts in rows.items():
        a = np.concatenate([p[0] for p in parts])
        b = np.concatenate([p[1] for p in parts])
        trans[blk] = np.linalg.lstsq(a, b, rcond=None)[0]


def _block_keypoint_cost(
    units: list[ObservationUnit],
    lms: LandmarkTemplates,
    rest: RestBody,
    pose: FloatArray,
    trans: FloatArray,
    st: TargetSettings,
) -> FloatArray:
    """(B,) robust keypoint cost of each pose block over all of its views (the init's Cauchy, σ units)."""
    fk = forward_kinematics(PARENTS, rest.joints, pose, trans)
    p = attached_positions(fk, attached_landmarks(lms, rest))  # (B, P, 3)
    c2 = st.robust_keypoint**2
    out = np.zeros(pose.shape[0])
    for un in units:
        uv = project(un.k_matrix, p[un.block] @ un.R_cam_from_fit.T + un.t_cam_from_fit)
        e2 = np.sum((uv - un.kp) ** 2, axis=1) / st.sigma_keypoint_px**2
        out[un.block] += float(np.sum(un.kp_weight * c2 * np.log1p(e2 / c2)))
    return out


#: σ of :func:`pose_from_points`'s landmark-to-point residuals, metres.
POINTS_SIGMA_M = 0.02


#: Their Cauchy scale, in σ units.
POINTS_ROBUST = 3.0


#: BlazePose's shoulders and hips: the root rotation is first aligned on these (Procrustes).
TORSO_LANDMARKS: tuple[int, ...] = (11, 12, 23, 24)


@dataclass(frozen=True)
class PointsFit:
    """Per-frame poses fitted to 3D landmark positions (:func:`pose_from_points`).

    Attributes:
        pose: (n, 24, 3) float64 radians.
        trans: (n, 3) float64 metres, the targets' frame: root translation.
        ok: (n,) bool, the frame had enough points (3 torso points, 8 in all) and was fitted; elsewhere
            pose and trans are zero.
        rms_m: (n,) float64 weighted RMS distance of the landmarks to their targets, metres (NaN where
            not ok).
    """

    pose: FloatArray
    trans: FloatArray
    ok: BoolArray
    rms_m: FloatArray


def pose_from_points(
    rest: RestBody,
    points: AttachedPoints,
    targets: npt.ArrayLike,
    weights: npt.ArrayLike,
    torso: npt.ArrayLike,
    *,
    pose_prior: float = 0.1,
    twist: tuple[IntArray, FloatArray] | None = None,
    bounds: FloatArray | None = None,
    iterations: int = 30,
) -> PointsFit:
    """Fit each frame's pose so that the body's attached points reach 3D targets (triangulated keypoints).

    The root is first aligned on the torso points by Procrustes from an A-pose (no heading hypotheses
    needed: the torso fixes it in 3D); then a batched per-frame Levenberg-Marquardt of all the points
    (Cauchy-robust, σ = :data:`POINTS_SIGMA_M`, scale :data:`POINTS_ROBUST` σ) with a pull of the joint
    rotations ω_1 … ω_23 towards zero and an optional twist prior, inside the joint limits.

    Args:
        rest: the rest body (its joints are the skeleton).
        points: P attached points (body space offsets on their joints).
        targets: (n, P, 3) float metres, the frame the pose lives in (world); NaN where unknown.
        weights: (n, P) float >= 0, per-point weight (0 = unused).
        torso: (T,) int indices into P of the torso points for the root alignment.
        pose_prior: λ of the pull of ω_1 … ω_23 towards zero, per radian² (residuals in σ units).
        twist: (joints (T,), scaled axes (T, 3)) of :func:`solvers.target.problem.twist_axes`, or None.
        bounds: (24, 3, 2) joint limits (:func:`solvers.body.skeleton.pose_bounds`), or None.
        iterations: LM iterations.

    Returns:
        PointsFit.
    """
    tgt = np.asarray(targets, dtype=np.float64)
    w0 = np.where(np.isfinite(tgt).all(axis=-1), np.asarray(weights, dtype=np.float64), 0.0)
    tgt = np.nan_to_num(tgt)
    n = tgt.shape[0]
    tor = np.asarray(torso, dtype=np.int64)
    ok = (np.count_nonzero(w0[:, tor] > 0, axis=1) >= 3) & (np.count_nonzero(w0 > 0, axis=1) >= 8)
    pose = np.zeros((n, N_JOINTS, 3))
    trans = np.zeros((n, 3))
    rms = np.full(n, np.nan)
    if not ok.any():
        return PointsFit(pose, trans, ok, rms)
    idx = np.flatnonzero(ok)
    a_pose = _a_pose_guess(0.0)
    ref = attached_positions(forward_kinematics(PARENTS, rest.joints, a_pose[None]), points)[0]  # (P, 3)
    j0 = rest.joints[0]
    for k in idx:
        use = tor[w0[k, tor] > 0]
        src, dst = ref[use], tgt[k, use]
        ms, md = src.mean(axis=0), dst.mean(axis=0)
        u, _, vt = np.linalg.svd((dst - md).T @ (src - ms))
        r = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt)) or 1.0]) @ vt
        pose[k] = a_pose
        pose[k, 0] = Rotation.from_matrix(r).as_rotvec()
        trans[k] = md - r @ ms + r @ j0 - j0  # p = R (q - J_0) + J_0 + t for q at zero translation
    x = np.concatenate([trans[idx], pose[idx].reshape(idx.size, -1)], axis=1)  # (m, 75)
    w = w0[idx]
    t_pts = tgt[idx]
    lam_pri = np.zeros(D)
    lam_pri[6:] = pose_prior
    tw_j, tw_a = twist if twist is not None else (np.zeros(0, dtype=np.int64), np.zeros((0, 3)))
    h_tw = np.zeros((D, D))
    for j, a in zip(tw_j, tw_a, strict=True):
        c = 3 + 3 * int(j) + np.arange(3)
        h_tw[np.ix_(c, c)] += np.outer(a, a)
    c2 = POINTS_ROBUST**2
    lo = np.full(D, -np.inf)
    hi = np.full(D, np.inf)
    if bounds is not None:
        lo[3:], hi[3:] = bounds[..., 0].ravel(), bounds[..., 1].ravel()

    def state(xx: FloatArray) -> tuple[FloatArray, FloatArray, FKResult]:
        p = xx[:, 3:].reshape(-1, N_JOINTS, 3)
        fk = forward_kinematics(PARENTS, rest.joints, p, xx[:, :3])
        e = (attached_positions(fk, points) - t_pts) / POINTS_SIGMA_M  # (m, P, 3)
        e2 = np.sum(e**2, axis=-1)
        pri = 0.5 * np.sum(lam_pri * xx**2, axis=1) + 0.5 * np.einsum("md,de,me->m", xx, h_tw, xx)
        cost = 0.5 * np.sum(w * c2 * np.log1p(e2 / c2), axis=1) + pri
        return cost, e, fk

    cost, e, fk = state(x)
    damp = np.full(idx.size, 1e-2)
    for _ in range(iterations):
        jac = point_jacobian(PARENTS, x[:, 3:].reshape(-1, N_JOINTS, 3), fk, points) / POINTS_SIGMA_M
        wr = w / (1.0 + np.sum(e**2, axis=-1) / c2)  # (m, P) IRLS weights
        h = np.einsum("mp,mpai,mpaj->mij", wr, jac, jac) + np.diag(lam_pri) + h_tw
        g = np.einsum("mp,mpai,mpa->mi", wr, jac, e) + lam_pri * x + x @ h_tw
        diag = np.maximum(np.einsum("mii->mi", h), 1e-6)
        step = np.linalg.solve(h + damp[:, None, None] * diag[:, :, None] * np.eye(D), -g[..., None])[..., 0]
        x_new = np.clip(x + step, lo, hi)
        cost_new, e_new, _ = state(x_new)
        better = cost_new < cost
        x = np.where(better[:, None], x_new, x)
        cost = np.where(better, cost_new, cost)
        e = np.where(better[:, None, None], e_new, e)
        damp = np.where(better, np.maximum(damp / 3.0, 1e-7), damp * 4.0)
        fk = forward_kinematics(PARENTS, rest.joints, x[:, 3:].reshape(-1, N_JOINTS, 3), x[:, :3])
        if np.all(np.abs(np.where(better[:, None], step, 0.0)) < 1e-5):
            break
    trans[idx] = x[:, :3]
    pose[idx] = x[:, 3:].reshape(-1, N_JOINTS, 3)
    d2 = np.sum(e**2, axis=-1) * POINTS_SIGMA_M**2
    rms[idx] = np.sqrt(np.sum(w * d2, axis=1) / np.maximum(w.sum(axis=1), 1e-12))
    return PointsFit(pose, trans, ok, rms)


#: BlazePose landmark pairs along the limbs and the torso sides: the body size from triangulated points.
SIZE_SEGMENTS: tuple[tuple[int, int], ...] = (
    (11, 13), (13, 15), (12, 14), (14, 16), (23, 25), (25, 27), (24, 26), (26, 28), (11, 23), (12, 24),
)  # fmt: skip


def _size_ratio(points: FloatArray, lms: LandmarkTemplates, rest: RestBody) -> float:
    """Median ratio of triangulated segment lengths to the rest body's (NaN when none is seen).

    ``points``: (n, P, 3) float64 metres, the used landmarks (``lms.ids``); NaN where not triangulated.
    """
    ref = rest_array(rest)[lms.source] + lms.delta  # (P, 3)
    pos = {int(i): k for k, i in enumerate(lms.ids)}
    ratios = []
    for a, b in SIZE_SEGMENTS:
        if a in pos and b in pos:
            ka, kb = pos[a], pos[b]
            length = np.linalg.norm(points[:, ka] - points[:, kb], axis=-1)
            ratios.append(length / max(float(np.linalg.norm(ref[ka] - ref[kb])), 1e-6))
    r = np.concatenate(ratios) if ratios else np.zeros(0)
    r = r[np.isfinite(r)]
    return float(np.median(r)) if r.size else float("nan")


def _triangulate_group(
    views: tuple[TargetView, ...], g: PoseGroup, lms: LandmarkTemplates, st: TargetSettings
) -> FloatArray:
    """(n, P, 3) float64 metres, world: robust triangulation of a synchronised group's used landmarks."""
    cams, kps, viss = [], [], []
    for i in g.views:
        v = views[i]
        cams.append(v.calibration(f"view {i}"))  # metres
        kps.append(np.asarray(v.keypoints, dtype=np.float64)[g.frames])
        vis = np.asarray(v.visibility, dtype=np.float64)[g.frames]
        viss.append(np.where(np.asarray(v.valid)[g.frames, None], vis, 0.0))
    tri = triangulate_robust(
        cams, np.stack(kps, axis=2), np.stack(viss, axis=2), min_visibility=st.min_visibility
    )
    out: FloatArray = tri.points[:, lms.ids]
    return out


def _triangulated_init(
    points: FloatArray, lms: LandmarkTemplates, rest: RestBody, st: TargetSettings
) -> PointsFit:
    """:func:`pose_from_points` on a group's triangulated landmarks (n, P, 3)."""
    torso = np.flatnonzero(np.isin(lms.ids, TORSO_LANDMARKS))
    weights = np.broadcast_to(lms.trust, (points.shape[0], lms.ids.size))
    return pose_from_points(
        rest,
        attached_landmarks(lms, rest),
        points,
        weights,
        torso,
        twist=twist_axes(rest, st.twist_prior),
        bounds=pose_bounds() if st.joint_limits else None,
    )


def _use_triangulated_init(
    points: FloatArray,
    g: PoseGroup,
    blocks: IntArray,
    units: list[ObservationUnit],
    lms: LandmarkTemplates,
    rest: RestBody,
    st: TargetSettings,
    pose: FloatArray,
    trans: FloatArray,
) -> None:
    """Replace a synchronised group's one-view initial poses by :func:`_triangulated_init` (in place).

    ``points``: (n, P, 3) the group's triangulated landmarks (:func:`_triangulate_group`).

    Per frame, the triangulated start is kept where its robust keypoint cost over all the group's views
    (:func:`_block_keypoint_cost`) is no higher than that of the one-view start (with linear root
    translations over all views).
    """
    t0 = time.perf_counter()
    fit = _triangulated_init(points, lms, rest, st)
    old_t = trans.copy()
    linear_translation(units, lms, rest, pose, old_t)
    cand_p, cand_t = pose.copy(), trans.copy()
    cand_p[blocks[fit.ok]], cand_t[blocks[fit.ok]] = fit.pose[fit.ok], fit.trans[fit.ok]
    c_old = _block_keypoint_cost(units, lms, rest, pose, old_t, st)[blocks]
    c_new = _block_keypoint_cost(units, lms, rest, cand_p, cand_t, st)[blocks]
    keep = fit.ok & (c_new <= c_old)
    pose[blocks[keep]], trans[blocks[keep]] = fit.pose[keep], fit.trans[keep]
    log.info(
        "target shape: views %s, triangulated start kept in %d of %d frames (%d triangulated; landmark "
        "RMS %.1f cm median; keypoint cost %.0f -> %.0f), %.1f s",
        list(g.views),
        int(keep.sum()),
        g.frames.size,
        int(fit.ok.sum()),
        100.0 * float(np.nanmedian(fit.rms_m)) if fit.ok.any() else float("nan"),
        float(c_old.sum()),
        float(np.where(keep, c_new, c_old).sum()),
        time.perf_counter() - t0,
    )


def initial_poses(
    views: tuple[TargetView, ...],
    groups: list[PoseGroup],
    lms: LandmarkTemplates,
    rest0: RestBody,
    st: TargetSettings,
) -> tuple[list[ObservationUnit], FloatArray, FloatArray, list[IntArray]]:
    """Observation units and each pose block's start from its keypoints alone (best view's fit).

    Each group's frames are fitted per view (:func:`_init_view_frames`, several headings), re-expressed
    in the group's fit frame; per frame the view with the lowest robust keypoint cost gives the start.

    Args:
        views: the views (labels already exchanged back).
        groups: the pose groups, their selected frames and fit-frame transforms.
        lms: the landmark templates.
        rest0: the start shape's rest body.
        st: the settings.

    Returns:
        The units (one per block and view tracking that frame), pose (B, 24, 3) radians, trans (B, 3)
        metres in the fit frame, and per group its (n,) int64 blocks.
    """
    units: list[ObservationUnit] = []
    pose_blocks: list[FloatArray] = []
    trans_blocks: list[FloatArray] = []
    group_blocks: list[IntArray] = []
    for g in groups:
        start = len(pose_blocks)
        n = g.frames.size
        pose = np.zeros((n, N_JOINTS, 3))
        trans = np.zeros((n, 3))
        best = np.full(n, np.inf)
        for gi, vi in enumerate(g.views):
            v = views[vi]
            ok = np.asarray(v.valid)[g.frames]
            if not ok.any():
                continue
            fr = np.flatnonzero(ok)
            p, t, c = _init_view_frames(v, g.frames[fr], lms, rest0, st)
            t_cam_from_mono = rigid_transform(R_CAM_FROM_BODY, np.zeros(3))
            _to_fit_frame(p, t, rest0, np.linalg.inv(g.T_cam_from_fit[gi]) @ t_cam_from_mono)
            better = c < best[fr]
            pose[fr[better]], trans[fr[better]], best[fr[better]] = p[better], t[better], c[better]
        for k in range(n):
            blk = start + k
            for gi, vi in enumerate(g.views):
                v = views[vi]
                f = int(g.frames[k])
                if not v.valid[f]:
                    continue
                units.append(make_unit(v, vi, f, blk, g.T_cam_from_fit[gi], lms, st))
        pose_blocks.append(pose)
        trans_blocks.append(trans)
        group_blocks.append(np.arange(start, start + n))
    return units, np.concatenate(pose_blocks), np.concatenate(trans_blocks), group_blocks


def triangulated_start(
    model: MakeHumanBody,
    views: tuple[TargetView, ...],
    groups: list[PoseGroup],
    group_blocks: list[IntArray],
    units: list[ObservationUnit],
    lms: LandmarkTemplates,
    rest0: RestBody,
    beta0: FloatArray,
    height_m: float | None,
    st: TargetSettings,
    pose: FloatArray,
    trans: FloatArray,
) -> tuple[FloatArray, RestBody]:
    """Synchronised calibrated groups: start from the triangulated keypoints, the body scaled to their size.

    Without a given height, the start shape is ``beta0`` re-solved to the height that the median
    triangulated segment length gives (:func:`_size_ratio`); each such group's blocks then take the
    triangulated start where it reprojects better (:func:`_use_triangulated_init`, ``pose`` and
    ``trans`` (B, 24, 3) / (B, 3) changed in place).

    Returns:
        (6,) the start shape (``beta0`` itself when unchanged) and its rest body.
    """
    tri_points = {
        gi: _triangulate_group(views, g, lms, st)
        for gi, g in enumerate(groups)
        if st.init_triangulated and len(g.views) >= 2
    }
    beta_start = beta0
    if tri_points and height_m is None:
        ratio = _size_ratio(np.concatenate(list(tri_points.values())), lms, rest0)
        if np.isfinite(ratio) and ratio > 0:
            try:
                beta_start = model.solve_height(ratio * rest0.standing_height, beta0).shape
                log.info(
                    "target shape: start height %.3f m from the triangulated keypoints",
                    ratio * rest0.standing_height,
                )
            except SolverInputError as err:
                log.info("target shape: start height from the triangulation not reachable (%s)", err)
    rest_start = model.rest(beta_start) if beta_start is not beta0 else rest0
    for gi, pts in tri_points.items():
        _use_triangulated_init(pts, groups[gi], group_blocks[gi], units, lms, rest_start, st, pose, trans)
    return beta_start, rest_start
