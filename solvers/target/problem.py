"""One linearisation of the target shape fit's energy: skinned points, residual rows and Jacobians.

No bpy. Frames, units and the energy's terms as in :mod:`solvers.target.shape`. Parameters
``x = (β (6), block_0 (75), …, block_{B-1} (75))``, each block ``(τ (3), ω_0 … ω_23 (72))``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, FloatArray, IntArray
from ..body.body_model import RestBody
from ..body.camera import MIN_DEPTH_M
from ..body.kinematic_jacobian import (
    ancestors,
    so3_left_jacobian,
)
from ..body.kinematics import FKResult, forward_kinematics
from ..body.landmarks import makehuman_correspondence
from ..body.makehuman import SHAPE_NAMES, MakeHumanBody
from ..body.skeleton import N_JOINTS, PARENTS, joint_index
from ..source.motion_problem import D
from .data import TWIST_JOINTS
from .silhouette import bilinear

S = len(SHAPE_NAMES)
_ANCESTORS = ancestors(PARENTS)


@dataclass(frozen=True)
class SkinnedPoints:
    """Body points that follow both pose and shape: ``q = Σ_k w_k (p_jk + R_jk (r(β) − J_jk(β)))``.

    ``r(β) = A(β)[source] + delta`` with ``A = [rest vertices (V); rest joints (24)]`` (a joint centre is
    source ``V + j``). Mesh vertices carry their skinning weights; landmarks ride on one joint.

    Attributes:
        block: (N,) int64 pose block of each point.
        unit: (N,) int64 observation unit (frame, view) of each point.
        source: (N,) int64 row of A.
        delta: (N, 3) float64 metres, body space, fixed rest offset from that row.
        joints: (N, 4) int64 influencing joints.
        weights: (N, 4) float64 influence weights (rows sum to 1; unused slots 0).
    """

    block: IntArray
    unit: IntArray
    source: IntArray
    delta: FloatArray
    joints: IntArray
    weights: FloatArray

    @property
    def size(self) -> int:
        """N."""
        return int(self.block.size)

    @staticmethod
    def concat(parts: list[SkinnedPoints]) -> SkinnedPoints:
        """Stack several point sets."""
        if not parts:
            return _empty_points()
        return SkinnedPoints(
            block=np.concatenate([p.block for p in parts]),
            unit=np.concatenate([p.unit for p in parts]),
            source=np.concatenate([p.source for p in parts]),
            delta=np.concatenate([p.delta for p in parts]),
            joints=np.concatenate([p.joints for p in parts]),
            weights=np.concatenate([p.weights for p in parts]),
        )


def _empty_points() -> SkinnedPoints:
    z = np.zeros(0, dtype=np.int64)
    return SkinnedPoints(z, z, z, np.zeros((0, 3)), np.zeros((0, 4), np.int64), np.zeros((0, 4)))


@dataclass(frozen=True)
class LandmarkTemplates:
    """The 33 BlazePose landmarks as skinned-point templates (trusted ones only)."""

    ids: IntArray  # (P,) landmark indices used
    trust: FloatArray  # (P,)
    source: IntArray  # (P,)
    delta: FloatArray  # (P, 3)
    joint: IntArray  # (P,)


def landmark_templates(model: MakeHumanBody, rest: RestBody) -> LandmarkTemplates:
    """The trusted BlazePose landmarks as skinned-point templates: a rest vertex (or joint) plus an offset."""
    corr = makehuman_correspondence(model, rest)
    ids = np.flatnonzero(corr.trust > 0)
    n_v = rest.vertices.shape[0]
    src = np.zeros(ids.size, dtype=np.int64)
    delta = np.zeros((ids.size, 3))
    joint = corr.points.joints[ids].astype(np.int64)
    for k, i in enumerate(ids):
        off = corr.points.offsets[i]
        if np.allclose(off, 0.0):
            src[k] = n_v + joint[k]
        else:
            p = rest.joints[joint[k]] + off
            nearest = int(np.argmin(np.sum((rest.vertices - p) ** 2, axis=1)))
            src[k], delta[k] = nearest, p - rest.vertices[nearest]
    return LandmarkTemplates(
        ids=ids.astype(np.int64), trust=corr.trust[ids], source=src, delta=delta, joint=joint
    )


@dataclass(frozen=True)
class ShapeProblem:
    """Everything one linearisation of the energy holds fixed (see the module docstring for the terms).

    U observation units, each one (pose block, view). Units index the per-unit arrays.

    Attributes:
        model: the MakeHuman body.
        n_blocks: B pose blocks.
        unit_block: (U,) int64 pose block of each unit.
        R_cam_from_fit: (U, 3, 3) float64.
        t_cam_from_fit: (U, 3) float64 metres.
        k_matrix: (U, 3, 3) float64 intrinsics, image pixels.
        mask_scale: (U,) float64 mask pixels per image pixel.
        sdf: per unit, (h, w) float64 signed distance to the observed mask boundary, mask pixels (an
            empty (0, 0) array when the unit has no silhouette).
        kp_points: landmark points observed (one per unit and used landmark).
        kp_target: (Nk, 2) float64 observed keypoints, image pixels.
        kp_scale: (Nk,) float64 ``sqrt(weight) / σ_kp``.
        a_points: model contour points (term 2).
        a_scale: (Na,) float64 their ``sqrt(weight) / σ_sil``.
        a_offset: (Na,) float64 image pixels, each point's signed distance to the rendered model outline
            when it was picked (≤ 0: contour-generator vertices of a polygon mesh lie on or just inside
            the outline); subtracted so that the term compares outlines, not vertices, and is unbiased.
        b_points: model vertices matched to observed boundary points (term 3).
        b_target: (Nb, 2) float64 observed boundary points, image pixels.
        b_normal: (Nb, 2) float64 their outward unit normals.
        b_scale: (Nb,) float64.
        b_offset: (Nb,) float64 image pixels, the matched vertices' outline offsets (as a_offset).
        robust_keypoint: Cauchy scale of term 1, σ units.
        robust_silhouette: Cauchy scale of terms 2 and 3, σ units.
        pose_prior: sqrt(λ_prior).
        shape_center: (6,) β_0.
        shape_prior: sqrt(λ_shape).
        height_m: the height the height row holds (given, or the world landmarks' evidence), or None.
        height_sigma_m: σ_h.
        free_shape: (6,) bool, macros being fitted.
        pose_bounds: (24, 3, 2) joint limits, or None.
        scaled_blocks: (B,) bool, blocks seen by a single camera. Their first three parameters are
            ``τ = (J_0(β) + t − c) / ρ(β)``: the root joint's position relative to that camera's centre
            c, over the body scale ``ρ(β) = height(β) / height_ref_m``. A change of height then moves the
            body along the camera's rays, which keeps its image: the monocular size/depth valley becomes
            a single parameter direction, which the damped steps follow far better than a diagonal one.
        scale_centre: (B, 3) float64 metres, fit frame: c of each block (the origin for an uncalibrated
            view, whose fit frame has the camera at its origin; unused where not scaled).
        height_ref_m: the body scale's reference height, metres.
        twist_joints: (T,) int64 joints of the twist prior (empty when it is off).
        twist_axes: (T, 3) float64 ``sqrt(λ_twist) d_j``, d_j the unit rest direction of joint j's bone
            (body space, the start shape's rest); a twist row is ``twist_axes[t] · ω_j``.
        pair_a: (M,) int64 parameter indices of the temporal rows ``pair_scale (x[a] − x[b])``.
        pair_b: (M,) int64 the other parameter of each row.
        pair_scale: (M,) float64 ``sqrt(λ / gap)``.
    """

    model: MakeHumanBody
    n_blocks: int
    unit_block: IntArray
    R_cam_from_fit: FloatArray
    t_cam_from_fit: FloatArray
    k_matrix: FloatArray
    mask_scale: FloatArray
    sdf: tuple[FloatArray, ...]
    kp_points: SkinnedPoints
    kp_target: FloatArray
    kp_scale: FloatArray
    a_points: SkinnedPoints
    a_scale: FloatArray
    a_offset: FloatArray
    b_points: SkinnedPoints
    b_target: FloatArray
    b_normal: FloatArray
    b_scale: FloatArray
    b_offset: FloatArray
    robust_keypoint: float
    robust_silhouette: float
    pose_prior: float
    shape_center: FloatArray
    shape_prior: float
    height_m: float | None
    height_sigma_m: float
    free_shape: BoolArray
    pose_bounds: FloatArray | None
    scaled_blocks: BoolArray
    scale_centre: FloatArray
    height_ref_m: float
    twist_joints: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    twist_axes: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    pair_a: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    pair_b: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    pair_scale: FloatArray = field(default_factory=lambda: np.zeros(0))

    @property
    def n_parameters(self) -> int:
        """6 + 75 B."""
        return S + D * self.n_blocks


def pack(shape: npt.ArrayLike, pose: npt.ArrayLike, trans: npt.ArrayLike) -> FloatArray:
    """(6,) β, (B, 24, 3) pose and (B, 3) translation -> (6 + 75 B,) parameters."""
    p = np.asarray(pose, dtype=np.float64)
    blocks = np.concatenate([np.asarray(trans, np.float64), p.reshape(p.shape[0], -1)], axis=1)
    return np.concatenate([np.asarray(shape, np.float64).reshape(S), blocks.ravel()])


def unpack(x: npt.ArrayLike, n_blocks: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(6 + 75 B,) parameters -> (6,) β, (B, 24, 3) pose, (B, 3) translation."""
    a = np.asarray(x, dtype=np.float64)
    blocks = a[S:].reshape(n_blocks, D)
    return a[:S].copy(), blocks[:, 3:].reshape(n_blocks, N_JOINTS, 3), blocks[:, :3]


def rest_array(rest: RestBody) -> FloatArray:
    """(V + 24, 3) float64 metres, body space: A = the rest vertices, then the rest joints."""
    return np.concatenate([rest.vertices, rest.joints])


def _rest_derivative(
    model: MakeHumanBody, shape: FloatArray, free: BoolArray, base: FloatArray, step: float = 1e-2
) -> FloatArray:
    """(V + 24, 3, 6) d A / d β by forward differences (backward at the upper bound); 0 for fixed macros.

    ``base`` is A at ``shape``. The macro rule is piecewise linear in β, so a one-sided difference is the
    exact slope on its side of a kink (central differences would average two slopes at the kinks).
    """
    out = np.zeros((base.shape[0], 3, S))
    for i in np.flatnonzero(free):
        b = shape.copy()
        b[i] = shape[i] + step if shape[i] + step <= 1.0 else shape[i] - step
        out[..., i] = (rest_array(model.rest(b)) - base) / (b[i] - shape[i])
    return out


def _positions(pts: SkinnedPoints, rest_a: FloatArray, fk: FKResult) -> tuple[FloatArray, FloatArray]:
    """Per-influence positions (N, 4, 3) and blended positions (N, 3), fit frame."""
    j = pts.joints
    r = rest_a[pts.source] + pts.delta  # (N, 3)
    joints_rest = rest_a[-N_JOINTS:]
    rot = fk.rotations[pts.block[:, None], j]  # (N, 4, 3, 3)
    lever = r[:, None, :] - joints_rest[j]
    qk = fk.joints[pts.block[:, None], j] + np.einsum("nkab,nkb->nka", rot, lever)
    q = np.einsum("nk,nka->na", pts.weights, qk)
    return qk, q


def _point_jacobians(
    pts: SkinnedPoints,
    qk: FloatArray,
    fk: FKResult,
    axes: FloatArray,
    d_rest: FloatArray,
    d_joint_pos: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Derivatives d q / d block (N, 3, 75) and d q / d β (N, 3, 6) of skinned points.

    With u_{a,i} the world axis of ω_a's component i, ``d q / d ω_a,i = u_{a,i} × L_a``,
    ``L_a = Σ_k w_k [a is j_k or above] (q_k − p_a)``; translation moves every point one to one.
    """
    n = pts.size
    m = _ANCESTORS[pts.joints]  # (N, 4, 24)
    wm = pts.weights[..., None] * m  # (N, 4, 24)
    big_w = wm.sum(axis=1)  # (N, 24)
    big_q = np.einsum("nkj,nka->nja", wm, qk)  # (N, 24, 3)
    lever = big_q - big_w[..., None] * fk.joints[pts.block]  # (N, 24, 3)
    u = axes[pts.block]  # (N, 24, 3 xyz, 3 i)
    jr = np.empty((n, N_JOINTS, 3, 3))  # (N, J, xyz, i)
    for i in range(3):
        jr[..., i] = np.cross(u[..., i], lever)
    d_block = np.empty((n, 3, D))
    d_block[:, :, :3] = np.eye(3)
    d_block[:, :, 3:] = jr.transpose(0, 2, 1, 3).reshape(n, 3, 3 * N_JOINTS)
    j = pts.joints
    rot = fk.rotations[pts.block[:, None], j]  # (N, 4, 3, 3)
    dr = d_rest[pts.source][:, None] - d_rest[-N_JOINTS:][j]  # (N, 4, 3, S)
    dqk = np.einsum("nkab,nkbs->nkas", rot, dr) + d_joint_pos[pts.block[:, None], j]
    d_shape = np.einsum("nk,nkas->nas", pts.weights, dqk)
    return d_block, d_shape


def _joint_position_derivative(fk: FKResult, d_rest: FloatArray) -> FloatArray:
    """(B, 24, 3, 6) d p_j / d β of the posed joints (FK is linear in the rest joints)."""
    dj = d_rest[-N_JOINTS:]  # (24, 3, S)
    out = np.empty((fk.joints.shape[0], N_JOINTS, 3, S))
    out[:, 0] = dj[0]
    for j in range(1, N_JOINTS):
        k = int(PARENTS[j])
        out[:, j] = out[:, k] + fk.rotations[:, k] @ (dj[j] - dj[k])
    return out


@dataclass(frozen=True)
class Evaluation:
    """Residual rows, their Jacobian blocks and robust grouping at one x."""

    r: FloatArray  # (R,)
    jx: FloatArray | None  # (R, 75) derivative by the row's pose block (zero rows for block -1)
    jb: FloatArray | None  # (R, 6)
    block: IntArray  # (R,) pose block, -1 for shape-only rows
    group: IntArray  # (R,) robust group (keypoint pairs share one)
    scale: FloatArray  # (R,) Cauchy scale in residual units (inf = plain least squares)
    kind: IntArray  # (R,) 0 keypoint, 1 model contour, 2 observed contour, 3 prior


def physical_translation(
    tau: npt.ArrayLike,
    rest: RestBody,
    scaled_blocks: npt.ArrayLike,
    scale_centre: npt.ArrayLike,
    height_ref_m: float,
) -> FloatArray:
    """Root translations from the blocks' first three parameters (see :class:`ShapeProblem`).

    Args:
        tau: (B, 3) float, the blocks' first three parameters.
        rest: the shaped rest body.
        scaled_blocks: (B,) bool.
        scale_centre: (B, 3) float metres, fit frame.
        height_ref_m: reference height of the body scale, metres.

    Returns:
        (B, 3) float64 root translations, metres, fit frame.
    """
    t = np.asarray(tau, dtype=np.float64)
    c = np.asarray(scale_centre, dtype=np.float64)
    rho = rest.standing_height / height_ref_m
    out: FloatArray = np.where(np.asarray(scaled_blocks)[:, None], c + rho * t - rest.joints[0], t)
    return out


def block_parameters(
    trans: FloatArray, rest: RestBody, scaled_blocks: BoolArray, scale_centre: FloatArray, height_ref_m: float
) -> FloatArray:
    """Inverse of :func:`physical_translation`."""
    rho = rest.standing_height / height_ref_m
    out: FloatArray = np.where(scaled_blocks[:, None], (trans + rest.joints[0] - scale_centre) / rho, trans)
    return out


@dataclass(frozen=True)
class _Posed:
    """The body at one x: shaped, posed, its points in the cameras and in the images."""

    beta: FloatArray  # (6,) clipped to [0, 1]
    pose: FloatArray  # (B, 24, 3) radians
    tau: FloatArray  # (B, 3) the blocks' first three parameters
    rest: RestBody
    rest_a: FloatArray  # (V + 24, 3) metres, body space
    fk: FKResult
    pts: SkinnedPoints  # keypoint, model contour and observed contour points, in that order
    qk: FloatArray  # (N, 4, 3) per-influence positions, metres, fit frame
    qc: FloatArray  # (N, 3) metres, each point's camera frame
    kc: FloatArray  # (N, 3, 3) each point's intrinsics
    rc: FloatArray  # (N, 3, 3) each point's R_cam_from_fit
    uv: FloatArray  # (N, 2) image pixels


def _posed(x: FloatArray, prob: ShapeProblem) -> _Posed:
    beta, pose, tau = unpack(x, prob.n_blocks)
    beta = np.clip(beta, 0.0, 1.0)
    rest = prob.model.rest(beta)
    rest_a = rest_array(rest)
    trans = physical_translation(tau, rest, prob.scaled_blocks, prob.scale_centre, prob.height_ref_m)
    fk = forward_kinematics(PARENTS, rest.joints, pose, trans)
    pts = SkinnedPoints.concat([prob.kp_points, prob.a_points, prob.b_points])
    qk, q = _positions(pts, rest_a, fk)
    u = pts.unit
    rc, tc, kc = prob.R_cam_from_fit[u], prob.t_cam_from_fit[u], prob.k_matrix[u]
    qc = np.einsum("nab,nb->na", rc, q) + tc
    uv = _project_each(kc, qc)
    return _Posed(beta, pose, tau, rest, rest_a, fk, pts, qk, qc, kc, rc, uv)


def evaluate(x: FloatArray, prob: ShapeProblem, jac: bool) -> Evaluation:
    """The residual rows of the energy's terms 1-5 at x, their robust grouping and optionally Jacobian.

    Args:
        x: (6 + 75 B,) parameters.
        prob: the fixed structure of this linearisation.
        jac: also form the Jacobian rows (exact in the pose, forward differences of the rest body in β).

    Returns:
        Evaluation (``jx`` and ``jb`` None without ``jac``).
    """
    s = _posed(x, prob)
    r, g_a = _residual_rows(prob, s)
    block, group, scale, kind = _row_structure(prob, s.pts.block, r.size)
    if not jac:
        return Evaluation(r, None, None, block, group, scale, kind)
    jx, jb = _jacobian_rows(prob, s, g_a, block, r.size)
    return Evaluation(r, jx, jb, block, group, scale, kind)


def _residual_rows(prob: ShapeProblem, s: _Posed) -> tuple[FloatArray, FloatArray]:
    """(R,) residual rows and (Na, 2) the observed distance field's gradient at the model contour points."""
    nk, na = prob.kp_points.size, prob.a_points.size
    uv, u = s.uv, s.pts.unit
    rows_r: list[FloatArray] = []
    # keypoints: 2 rows each
    e_kp = (uv[:nk] - prob.kp_target) * prob.kp_scale[:, None]
    rows_r.append(e_kp.ravel())
    # model contour: signed distance of the observed mask, image pixels
    e_a = np.zeros(na)
    g_a = np.zeros((na, 2))
    ua = u[nk : nk + na]
    for unit in np.unique(ua):
        sel = np.flatnonzero(ua == unit)
        sc = prob.mask_scale[unit]
        val, grad = bilinear(prob.sdf[unit], uv[nk + sel] * sc - 0.5)
        e_a[sel], g_a[sel] = val / sc, grad
    rows_r.append((e_a - prob.a_offset) * prob.a_scale)
    e_b = (np.sum((uv[nk + na :] - prob.b_target) * prob.b_normal, axis=1) - prob.b_offset) * prob.b_scale
    rows_r.append(e_b)
    r_pri = (s.pose[:, 1:].reshape(prob.n_blocks, -1) * prob.pose_prior).ravel()
    rows_r.append(r_pri)
    r_tw = np.einsum("btc,tc->bt", s.pose[:, prob.twist_joints], prob.twist_axes).ravel()
    rows_r.append(r_tw)
    r_shape = (s.beta - prob.shape_center) * prob.shape_prior * prob.free_shape
    rows_r.append(r_shape)
    if prob.height_m is not None:
        rows_r.append(np.array([(s.rest.standing_height - prob.height_m) / prob.height_sigma_m]))
    return np.concatenate(rows_r), g_a


def _row_structure(
    prob: ShapeProblem, point_block: IntArray, n_rows: int
) -> tuple[IntArray, IntArray, FloatArray, IntArray]:
    """Per row: pose block (-1: shape only), robust group, Cauchy scale and kind (:class:`Evaluation`)."""
    nk, na, nb = prob.kp_points.size, prob.a_points.size, prob.b_points.size
    n_tw = prob.twist_joints.size
    n_pri = prob.n_blocks * 3 * (N_JOINTS - 1) + prob.n_blocks * n_tw
    n_tail = S + (1 if prob.height_m is not None else 0)
    block = np.concatenate(
        [
            np.repeat(point_block[:nk], 2),
            point_block[nk:],
            np.repeat(np.arange(prob.n_blocks), 3 * (N_JOINTS - 1)),
            np.repeat(np.arange(prob.n_blocks), n_tw),
            np.full(n_tail, -1),
        ]
    ).astype(np.int64)
    group = np.arange(n_rows, dtype=np.int64)
    group[: 2 * nk] = np.repeat(np.arange(nk), 2)
    inf = np.inf
    scale = np.concatenate(
        [
            np.repeat(prob.robust_keypoint * prob.kp_scale, 2),
            prob.robust_silhouette * prob.a_scale,
            prob.robust_silhouette * prob.b_scale,
            np.full(n_pri + n_tail, inf),
        ]
    )
    kind = np.concatenate([np.zeros(2 * nk), np.ones(na), np.full(nb, 2), np.full(n_pri + n_tail, 3)]).astype(
        np.int64
    )
    return block, group, scale, kind


def _jacobian_rows(
    prob: ShapeProblem, s: _Posed, g_a: FloatArray, block: IntArray, n_rows: int
) -> tuple[FloatArray, FloatArray]:
    """(R, 75) derivatives of the rows by their pose block and (R, 6) by β (see :class:`Evaluation`)."""
    nk, na, nb = prob.kp_points.size, prob.a_points.size, prob.b_points.size
    pts, fk, rest, kc, qc, rc = s.pts, s.fk, s.rest, s.kc, s.qc, s.rc
    parent_rot = np.concatenate(
        [np.broadcast_to(np.eye(3), (prob.n_blocks, 1, 3, 3)), fk.rotations[:, PARENTS[1:]]], axis=1
    )
    axes = parent_rot @ so3_left_jacobian(s.pose)  # (B, 24, 3, 3)
    free = prob.free_shape
    d_rest = _rest_derivative(prob.model, s.beta, free, s.rest_a)
    d_jpos = _joint_position_derivative(fk, d_rest)
    dpi = _project_jacobian_each(kc, qc) @ rc  # (N, 2, 3): d uv / d q_fit
    # d residual / d q_fit per point row, then chain with the point Jacobians, in chunks
    lin = np.zeros((nk * 2 + na + nb, 3))
    lin[: 2 * nk] = (dpi[:nk] * prob.kp_scale[:, None, None]).reshape(-1, 3)
    lin[2 * nk : 2 * nk + na] = np.einsum("na,nab->nb", g_a, dpi[nk : nk + na]) * prob.a_scale[:, None]
    lin[2 * nk + na :] = np.einsum("na,nab->nb", prob.b_normal, dpi[nk + na :]) * prob.b_scale[:, None]
    row_point = np.concatenate([np.repeat(np.arange(nk), 2), nk + np.arange(na + nb)])
    jx = np.zeros((n_rows, D))
    jb = np.zeros((n_rows, S))
    n_pt_rows = row_point.size
    chunk = 4096
    for c0 in range(0, pts.size, chunk):
        c1 = min(c0 + chunk, pts.size)
        sub = SkinnedPoints(
            pts.block[c0:c1],
            pts.unit[c0:c1],
            pts.source[c0:c1],
            pts.delta[c0:c1],
            pts.joints[c0:c1],
            pts.weights[c0:c1],
        )
        d_block, d_shape = _point_jacobians(sub, s.qk[c0:c1], fk, axes, d_rest, d_jpos)
        rows = np.flatnonzero((row_point >= c0) & (row_point < c1))
        loc = row_point[rows] - c0
        jx[rows] = np.einsum("ra,rad->rd", lin[rows], d_block[loc])
        jb[rows] = np.einsum("ra,ras->rs", lin[rows], d_shape[loc])
    scaled = prob.scaled_blocks[np.maximum(block, 0)] & (block >= 0)
    if scaled.any():
        # t = ρ(β) τ − J_0(β): d r / d τ = ρ d r / d t, and d r / d β gains d r / d t (τ dρ/dβ − dJ_0/dβ)
        top, bottom = int(np.argmax(rest.vertices[:, 1])), int(np.argmin(rest.vertices[:, 1]))
        d_rho = (d_rest[top, 1] - d_rest[bottom, 1]) / prob.height_ref_m  # (S,)
        rho = rest.standing_height / prob.height_ref_m
        rows = np.flatnonzero(scaled)
        dt = jx[rows, :3].copy()
        # (n, 3, S)
        d_t_beta = s.tau[block[rows]][:, :, None] * d_rho[None, None, :] - d_rest[-N_JOINTS][None]
        jb[rows] += np.einsum("ra,ras->rs", dt, d_t_beta)
        jx[rows, :3] = rho * dt
    n_tw = prob.twist_joints.size
    n_pose_pri, n_twist = prob.n_blocks * 3 * (N_JOINTS - 1), prob.n_blocks * n_tw
    pri_rows = n_pt_rows + np.arange(n_pose_pri)
    jx[pri_rows, 6 + np.arange(n_pose_pri) % (3 * (N_JOINTS - 1))] = prob.pose_prior
    if n_tw:
        tw_rows = (n_pt_rows + n_pose_pri + np.arange(n_twist)).reshape(prob.n_blocks, n_tw)
        cols = 3 + 3 * prob.twist_joints[:, None] + np.arange(3)[None]  # (T, 3) within the block
        jx[tw_rows[:, :, None], np.broadcast_to(cols, (prob.n_blocks, n_tw, 3))] = prob.twist_axes[None]
    shape_rows = n_pt_rows + n_pose_pri + n_twist + np.arange(S)
    jb[shape_rows, np.arange(S)] = prob.shape_prior * free
    if prob.height_m is not None:
        top, bottom = int(np.argmax(rest.vertices[:, 1])), int(np.argmin(rest.vertices[:, 1]))
        jb[-1] = (d_rest[top, 1] - d_rest[bottom, 1]) / prob.height_sigma_m
    return jx, jb


def _project_each(k: FloatArray, q: FloatArray) -> FloatArray:
    """(N, 2) pixels of camera points q (N, 3) under per-point intrinsics k (N, 3, 3)."""
    z = np.maximum(q[:, 2], MIN_DEPTH_M)
    x, y = q[:, 0] / z, q[:, 1] / z
    return np.stack([k[:, 0, 0] * x + k[:, 0, 1] * y + k[:, 0, 2], k[:, 1, 1] * y + k[:, 1, 2]], axis=1)


def _project_jacobian_each(k: FloatArray, q: FloatArray) -> FloatArray:
    """(N, 2, 3) derivative of :func:`_project_each` by the camera point, pixels per metre."""
    z = np.maximum(q[:, 2], MIN_DEPTH_M)
    iz = 1.0 / z
    out = np.zeros((q.shape[0], 2, 3))
    out[:, 0, 0] = k[:, 0, 0] * iz
    out[:, 0, 1] = k[:, 0, 1] * iz
    out[:, 0, 2] = -(k[:, 0, 0] * q[:, 0] + k[:, 0, 1] * q[:, 1]) * iz * iz
    out[:, 1, 1] = k[:, 1, 1] * iz
    out[:, 1, 2] = -k[:, 1, 1] * q[:, 1] * iz * iz
    return out


def residuals(x: npt.ArrayLike, problem: ShapeProblem) -> FloatArray:
    """Stacked residual rows of the energy (plain least squares, before the Cauchy weights).

    Args:
        x: (6 + 75 B,) parameters.
        problem: the fixed structure of this linearisation.

    Returns:
        (R,) float64: keypoints (2 Nk), model contour (Na), observed contour (Nb), pose prior (69 B),
        twist prior (T B), shape prior (6), the height row when a height is given, then the temporal
        rows (M, :func:`temporal_residuals`).
    """
    a = np.asarray(x, dtype=np.float64)
    return np.concatenate([evaluate(a, problem, jac=False).r, temporal_residuals(a, problem)])


def jacobian(x: npt.ArrayLike, problem: ShapeProblem) -> FloatArray:
    """Jacobian of :func:`residuals` (exact in the pose; forward differences of the rest body in β).

    Args:
        x: (6 + 75 B,) parameters.
        problem: the fixed structure of this linearisation.

    Returns:
        (R, 6 + 75 B) float64, dense (tests and debugging; the solver uses the per-block rows).
    """
    ev = evaluate(np.asarray(x, dtype=np.float64), problem, jac=True)
    if ev.jx is None or ev.jb is None:
        raise RuntimeError("internal: evaluate(jac=True) returned no Jacobian")
    out = np.zeros((ev.r.size, problem.n_parameters))
    out[:, :S] = ev.jb
    rows = np.flatnonzero(ev.block >= 0)
    cols = S + ev.block[rows, None] * D + np.arange(D)[None]
    out[rows[:, None], cols] = ev.jx[rows]
    return np.concatenate([out, temporal_jacobian(problem)])


def jacobian_sparsity(problem: ShapeProblem) -> BoolArray:
    """(R, 6 + 75 B) bool pattern of :func:`jacobian`.

    A row may depend on β and on its own pose block only; a temporal row on its two parameters.
    """
    ev = evaluate(np.zeros(problem.n_parameters) + _neutral(problem), problem, jac=False)
    out = np.zeros((ev.r.size, problem.n_parameters), dtype=bool)
    out[:, :S] = True
    rows = np.flatnonzero(ev.block >= 0)
    out[rows[:, None], S + ev.block[rows, None] * D + np.arange(D)[None]] = True
    return np.concatenate([out, temporal_jacobian(problem) != 0])


def temporal_residuals(x: npt.ArrayLike, problem: ShapeProblem) -> FloatArray:
    """Temporal smoothness rows ``pair_scale (x[pair_a] − x[pair_b])`` (unitless).

    Args:
        x: (6 + 75 B,) parameters.
        problem: the fixed structure of this linearisation.

    Returns:
        (M,) float64.
    """
    a = np.asarray(x, dtype=np.float64)
    out: FloatArray = problem.pair_scale * (a[problem.pair_a] - a[problem.pair_b])
    return out


def temporal_jacobian(problem: ShapeProblem) -> FloatArray:
    """Jacobian of :func:`temporal_residuals` (the rows are linear: constant).

    Args:
        problem: the fixed structure of this linearisation.

    Returns:
        (M, 6 + 75 B) float64, dense: ``+pair_scale`` at pair_a, ``−pair_scale`` at pair_b.
    """
    m = problem.pair_a.size
    out = np.zeros((m, problem.n_parameters))
    out[np.arange(m), problem.pair_a] += problem.pair_scale
    out[np.arange(m), problem.pair_b] -= problem.pair_scale
    return out


def temporal_pairs(
    group_blocks: list[npt.NDArray[np.int64]] | tuple[npt.NDArray[np.int64], ...],
    group_frames: list[npt.NDArray[np.int64]] | tuple[npt.NDArray[np.int64], ...],
    joints_weight: float,
    translation_weight: float,
) -> tuple[IntArray, IntArray, FloatArray]:
    """The temporal rows between consecutive fitted frames of each pose group.

    For consecutive blocks b, b' of a group, fitted at frames f < f' (g = f' − f), one row per joint
    rotation component of ω_1 … ω_23 with scale ``sqrt(joints_weight / g)`` and one per root translation
    parameter with ``sqrt(translation_weight / g)``; a zero weight gives no rows.

    Args:
        group_blocks: per group, (n,) int pose block indices in frame order.
        group_frames: per group, (n,) int increasing frame indices of those blocks.
        joints_weight: λ of the joint rotations, per radian² per frame of gap.
        translation_weight: λ of the translation parameters, per metre² per frame of gap.

    Returns:
        (M,) int64 pair_a, (M,) int64 pair_b (parameter indices, a the later frame), (M,) float64 scales.
    """
    cols: list[IntArray] = []
    weights: list[float] = []
    if joints_weight > 0:
        cols.append(np.arange(6, D, dtype=np.int64))
        weights.append(joints_weight)
    if translation_weight > 0:
        cols.append(np.arange(3, dtype=np.int64))
        weights.append(translation_weight)
    pa: list[IntArray] = []
    pb: list[IntArray] = []
    ps: list[FloatArray] = []
    for blocks, frames in zip(group_blocks, group_frames, strict=True):
        b = np.asarray(blocks, dtype=np.int64)
        f = np.asarray(frames, dtype=np.float64)
        for k in range(b.size - 1):
            gap = max(float(f[k + 1] - f[k]), 1.0)
            for c, lam in zip(cols, weights, strict=True):
                pa.append(S + D * int(b[k + 1]) + c)
                pb.append(S + D * int(b[k]) + c)
                ps.append(np.full(c.size, np.sqrt(lam / gap)))
    if not pa:
        z = np.zeros(0, dtype=np.int64)
        return z, z.copy(), np.zeros(0)
    return np.concatenate(pa), np.concatenate(pb), np.concatenate(ps)


def _neutral(problem: ShapeProblem) -> FloatArray:
    x = np.zeros(problem.n_parameters)
    x[:S] = problem.shape_center
    return x


def robust_cost(ev: Evaluation) -> tuple[float, FloatArray]:
    """Robust cost ``0.5 Σ_groups c² log(1 + |r_g|² / c²)`` (plain where c = inf) and row IRLS weights."""
    r2 = np.bincount(ev.group, weights=ev.r**2)
    c = np.full(r2.size, np.inf)
    c[ev.group] = ev.scale
    plain = ~np.isfinite(c)
    cc = np.where(plain, 1.0, c) ** 2
    rho = np.where(plain, r2, cc * np.log1p(r2 / cc))
    w = np.where(plain, 1.0, 1.0 / (1.0 + r2 / cc))
    return 0.5 * float(rho.sum()), w[ev.group]


def twist_axes(rest: RestBody, weight: float) -> tuple[IntArray, FloatArray]:
    """The twist prior's joints and scaled bone axes (see :attr:`ShapeProblem.twist_axes`).

    Args:
        rest: the rest body whose bone directions are used.
        weight: λ_twist per radian²; 0 gives no rows.

    Returns:
        (T,) int64 joints and (T, 3) float64 ``sqrt(weight) d_j`` (body space, unit d_j).
    """
    if weight <= 0:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    joints = np.array([joint_index(j) for j, _ in TWIST_JOINTS], dtype=np.int64)
    child = np.array([joint_index(c) for _, c in TWIST_JOINTS], dtype=np.int64)
    d = rest.joints[child] - rest.joints[joints]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return joints, np.sqrt(weight) * d
