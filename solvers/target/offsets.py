"""Free-form vertex offsets along the rest normals, fitted to the silhouettes (loose clothing, hair).

No bpy. Frames and units as in :mod:`solvers.target.shape`: body space (MakeHuman / SMPL, Y up, facing
+Z, left +X, metres); the fit frame of each view (``ViewFit.T_cam_from_fit`` takes it to the OpenCV
camera frame, x right, y down, z forward, metres); image pixels (u right, v down, origin at the top-left
corner of the top-left pixel); mask index coordinates are image pixels times ``mask_scale`` minus ½.

Model: the fitted shape β and the fitted poses are held fixed. Each rest vertex v moves by a scalar
``d_v`` (metres) along its rest normal ``n_v`` (area-weighted mean of the adjacent face normals, outward):
``r_v(d) = r_v + d_v n_v``. Linear blend skinning is affine in the rest position, so a posed vertex is
exactly ``p_v(d) = LBS(r)_v + d_v M_v n_v`` with ``M_v = Σ_j w_vj R_j`` the blended joint rotation;
the model is linear in d up to the camera projection.

Unknowns: ``x = d[free]`` (N,) float64 metres, one per free vertex (:attr:`OffsetProblem.free`). The
vertices skinned mostly (weight > ½) to the wrists, hands, ankles or feet are held at 0: they are small
and articulated, their masks are the noisiest (fingers merge, shoes and floor shadows), and the
Laplacian below lets the field fall smoothly to 0 towards them. Head and face vertices are free (hair);
the symmetry term keeps a one-sided mask error from growing a lopsided face.

Energy (residual rows, unitless), re-linearised each iteration with re-matched contours:
    1. model contour → observed silhouette, (A,): ``s_a (D(π(q_a)) − o_a) / σ`` as in
       :mod:`solvers.target.shape` (D the observed mask's signed distance, image pixels, + outside; o_a
       the vertex's own signed distance to the rendered model outline), over the posed mesh's
       contour-generator vertices on the rendered model silhouette's outer boundary; Cauchy-robust.
    2. observed silhouette → model contour, (C,): ``s_c (n_c · (π(q_c) − c) − o_c) / σ``, each observed
       boundary point c matched to its nearest model contour vertex; Cauchy-robust. Each (frame, view)
       weighs as ``contour_points`` rows per direction whatever its sampling.
    3. Laplacian, (V,): ``sqrt(λ_L) (L d)_v``, L = I − D⁻¹A the uniform (umbrella) graph Laplacian over
       the quad edges: penalises the field's curvature (a constant offset is free), so the few contour
       vertices seen per view drag their neighbours along and unseen vertices are filled smoothly.
    4. symmetry, (P,): ``sqrt(λ_sym) (d_v − d_mirror(v))`` over the left/right vertex pairs of the rest
       mesh (x → −x, nearest vertex within ``mirror_tolerance_m``).
    5. magnitude, (N,): ``sqrt(λ_mag) d_v``: a weak pull to no offset.
Bounds: ``−max_inward_m ≤ d ≤ max_outward_m`` (projected after each step).

Solver: a few Levenberg-Marquardt iterations (IRLS for the Cauchy rows; one sparse normal-equation solve
of size N per trial). The data rows each touch one vertex, so their normal matrix is diagonal; the
regularisers give the couplings. At the end the offsets are kept only if the mean silhouette IoU over
all (frame, view) masks did not drop (:attr:`OffsetFit.accepted`); otherwise they are all zero.

On a synthetic skirt the offsets raise the IoU and follow the true ones; on the plain body's own masks
the IoU check drops them; on real BlazePose masks most of the in-sample gain is each frame's mask and
pose error.
Not done: the shape is not re-fitted with the offsets (the shape stage may already have grown the
body into loose clothing); the keypoints' mesh landmarks do not follow the offsets.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import sparse
from scipy.spatial import cKDTree

from ..arrays import BoolArray, FloatArray, IntArray
from ..body.body_model import RestBody
from ..body.camera import MIN_DEPTH_M, project
from ..body.kinematics import forward_kinematics, linear_blend_skinning
from ..body.makehuman import MakeHumanBody
from ..body.skeleton import JOINT_NAMES, PARENTS, joint_index
from ..errors import SolverInputError
from ..optim.linalg import SparseLinearisation
from ..optim.lm import fixed_rule_options, levenberg_marquardt
from . import silhouette as silh
from .data import TargetView, ViewFit

log = logging.getLogger(__name__)


#: Joints whose vertices (skinning weight > ½) keep no offset by default.
FIXED_JOINTS: tuple[str, ...] = (
    "left_wrist",
    "right_wrist",
    "left_hand",
    "right_hand",
    "left_ankle",
    "right_ankle",
    "left_foot",
    "right_foot",
)


@dataclass(frozen=True)
class OffsetSettings:
    """Settings of :func:`fit_offsets`.

    The defaults were chosen on the synthetic skirt of ``tests/unit/test_target_offsets.py`` (a 4 cm
    smooth, symmetric bulge round the hips and thighs, seen from four headings).

    Attributes:
        iterations: linearisations (each renders every (frame, view) and re-matches the contours).
        sigma_silhouette_px: contour distance that counts as one unit, image pixels.
        robust_silhouette: Cauchy scale of the silhouette rows, in σ units.
        silhouette: λ of the silhouette rows.
        contour_points: samples per (frame, view) and direction; each (frame, view) weighs as this many
            rows whatever its sampling.
        laplacian: λ_L of the umbrella-Laplacian rows, per metre² (the rows are differences of
            offsets). A contour row's normal matrix entry is about (f / z / σ)² ≈ 7·10³ per metre² (f =
            520 px, z = 3.2 m, σ = 2 px), so λ_L above that makes a contour vertex carry its rings
            along; the default fits less of each frame's mask noise than smaller ones.
        symmetry: λ_sym of the left/right rows, per metre² (without it the skirt's recovered field is
            less like the true one).
        magnitude: λ_mag of the pull towards no offset, per metre² (a strong pull shrinks the skirt).
        max_outward_m: largest offset along the outward normal, metres.
        max_inward_m: largest offset into the body, metres (small: the fitted shape is already the best
            smooth body; larger inward steps fold the mesh).
        fixed_joints: joints whose vertices (skinning weight > ½) are held at 0.
        mirror_tolerance_m: a vertex pairs with the mirror image's nearest vertex only within this.
        require_improvement: keep the offsets only when the mean silhouette IoU did not drop.
    """

    iterations: int = 8
    sigma_silhouette_px: float = 2.0
    robust_silhouette: float = 3.0
    silhouette: float = 1.0
    contour_points: int = 200
    laplacian: float = 1.0e6
    symmetry: float = 1.0e4
    magnitude: float = 10.0
    max_outward_m: float = 0.15
    max_inward_m: float = 0.05
    fixed_joints: tuple[str, ...] = FIXED_JOINTS
    mirror_tolerance_m: float = 0.005
    require_improvement: bool = True


@dataclass(frozen=True)
class OffsetFit:
    """Fitted free-form offsets.

    Attributes:
        offsets: (V, 3) float64 metres, rest body space: the displacement to add to
            ``model.rest(shape).vertices`` (``normal_offsets[:, None] * normals``); all zero when not
            accepted.
        normal_offsets: (V,) float64 metres, d along the rest normal (+ outward).
        normals: (V, 3) float64 unit rest vertex normals, body space.
        iou_before: per view, the mean silhouette IoU without offsets.
        iou_after: per view, the mean silhouette IoU with the returned offsets.
        iou_frames: per view, (F_sel,) float64 IoU of each fitted frame with the returned offsets (NaN
            where the frame had no usable mask), aligned with ``ViewFit.frames``.
        accepted: the fit raised (or kept) the mean IoU and its offsets are returned.
        iterations: linearisations run.
        cost: robust objective at the end (unitless).
        timings_s: seconds per stage: "setup", "fit", "metrics", "total".
    """

    offsets: FloatArray
    normal_offsets: FloatArray
    normals: FloatArray
    iou_before: tuple[float, ...]
    iou_after: tuple[float, ...]
    iou_frames: tuple[FloatArray, ...]
    accepted: bool
    iterations: int
    cost: float
    timings_s: dict[str, float]

    @property
    def max_offset_m(self) -> float:
        """Largest |d|, metres."""
        return float(np.max(np.abs(self.normal_offsets))) if self.normal_offsets.size else 0.0


# --------------------------------------------------------------------------------------------------
# Mesh structure: normals, Laplacian, mirror pairs, free vertices
# --------------------------------------------------------------------------------------------------


def vertex_normals(vertices: npt.ArrayLike, faces: npt.ArrayLike) -> FloatArray:
    """Area-weighted unit vertex normals of a triangle mesh.

    Args:
        vertices: (V, 3) float, metres, any frame.
        faces: (T, 3) int, counter-clockwise seen from outside.

    Returns:
        (V, 3) float64 unit outward normals in the vertices' frame ((0, 0, 0) for unused vertices).
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # 2 × area × unit normal
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    out: FloatArray = np.where(norm > 0, n / np.maximum(norm, 1e-300), 0.0)
    return out


def mesh_laplacian(n_vertices: int, polygons: npt.ArrayLike) -> sparse.csr_matrix:
    """Uniform (umbrella) graph Laplacian ``L = I − D⁻¹A`` over the polygons' boundary edges.

    Args:
        n_vertices: V.
        polygons: (P, k) int vertex indices of each polygon (quads for MakeHuman: their diagonals are
            not edges).

    Returns:
        (V, V) float64 CSR; ``(L d)_v`` is d_v minus the mean of its neighbours (0 for isolated vertices).
    """
    p = np.asarray(polygons, dtype=np.int64)
    e = np.concatenate([p[:, [k, (k + 1) % p.shape[1]]] for k in range(p.shape[1])])
    e = np.unique(np.sort(e, axis=1), axis=0)
    a = sparse.coo_matrix(
        (np.ones(2 * e.shape[0]), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
        shape=(n_vertices, n_vertices),
    ).tocsr()
    deg = np.asarray(a.sum(axis=1)).reshape(-1)
    inv = np.where(deg > 0, 1.0 / np.maximum(deg, 1.0), 0.0)
    lap = sparse.identity(n_vertices, format="csr") - sparse.diags(inv) @ a
    lap = sparse.csr_matrix(lap)
    lap[np.flatnonzero(deg == 0), :] = 0.0
    lap.eliminate_zeros()
    return lap


def mirror_pairs(vertices: npt.ArrayLike, tolerance_m: float = 0.005) -> tuple[IntArray, IntArray]:
    """Left/right vertex pairs of a rest mesh: v and the nearest vertex to its mirror image (−x, y, z).

    Args:
        vertices: (V, 3) float, metres, body space (left +X).
        tolerance_m: pairs farther than this from an exact mirror image are left out.

    Returns:
        (a, b): (P,) int64 each, a < b, every unordered pair once; vertices on the mirror plane
        (their own mirror) are in no pair.
    """
    v = np.asarray(vertices, dtype=np.float64)
    dist, idx = cKDTree(v).query(v * np.array([-1.0, 1.0, 1.0]))
    idx = np.asarray(idx, dtype=np.int64)
    src = np.arange(v.shape[0], dtype=np.int64)
    ok = (np.asarray(dist) <= tolerance_m) & (idx != src)
    pairs = np.unique(np.sort(np.stack([src[ok], idx[ok]], axis=1), axis=1), axis=0)
    return pairs[:, 0].copy(), pairs[:, 1].copy()


def free_vertices(model: MakeHumanBody, fixed_joints: Sequence[str] = FIXED_JOINTS) -> IntArray:
    """(N,) int64 ids of the vertices that may move: not skinned mostly (> ½) to ``fixed_joints``.

    Raises:
        SolverInputError: an unknown joint name.
    """
    unknown = [j for j in fixed_joints if j not in JOINT_NAMES]
    if unknown:
        raise SolverInputError(
            f"unknown joint(s) {unknown} in fixed_joints; available: {', '.join(JOINT_NAMES)}"
        )
    w = model.weights.tocsc()
    fixed_weight = np.zeros(w.shape[0])
    for j in fixed_joints:
        fixed_weight += np.asarray(w[:, joint_index(j)].toarray()).reshape(-1)
    return np.flatnonzero(fixed_weight <= 0.5).astype(np.int64)


# --------------------------------------------------------------------------------------------------
# The problem of one linearisation
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _OffsetUnit:
    """One (view, fitted frame) with a usable mask, and its fixed data."""

    view: int
    index: int  # position in the view's ViewFit.frames
    q0: FloatArray  # (V, 3) metres, camera frame: posed vertices without offsets
    mq: FloatArray  # (V, 3) camera frame: each vertex's posed normal, R_cam M_v n_v (unit length)
    k_matrix: FloatArray  # (3, 3) image intrinsics, pixels
    mask_scale: float
    mask_size: tuple[int, int]  # (w, h)
    observed: BoolArray  # (h, w)
    sdf: FloatArray  # (h, w) observed signed distance, mask pixels
    contour: FloatArray  # (M, 2) observed boundary points, mask index coordinates
    normal: FloatArray  # (M, 2) their outward normals


@dataclass(frozen=True)
class OffsetProblem:
    """Everything one linearisation holds fixed (see the module docstring for the rows).

    U (frame, view) units, V vertices, N free vertices, A / C contour rows.

    Attributes:
        free: (N,) int64 vertex id of each unknown.
        n_vertices: V.
        q0: (U, V, 3) float64 metres, camera frame, posed vertices without offsets.
        mq: (U, V, 3) float64, camera frame, posed unit normals (the derivative of q0 by d).
        k_matrix: (U, 3, 3) float64 image intrinsics, pixels.
        mask_scale: (U,) float64 mask pixels per image pixel.
        sdf: per unit, (h, w) float64 observed signed distance, mask pixels (+ outside).
        a_unit, a_vertex: (A,) int64 unit and vertex of each model-contour row.
        a_scale: (A,) float64 row weight, 1 / image pixels.
        a_offset: (A,) float64 image pixels, the vertex's signed distance to the rendered outline.
        b_unit, b_vertex: (C,) int64 unit and matched vertex of each observed-contour row.
        b_target: (C, 2) float64 image pixels, the observed boundary point.
        b_normal: (C, 2) float64 its unit outward normal.
        b_scale: (C,) float64 row weight, 1 / image pixels.
        b_offset: (C,) float64 image pixels.
        robust: Cauchy scale of the contour rows (unitless).
        regulariser: (Q, V) float64 CSR, the weighted Laplacian, symmetry and magnitude rows on the full d
            (per metre); its columns of fixed vertices are unused (d = 0 there).
    """

    free: IntArray
    n_vertices: int
    q0: FloatArray
    mq: FloatArray
    k_matrix: FloatArray
    mask_scale: FloatArray
    sdf: tuple[FloatArray, ...]
    a_unit: IntArray
    a_vertex: IntArray
    a_scale: FloatArray
    a_offset: FloatArray
    b_unit: IntArray
    b_vertex: IntArray
    b_target: FloatArray
    b_normal: FloatArray
    b_scale: FloatArray
    b_offset: FloatArray
    robust: float
    regulariser: sparse.csr_matrix

    @property
    def n_parameters(self) -> int:
        """N."""
        return int(self.free.size)

    @property
    def n_contour_rows(self) -> int:
        """A + C, the robust rows at the top of the residual vector."""
        return int(self.a_unit.size + self.b_unit.size)


def scatter(x: npt.ArrayLike, problem: OffsetProblem) -> FloatArray:
    """(V,) float64 metres: the full offset field d for the free-vertex parameters x (N,)."""
    return _scatter(np.asarray(x, dtype=np.float64), problem.free, problem.n_vertices)


def _scatter(x: FloatArray, free: IntArray, n_vertices: int) -> FloatArray:
    d = np.zeros(n_vertices)
    d[free] = x
    return d


def _check_x(x: npt.ArrayLike, problem: OffsetProblem) -> FloatArray:
    xx = np.asarray(x, dtype=np.float64).reshape(-1)
    if xx.size != problem.n_parameters:
        raise SolverInputError(f"x needs {problem.n_parameters} free-vertex offsets, got {xx.size}")
    return xx


def _projection_jacobian(k: FloatArray, q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Pixels (n, 2) and ∂(u, v)/∂q (n, 2, 3) of camera points q (n, 3), per-row intrinsics k (n, 3, 3)."""
    p = np.einsum("nab,nb->na", k, q)
    z = p[:, 2:3]
    uv = p[:, :2] / z
    jac = (k[:, :2, :] - uv[:, :, None] * k[:, 2:3, :]) / z[:, :, None]
    return uv, jac


def _contour_rows(x: FloatArray, problem: OffsetProblem, jac: bool) -> tuple[FloatArray, FloatArray]:
    """Contour residuals (A + C,) and, with ``jac``, their derivatives by d_vertex (A + C,; else zeros)."""
    d = scatter(x, problem)
    pr = problem
    ra, ja = np.zeros(pr.a_unit.size), np.zeros(pr.a_unit.size)
    if pr.a_unit.size:
        q = pr.q0[pr.a_unit, pr.a_vertex] + d[pr.a_vertex, None] * pr.mq[pr.a_unit, pr.a_vertex]
        uv, duv = _projection_jacobian(pr.k_matrix[pr.a_unit], q)
        s = pr.mask_scale[pr.a_unit]
        for u in np.unique(pr.a_unit):
            rows = np.flatnonzero(pr.a_unit == u)
            val, grad = silh.bilinear(pr.sdf[u], uv[rows] * s[rows, None] - 0.5)
            ra[rows] = pr.a_scale[rows] * (val / s[rows] - pr.a_offset[rows])
            if jac:
                dq = np.einsum("na,nab,nb->n", grad, duv[rows], pr.mq[u, pr.a_vertex[rows]])
                ja[rows] = pr.a_scale[rows] * dq
    rb, jb = np.zeros(pr.b_unit.size), np.zeros(pr.b_unit.size)
    if pr.b_unit.size:
        q = pr.q0[pr.b_unit, pr.b_vertex] + d[pr.b_vertex, None] * pr.mq[pr.b_unit, pr.b_vertex]
        uv, duv = _projection_jacobian(pr.k_matrix[pr.b_unit], q)
        rb = pr.b_scale * (np.sum(pr.b_normal * (uv - pr.b_target), axis=1) - pr.b_offset)
        if jac:
            jb = pr.b_scale * np.einsum("na,nab,nb->n", pr.b_normal, duv, pr.mq[pr.b_unit, pr.b_vertex])
    return np.concatenate([ra, rb]), np.concatenate([ja, jb])


def residuals(x: npt.ArrayLike, problem: OffsetProblem) -> FloatArray:
    """Residual rows (unitless, not robustified): contour rows (A + C), then the regulariser rows (Q).

    Args:
        x: (N,) float, metres: the offsets of the free vertices along their rest normals.
        problem: the linearisation (contour vertices and matches held fixed).

    Returns:
        (A + C + Q,) float64. The solver applies the Cauchy loss to the first A + C rows.
    """
    xx = _check_x(x, problem)
    r, _ = _contour_rows(xx, problem, jac=False)
    return np.concatenate([r, problem.regulariser @ scatter(xx, problem)])


def jacobian(x: npt.ArrayLike, problem: OffsetProblem) -> sparse.csr_matrix:
    """∂ residuals / ∂ x, exact (the signed-distance field, bilinearly sampled).

    Args:
        x: (N,) float, metres.
        problem: the linearisation.

    Returns:
        (A + C + Q, N) float64 CSR: one entry per contour row (its vertex's column, none when the vertex is
        held at 0), the regulariser's free columns below.
    """
    xx = _check_x(x, problem)
    _, jc = _contour_rows(xx, problem, jac=True)
    col = _column_of(problem)
    verts = np.concatenate([problem.a_vertex, problem.b_vertex])
    c = col[verts]
    keep = c >= 0
    top = sparse.csr_matrix(
        (jc[keep], (np.flatnonzero(keep), c[keep])), shape=(verts.size, problem.n_parameters)
    )
    return sparse.csr_matrix(sparse.vstack([top, problem.regulariser[:, problem.free]], format="csr"))


def jacobian_sparsity(problem: OffsetProblem) -> sparse.csr_matrix:
    """Boolean (A + C + Q, N) CSR: where :func:`jacobian` may be nonzero."""
    col = _column_of(problem)
    verts = np.concatenate([problem.a_vertex, problem.b_vertex])
    c = col[verts]
    keep = c >= 0
    top = sparse.csr_matrix(
        (np.ones(int(keep.sum()), dtype=bool), (np.flatnonzero(keep), c[keep])),
        shape=(verts.size, problem.n_parameters),
    )
    reg = problem.regulariser[:, problem.free].astype(bool)
    return sparse.csr_matrix(sparse.vstack([top, reg], format="csr"))


def _column_of(problem: OffsetProblem) -> IntArray:
    col = np.full(problem.n_vertices, -1, dtype=np.int64)
    col[problem.free] = np.arange(problem.free.size)
    return col


# --------------------------------------------------------------------------------------------------
# Building the problem: units, contours, regularisers
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Setup:
    units: list[_OffsetUnit]
    n_frames: list[int]  # per view, F_sel
    faces: npt.NDArray[np.int64]
    edge_vertices: npt.NDArray[np.int64]  # (E, 2)
    edge_faces: npt.NDArray[np.int64]  # (E, 2), -1 for a border edge
    free: IntArray
    normals: FloatArray
    regulariser: sparse.csr_matrix


def _check_inputs(
    model: MakeHumanBody, views: Sequence[TargetView], view_fits: Sequence[ViewFit], st: OffsetSettings
) -> None:
    if len(views) != len(view_fits) or not views:
        raise SolverInputError(
            f"give one ViewFit per TargetView (got {len(views)} views, {len(view_fits)} fits): "
            "pass fit_target_shape's views and TargetFit.views"
        )
    if st.iterations < 0 or min(st.laplacian, st.symmetry, st.magnitude, st.silhouette) < 0:
        raise SolverInputError("offset iterations and weights must be >= 0")
    if st.max_outward_m < 0 or st.max_inward_m < 0 or st.sigma_silhouette_px <= 0:
        raise SolverInputError(
            "max_outward_m, max_inward_m must be >= 0 and sigma_silhouette_px > 0 (metres, px)"
        )
    for i, (v, vf) in enumerate(zip(views, view_fits, strict=True)):
        fr = np.asarray(vf.frames)
        if fr.size and (fr.min() < 0 or fr.max() >= v.n_frames):
            raise SolverInputError(
                f"view {i}: fitted frames {fr.min()}..{fr.max()} outside its {v.n_frames} frames"
            )
        if np.shape(vf.pose) != (fr.size, 24, 3) or np.shape(vf.trans) != (fr.size, 3):
            raise SolverInputError(
                f"view {i}: pose {np.shape(vf.pose)} / trans {np.shape(vf.trans)} do not match "
                f"its {fr.size} fitted frames"
            )


def _setup(
    model: MakeHumanBody,
    rest: RestBody,
    views: Sequence[TargetView],
    view_fits: Sequence[ViewFit],
    st: OffsetSettings,
) -> _Setup:
    faces = np.asarray(model.faces, dtype=np.int64)
    n_v = rest.vertices.shape[0]
    normals = vertex_normals(rest.vertices, faces)
    units: list[_OffsetUnit] = []
    for vi, (v, vf) in enumerate(zip(views, view_fits, strict=True)):
        frames = np.asarray(vf.frames, dtype=np.int64)
        if frames.size == 0:
            continue
        fk = forward_kinematics(PARENTS, rest.joints, vf.pose, vf.trans)
        posed = linear_blend_skinning(rest.vertices, model.weights, fk.skinning)
        rot_only = fk.skinning.copy()
        rot_only[..., 3] = 0.0
        posed_n = linear_blend_skinning(normals, model.weights, rot_only)
        t_cf = np.asarray(vf.T_cam_from_fit, dtype=np.float64)
        r_cf, t = t_cf[:3, :3], t_cf[:3, 3]
        for k, f in enumerate(frames):
            if not bool(np.asarray(v.valid)[f]):
                continue
            mask = np.asarray(v.masks)[f]
            observed = mask >= silh.MASK_THRESHOLD
            if np.count_nonzero(observed) < silh.MIN_MASK_PIXELS:
                continue
            sdf = silh.signed_distance(observed)
            contour, cnormal = silh.observed_contour(sdf, st.contour_points)
            units.append(
                _OffsetUnit(
                    view=vi,
                    index=k,
                    q0=posed[k] @ r_cf.T + t,
                    mq=posed_n[k] @ r_cf.T,
                    k_matrix=np.asarray(v.k_matrix, dtype=np.float64),
                    mask_scale=float(v.mask_scale),
                    mask_size=(int(mask.shape[1]), int(mask.shape[0])),
                    observed=observed,
                    sdf=sdf,
                    contour=contour,
                    normal=cnormal,
                )
            )
    free = free_vertices(model, st.fixed_joints)
    lap = mesh_laplacian(n_v, model.quads)
    pa, pb = mirror_pairs(rest.vertices, st.mirror_tolerance_m)
    sym = sparse.csr_matrix(
        (
            np.r_[np.ones(pa.size), -np.ones(pb.size)],
            (np.r_[np.arange(pa.size), np.arange(pb.size)], np.r_[pa, pb]),
        ),
        shape=(pa.size, n_v),
    )
    mag = sparse.csr_matrix((np.ones(free.size), (np.arange(free.size), free)), shape=(free.size, n_v))
    reg = sparse.vstack(
        [np.sqrt(st.laplacian) * lap, np.sqrt(st.symmetry) * sym, np.sqrt(st.magnitude) * mag], format="csr"
    )
    edge_vertices, edge_faces = silh.mesh_edges(faces)
    return _Setup(
        units=units,
        n_frames=[int(np.size(vf.frames)) for vf in view_fits],
        faces=faces,
        edge_vertices=edge_vertices,
        edge_faces=edge_faces,
        free=free,
        normals=normals,
        regulariser=sparse.csr_matrix(reg),
    )


def _posed(un: _OffsetUnit, d: FloatArray) -> FloatArray:
    out: FloatArray = un.q0 + d[:, None] * un.mq
    return out


def _build_problem(d: FloatArray, setup: _Setup, st: OffsetSettings) -> OffsetProblem:
    """Render the body with offsets d (V,), pick contour vertices and matches, freeze them."""
    a_u, a_v, a_s, a_o, b_u, b_v, b_t, b_n, b_s, b_o = ([] for _ in range(10))
    n_ref = float(st.contour_points)
    lam = np.sqrt(st.silhouette) / st.sigma_silhouette_px
    ef = setup.edge_faces
    for ui, un in enumerate(setup.units):
        v_cam = _posed(un, d)
        s = un.mask_scale
        k_mask = np.diag([s, s, 1.0]) @ un.k_matrix
        facing = silh.front_facing(v_cam, setup.faces)
        model_mask = silh.render_silhouette(v_cam, setup.faces[facing], k_mask, un.mask_size)
        sil = (ef[:, 1] < 0) | (facing[ef[:, 0]] != facing[np.maximum(ef[:, 1], 0)])
        cand = np.unique(setup.edge_vertices[sil])
        cand = cand[v_cam[cand, 2] > MIN_DEPTH_M]
        if cand.size == 0:
            continue
        xy = project(k_mask, v_cam[cand]) - 0.5
        val, _ = silh.bilinear(silh.signed_distance(model_mask), xy)
        on = val > -1.5
        cand, xy, off = cand[on], xy[on], val[on]
        if cand.size == 0:
            continue
        stride = max(1, int(np.ceil(cand.size / st.contour_points)))
        va = cand[::stride]
        a_u.append(np.full(va.size, ui))
        a_v.append(va)
        a_o.append(off[::stride] / s)
        a_s.append(np.full(va.size, lam * np.sqrt(n_ref / va.size)))
        if un.contour.shape[0]:
            _, nearest = cKDTree(xy).query(un.contour)
            nearest = np.asarray(nearest, dtype=np.int64)
            b_u.append(np.full(nearest.size, ui))
            b_v.append(cand[nearest])
            b_t.append((un.contour + 0.5) / s)
            b_n.append(un.normal)
            b_o.append(off[nearest] / s)
            b_s.append(np.full(nearest.size, lam * np.sqrt(n_ref / nearest.size)))

    def ints(parts: Sequence[npt.NDArray[Any]]) -> IntArray:
        return np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, dtype=np.int64)

    def floats(parts: Sequence[npt.NDArray[Any]], shape: tuple[int, ...] = (0,)) -> FloatArray:
        return np.concatenate(parts).astype(np.float64) if parts else np.zeros(shape)

    units = setup.units
    return OffsetProblem(
        free=setup.free,
        n_vertices=int(d.size),
        q0=np.stack([u.q0 for u in units]) if units else np.zeros((0, d.size, 3)),
        mq=np.stack([u.mq for u in units]) if units else np.zeros((0, d.size, 3)),
        k_matrix=np.stack([u.k_matrix for u in units]) if units else np.zeros((0, 3, 3)),
        mask_scale=np.array([u.mask_scale for u in units], dtype=np.float64),
        sdf=tuple(u.sdf for u in units),
        a_unit=ints(a_u),
        a_vertex=ints(a_v),
        a_scale=floats(a_s),
        a_offset=floats(a_o),
        b_unit=ints(b_u),
        b_vertex=ints(b_v),
        b_target=floats(b_t, (0, 2)),
        b_normal=floats(b_n, (0, 2)),
        b_scale=floats(b_s),
        b_offset=floats(b_o),
        robust=float(st.robust_silhouette),
        regulariser=setup.regulariser,
    )


# --------------------------------------------------------------------------------------------------
# Solver
# --------------------------------------------------------------------------------------------------


def _cost_and_weights(r: FloatArray, problem: OffsetProblem) -> tuple[float, FloatArray]:
    """Cost ``0.5 Σ c² log(1 + r²/c²)`` (contour rows) + ``0.5 Σ r²`` (the rest), and the IRLS weights."""
    n_c = problem.n_contour_rows
    c2 = problem.robust**2
    rc, rr = r[:n_c], r[n_c:]
    w = np.ones(r.size)
    w[:n_c] = 1.0 / (1.0 + rc**2 / c2)
    return 0.5 * float(np.sum(c2 * np.log1p(rc**2 / c2)) + np.sum(rr**2)), w


@dataclass
class _OffsetModel:
    """The offsets fit for the LM core: every linearisation re-renders and re-matches (``problem``)."""

    setup: _Setup
    st: OffsetSettings
    n_vertices: int
    problem: OffsetProblem | None = None

    def evaluate(self, x: FloatArray) -> tuple[None, float]:
        """The robust cost with the current matches (NaN before the first linearisation)."""
        if self.problem is None:
            return None, float("nan")
        cost, _ = _cost_and_weights(residuals(x, self.problem), self.problem)
        return None, cost

    def linearise(self, x: FloatArray, state: None) -> SparseLinearisation:
        """Re-render and re-match at x (N,) metres; the IRLS normal equations and the cost there."""
        prob = _build_problem(_scatter(x, self.setup.free, self.n_vertices), self.setup, self.st)
        self.problem = prob
        r = residuals(x, prob)
        cost, w = _cost_and_weights(r, prob)
        jw = sparse.diags(np.sqrt(w)) @ jacobian(x, prob)
        return SparseLinearisation(sparse.csr_matrix(jw.T @ jw), jw.T @ (np.sqrt(w) * r), cost)

    def apply(self, x: FloatArray, step: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The trial point x + step within the bounds ``[−max_inward_m, max_outward_m]``."""
        x_new = np.clip(x + step, -self.st.max_inward_m, self.st.max_outward_m)
        return x_new, x_new - x


def _ious(setup: _Setup, d: FloatArray) -> list[FloatArray]:
    """Per view, (F_sel,) IoU of the body with offsets d against the observed masks (NaN: no mask)."""
    out = [np.full(n, np.nan) for n in setup.n_frames]
    for un in setup.units:
        s = un.mask_scale
        k_mask = np.diag([s, s, 1.0]) @ un.k_matrix
        m = silh.render_silhouette(_posed(un, d), setup.faces, k_mask, un.mask_size, closed=True)
        out[un.view][un.index] = silh.silhouette_iou(m > 0, un.observed)
    return out


def _mean(a: FloatArray) -> float:
    return float(np.nanmean(a)) if np.any(np.isfinite(a)) else float("nan")


def fit_offsets(
    model: MakeHumanBody,
    shape: npt.ArrayLike,
    views: Sequence[TargetView],
    view_fits: Sequence[ViewFit],
    *,
    settings: OffsetSettings | None = None,
) -> OffsetFit:
    """Fit free-form offsets along the rest normals so the posed body matches the observed masks.

    The shape and every view's poses are held (``fit_target_shape``'s result); see the module docstring
    for the energy.

    Args:
        model: the MakeHuman body.
        shape: (6,) β of the fitted body (``TargetFit.shape``).
        views: the views the body was fitted to (their masks are used), with each view's
            ``ViewFit.principal_shift_px`` already added to its ``k_matrix`` (as ``fit_target_shape``
            passes them); the shift itself is not read here.
        view_fits: ``TargetFit.views``, one per view: fitted frames, poses, root translations and
            ``T_cam_from_fit``.
        settings: solver settings.

    Returns:
        OffsetFit (zero offsets and ``accepted`` False when they lowered the mean IoU and
        ``require_improvement`` is set).

    Raises:
        SolverInputError: mismatched views and fits, negative weights or bounds, an unknown joint.
    """
    t_start = time.perf_counter()
    st = settings or OffsetSettings()
    _check_inputs(model, views, view_fits, st)
    rest = model.rest(shape)
    setup = _setup(model, rest, views, view_fits, st)
    n_v = rest.vertices.shape[0]
    timings = {"setup": time.perf_counter() - t_start}
    t0 = time.perf_counter()
    ious0 = _ious(setup, np.zeros(n_v))
    fit = _OffsetModel(setup, st, n_v)
    # λ on diag H + 1, at least 1e-6, at most 6 tries; no tolerance test (each linearisation re-matches)
    options = fixed_rule_options(
        st.iterations if setup.units else 0, "shifted", min_damping=1e-6, max_tries=6
    )
    res = levenberg_marquardt(fit, np.zeros(setup.free.size), options)
    n_it, cost = res.n_linearisations, res.cost
    d = _scatter(res.x, setup.free, n_v)
    timings["fit"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    ious1 = _ious(setup, d)
    before = [_mean(a) for a in ious0]
    after = [_mean(a) for a in ious1]
    all0 = np.concatenate(ious0) if ious0 else np.zeros(0)
    all1 = np.concatenate(ious1) if ious1 else np.zeros(0)
    accepted = not st.require_improvement or (bool(np.any(np.isfinite(all0))) and _mean(all1) >= _mean(all0))
    if not accepted:
        log.info("target offsets: mean IoU %.4f -> %.4f, offsets dropped", _mean(all0), _mean(all1))
        d = np.zeros(n_v)
        ious1, after = ious0, before
    timings["metrics"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_start
    log.info(
        "target offsets: IoU %s -> %s, |d| max %.1f cm, %d iterations, %.1f s",
        [round(b, 4) for b in before],
        [round(a, 4) for a in after],
        100 * float(np.max(np.abs(d))) if d.size else 0.0,
        n_it,
        timings["total"],
    )
    return OffsetFit(
        offsets=d[:, None] * setup.normals,
        normal_offsets=d,
        normals=setup.normals,
        iou_before=tuple(before),
        iou_after=tuple(after),
        iou_frames=tuple(ious1),
        accepted=accepted,
        iterations=n_it,
        cost=float(cost),
        timings_s=timings,
    )
