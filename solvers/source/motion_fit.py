"""Motion estimation in one camera (paper §3.2, eq. 1): a window of frames fitted to 2D keypoints.

No bpy. Unknowns per frame k: ``x_k = (t_k (3), ω_k,0 … ω_k,23 (72))``, D = 75 — the root translation
in body space (metres) and 24 SMPL axis-angle vectors (radians); the shape is fixed for the clip
(its rest joints are given). A body point p (body space, from FK) is seen in the camera frame
(x right, y down, z forward, metres) at ``R_CAM_FROM_BODY @ p``.

Residual blocks, in this order (R rows in all):
    1. reprojection, (F, P, 2): ``sqrt(w_kp · λ_reproj) (π(K q_kp) − x_kp) / σ_px`` — visibility- and
       robustness-weighted (IRLS weights), pixels over σ_px;
    2. 3D directions, (F, B, 3): ``sqrt(w_kb · λ_dir) (R (p_b − p_a) / L_ab − d_kb)`` — the per-frame 3D
       initialisation from BlazePose's world landmarks (unit directions in the camera frame);
    3. temporal smoothness, (F − 2, Q, 3): ``sqrt(λ_acc) (q_{k+1} − 2 q_k + q_{k−1}) / σ_acc`` on the Q = 4
       joint centres the root carries (pelvis, hips, spine1: :data:`ROOT_POINTS`), which depend only on the
       six global parameters (t_k, ω_k,0) — the monocular fit's jitter is in depth and heading, and the
       joint-angle jitter is the smoothing step's (eq. 3) business;
    4. pose prior, (F, 69): ``sqrt(λ_prior) (ω_k,j − ω̄_k,j)`` for j ≥ 1.
Joint limits are box constraints on the ω components (``WindowProblem.pose_bounds``), not residuals.

Because only the global parameters are coupled in time, the Gauss-Newton normal equations are block
diagonal in the 69 local parameters of each frame and pentadiagonal in the 6 global ones: the
Levenberg-Marquardt solver eliminates the local ones frame by frame (batched) and solves the small
6F × 6F system that remains (:func:`solve_normal_equations`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Literal, NamedTuple

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
from scipy.optimize import least_squares

from ..body.camera import R_CAM_FROM_BODY, project, project_jacobian
from ..body.kinematic_jacobian import (
    AttachedPoints,
    ancestors,
    attached_positions,
    point_jacobian,
    skew,
    so3_left_jacobian,
)
from ..body.kinematics import FKResult, FloatArray, forward_kinematics
from ..body.skeleton import JOINT_NAMES, N_JOINTS, PARENTS
from ..errors import SolverInputError

D = 3 + 3 * N_JOINTS
G = 6  # global parameters per frame: root translation and root rotation

#: Joint centres carried by the root alone (pelvis, hips, spine1): the smoothness term's points.
ROOT_JOINTS: tuple[int, ...] = (0, 1, 2, 3)
ROOT_POINTS = AttachedPoints.joint_centres(ROOT_JOINTS, tuple(JOINT_NAMES[j] for j in ROOT_JOINTS))


class SolveStatus(StrEnum):
    """How a window's solve ended."""

    CONVERGED = "CONVERGED"
    MAX_ITERATIONS = "MAX_ITERATIONS"
    FAILED = "FAILED"


@dataclass(frozen=True)
class FitWeights:
    """Term weights of eq. 1 (λ's) and the scales that make residuals unitless."""

    reprojection: float = 1.0
    direction: float = 16.0  # measured on the pose2sim multi-view check: 4 -> 84.8, 16 -> 61.6 mm PA-MPJPE
    smoothness: float = 1.0
    pose_prior: float = 0.01
    sigma_px: float = 4.0  # pixels: the keypoint noise a unit residual stands for
    sigma_acc: float = 0.001  # metres per frame², on the root-carried joints (bench-motion: 0.01 -> 0.001
    # lowered the root error from 110-117 to 87-91 mm)


@dataclass(frozen=True)
class WindowProblem:
    """One window of F frames to fit.

    Attributes:
        rest_joints: (24, 3) float64, metres, body space, the clip's shape at θ = 0.
        points: P attached points matched to keypoints.
        k_matrix: (3, 3) intrinsics, pixels.
        keypoints: (F, P, 2) float64 observed pixels (anything where the weight is 0).
        keypoint_weights: (F, P) float64 >= 0 (visibility; 0 = unseen).
        bones: (B, 2) int64 point index pairs (a, b) with 3D direction targets.
        directions: (F, B, 3) float64 unit vectors, camera frame, direction from point a to b.
        direction_weights: (F, B) float64 >= 0.
        prior_pose: (F, 24, 3) float64 radians, the pose prior's centre ω̄.
        weights: term weights.
        robust: (F, P) float64 IRLS weights on the reprojection term (1 = plain least squares).
        pose_bounds: (24, 3, 2) float64 joint limits (lower, upper) per axis-angle component, radians,
            ±inf where free (:func:`solvers.body.skeleton.pose_bounds`); None for no limits. The solvers keep
            every frame inside them (scipy: bounded trust region; lm: projected steps).
    """

    rest_joints: FloatArray
    points: AttachedPoints
    k_matrix: FloatArray
    keypoints: FloatArray
    keypoint_weights: FloatArray
    bones: npt.NDArray[np.int64]
    directions: FloatArray
    direction_weights: FloatArray
    prior_pose: FloatArray
    weights: FitWeights = field(default_factory=FitWeights)
    robust: FloatArray | None = None
    pose_bounds: FloatArray | None = None

    @property
    def n_frames(self) -> int:
        """F."""
        return int(self.keypoints.shape[0])

    def check(self) -> None:
        """Validate shapes and values.

        Raises:
            SolverInputError: names the array and the expected shape.
        """
        f, p = self.keypoints.shape[:2]
        b = self.bones.shape[0]
        expect = {
            "rest_joints": (self.rest_joints, (N_JOINTS, 3)),
            "keypoints": (self.keypoints, (f, p, 2)),
            "keypoint_weights": (self.keypoint_weights, (f, p)),
            "directions": (self.directions, (f, b, 3)),
            "direction_weights": (self.direction_weights, (f, b)),
            "prior_pose": (self.prior_pose, (f, N_JOINTS, 3)),
        }
        for name, (arr, shape) in expect.items():
            if arr.shape != shape:
                raise SolverInputError(f"{name} has shape {arr.shape}, expected {shape}")
        if self.points.joints.size != p:
            raise SolverInputError(f"{self.points.joints.size} attached points for {p} keypoint columns")
        if f < 1:
            raise SolverInputError("a window needs at least one frame")
        if np.any(self.keypoint_weights < 0) or np.any(self.direction_weights < 0):
            raise SolverInputError("weights must be non-negative")


@dataclass(frozen=True)
class WindowResult:
    """A solved window.

    Attributes:
        start: first frame of the window in the clip.
        pose: (F, 24, 3) float64 radians.
        trans: (F, 3) float64 metres, body space.
        reprojection_rms_px: RMS reprojection error over weighted keypoints, pixels.
        status: how the solve ended.
        n_evaluations: residual evaluations.
        cost: the objective at the solution (:func:`robust_cost`; NaN when not computed).
    """

    start: int
    pose: FloatArray
    trans: FloatArray
    reprojection_rms_px: float
    status: SolveStatus
    n_evaluations: int
    cost: float = float("nan")


def parameter_bounds(problem: WindowProblem) -> tuple[FloatArray, FloatArray]:
    """(F * 75,) lower and upper bounds of the parameters (translation and root free)."""
    f = problem.n_frames
    lo = np.full((f, D), -np.inf)
    hi = np.full((f, D), np.inf)
    if problem.pose_bounds is not None:
        b = np.asarray(problem.pose_bounds, dtype=np.float64)
        if b.shape != (N_JOINTS, 3, 2) or np.any(b[..., 0] >= b[..., 1]):
            raise SolverInputError(f"pose_bounds must be (24, 3, 2) with lower < upper, got shape {b.shape}")
        lo[:, 3:] = b[..., 0].reshape(-1)
        hi[:, 3:] = b[..., 1].reshape(-1)
    return lo.ravel(), hi.ravel()


def pack(pose: npt.ArrayLike, trans: npt.ArrayLike) -> FloatArray:
    """(F, 24, 3) pose and (F, 3) translation -> (F * 75,) parameter vector."""
    p = np.asarray(pose, dtype=np.float64)
    t = np.asarray(trans, dtype=np.float64)
    return np.concatenate([t, p.reshape(p.shape[0], -1)], axis=1).ravel()


def unpack(x: npt.ArrayLike, n_frames: int) -> tuple[FloatArray, FloatArray]:
    """(F * 75,) parameter vector -> (F, 24, 3) pose, (F, 3) translation."""
    a = np.asarray(x, dtype=np.float64).reshape(n_frames, D)
    return a[:, 3:].reshape(n_frames, N_JOINTS, 3), a[:, :3]


def _term_scales(problem: WindowProblem) -> tuple[FloatArray, FloatArray, float, float]:
    w = problem.weights
    robust = problem.robust if problem.robust is not None else np.ones_like(problem.keypoint_weights)
    s_rep = np.sqrt(problem.keypoint_weights * robust * w.reprojection) / w.sigma_px  # (F, P)
    s_dir = np.sqrt(problem.direction_weights * w.direction)  # (F, B)
    return s_rep, s_dir, float(np.sqrt(w.smoothness) / w.sigma_acc), float(np.sqrt(w.pose_prior))


def _bone_lengths(problem: WindowProblem) -> FloatArray:
    rest_fk = forward_kinematics(PARENTS, problem.rest_joints, np.zeros((1, N_JOINTS, 3)))
    rest_pts = attached_positions(rest_fk, problem.points)[0]
    lengths: FloatArray = np.linalg.norm(
        rest_pts[problem.bones[:, 1]] - rest_pts[problem.bones[:, 0]], axis=1
    )
    if np.any(lengths < 1e-6):
        raise SolverInputError("a direction pair joins two points at the same rest position")
    return lengths


def _residual_blocks(
    x: npt.ArrayLike, problem: WindowProblem
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The four residual blocks: (F, P, 2), (F, B, 3), (F - 2, Q, 3), (F, 69)."""
    f = problem.n_frames
    pose, trans = unpack(x, f)
    fk = forward_kinematics(PARENTS, problem.rest_joints, pose, trans)
    pts = attached_positions(fk, problem.points)  # (F, P, 3) body
    cam = pts @ R_CAM_FROM_BODY.T
    s_rep, s_dir, s_acc, s_pri = _term_scales(problem)
    r_rep = (project(problem.k_matrix, cam) - problem.keypoints) * s_rep[..., None]
    a, b = problem.bones[:, 0], problem.bones[:, 1]
    r_dir = ((cam[:, b] - cam[:, a]) / _bone_lengths(problem)[:, None] - problem.directions) * s_dir[
        ..., None
    ]
    q = fk.joints[:, ROOT_JOINTS]
    r_acc = (q[2:] - 2.0 * q[1:-1] + q[:-2]) * s_acc
    r_pri = (pose[:, 1:] - problem.prior_pose[:, 1:]).reshape(f, -1) * s_pri
    return r_rep, r_dir, r_acc, r_pri


def residuals(x: npt.ArrayLike, problem: WindowProblem) -> FloatArray:
    """Stacked residuals of eq. 1 for one window (see the module docstring for the blocks).

    Args:
        x: (F * 75,) parameters.
        problem: the window.

    Returns:
        (R,) float64.
    """
    return np.concatenate([r.ravel() for r in _residual_blocks(x, problem)])


def _point_mask(problem: WindowProblem) -> npt.NDArray[np.bool_]:
    """(P, 75) bool: which parameters of its frame each attached point depends on."""
    anc = ancestors(PARENTS)[problem.points.joints]  # (P, J)
    return np.concatenate([np.ones((anc.shape[0], 3), dtype=bool), np.repeat(anc, 3, axis=1)], axis=1)


def _assemble(
    problem: WindowProblem, blocks: tuple[FloatArray, FloatArray, FloatArray] | None
) -> sp.csr_matrix:
    """Sparse Jacobian from dense per-frame blocks (or the sparsity pattern when ``blocks`` is None)."""
    f = problem.n_frames
    n_p = problem.points.joints.size
    n_b = problem.bones.shape[0]
    pmask = _point_mask(problem)  # (P, D)
    rows, cols, vals = [], [], []
    frame_cols = np.arange(f)[:, None, None] * D + np.arange(D)[None, None, :]  # (F, 1, D)

    # 1. reprojection (F, P, 2, D)
    m = np.broadcast_to(pmask[None, :, None, :], (f, n_p, 2, D))
    r_idx = np.arange(f * n_p * 2).reshape(f, n_p, 2)
    rr = np.broadcast_to(r_idx[..., None], m.shape)[m]
    cc = np.broadcast_to(frame_cols[:, :, None, :], m.shape)[m]
    rows.append(rr)
    cols.append(cc)
    vals.append(blocks[0][m] if blocks is not None else np.ones(rr.size))
    offset = f * n_p * 2

    # 2. directions (F, B, 3, D)
    bmask = pmask[problem.bones[:, 0]] | pmask[problem.bones[:, 1]]
    m = np.broadcast_to(bmask[None, :, None, :], (f, n_b, 3, D))
    r_idx = offset + np.arange(f * n_b * 3).reshape(f, n_b, 3)
    rr = np.broadcast_to(r_idx[..., None], m.shape)[m]
    cc = np.broadcast_to(frame_cols[:, :, None, :], m.shape)[m]
    rows.append(rr)
    cols.append(cc)
    vals.append(blocks[1][m] if blocks is not None else np.ones(rr.size))
    offset += f * n_b * 3

    # 3. smoothness: rows (F-2, Q, 3), each touching the global parameters of frames k, k+1, k+2 with
    # coefficients 1, -2, 1
    if f > 2:
        n_q = len(ROOT_JOINTS)
        qmask = np.zeros((n_q, D), dtype=bool)
        qmask[:, :G] = True
        m = np.broadcast_to(qmask[None, :, None, :], (f - 2, n_q, 3, D))
        r_idx = offset + np.arange((f - 2) * n_q * 3).reshape(f - 2, n_q, 3)
        rr = np.broadcast_to(r_idx[..., None], m.shape)[m]
        for shift, coef in ((0, 1.0), (1, -2.0), (2, 1.0)):
            cc = np.broadcast_to(frame_cols[shift : shift + f - 2, :, None, :], m.shape)[m]
            rows.append(rr)
            cols.append(cc)
            vals.append(
                coef * blocks[2][shift : shift + f - 2][m] if blocks is not None else np.ones(rr.size)
            )
        offset += (f - 2) * n_q * 3

    # 4. pose prior: identity on ω_1..ω_23
    n_pri = f * 3 * (N_JOINTS - 1)
    rr = offset + np.arange(n_pri)
    cc = (np.arange(f)[:, None] * D + 6 + np.arange(3 * (N_JOINTS - 1))[None, :]).ravel()
    rows.append(rr)
    cols.append(cc)
    s_pri = _term_scales(problem)[3]
    vals.append(np.full(n_pri, s_pri) if blocks is not None else np.ones(n_pri))
    offset += n_pri
    return sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(offset, f * D)
    )


def _jacobian_blocks(x: npt.ArrayLike, problem: WindowProblem) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Dense per-frame Jacobian blocks.

    Returns:
        reprojection (F, P, 2, D), directions (F, B, 3, D), and the scaled root-point derivatives
        (F, Q, 3, D) that the smoothness rows combine with coefficients (1, -2, 1).
    """
    f = problem.n_frames
    pose, trans = unpack(x, f)
    fk = forward_kinematics(PARENTS, problem.rest_joints, pose, trans)
    dpts = point_jacobian(PARENTS, pose, fk, problem.points)  # (F, P, 3, D) body
    cam = attached_positions(fk, problem.points) @ R_CAM_FROM_BODY.T
    dcam = np.einsum("ab,fpbd->fpad", R_CAM_FROM_BODY, dpts)
    s_rep, s_dir, s_acc, _ = _term_scales(problem)
    j_rep = (
        np.einsum("fpab,fpbd->fpad", project_jacobian(problem.k_matrix, cam), dcam) * s_rep[..., None, None]
    )
    a, b = problem.bones[:, 0], problem.bones[:, 1]
    j_dir = (dcam[:, b] - dcam[:, a]) / _bone_lengths(problem)[None, :, None, None] * s_dir[..., None, None]
    return j_rep, j_dir, point_jacobian(PARENTS, pose, fk, ROOT_POINTS) * s_acc


def jacobian(x: npt.ArrayLike, problem: WindowProblem) -> sp.csr_matrix:
    """Exact sparse Jacobian of :func:`residuals`.

    Args:
        x: (F * 75,) parameters.
        problem: the window.

    Returns:
        (R, F * 75) float64 CSR.
    """
    return _assemble(problem, _jacobian_blocks(x, problem))


def jacobian_sparsity(problem: WindowProblem) -> sp.csr_matrix:
    """(R, F * 75) pattern of :func:`jacobian` (ones where an entry may be nonzero)."""
    return _assemble(problem, None)


# --------------------------------------------------------------------------------------------------
# Levenberg-Marquardt on the normal equations, local parameters eliminated per frame (solver="lm")
# --------------------------------------------------------------------------------------------------


class NormalEquations(NamedTuple):
    """Gauss-Newton normal equations ``H h = -g`` of one window, with ``H = JᵀJ`` and ``g = Jᵀr``.

    The smoothness term couples the G = 6 global parameters of frames k..k+2, so H is block diagonal
    with D × D blocks (D = 75) plus pentadiagonal coupling between the frames' leading G × G corners;
    only the upper coupling blocks are stored (``H[k+1, k] = H[k, k+1]ᵀ``).

    Attributes:
        diag: (F, D, D) float64, ``H[k, k]``.
        off1: (max(F - 1, 0), G, G) float64, ``H[k, k + 1][:G, :G]`` (the rest of the block is zero).
        off2: (max(F - 2, 0), G, G) float64, ``H[k, k + 2][:G, :G]``.
        gradient: (F * D,) float64, ``Jᵀ r``.
        cost: ``0.5 |r|²`` at the linearisation point.
    """

    diag: FloatArray
    off1: FloatArray
    off2: FloatArray
    gradient: FloatArray
    cost: float


@dataclass(frozen=True)
class _Structure:
    """What stays fixed while one window is solved: term scales, bone lengths, (point, ancestor) pairs."""

    s_dir: FloatArray  # (F, B)
    s_acc: float
    s_pri: float
    base_rep: FloatArray  # (F, P): sqrt(w_kp λ) / σ_px · sqrt(robust), before robust Cauchy weights
    inv_len: FloatArray  # (B,)
    pair_point: npt.NDArray[np.int64]  # (N,) attached point of each (point, ancestor joint) pair
    pair_joint: npt.NDArray[np.int64]  # (N,) the ancestor joint
    acc_coef: tuple[FloatArray, FloatArray]  # (F,), (F - 1,) smoothness coefficients of H[k, k], H[k, k+1]


def _structure(problem: WindowProblem) -> _Structure:
    s_rep, s_dir, s_acc, s_pri = _term_scales(problem)
    anc = ancestors(PARENTS)[problem.points.joints]  # (P, J)
    pp, aa = np.nonzero(anc)
    f = problem.n_frames
    c = np.array([1.0, -2.0, 1.0])
    a0 = np.zeros(f)
    a1 = np.zeros(max(f - 1, 0))
    for m in range(f - 2):  # smoothness row block m touches frames m, m+1, m+2
        a0[m : m + 3] += c * c
        a1[m : m + 2] += c[:2] * c[1:]
    return _Structure(
        s_dir=s_dir,
        s_acc=s_acc,
        s_pri=s_pri,
        base_rep=s_rep,
        inv_len=1.0 / _bone_lengths(problem),
        pair_point=pp.astype(np.int64),
        pair_joint=aa.astype(np.int64),
        acc_coef=(a0, a1),
    )


@dataclass(frozen=True)
class _State:
    """FK of one parameter vector and its residual blocks (unweighted by the Cauchy weights)."""

    pose: FloatArray  # (F, 24, 3)
    fk: FKResult
    pts: FloatArray  # (F, P, 3) body
    cam: FloatArray  # (F, P, 3) camera
    err_px: FloatArray  # (F, P, 2) π(K q) − x, pixels
    r_dir: FloatArray  # (F, B, 3)
    r_acc: FloatArray  # (F - 2, Q, 3)
    r_pri: FloatArray  # (F, 69)


def _state(x: FloatArray, problem: WindowProblem, st: _Structure) -> _State:
    f = problem.n_frames
    pose, trans = unpack(x, f)
    fk = forward_kinematics(PARENTS, problem.rest_joints, pose, trans)
    pts = attached_positions(fk, problem.points)
    cam = pts @ R_CAM_FROM_BODY.T
    err = project(problem.k_matrix, cam) - problem.keypoints
    a, b = problem.bones[:, 0], problem.bones[:, 1]
    r_dir = ((cam[:, b] - cam[:, a]) * st.inv_len[:, None] - problem.directions) * st.s_dir[..., None]
    q = fk.joints[:, ROOT_JOINTS]
    r_acc = (q[2:] - 2.0 * q[1:-1] + q[:-2]) * st.s_acc
    r_pri = (pose[:, 1:] - problem.prior_pose[:, 1:]).reshape(f, -1) * st.s_pri
    return _State(pose, fk, pts, cam, err, r_dir, r_acc, r_pri)


def _cauchy_weights(state: _State, scale_px: float | None) -> FloatArray:
    """(F, P) IRLS weights ``1 / (1 + (e / c)²)``; ones for plain least squares (``scale_px`` None)."""
    if scale_px is None:
        return np.ones(state.err_px.shape[:2])
    e2 = np.sum(state.err_px**2, axis=-1)
    out: FloatArray = 1.0 / (1.0 + e2 / scale_px**2)
    return out


def _cost(state: _State, st: _Structure, scale_px: float | None) -> float:
    """Objective ``0.5 Σ s² ρ(e²) + 0.5 |r_dir, r_acc, r_pri|²``, Cauchy ``ρ(s) = c² log(1 + s / c²)``."""
    e2 = np.sum(state.err_px**2, axis=-1)
    if scale_px is None:
        rep = float(np.sum(st.base_rep**2 * e2))
    else:
        rep = float(np.sum(st.base_rep**2 * scale_px**2 * np.log1p(e2 / scale_px**2)))
    rest = float(np.sum(state.r_dir**2) + np.sum(state.r_acc**2) + np.sum(state.r_pri**2))
    return 0.5 * (rep + rest)


def _point_jacobian_cam(state: _State, st: _Structure) -> tuple[FloatArray, FloatArray]:
    """Body-space point derivatives (F, P, 3, D) and the same in the camera frame.

    Same values as :func:`point_jacobian`, computed only for the (point, ancestor) pairs.
    """
    f, n_p = state.pts.shape[:2]
    rot = state.fk.rotations
    parent_rot = np.concatenate([np.broadcast_to(np.eye(3), (f, 1, 3, 3)), rot[:, PARENTS[1:]]], axis=1)
    axes = parent_rot @ so3_left_jacobian(state.pose)  # (F, J, 3, 3): column i is ω_a,i's world axis
    pp, aa = st.pair_point, st.pair_joint
    u = axes[:, aa]  # (F, N, 3, 3)
    d = state.pts[:, pp] - state.fk.joints[:, aa]  # (F, N, 3) lever
    # u_i × d for each column i, as (F, N, 3 xyz, 3 i)
    cr = np.empty_like(u)
    cr[:, :, 0] = u[:, :, 1] * d[:, :, 2, None] - u[:, :, 2] * d[:, :, 1, None]
    cr[:, :, 1] = u[:, :, 2] * d[:, :, 0, None] - u[:, :, 0] * d[:, :, 2, None]
    cr[:, :, 2] = u[:, :, 0] * d[:, :, 1, None] - u[:, :, 1] * d[:, :, 0, None]
    full = np.zeros((f, n_p, N_JOINTS, 3, 3))  # (F, P, J, xyz, i)
    full[:, pp, aa] = cr
    dpts = np.empty((f, n_p, 3, D))
    dpts[..., :3] = np.eye(3)
    dpts[..., 3:] = full.transpose(0, 1, 3, 2, 4).reshape(f, n_p, 3, 3 * N_JOINTS)
    dcam: FloatArray = R_CAM_FROM_BODY @ dpts
    return dpts, dcam


def _root_point_jacobian(state: _State) -> FloatArray:
    """(F, 3Q, G) derivatives of the root-carried joint centres by (t_k, ω_k,0)."""
    f = state.pose.shape[0]
    u = so3_left_jacobian(state.pose[:, 0])  # (F, 3, 3): column i is ω_0,i's world axis
    lever = state.fk.joints[:, ROOT_JOINTS] - state.fk.joints[:, :1]  # (F, Q, 3)
    n_q = lever.shape[1]
    out = np.zeros((f, n_q, 3, G))
    out[..., :3] = np.eye(3)
    # column i of the rotation part: u_i × lever = -lever × u_i = -skew(lever) @ u
    out[..., 3:] = -skew(lever) @ u[:, None]
    return out.reshape(f, 3 * n_q, G)


def _normal_equations(
    state: _State, problem: WindowProblem, st: _Structure, w: FloatArray
) -> NormalEquations:
    f = problem.n_frames
    n_p = problem.points.joints.size
    _, dcam = _point_jacobian_cam(state, st)
    s_rep = st.base_rep * np.sqrt(w)  # (F, P)
    pj = project_jacobian(problem.k_matrix, state.cam) * s_rep[..., None, None]  # (F, P, 2, 3)
    j_rep = (pj @ dcam).reshape(f, 2 * n_p, D)
    a, b = problem.bones[:, 0], problem.bones[:, 1]
    j_dir = (dcam[:, b] - dcam[:, a]) * (st.inv_len[None, :, None, None] * st.s_dir[..., None, None])
    jac = np.concatenate([j_rep, j_dir.reshape(f, -1, D)], axis=1)  # (F, R_k, D)
    res = np.concatenate(
        [(state.err_px * s_rep[..., None]).reshape(f, -1), state.r_dir.reshape(f, -1)], axis=1
    )
    jt = jac.transpose(0, 2, 1)
    diag = jt @ jac
    grad = (jt @ res[..., None])[..., 0]  # (F, D)
    idx = np.arange(6, D)
    diag[:, idx, idx] += st.s_pri**2
    grad[:, 6:] += st.s_pri * state.r_pri
    off1 = np.zeros((max(f - 1, 0), G, G))
    off2 = np.zeros((max(f - 2, 0), G, G))
    if f > 2 and st.s_acc > 0.0:
        s = _root_point_jacobian(state) * st.s_acc  # (F, 3Q, G)
        st_ = s.transpose(0, 2, 1)
        a0, a1 = st.acc_coef
        diag[:, :G, :G] += a0[:, None, None] * (st_ @ s)
        off1 += a1[:, None, None] * (st_[:-1] @ s[1:])
        off2 += st_[:-2] @ s[2:]
        r = state.r_acc.reshape(f - 2, -1)
        z = np.zeros((f, r.shape[1]))
        z[:-2] += r
        z[1:-1] -= 2.0 * r
        z[2:] += r
        grad[:, :G] += (st_ @ z[..., None])[..., 0]
    cost = 0.5 * float(np.sum(res**2) + np.sum(state.r_acc**2) + np.sum(state.r_pri**2))
    return NormalEquations(diag, off1, off2, grad.ravel(), cost)


def normal_equations(x: npt.ArrayLike, problem: WindowProblem) -> NormalEquations:
    """Gauss-Newton normal equations of :func:`residuals`, formed from dense per-frame blocks.

    Equal to ``J.T @ J`` and ``J.T @ r`` with ``J = jacobian(x, problem)`` and ``r = residuals(x, problem)``,
    without ever building J.

    Args:
        x: (F * 75,) parameters.
        problem: the window (its ``robust`` weights are applied).

    Returns:
        NormalEquations.
    """
    xx = np.asarray(x, dtype=np.float64)
    st = _structure(problem)
    return _normal_equations(_state(xx, problem, st), problem, st, np.ones(problem.keypoints.shape[:2]))


def normal_matrix(eq: NormalEquations) -> FloatArray:
    """The dense symmetric (F * D, F * D) matrix H of :class:`NormalEquations` (for tests and debugging)."""
    f = eq.diag.shape[0]
    h = np.zeros((f * D, f * D))
    for k in range(f):
        h[k * D : (k + 1) * D, k * D : (k + 1) * D] = eq.diag[k]
        for dk, blocks in ((1, eq.off1), (2, eq.off2)):
            if k + dk < f:
                h[k * D : k * D + G, (k + dk) * D : (k + dk) * D + G] = blocks[k]
                h[(k + dk) * D : (k + dk) * D + G, k * D : k * D + G] = blocks[k].T
    return h


def solve_normal_equations(
    diag: FloatArray, off1: FloatArray, off2: FloatArray, rhs: FloatArray
) -> FloatArray:
    """Solve ``H h = rhs`` for the structure of :class:`NormalEquations` by eliminating the local parameters.

    Each frame's local parameters (all but the first G = 6) appear only in that frame's diagonal block, so
    they are eliminated frame by frame (one batched solve); the Schur complement on the global parameters
    is a 6F × 6F banded system, solved densely (a window has at most a few hundred frames). Then the
    local parameters are recovered (batched). Exact, with the cost linear in F for the per-frame part.

    Args:
        diag: (F, n, n) ``H[k, k]``, symmetric positive definite, n > G.
        off1: (F - 1, G, G) ``H[k, k + 1]`` on the global parameters.
        off2: (F - 2, G, G) ``H[k, k + 2]`` on the global parameters.
        rhs: (F * n,) right-hand side.

    Returns:
        (F * n,) float64 solution.

    Raises:
        numpy.linalg.LinAlgError: H is singular.
    """
    f, n = diag.shape[:2]
    b = rhs.reshape(f, n)
    a_gg, a_gl, a_ll = diag[:, :G, :G], diag[:, :G, G:], diag[:, G:, G:]
    # numpy's LAPACK only: mixing in scipy.linalg's separate OpenBLAS makes both thread pools spin against
    # each other on small matrices (10-50x slower on 2 cores).
    rhs_l = np.concatenate([a_gl.transpose(0, 2, 1), b[:, G:, None]], axis=2)  # (F, n - G, G + 1)
    sol = np.linalg.solve(a_ll, rhs_l)
    x_lg, x_lb = sol[..., :G], sol[..., G]
    s_diag = a_gg - a_gl @ x_lg  # (F, G, G)
    s_rhs = b[:, :G] - (a_gl @ x_lb[..., None])[..., 0]  # (F, G)
    big = np.zeros((f, G, f, G))
    k = np.arange(f)
    big[k, :, k, :] = s_diag
    if f > 1:
        big[k[:-1], :, k[:-1] + 1, :] = off1
        big[k[:-1] + 1, :, k[:-1], :] = off1.transpose(0, 2, 1)
    if f > 2:
        big[k[:-2], :, k[:-2] + 2, :] = off2
        big[k[:-2] + 2, :, k[:-2], :] = off2.transpose(0, 2, 1)
    h_g = np.linalg.solve(big.reshape(f * G, f * G), s_rhs.ravel()).reshape(f, G)
    h_l = x_lb - (x_lg @ h_g[..., None])[..., 0]
    out: FloatArray = np.concatenate([h_g, h_l], axis=1).ravel()
    return out


def robust_cost(x: npt.ArrayLike, problem: WindowProblem, robust_scale_px: float | None = 12.0) -> float:
    """The robust eq. 1 objective that both solvers of :func:`fit_window` minimise.

    ``0.5 Σ_kp s_kp² c² log(1 + e_kp² / c²) + 0.5 |r_dir|² + 0.5 |r_acc|² + 0.5 |r_prior|²`` with e the pixel
    error, s the reprojection scale of :func:`residuals` and c = ``robust_scale_px``; None gives the plain
    ``0.5 |residuals(x)|²``. Its stationary points are the fixed points of the IRLS reweighting.

    Args:
        x: (F * 75,) parameters.
        problem: the window.
        robust_scale_px: Cauchy scale c, pixels, or None.

    Returns:
        The cost (unitless).
    """
    st = _structure(problem)
    return _cost(_state(np.asarray(x, dtype=np.float64), problem, st), st, robust_scale_px)


class LMSettings(NamedTuple):
    """Stopping and damping settings of the ``solver="lm"`` path of :func:`fit_window`.

    Attributes:
        max_iterations: linearisations per phase (plain, then robust).
        ftol: stop when an accepted step lowers the cost by less than ``ftol`` times the cost.
        xtol: stop when the step is below ``xtol (|x| + xtol)``.
        gtol: stop when ``max |g|`` falls below this.
        damping0: initial λ, relative to H's (running maximum) diagonal.
        warmup_ftol: ``ftol`` of the plain least-squares phase when a robust phase follows.
        damping: ``"identity"``: ``H + λ max(diag H) I`` (a spherical trust region in radians and metres, as
            scipy's TRF with unit ``x_scale``); ``"marquardt"``: ``H + λ diag(H)`` (running maximum).
    """

    max_iterations: int = 100
    ftol: float = 1e-8
    xtol: float = 1e-8
    gtol: float = 1e-10
    damping0: float = 1e-3
    warmup_ftol: float = 1e-3
    damping: Literal["identity", "marquardt"] = "identity"


def _lm(
    problem: WindowProblem,
    x0: FloatArray,
    st: _Structure,
    scale_px: float | None,
    settings: LMSettings,
    bounds: tuple[FloatArray, FloatArray] | None = None,
) -> tuple[FloatArray, int, bool]:
    """Levenberg-Marquardt with Nielsen's damping update; returns x, evaluations, converged.

    With ``bounds``, each trial point is projected onto the box (a projected LM step); the gain ratio
    uses the projected step.
    """
    x = x0.copy()
    state = _state(x, problem, st)
    cost = _cost(state, st, scale_px)
    n_eval = 1
    lam = settings.damping0
    nu = 2.0
    dmax = np.zeros(x.size)
    idx = np.arange(D)
    for _ in range(settings.max_iterations):
        w = _cauchy_weights(state, scale_px)
        eq = _normal_equations(state, problem, st, w)
        g = eq.gradient
        if np.max(np.abs(g)) < settings.gtol:
            return x, n_eval, True
        dmax = np.maximum(dmax, eq.diag[:, idx, idx].ravel())
        if settings.damping == "marquardt":
            scale = np.maximum(dmax, 1e-9 * max(float(dmax.max()), 1e-12))
        else:
            scale = np.full(x.size, max(float(dmax.max()), 1e-12))
        while True:
            diag = eq.diag.copy()
            diag[:, idx, idx] += lam * scale.reshape(-1, D)
            try:
                h = solve_normal_equations(diag, eq.off1, eq.off2, -g)
            except np.linalg.LinAlgError:
                lam *= nu
                nu *= 2.0
                continue
            x_new = x + h
            if bounds is not None:  # projected step: joint limits hold at every iterate
                x_new = np.clip(x_new, bounds[0], bounds[1])
                h = x_new - x
            state_new = _state(x_new, problem, st)
            cost_new = _cost(state_new, st, scale_px)
            n_eval += 1
            predicted = 0.5 * float(h @ (lam * scale * h - g))
            rho = (cost - cost_new) / predicted if predicted > 0 else -1.0
            if rho > 0:
                small_step = np.linalg.norm(h) <= settings.xtol * (np.linalg.norm(x) + settings.xtol)
                small_gain = cost - cost_new <= settings.ftol * cost
                x, state, cost = x_new, state_new, cost_new
                lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
                if small_step or small_gain:
                    return x, n_eval, True
                break
            lam *= nu
            nu *= 2.0
            if lam > 1e16:
                return x, n_eval, True
    return x, n_eval, False


def _frame_costs(state: _State, st: _Structure, scale_px: float | None) -> FloatArray:
    """(F,) per-frame objective without the smoothness term (the frames are independent without it)."""
    e2 = np.sum(state.err_px**2, axis=-1)
    if scale_px is None:
        rep = np.sum(st.base_rep**2 * e2, axis=1)
    else:
        rep = np.sum(st.base_rep**2 * scale_px**2 * np.log1p(e2 / scale_px**2), axis=1)
    rest = np.sum(state.r_dir**2, axis=(1, 2)) + np.sum(state.r_pri**2, axis=1)
    out: FloatArray = 0.5 * (rep + rest)
    return out


def _lm_frames(
    problem: WindowProblem,
    x0: FloatArray,
    st: _Structure,
    scale_px: float | None,
    settings: LMSettings,
    bounds: tuple[FloatArray, FloatArray] | None,
) -> tuple[FloatArray, int, npt.NDArray[np.bool_]]:
    """Levenberg-Marquardt on every frame at once, each with its own damping (no smoothness term).

    Without the temporal term the normal equations are block diagonal, so every frame is an independent
    75-parameter problem; all of them are linearised and solved together (batched Cholesky), and each
    frame accepts or rejects its own step. Returns x, linearisations, and which frames converged.
    """
    f = problem.n_frames
    x = x0.reshape(f, D).copy()
    state = _state(x.ravel(), problem, st)
    cost = _frame_costs(state, st, scale_px)
    lam = np.full(f, settings.damping0)
    nu = np.full(f, 2.0)
    dmax = np.zeros((f, D))
    done = np.zeros(f, dtype=bool)
    idx = np.arange(D)
    n_lin = 0
    lo = hi = None
    if bounds is not None:
        lo, hi = bounds[0].reshape(f, D), bounds[1].reshape(f, D)
    for _ in range(settings.max_iterations):
        if done.all():
            break
        n_lin += 1
        w = _cauchy_weights(state, scale_px)
        eq = _normal_equations(state, problem, st, w)
        g = eq.gradient.reshape(f, D)
        done |= np.max(np.abs(g), axis=1) < settings.gtol
        dmax = np.maximum(dmax, eq.diag[:, idx, idx])
        if settings.damping == "marquardt":
            scale = np.maximum(dmax, 1e-9 * np.maximum(dmax.max(axis=1, keepdims=True), 1e-12))
        else:
            scale = np.broadcast_to(np.maximum(dmax.max(axis=1, keepdims=True), 1e-12), (f, D))
        # Up to a few damping increases per linearisation, all frames together.
        pending = ~done
        for _inner in range(8):
            if not pending.any():
                break
            a = eq.diag[pending].copy()
            a[:, idx, idx] += lam[pending, None] * scale[pending]
            try:
                h = np.linalg.solve(a, -g[pending][..., None])[..., 0]
            except np.linalg.LinAlgError:
                lam[pending] *= nu[pending]
                nu[pending] *= 2.0
                continue
            x_new = x.copy()
            x_new[pending] += h
            if lo is not None and hi is not None:
                x_new = np.clip(x_new, lo, hi)
            hh = (x_new - x)[pending]
            state_new = _state(x_new.ravel(), problem, st)
            cost_new = _frame_costs(state_new, st, scale_px)
            pred = 0.5 * np.sum(hh * (lam[pending, None] * scale[pending] * hh - g[pending]), axis=1)
            gain = cost[pending] - cost_new[pending]
            rho = np.where(pred > 0, gain / np.where(pred > 0, pred, 1.0), -1.0)
            ok = rho > 0
            rows = np.nonzero(pending)[0]
            acc = rows[ok]
            if acc.size:
                small_step = np.linalg.norm(hh[ok], axis=1) <= settings.xtol * (
                    np.linalg.norm(x[acc], axis=1) + settings.xtol
                )
                small_gain = gain[ok] <= settings.ftol * cost[acc]
                x[acc] = x_new[acc]
                cost[acc] = cost_new[acc]
                lam[acc] *= np.maximum(1.0 / 3.0, 1.0 - (2.0 * rho[ok] - 1.0) ** 3)
                nu[acc] = 2.0
                done[acc] |= small_step | small_gain
            rej = rows[~ok]
            lam[rej] *= nu[rej]
            nu[rej] *= 2.0
            done[rej] |= lam[rej] > 1e16
            pending = np.zeros(f, dtype=bool)
            pending[rej] = ~done[rej]
            state = _state(x.ravel(), problem, st) if acc.size else state
    return x.ravel(), n_lin, done


def initial_translation(problem: WindowProblem, pose: npt.ArrayLike) -> FloatArray:
    """Per-frame root translation that best reprojects the keypoints for a given pose (linear).

    With q = R (p + t) and u = f_x q_x / q_z + c_x, each weighted keypoint gives two equations linear in t.

    Args:
        problem: the window (its keypoints and weights are used).
        pose: (F, 24, 3) radians.

    Returns:
        (F, 3) float64 metres, body space; frames with fewer than 2 weighted keypoints get the mean
        of the others.
    """
    k = problem.k_matrix
    f = problem.n_frames
    fk = forward_kinematics(PARENTS, problem.rest_joints, pose)
    cam0 = attached_positions(fk, problem.points) @ R_CAM_FROM_BODY.T  # q with t = 0
    out = np.full((f, 3), np.nan)
    rc = R_CAM_FROM_BODY
    for i in range(f):
        w = problem.keypoint_weights[i]
        ok = w > 0
        if ok.sum() < 2:
            continue
        u = (problem.keypoints[i, ok, 0] - k[0, 2]) / k[0, 0]
        v = (problem.keypoints[i, ok, 1] - k[1, 2]) / k[1, 1]
        q = cam0[i, ok]
        # (q + R t)_x - u (q + R t)_z = 0 ;  (q + R t)_y - v (q + R t)_z = 0
        a_x = rc[0][None, :] - u[:, None] * rc[2][None, :]
        a_y = rc[1][None, :] - v[:, None] * rc[2][None, :]
        rhs = np.concatenate([u * q[:, 2] - q[:, 0], v * q[:, 2] - q[:, 1]])
        sw = np.sqrt(np.concatenate([w[ok], w[ok]]))
        out[i] = np.linalg.lstsq(np.concatenate([a_x, a_y]) * sw[:, None], rhs * sw, rcond=None)[0]
    bad = np.isnan(out[:, 0])
    if bad.all():
        raise SolverInputError("no frame of the window has two or more weighted keypoints")
    out[bad] = np.nanmean(out, axis=0)
    return out


def fit_window(
    problem: WindowProblem,
    pose0: npt.ArrayLike,
    trans0: npt.ArrayLike,
    *,
    start: int = 0,
    irls_rounds: int = 2,
    robust_scale_px: float = 12.0,
    max_nfev: int = 50,
    solver: Literal["scipy", "lm"] = "lm",
    lm_settings: LMSettings | None = None,
) -> WindowResult:
    """Solve one window of eq. 1, with the reprojection term made robust by Cauchy weights.

    The Cauchy weight of a keypoint with pixel error e is ``1 / (1 + (e / robust_scale_px)²)``.

    Two solvers:
        * ``"scipy"``: scipy's trust-region least squares (TRF, LSMR) with the exact sparse Jacobian;
          a plain least-squares solve, then ``irls_rounds`` solves with the weights frozen at the previous
          solution (iteratively reweighted least squares).
        * ``"lm"``: Levenberg-Marquardt on the normal equations formed directly from the dense per-frame
          Jacobian blocks (:func:`normal_equations`) and solved by eliminating each frame's local
          parameters (:func:`solve_normal_equations`); a plain
          least-squares phase, then (when ``irls_rounds > 0``) a phase on the robust objective itself
          (:func:`robust_cost`) with the weights refreshed at every linearisation, so it converges to the
          IRLS fixed point rather than stopping after a set number of rounds.

    Args:
        problem: the window.
        pose0: (F, 24, 3) initial pose, radians.
        trans0: (F, 3) initial translation, metres.
        start: first frame of the window in the clip (reported back).
        irls_rounds: scipy: reweighting rounds after the first solve; lm: 0 for plain least squares, any
            other value for the robust phase.
        robust_scale_px: Cauchy scale, pixels.
        max_nfev: scipy: residual evaluations per round.
        solver: ``"lm"`` (the default: on a real 30-frame window it reached a lower cost in a quarter of
            scipy's time, see BENCHMARKS.md) or ``"scipy"``.
        lm_settings: stopping and damping settings of the lm solver (None for the defaults).

    Returns:
        WindowResult; its ``cost`` is :func:`robust_cost` at the solution (the plain cost when
        ``irls_rounds == 0``), comparable between the solvers.

    Raises:
        SolverInputError: bad shapes or an unknown solver.
    """
    problem.check()
    if solver not in ("scipy", "lm"):
        raise SolverInputError(f"unknown solver {solver!r}; available: 'scipy', 'lm'")
    x = pack(pose0, trans0)
    if x.size != problem.n_frames * D:
        raise SolverInputError(
            f"initial pose/translation give {x.size} parameters, expected {problem.n_frames * D}"
        )
    lo, hi = parameter_bounds(problem)
    # Start strictly inside the joint limits (scipy's bounded TRF needs a feasible start).
    x = np.clip(x, lo + 1e-6, hi - 1e-6)
    n_eval = 0
    status = SolveStatus.FAILED
    scale = robust_scale_px if irls_rounds > 0 else None
    if solver == "lm":
        st = _structure(problem)
        lm = lm_settings or LMSettings()
        warm = lm if scale is None else lm._replace(ftol=lm.warmup_ftol)
        box = (lo, hi) if problem.pose_bounds is not None else None
        x, n_eval, converged = _lm(problem, x, st, None, warm, box)
        if scale is not None:
            x, n2, converged = _lm(problem, x, st, scale, lm, box)
            n_eval += n2
        status = SolveStatus.CONVERGED if converged else SolveStatus.MAX_ITERATIONS
    else:
        prob = problem
        for _ in range(irls_rounds + 1):
            sol = least_squares(
                residuals,
                x,
                jac=jacobian,
                args=(prob,),
                method="trf",
                tr_solver="lsmr",
                bounds=(lo, hi),
                max_nfev=max_nfev,
                xtol=1e-8,
                ftol=1e-8,
            )
            x = sol.x
            n_eval += int(sol.nfev)
            status = SolveStatus.CONVERGED if sol.status > 0 else SolveStatus.MAX_ITERATIONS
            err = _pixel_errors(x, problem)
            prob = replace(problem, robust=1.0 / (1.0 + (err / robust_scale_px) ** 2))
    if not np.all(np.isfinite(x)):
        status = SolveStatus.FAILED
    pose, trans = unpack(x, problem.n_frames)
    err = _pixel_errors(x, problem)
    w = problem.keypoint_weights
    rms = float(np.sqrt(np.sum(w * err**2) / max(np.sum(w), 1e-12)))
    return WindowResult(start, pose, trans, rms, status, n_eval, robust_cost(x, problem, scale))


def fit_frames(
    problem: WindowProblem,
    pose0: npt.ArrayLike,
    trans0: npt.ArrayLike,
    *,
    start: int = 0,
    robust: bool = True,
    robust_scale_px: float = 12.0,
    lm_settings: LMSettings | None = None,
) -> WindowResult:
    """Eq. 1 without its temporal term: every frame fitted on its own, all frames in one batched solve.

    The same terms as :func:`fit_window` (robust reprojection, 3D directions, pose prior, joint limits) but
    no smoothness, so the problem splits into F independent 75-parameter problems that one batched
    Levenberg-Marquardt solves together (:func:`_lm_frames`): a plain phase, then the robust (Cauchy)
    objective. It is the fast start of the windowed solve, which then adds the temporal term.

    Args:
        problem: the frames (its smoothness weight is ignored).
        pose0: (F, 24, 3) initial pose, radians.
        trans0: (F, 3) initial translation, metres.
        start: first frame in the clip (reported back).
        robust: add the Cauchy phase.
        robust_scale_px: Cauchy scale, pixels.
        lm_settings: stopping and damping settings (None for the defaults).

    Returns:
        WindowResult; ``status`` is CONVERGED when every frame converged, ``n_evaluations`` counts
        batched linearisations, ``cost`` is :func:`robust_cost` of the frames without the smoothness term.

    Raises:
        SolverInputError: bad shapes.
    """
    problem.check()
    x = pack(pose0, trans0)
    if x.size != problem.n_frames * D:
        raise SolverInputError(
            f"initial pose/translation give {x.size} parameters, expected {problem.n_frames * D}"
        )
    lo, hi = parameter_bounds(problem)
    x = np.clip(x, lo + 1e-6, hi - 1e-6)
    st = replace(_structure(problem), s_acc=0.0)
    lm = lm_settings or LMSettings()
    box = (lo, hi) if problem.pose_bounds is not None else None
    scale = robust_scale_px if robust else None
    warm = lm if scale is None else lm._replace(ftol=lm.warmup_ftol)
    x, n_lin, done = _lm_frames(problem, x, st, None, warm, box)
    if scale is not None:
        x, n2, done = _lm_frames(problem, x, st, scale, lm, box)
        n_lin += n2
    status = SolveStatus.CONVERGED if done.all() else SolveStatus.MAX_ITERATIONS
    if not np.all(np.isfinite(x)):
        status = SolveStatus.FAILED
    pose, trans = unpack(x, problem.n_frames)
    err = _pixel_errors(x, problem)
    w = problem.keypoint_weights
    rms = float(np.sqrt(np.sum(w * err**2) / max(np.sum(w), 1e-12)))
    cost = float(np.sum(_frame_costs(_state(x, problem, st), st, scale)))
    return WindowResult(start, pose, trans, rms, status, n_lin, cost)


def _pixel_errors(x: npt.ArrayLike, problem: WindowProblem) -> FloatArray:
    """(F, P) reprojection error of each keypoint, pixels."""
    pose, trans = unpack(x, problem.n_frames)
    fk = forward_kinematics(PARENTS, problem.rest_joints, pose, trans)
    cam = attached_positions(fk, problem.points) @ R_CAM_FROM_BODY.T
    return np.asarray(
        np.linalg.norm(project(problem.k_matrix, cam) - problem.keypoints, axis=-1), dtype=np.float64
    )
