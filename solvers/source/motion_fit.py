"""Motion estimation in one camera (paper §3.2, eq. 1): a window of frames fitted to 2D keypoints.

No bpy. The problem (parameters, residual blocks, sparse Jacobian) is :mod:`.motion_problem`'s; this
module forms its Gauss-Newton normal equations directly from dense per-frame blocks and solves it.

Because only the global parameters are coupled in time, the normal equations are block diagonal in the 69
local parameters of each frame and pentadiagonal in the 6 global ones: the Levenberg-Marquardt core
(:func:`solvers.optim.lm.levenberg_marquardt`) solves each damped system by eliminating the local
parameters frame by frame (batched) and solving the small 6F × 6F banded system that remains
(:func:`solvers.optim.linalg.solve_schur`). Without the temporal term every frame is independent and the
batched core (:func:`solvers.optim.lm.batched_levenberg_marquardt`) solves all frames at once.

Given the global parameters, no residual couples the legs with the upper body (a joint's rotation does not
move a point sitting at that joint's centre), so each frame's local block splits into independent groups
(:func:`solvers.optim.linalg.block_groups`, found once per window from the points' ancestors and the
direction pairs), each eliminated on its own.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal, NamedTuple

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares

from ..arrays import FloatArray
from ..body.camera import R_CAM_FROM_BODY, project, project_jacobian
from ..body.kinematic_jacobian import AttachedPoints, ancestors, attached_positions, skew, so3_left_jacobian
from ..body.kinematics import FKResult, forward_kinematics
from ..body.skeleton import N_JOINTS, PARENTS
from ..errors import SolverInputError
from ..optim.linalg import BlockGroups, BlockLinearisation, block_groups, solve_frames, solve_schur
from ..optim.lm import (
    BatchResult,
    LMOptions,
    LMResult,
    SolveStatus,
    batched_levenberg_marquardt,
    levenberg_marquardt,
)
from ..optim.robust import cauchy_loss, cauchy_weights
from .motion_problem import (
    ROOT_JOINTS,
    D,
    G,
    WindowProblem,
    bone_lengths,
    jacobian,
    pack,
    parameter_bounds,
    pixel_errors,
    residuals,
    term_scales,
    unpack,
)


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
    pair_point: npt.NDArray[np.int64]  # (N,) attached point of each (point, moving ancestor joint) pair
    pair_joint: npt.NDArray[np.int64]  # (N,) the ancestor joint
    acc_coef: tuple[FloatArray, FloatArray]  # (F,), (F - 1,) smoothness coefficients of H[k, k], H[k, k+1]
    local_groups: BlockGroups  # independent groups of a frame's 69 local parameters (indices from 0)


def moving_pairs(points: AttachedPoints) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """The (point, joint) pairs where the joint's rotation moves the point.

    Every ancestor of the point's joint, and that joint itself unless the point sits at its centre (zero
    offset: its own rotation leaves it in place, the derivative is exactly zero).

    Args:
        points: P attached points.

    Returns:
        (N,) int64 point indices and (N,) int64 joint indices.
    """
    anc = ancestors(PARENTS)[points.joints].copy()  # (P, J)
    at_centre = np.all(points.offsets == 0.0, axis=1)
    anc[np.arange(points.joints.size)[at_centre], points.joints[at_centre]] = False
    pp, aa = np.nonzero(anc)
    return pp.astype(np.int64), aa.astype(np.int64)


def local_pattern(problem: WindowProblem) -> npt.NDArray[np.bool_]:
    """(69, 69) bool: where a frame's normal equations may be nonzero among its local parameters.

    From the residuals' dependencies: a point's reprojection on the joints of :func:`moving_pairs`, a
    direction pair's on both its points' joints; the prior adds the diagonal; the smoothness term touches
    only the global parameters.
    """
    pp, aa = moving_pairs(problem.points)
    dep = np.zeros((problem.points.joints.size, N_JOINTS), dtype=bool)
    dep[pp, aa] = True
    rows = np.concatenate([dep, dep[problem.bones[:, 0]] | dep[problem.bones[:, 1]]])  # (P + B, J)
    joints = (rows.T.astype(np.int64) @ rows.astype(np.int64)) > 0  # (J, J)
    full = np.kron(joints, np.ones((3, 3), dtype=bool)) | np.eye(3 * N_JOINTS, dtype=bool)
    local: npt.NDArray[np.bool_] = full[3:, 3:]  # drop ω_0 (global)
    return local


def _structure(problem: WindowProblem) -> _Structure:
    s_rep, s_dir, s_acc, s_pri = term_scales(problem)
    pp, aa = moving_pairs(problem.points)
    groups = block_groups(local_pattern(problem))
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
        inv_len=1.0 / bone_lengths(problem),
        pair_point=pp,
        pair_joint=aa,
        acc_coef=(a0, a1),
        local_groups=groups,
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
    return cauchy_weights(np.sum(state.err_px**2, axis=-1), scale_px)


def _cost(state: _State, st: _Structure, scale_px: float | None) -> float:
    """Objective ``0.5 Σ s² ρ(e²) + 0.5 |r_dir, r_acc, r_pri|²``, Cauchy ``ρ(s) = c² log(1 + s / c²)``."""
    e2 = np.sum(state.err_px**2, axis=-1)
    if scale_px is None:
        rep = float(np.sum(st.base_rep**2 * e2))
    else:
        rep = float(np.sum(cauchy_loss(st.base_rep**2, e2, scale_px)))
    rest = float(np.sum(state.r_dir**2) + np.sum(state.r_acc**2) + np.sum(state.r_pri**2))
    return 0.5 * (rep + rest)


def _point_jacobian_cam(state: _State, st: _Structure) -> FloatArray:
    """(F, P, 3, D) derivatives of the camera-frame points by each frame's parameters.

    ``R_CAM_FROM_BODY`` times :func:`point_jacobian`'s values, computed in the camera frame (a rotation
    keeps cross products: ``R (u × d) = (R u) × (R d)``) and only for the (point, moving joint) pairs.
    """
    f, n_p = state.pts.shape[:2]
    rot = state.fk.rotations
    parent_rot = np.concatenate([np.broadcast_to(np.eye(3), (f, 1, 3, 3)), rot[:, PARENTS[1:]]], axis=1)
    pp, aa = st.pair_point, st.pair_joint
    joints = np.unique(aa)
    # column i of axes[a] is ω_a,i's axis in the camera frame
    axes = np.zeros((f, N_JOINTS, 3, 3))
    axes[:, joints] = R_CAM_FROM_BODY @ (parent_rot[:, joints] @ so3_left_jacobian(state.pose[:, joints]))
    u = axes[:, aa]  # (F, N, 3, 3)
    d = state.cam[:, pp] - (state.fk.joints[:, aa] @ R_CAM_FROM_BODY.T)  # (F, N, 3) lever, camera frame
    # u_i × d for each column i, as (F, N, 3 xyz, 3 i)
    cr = np.empty_like(u)
    cr[:, :, 0] = u[:, :, 1] * d[:, :, 2, None] - u[:, :, 2] * d[:, :, 1, None]
    cr[:, :, 1] = u[:, :, 2] * d[:, :, 0, None] - u[:, :, 0] * d[:, :, 2, None]
    cr[:, :, 2] = u[:, :, 0] * d[:, :, 1, None] - u[:, :, 1] * d[:, :, 0, None]
    dcam = np.zeros((f, n_p, 3, D))
    dcam[..., :3] = R_CAM_FROM_BODY
    rot_cols = dcam[..., 3:].reshape(f, n_p, 3, N_JOINTS, 3)  # a view: (F, P, xyz, J, i)
    rot_cols[:, pp, :, aa, :] = cr.transpose(1, 0, 2, 3)
    return dcam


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
    dcam = _point_jacobian_cam(state, st)
    s_rep = st.base_rep * np.sqrt(w)  # (F, P)
    pj = project_jacobian(problem.k_matrix, state.cam) * s_rep[..., None, None]  # (F, P, 2, 3)
    a, b = problem.bones[:, 0], problem.bones[:, 1]
    n_b = a.size
    jac = np.empty((f, 2 * n_p + 3 * n_b, D))  # (F, R_k, D)
    np.matmul(pj, dcam, out=jac[:, : 2 * n_p].reshape(f, n_p, 2, D))
    j_dir = jac[:, 2 * n_p :].reshape(f, n_b, 3, D)  # a view
    np.multiply(dcam[:, b] - dcam[:, a], (st.inv_len[None, :] * st.s_dir)[..., None, None], out=j_dir)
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
    """Gauss-Newton normal equations of :func:`.motion_problem.residuals`, from dense per-frame blocks.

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


def robust_cost(x: npt.ArrayLike, problem: WindowProblem, robust_scale_px: float | None = 12.0) -> float:
    """The robust eq. 1 objective that both solvers of :func:`fit_window` minimise.

    ``0.5 Σ_kp s_kp² c² log(1 + e_kp² / c²) + 0.5 |r_dir|² + 0.5 |r_acc|² + 0.5 |r_prior|²`` with e the pixel
    error, s the reprojection scale of :func:`.motion_problem.residuals` and c = ``robust_scale_px``; None
    gives the plain ``0.5 |residuals(x)|²``. Its stationary points are the fixed points of the IRLS
    reweighting.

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


def _frame_costs(state: _State, st: _Structure, scale_px: float | None) -> FloatArray:
    """(F,) per-frame objective without the smoothness term (the frames are independent without it)."""
    e2 = np.sum(state.err_px**2, axis=-1)
    if scale_px is None:
        rep = np.sum(st.base_rep**2 * e2, axis=1)
    else:
        rep = np.sum(cauchy_loss(st.base_rep**2, e2, scale_px), axis=1)
    rest = np.sum(state.r_dir**2, axis=(1, 2)) + np.sum(state.r_pri**2, axis=1)
    out: FloatArray = 0.5 * (rep + rest)
    return out


def _options(settings: LMSettings) -> LMOptions:
    return LMOptions(
        max_iterations=settings.max_iterations,
        ftol=settings.ftol,
        xtol=settings.xtol,
        gtol=settings.gtol,
        damping0=settings.damping0,
        damping=settings.damping,
    )


class _WindowLinearisation(BlockLinearisation):
    """One window's normal equations for the LM core; damped systems solved by :func:`solve_schur`."""

    def __init__(self, eq: NormalEquations, groups: BlockGroups | None = None) -> None:
        super().__init__(eq.diag, eq.gradient)
        self.eq = eq
        self.groups = groups

    def solve(self, damping: FloatArray | float) -> FloatArray:
        return solve_schur(
            self.damped_blocks(damping), self.eq.off1, self.eq.off2, -self.gradient, G, self.groups
        )

    def predicted_decrease(self, step: FloatArray, damping: FloatArray | float) -> float:
        return 0.5 * float(step @ (damping * step - self.gradient))


@dataclass(frozen=True)
class _Fit:
    """One phase of the fit: the window, its structure, the Cauchy scale (None: plain), the joint limits."""

    problem: WindowProblem
    st: _Structure
    scale_px: float | None
    bounds: tuple[FloatArray, FloatArray] | None


class _WindowModel(_Fit):
    """Eq. 1 over one window for :func:`levenberg_marquardt` (Cauchy reprojection when ``scale_px``)."""

    def evaluate(self, x: FloatArray) -> tuple[_State, float]:
        state = _state(x, self.problem, self.st)
        return state, _cost(state, self.st, self.scale_px)

    def linearise(self, x: FloatArray, state: _State) -> _WindowLinearisation:
        w = _cauchy_weights(state, self.scale_px)
        return _WindowLinearisation(_normal_equations(state, self.problem, self.st, w), self.st.local_groups)

    def apply(self, x: FloatArray, step: FloatArray) -> tuple[FloatArray, FloatArray]:
        x_new = x + step
        if self.bounds is not None:  # projected step: joint limits hold at every iterate
            x_new = np.clip(x_new, self.bounds[0], self.bounds[1])
            step = x_new - x
        return x_new, step


class _FramesModel(_Fit):
    """Eq. 1 without its temporal term, one independent problem per frame, for the batched core."""

    def state(self, x: FloatArray) -> _State:
        return _state(x.ravel(), self.problem, self.st)

    def costs(self, state: _State) -> FloatArray:
        return _frame_costs(state, self.st, self.scale_px)

    def normal_equations(self, state: _State) -> tuple[FloatArray, FloatArray]:
        eq = _normal_equations(state, self.problem, self.st, _cauchy_weights(state, self.scale_px))
        return eq.diag, eq.gradient.reshape(-1, D)

    def project(self, x: FloatArray) -> FloatArray:
        if self.bounds is None:
            return x
        f = self.problem.n_frames
        out: FloatArray = np.clip(x, self.bounds[0].reshape(f, D), self.bounds[1].reshape(f, D))
        return out


def _solve_frames(
    problem: WindowProblem,
    x0: FloatArray,
    st: _Structure,
    scale_px: float | None,
    settings: LMSettings,
    bounds: tuple[FloatArray, FloatArray] | None,
) -> BatchResult:
    """Every frame's 75 parameters by the batched LM (no smoothness term: the frames are independent)."""
    model = _FramesModel(problem, st, scale_px, bounds)

    def solve(a: FloatArray, rhs: FloatArray) -> FloatArray:
        return solve_frames(a, rhs, G, st.local_groups)

    return batched_levenberg_marquardt(
        model, x0.reshape(problem.n_frames, D), _options(settings), solve=solve
    )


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
    w = problem.keypoint_weights
    good = np.count_nonzero(w > 0, axis=1) >= 2
    kp = np.where((w > 0)[..., None], problem.keypoints, 0.0)  # unweighted keypoints may be anything
    u = (kp[..., 0] - k[0, 2]) / k[0, 0]  # (F, P)
    v = (kp[..., 1] - k[1, 2]) / k[1, 1]
    # (q + R t)_x - u (q + R t)_z = 0 ;  (q + R t)_y - v (q + R t)_z = 0, weighted least squares per frame
    a = np.stack([rc[0] - u[..., None] * rc[2], rc[1] - v[..., None] * rc[2]], axis=2)  # (F, P, 2, 3)
    rhs = np.stack([u * cam0[..., 2] - cam0[..., 0], v * cam0[..., 2] - cam0[..., 1]], axis=2)  # (F, P, 2)
    aw = a * w[..., None, None]
    ata = np.einsum("fpri,fprj->fij", aw, a)[good]
    atb = np.einsum("fpri,fpr->fi", aw, rhs)[good]
    cond_ok = np.linalg.cond(ata) < 1e10 if ata.size else np.ones(0, dtype=bool)
    if np.all(cond_ok):
        out[good] = np.linalg.solve(ata, atb[..., None])[..., 0]
    else:  # a nearly degenerate frame: the minimum-norm least-squares solution of each frame
        out[good] = np.einsum("fij,fj->fi", np.linalg.pinv(ata), atb)
    bad = np.isnan(out[:, 0])
    if bad.all():
        raise SolverInputError("no frame of the window has two or more weighted keypoints")
    out[bad] = np.nanmean(out, axis=0)
    return out


def _start(
    problem: WindowProblem, pose0: npt.ArrayLike, trans0: npt.ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The packed start (F * 75,) strictly inside the parameter bounds, and the bounds (lo, hi).

    Strictly inside: scipy's bounded TRF needs a feasible start.

    Raises:
        SolverInputError: the pose and translation do not match the window's frames.
    """
    x = pack(pose0, trans0)
    if x.size != problem.n_frames * D:
        raise SolverInputError(
            f"initial pose/translation give {x.size} parameters, expected {problem.n_frames * D}"
        )
    lo, hi = parameter_bounds(problem)
    return np.clip(x, lo + 1e-6, hi - 1e-6), lo, hi


def _result(
    problem: WindowProblem, x: FloatArray, start: int, status: SolveStatus, n_evaluations: int, cost: float
) -> WindowResult:
    """The WindowResult of the solved (F * 75,) x: pose, translation and weighted keypoint RMS (px).

    The status is FAILED, whatever the solver said, when x is not finite.
    """
    if not np.all(np.isfinite(x)):
        status = SolveStatus.FAILED
    pose, trans = unpack(x, problem.n_frames)
    err = pixel_errors(x, problem)
    w = problem.keypoint_weights
    rms = float(np.sqrt(np.sum(w * err**2) / max(np.sum(w), 1e-12)))
    return WindowResult(start, pose, trans, rms, status, n_evaluations, cost)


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
          parameters (:func:`solvers.optim.linalg.solve_schur`); a plain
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
    x, lo, hi = _start(problem, pose0, trans0)
    n_eval = 0
    status = SolveStatus.FAILED
    scale = robust_scale_px if irls_rounds > 0 else None
    if solver == "lm":
        st = _structure(problem)
        lm = lm_settings or LMSettings()
        warm = lm if scale is None else lm._replace(ftol=lm.warmup_ftol)
        box = (lo, hi) if problem.pose_bounds is not None else None
        res: LMResult = levenberg_marquardt(_WindowModel(problem, st, None, box), x, _options(warm))
        if scale is not None:
            n_warm = res.n_evaluations
            res = levenberg_marquardt(_WindowModel(problem, st, scale, box), res.x, _options(lm))
            res = replace(res, n_evaluations=n_warm + res.n_evaluations)
        x, n_eval, status = res.x, res.n_evaluations, res.status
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
            err = pixel_errors(x, problem)
            prob = replace(problem, robust=1.0 / (1.0 + (err / robust_scale_px) ** 2))
    return _result(problem, x, start, status, n_eval, robust_cost(x, problem, scale))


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
    Levenberg-Marquardt solves together (:func:`solvers.optim.lm.batched_levenberg_marquardt`): a plain
    phase, then the robust (Cauchy)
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
        WindowResult; ``status`` (of the last phase) is CONVERGED when every frame converged, STALLED when
        the others converged but some frame's damping ran away, else MAX_ITERATIONS; ``n_evaluations`` counts
        batched linearisations, ``cost`` is :func:`robust_cost` of the frames without the smoothness term.

    Raises:
        SolverInputError: bad shapes.
    """
    problem.check()
    x, lo, hi = _start(problem, pose0, trans0)
    st = replace(_structure(problem), s_acc=0.0)
    lm = lm_settings or LMSettings()
    box = (lo, hi) if problem.pose_bounds is not None else None
    scale = robust_scale_px if robust else None
    warm = lm if scale is None else lm._replace(ftol=lm.warmup_ftol)
    res = _solve_frames(problem, x, st, None, warm, box)
    n_lin = res.n_linearisations
    if scale is not None:
        res = _solve_frames(problem, res.x.ravel(), st, scale, lm, box)
        n_lin += res.n_linearisations
    x = res.x.ravel()
    cost = float(np.sum(_frame_costs(_state(x, problem, st), st, scale)))
    return _result(problem, x, start, res.status, n_lin, cost)
