"""Eq. 1's window problem (paper §3.2): its parameters, residuals and exact sparse Jacobian.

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
The solvers are in :mod:`.motion_fit`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

from ..arrays import FloatArray
from ..body.camera import R_CAM_FROM_BODY, project, project_jacobian
from ..body.kinematic_jacobian import AttachedPoints, ancestors, attached_positions, point_jacobian
from ..body.kinematics import forward_kinematics
from ..body.skeleton import JOINT_NAMES, N_JOINTS, PARENTS
from ..errors import SolverInputError

D = 3 + 3 * N_JOINTS
G = 6  # global parameters per frame: root translation and root rotation

#: Joint centres carried by the root alone (pelvis, hips, spine1): the smoothness term's points.
ROOT_JOINTS: tuple[int, ...] = (0, 1, 2, 3)
ROOT_POINTS = AttachedPoints.joint_centres(ROOT_JOINTS, tuple(JOINT_NAMES[j] for j in ROOT_JOINTS))


@dataclass(frozen=True)
class FitWeights:
    """Term weights of eq. 1 (λ's) and the scales that make residuals unitless."""

    reprojection: float = 1.0
    direction: float = 16.0  # the best of the direction weight sweep in BENCHMARKS.md
    smoothness: float = 1.0
    pose_prior: float = 0.01
    sigma_px: float = 4.0  # pixels: the keypoint noise a unit residual stands for
    sigma_acc: float = 0.001  # metres per frame², on the root-carried joints (sweep: BENCHMARKS.md)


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
    """(F, 24, 3) pose and (F, 3) translation -> (F * 75,) parameter vector, frame-major.

    The same layout serves the retarget's corrections (:mod:`solvers.retarget.spacetime_window`): pose is
    then the (F, 24, 3) correction e, radians, and trans the target root translation, metres.
    """
    p = np.asarray(pose, dtype=np.float64)
    t = np.asarray(trans, dtype=np.float64)
    return np.concatenate([t, p.reshape(p.shape[0], -1)], axis=1).ravel()


def unpack(x: npt.ArrayLike, n_frames: int) -> tuple[FloatArray, FloatArray]:
    """(F * 75,) parameter vector -> (F, 24, 3) pose (or correction e), radians; (F, 3) translation, m."""
    a = np.asarray(x, dtype=np.float64).reshape(n_frames, D)
    return a[:, 3:].reshape(n_frames, N_JOINTS, 3), a[:, :3]


def term_scales(problem: WindowProblem) -> tuple[FloatArray, FloatArray, float, float]:
    """Residual scales: reprojection (F, P) and directions (F, B) per row, smoothness and prior scalars."""
    w = problem.weights
    robust = problem.robust if problem.robust is not None else np.ones_like(problem.keypoint_weights)
    s_rep = np.sqrt(problem.keypoint_weights * robust * w.reprojection) / w.sigma_px  # (F, P)
    s_dir = np.sqrt(problem.direction_weights * w.direction)  # (F, B)
    return s_rep, s_dir, float(np.sqrt(w.smoothness) / w.sigma_acc), float(np.sqrt(w.pose_prior))


def bone_lengths(problem: WindowProblem) -> FloatArray:
    """(B,) float64 rest length of each direction pair, metres.

    Raises:
        SolverInputError: a pair joins two points at the same rest position.
    """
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
    s_rep, s_dir, s_acc, s_pri = term_scales(problem)
    r_rep = (project(problem.k_matrix, cam) - problem.keypoints) * s_rep[..., None]
    a, b = problem.bones[:, 0], problem.bones[:, 1]
    r_dir = ((cam[:, b] - cam[:, a]) / bone_lengths(problem)[:, None] - problem.directions) * s_dir[..., None]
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
    s_pri = term_scales(problem)[3]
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
    s_rep, s_dir, s_acc, _ = term_scales(problem)
    j_rep = (
        np.einsum("fpab,fpbd->fpad", project_jacobian(problem.k_matrix, cam), dcam) * s_rep[..., None, None]
    )
    a, b = problem.bones[:, 0], problem.bones[:, 1]
    j_dir = (dcam[:, b] - dcam[:, a]) / bone_lengths(problem)[None, :, None, None] * s_dir[..., None, None]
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


def pixel_errors(x: npt.ArrayLike, problem: WindowProblem) -> FloatArray:
    """(F, P) reprojection error of each keypoint, pixels."""
    pose, trans = unpack(x, problem.n_frames)
    fk = forward_kinematics(PARENTS, problem.rest_joints, pose, trans)
    cam = attached_positions(fk, problem.points) @ R_CAM_FROM_BODY.T
    return np.asarray(
        np.linalg.norm(project(problem.k_matrix, cam) - problem.keypoints, axis=-1), dtype=np.float64
    )
