"""The ICP step of the target shape fit: observation units, model contour vertices and matches.

No bpy. Frames and units as in :mod:`solvers.target.shape`. :func:`build_problem` renders the model at x,
picks its contour-generator vertices and the observed-to-model matches, and freezes them in a
:class:`solvers.target.problem.ShapeProblem`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from ..arrays import BoolArray, FloatArray, IntArray, UInt8Array
from ..body.camera import MIN_DEPTH_M, R_CAM_FROM_BODY, project
from ..body.makehuman import MakeHumanBody
from ..body.skeleton import pose_bounds
from .data import TargetSettings, TargetView
from .problem import LandmarkTemplates, ShapeProblem, SkinnedPoints, physical_translation, unpack
from .silhouette import (
    MASK_THRESHOLD,
    MIN_MASK_PIXELS,
    bilinear,
    front_facing,
    mesh_edges,
    observed_contour,
    render_silhouette,
    signed_distance,
)


@dataclass(frozen=True)
class ObservationUnit:
    """One (pose block, view) observation and its fixed data."""

    block: int
    view: int
    frame: int
    R_cam_from_fit: FloatArray  # (3, 3)
    t_cam_from_fit: FloatArray  # (3,)
    k_matrix: FloatArray  # (3, 3)
    mask_scale: float
    mask_size: tuple[int, int]  # (w, h)
    kp: FloatArray  # (P, 2) observed keypoints of the used landmarks
    kp_weight: FloatArray  # (P,)
    sdf: FloatArray  # (h, w) or (0, 0)
    observed: BoolArray  # (h, w) mask, or (0, 0)
    contour: FloatArray  # (M, 2) observed boundary points, mask index coords
    normal: FloatArray  # (M, 2)


@dataclass(frozen=True)
class ContourMesh:
    """Mesh data for contour extraction."""

    faces: npt.NDArray[np.int64]  # (T, 3)
    edge_vertices: npt.NDArray[np.int64]  # (E, 2)
    edge_faces: npt.NDArray[np.int64]  # (E, 2)
    skin_joints: IntArray  # (V, 4)
    skin_weights: FloatArray  # (V, 4)


def contour_mesh(model: MakeHumanBody) -> ContourMesh:
    """The body's faces, edges with their faces, and up to four skinning influences per vertex."""
    f = model.faces.astype(np.int64)
    edge_vertices, edge_faces = mesh_edges(f)
    w = model.weights.tocsr()
    n_v = w.shape[0]
    joints = np.zeros((n_v, 4), dtype=np.int64)
    weights = np.zeros((n_v, 4))
    nnz = np.diff(w.indptr)
    rows = np.repeat(np.arange(n_v), nnz)
    slot = np.arange(w.indices.size) - np.repeat(w.indptr[:-1], nnz)
    keep = slot < 4
    joints[rows[keep], slot[keep]] = w.indices[keep]
    weights[rows[keep], slot[keep]] = w.data[keep]
    weights /= np.maximum(weights.sum(axis=1, keepdims=True), 1e-12)
    return ContourMesh(
        faces=f,
        edge_vertices=edge_vertices,
        edge_faces=edge_faces,
        skin_joints=joints,
        skin_weights=weights,
    )


def _vertex_points(mesh: ContourMesh, verts: IntArray, block: int, unit: int) -> SkinnedPoints:
    n = verts.size
    return SkinnedPoints(
        block=np.full(n, block, dtype=np.int64),
        unit=np.full(n, unit, dtype=np.int64),
        source=verts.astype(np.int64),
        delta=np.zeros((n, 3)),
        joints=mesh.skin_joints[verts],
        weights=mesh.skin_weights[verts],
    )


def _contour_vertices(
    mesh: ContourMesh, v_cam: FloatArray, unit: ObservationUnit
) -> tuple[IntArray, FloatArray, FloatArray, UInt8Array]:
    """Contour-generator vertices on the rendered silhouette's outer boundary.

    Returns the vertex ids (n,), their mask index coordinates (n, 2), their signed distance to the
    rendered model outline (n,), mask pixels, and the rendered model mask (h, w).
    """
    s = unit.mask_scale
    k_mask = np.diag([s, s, 1.0]) @ unit.k_matrix
    facing = front_facing(v_cam, mesh.faces)
    model_mask = render_silhouette(v_cam, mesh.faces[facing], k_mask, unit.mask_size)
    ef = mesh.edge_faces
    sil = (ef[:, 1] < 0) | (facing[ef[:, 0]] != facing[np.maximum(ef[:, 1], 0)])
    cand = np.unique(mesh.edge_vertices[sil])
    cand = cand[v_cam[cand, 2] > MIN_DEPTH_M]
    xy = project(k_mask, v_cam[cand]) - 0.5
    sd_model = signed_distance(model_mask)
    val, _ = bilinear(sd_model, xy)
    on = val > -1.5
    return cand[on].astype(np.int64), xy[on], val[on], model_mask


@dataclass(frozen=True)
class SolveContext:
    """What stays fixed through the whole solve."""

    units: list[ObservationUnit]
    lms: LandmarkTemplates
    mesh: ContourMesh
    model: MakeHumanBody
    n_blocks: int
    st: TargetSettings
    shape_center: FloatArray
    height_m: float | None
    height_sigma_m: float
    scaled_blocks: BoolArray
    scale_centre: FloatArray
    height_ref_m: float
    twist_joints: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    twist_axes: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    pairs: tuple[IntArray, IntArray, FloatArray] | None = None
    tie: IntArray | None = None  # (6 + 75 B,) parameter -> reduced parameter, or None
    should_stop: Callable[[], bool] | None = None  # asked at every linearisation; True raises Cancelled


def build_problem(
    x: FloatArray, ctx: SolveContext, free_shape: BoolArray, use_silhouette: bool
) -> ShapeProblem:
    """Render the model at x, pick contour vertices and matches, and freeze them in a ShapeProblem."""
    units, lms, mesh, model, n_blocks, st = ctx.units, ctx.lms, ctx.mesh, ctx.model, ctx.n_blocks, ctx.st
    scaled_blocks, height_ref_m, scale_centre = ctx.scaled_blocks, ctx.height_ref_m, ctx.scale_centre
    beta, pose, tau = unpack(x, n_blocks)
    rest = model.rest(np.clip(beta, 0.0, 1.0))
    trans = physical_translation(tau, rest, scaled_blocks, scale_centre, height_ref_m)
    posed = model.pose(rest, pose, trans).vertices if use_silhouette else None
    kp_parts, kp_t, kp_s = [], [], []
    a_parts, a_s, a_o, b_parts, b_t, b_n, b_s, b_o = [], [], [], [], [], [], [], []
    n_ref = float(st.contour_points)
    sig_kp, sig_sil = st.sigma_keypoint_px, st.sigma_silhouette_px
    lam = np.sqrt(st.silhouette)
    for ui, un in enumerate(units):
        used = un.kp_weight > 0
        if used.any():
            p = int(used.sum())
            kp_parts.append(
                SkinnedPoints(
                    block=np.full(p, un.block, dtype=np.int64),
                    unit=np.full(p, ui, dtype=np.int64),
                    source=lms.source[used],
                    delta=lms.delta[used],
                    joints=np.pad(lms.joint[used, None], ((0, 0), (0, 3))),
                    weights=np.pad(np.ones((p, 1)), ((0, 0), (0, 3))),
                )
            )
            kp_t.append(un.kp[used])
            kp_s.append(np.sqrt(un.kp_weight[used]) / sig_kp)
        if posed is None or un.sdf.size == 0:
            continue
        v_cam = posed[un.block] @ un.R_cam_from_fit.T + un.t_cam_from_fit
        cand, xy, off, _ = _contour_vertices(mesh, v_cam, un)
        if cand.size == 0:
            continue
        stride = max(1, int(np.ceil(cand.size / st.contour_points)))
        va = cand[::stride]
        a_parts.append(_vertex_points(mesh, va, un.block, ui))
        a_o.append(off[::stride] / un.mask_scale)
        a_s.append(np.full(va.size, lam * np.sqrt(n_ref / va.size) / sig_sil))
        if un.contour.shape[0]:
            _, nearest = cKDTree(xy).query(un.contour)
            nearest = np.asarray(nearest, dtype=np.int64)
            vb = cand[nearest]
            b_parts.append(_vertex_points(mesh, vb, un.block, ui))
            b_t.append((un.contour + 0.5) / un.mask_scale)
            b_n.append(un.normal)
            b_o.append(off[nearest] / un.mask_scale)
            b_s.append(np.full(vb.size, lam * np.sqrt(n_ref / vb.size) / sig_sil))

    def cat(parts: list[FloatArray], shape: tuple[int, ...]) -> FloatArray:
        return np.concatenate(parts) if parts else np.zeros(shape)

    return ShapeProblem(
        model=model,
        n_blocks=n_blocks,
        unit_block=np.array([u.block for u in units], dtype=np.int64),
        R_cam_from_fit=np.stack([u.R_cam_from_fit for u in units]),
        t_cam_from_fit=np.stack([u.t_cam_from_fit for u in units]),
        k_matrix=np.stack([u.k_matrix for u in units]),
        mask_scale=np.array([u.mask_scale for u in units]),
        sdf=tuple(u.sdf for u in units),
        kp_points=SkinnedPoints.concat(kp_parts),
        kp_target=cat(kp_t, (0, 2)),
        kp_scale=cat(kp_s, (0,)),
        a_points=SkinnedPoints.concat(a_parts),
        a_scale=cat(a_s, (0,)),
        a_offset=cat(a_o, (0,)),
        b_points=SkinnedPoints.concat(b_parts),
        b_target=cat(b_t, (0, 2)),
        b_normal=cat(b_n, (0, 2)),
        b_scale=cat(b_s, (0,)),
        b_offset=cat(b_o, (0,)),
        robust_keypoint=st.robust_keypoint,
        robust_silhouette=st.robust_silhouette,
        pose_prior=float(np.sqrt(st.pose_prior)),
        shape_center=ctx.shape_center,
        shape_prior=float(np.sqrt(st.shape_prior)),
        height_m=ctx.height_m,
        height_sigma_m=ctx.height_sigma_m,
        free_shape=free_shape,
        pose_bounds=pose_bounds() if st.joint_limits else None,
        scaled_blocks=scaled_blocks,
        scale_centre=scale_centre,
        height_ref_m=height_ref_m,
        twist_joints=ctx.twist_joints,
        twist_axes=ctx.twist_axes,
        pair_a=np.zeros(0, dtype=np.int64) if ctx.pairs is None else ctx.pairs[0],
        pair_b=np.zeros(0, dtype=np.int64) if ctx.pairs is None else ctx.pairs[1],
        pair_scale=np.zeros(0) if ctx.pairs is None else ctx.pairs[2],
    )


def rigid_transform(r: FloatArray, t: FloatArray) -> FloatArray:
    """(4, 4) float64 transform from a (3, 3) rotation and a (3,) translation, metres."""
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = r, t
    return out


def view_transform(v: TargetView) -> FloatArray:
    """(4, 4) float64 fit frame -> camera of a view: its world transform, or ``R_CAM_FROM_BODY`` (mono)."""
    if v.T_cam_from_world is None:
        return rigid_transform(R_CAM_FROM_BODY, np.zeros(3))
    return np.asarray(v.T_cam_from_world, dtype=np.float64)


def make_unit(
    v: TargetView,
    vi: int,
    f: int,
    blk: int,
    T_cam_from_fit: FloatArray,  # noqa: N803
    lms: LandmarkTemplates,
    st: TargetSettings,
) -> ObservationUnit:
    """The observation unit of view ``vi`` (index), frame ``f`` as pose block ``blk``.

    ``T_cam_from_fit`` (4, 4) is the view's fit frame -> camera transform. The unit keeps the used
    landmarks' keypoints and weights (visibility below ``min_visibility`` weighs 0) and, when the mask
    has at least :data:`~solvers.target.silhouette.MIN_MASK_PIXELS` person pixels, its signed distance
    field and observed boundary points (else empty arrays).
    """
    vis = np.asarray(v.visibility, dtype=np.float64)[f, lms.ids]
    kw = np.where(vis >= st.min_visibility, vis, 0.0) * lms.trust
    mask = np.asarray(v.masks)[f]
    observed = mask >= MASK_THRESHOLD
    if np.count_nonzero(observed) >= MIN_MASK_PIXELS:
        sdf = signed_distance(observed)
        contour, normal = observed_contour(sdf, st.contour_points)
    else:
        sdf, observed = np.zeros((0, 0)), np.zeros((0, 0), dtype=bool)
        contour, normal = np.zeros((0, 2)), np.zeros((0, 2))
    return ObservationUnit(
        block=blk,
        view=vi,
        frame=f,
        R_cam_from_fit=T_cam_from_fit[:3, :3].copy(),
        t_cam_from_fit=T_cam_from_fit[:3, 3].copy(),
        k_matrix=np.asarray(v.k_matrix, dtype=np.float64),
        mask_scale=float(v.mask_scale),
        mask_size=(int(mask.shape[1]), int(mask.shape[0])),
        kp=np.asarray(v.keypoints, dtype=np.float64)[f, lms.ids],
        kp_weight=kw,
        sdf=sdf,
        observed=observed,
        contour=contour,
        normal=normal,
    )
