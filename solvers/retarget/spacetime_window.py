"""One window of eq. 6 (paper §3.4): its parameters, residuals, Jacobian, normal equations and solve.

No bpy. Body space: metres, Y up (SMPL's canonical frame). Both bodies are SMPL 24-joint skeletons
(:data:`solvers.body.skeleton.PARENTS`) given by their rest joints; a pose is one axis-angle vector per joint
(radians, in the parent joint's frame) plus a root translation (metres, body space), as in kinematics.py.

Unknowns of a window of n frames: per frame k the additive correction ``e_k = θ^t_k − θ^s_k`` (24 × 3
radians, on the axis-angle vectors) and the target root translation ``t^t_k`` (3, metres). One frame's
parameters are ordered ``x_k = (t^t_k (3), e_k,0 (3), …, e_k,23 (3))``, D = 75, the order of
kinematic_jacobian.py; a window's vector is ``(x_0, …, x_{n−1})``, n·75 long.

Energy (eq. 6), ``E = α1 C_P + α2 C_R + α3 Σ_k e_kᵀ W e_k = |r|²``, with residual blocks in this order:
    1. displacements (eq. 4), (n − 1, 24, 3): ``sqrt(α1 W_P[j]) (ΔP^t_k,j − s ΔP^s_k,j)`` with
       ``ΔP_k = FK(θ_{k+1}) − FK(θ_k)`` the per-frame 3D joint displacements and s the target/source leg
       ratio (hip-to-ankle chain length; 1 with ``scale_displacements=False``);
    2. continuity, (24, 3), windows after the first only: the same displacement residual between the
       previous window's committed frame just before this window and this window's first frame;
    3. anchor, (3,), first window only: ``sqrt(anchor) (t^t_0 − t^naive_0)``. Eq. 4-6 see only
       displacements, so without constraints a uniform shift of the whole motion costs nothing; this tiny
       term removes that null space (it is zero at the naive start);
    4. constraints (eq. 5), (Σ_c frames_c, 3): ``sqrt(α2 w_c W_R[j_c]) (FK(θ^t_k)_{j_c} − target_c(k))``;
    5. regulariser, (n, 24, 3): ``sqrt(α3 W[j]) e_k,j``.
W_P, W_R and W are diagonal with one weight per joint, ``1 / (1 + depth)`` where depth is the joint's
number of ancestors (pelvis 1, hips 1/2, knees 1/3, …, hands 1/9): the trunk's displacements count more
than the hands', and corrections are cheapest at the extremities.

Only consecutive frames are coupled, so the normal equations ``JᵀJ`` are block tridiagonal (75 × 75
blocks); the default solver ("lm") is the Levenberg-Marquardt core (:mod:`solvers.optim.lm`) on them,
formed from batched dense per-frame products (:func:`normal_equations`), reduced to the 60 parameters per
frame that move a joint (the five leaf joints' corrections stay at their optimum, 0) and solved by block
Cholesky, frame by frame (:func:`solvers.optim.linalg.solve_block_tridiagonal`). The clip-level solve
(windows, constraints, stitching) is :mod:`.spacetime`'s.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal, NamedTuple

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
from scipy.optimize import least_squares

from ..arrays import FloatArray
from ..body.kinematic_jacobian import AttachedPoints, ancestors, point_jacobian
from ..body.kinematics import forward_kinematics
from ..body.skeleton import JOINT_NAMES, N_JOINTS, PARENTS
from ..errors import SolverInputError
from ..optim.linalg import BlockLinearisation, solve_block_tridiagonal
from ..optim.lm import LMOptions, SolveStatus, levenberg_marquardt
from ..source.motion_problem import unpack

D = 3 + 3 * N_JOINTS
_ALL_JOINTS = AttachedPoints.joint_centres(np.arange(N_JOINTS), JOINT_NAMES)
SolverName = Literal["lm", "scipy", "scipy-fd"]


def joint_depths() -> npt.NDArray[np.int64]:
    """(24,) int64, the number of ancestors of each SMPL joint (pelvis 0, hands 8)."""
    depth = np.zeros(N_JOINTS, dtype=np.int64)
    for j in range(1, N_JOINTS):
        depth[j] = depth[PARENTS[j]] + 1
    return depth


def joint_weights() -> FloatArray:
    """(24,) float64, the diagonal of W_P, W_R and W: ``1 / (1 + depth)``, unitless."""
    out: FloatArray = 1.0 / (1.0 + joint_depths().astype(np.float64))
    return out


@dataclass(frozen=True)
class RetargetWeights:
    """Term weights of eq. 6 (unitless multipliers of m², m² and rad² terms).

    Attributes:
        displacement: α1, on the joint-displacement term C_P (eq. 4).
        constraint: α2, on the constraint term C_R (eq. 5).
        regularisation: α3, on ``Σ_k e_kᵀ W e_k``.
        anchor: weight of the first window's root-translation anchor (see the module docstring); tiny,
            it only removes the uniform-shift null space.
    """

    displacement: float = 10.0
    constraint: float = 5.0
    regularisation: float = 1.0
    anchor: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("displacement", "constraint", "regularisation", "anchor"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0.0):
                raise SolverInputError(f"weight '{name}' must be a finite number >= 0, got {v}")


@dataclass(frozen=True)
class WindowReport:
    """How one window's solve went.

    Attributes:
        start: first clip frame of the window.
        stop: one past its last clip frame.
        status: how the solve ended.
        iterations: lm: linearisations; scipy: Jacobian evaluations.
        n_evaluations: residual evaluations (scipy-fd: without those inside the finite differences).
        initial_cost: eq. 6 energy ``|r|²`` at the warm start (twice scipy's ``cost``).
        final_cost: eq. 6 energy at the solution.
        solve_s: wall-clock seconds of the solve.
    """

    start: int
    stop: int
    status: SolveStatus
    iterations: int
    n_evaluations: int
    initial_cost: float
    final_cost: float
    solve_s: float


# --------------------------------------------------------------------------------------------------
# Window problem: residuals, Jacobian, sparsity
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class WindowProblem:
    """One window of n frames of eq. 6 (targets already resolved to body-space points).

    Attributes:
        target_rest: (24, 3) float64 metres, body space, target rest joints (β^t).
        source_pose: (n, 24, 3) float64 radians, θ^s of the window's frames.
        source_steps: (n - 1, 24, 3) float64 metres, body space, ``s ΔP^s_k`` (scaled source displacements).
        constraint_frames: (C,) int64 window-local frame of each constraint row triple.
        constraint_joints: (C,) int64 joint of each.
        constraint_targets: (C, 3) float64 metres, body space, target position of each.
        constraint_scales: (C,) float64, ``sqrt(α2 w_c W_R[j])``.
        weights: term weights.
        continuity_target: (24, 3) float64 metres, body space, where the first frame's joints should be:
            the committed previous frame plus the scaled source displacement; None for no continuity row.
        anchor_trans: (3,) float64 metres, body space, the anchor of the first frame's root translation;
            None for no anchor.
    """

    target_rest: FloatArray
    source_pose: FloatArray
    source_steps: FloatArray
    constraint_frames: npt.NDArray[np.int64]
    constraint_joints: npt.NDArray[np.int64]
    constraint_targets: FloatArray
    constraint_scales: FloatArray
    weights: RetargetWeights = field(default_factory=RetargetWeights)
    continuity_target: FloatArray | None = None
    anchor_trans: FloatArray | None = None

    @property
    def n_frames(self) -> int:
        """Frames in the window, n."""
        return int(self.source_pose.shape[0])

    @property
    def n_params(self) -> int:
        """Parameters of the window, n · 75."""
        return self.n_frames * D

    def check(self) -> None:
        """Validate shapes.

        Raises:
            SolverInputError: names the array and the expected shape.
        """
        n = self.n_frames
        c = self.constraint_frames.shape[0]
        expect: dict[str, tuple[npt.NDArray[np.generic] | None, tuple[int, ...]]] = {
            "target_rest": (self.target_rest, (N_JOINTS, 3)),
            "source_pose": (self.source_pose, (n, N_JOINTS, 3)),
            "source_steps": (self.source_steps, (max(n - 1, 0), N_JOINTS, 3)),
            "constraint_joints": (self.constraint_joints, (c,)),
            "constraint_targets": (self.constraint_targets, (c, 3)),
            "constraint_scales": (self.constraint_scales, (c,)),
            "continuity_target": (self.continuity_target, (N_JOINTS, 3)),
            "anchor_trans": (self.anchor_trans, (3,)),
        }
        if n < 1:
            raise SolverInputError("a window needs at least one frame")
        for name, (arr, shape) in expect.items():
            if arr is not None and arr.shape != shape:
                raise SolverInputError(f"{name} has shape {arr.shape}, expected {shape}")
        if c and (self.constraint_frames.min() < 0 or self.constraint_frames.max() >= n):
            raise SolverInputError(f"constraint rows must lie on window frames 0-{n - 1}")

    @cached_property
    def _scales(self) -> tuple[FloatArray, FloatArray, float]:
        w = joint_weights()
        return (
            np.sqrt(self.weights.displacement * w),
            np.sqrt(self.weights.regularisation * w),
            float(np.sqrt(self.weights.anchor)),
        )

    @cached_property
    def _pattern(self) -> _Pattern:
        return _build_pattern(self)


def _joints(x: npt.ArrayLike, problem: WindowProblem) -> tuple[FloatArray, FloatArray, FloatArray]:
    """θ^t (n, 24, 3), e (n, 24, 3) and target joint positions (n, 24, 3) of a parameter vector."""
    e, t = unpack(x, problem.n_frames)
    theta = problem.source_pose + e
    return theta, e, forward_kinematics(PARENTS, problem.target_rest, theta, t).joints


def residuals(x: npt.ArrayLike, problem: WindowProblem) -> FloatArray:
    """Stacked residuals of eq. 6 for one window (blocks as in the module docstring).

    Args:
        x: (n · 75,) parameters (t^t_k, e_k) per frame.
        problem: the window.

    Returns:
        (R,) float64; ``|r|²`` is the eq. 6 energy.
    """
    xx = np.asarray(x, dtype=np.float64)
    _, e, pos = _joints(xx, problem)
    s_p, s_w, s_a = problem._scales
    parts = [((pos[1:] - pos[:-1] - problem.source_steps) * s_p[:, None]).ravel()]
    if problem.continuity_target is not None:
        parts.append(((pos[0] - problem.continuity_target) * s_p[:, None]).ravel())
    if problem.anchor_trans is not None:
        parts.append((xx[:3] - problem.anchor_trans) * s_a)
    cf, cj = problem.constraint_frames, problem.constraint_joints
    parts.append(((pos[cf, cj] - problem.constraint_targets) * problem.constraint_scales[:, None]).ravel())
    parts.append((e * s_w[:, None]).ravel())
    return np.concatenate(parts)


@dataclass(frozen=True)
class _Pattern:
    """Sparse structure of the window Jacobian, built once per problem.

    ``data = concat(blocks.ravel()[gather] * coef, constant)[order]`` fills a CSR matrix with
    ``indices`` / ``indptr``; ``blocks`` is the (n, 24, 3, 75) point Jacobian of all joints.
    """

    gather: npt.NDArray[np.int64]
    coef: FloatArray
    constant: FloatArray
    order: npt.NDArray[np.int64]
    indices: npt.NDArray[np.int32]
    indptr: npt.NDArray[np.int32]
    shape: tuple[int, int]


def _build_pattern(problem: WindowProblem) -> _Pattern:
    n = problem.n_frames
    s_p, s_w, s_a = problem._scales
    anc = ancestors(PARENTS)  # (J, J): [j, a] a is j or an ancestor
    mask = np.concatenate([np.ones((N_JOINTS, 3), dtype=bool), np.repeat(anc, 3, axis=1)], axis=1)  # (J, D)
    jc, dd = np.nonzero(np.repeat(mask, 3, axis=0))  # entries of one frame: row jc = 3 j + c, column dd
    jc = jc.astype(np.int64)
    dd = dd.astype(np.int64)
    rows: list[npt.NDArray[np.int64]] = []
    cols: list[npt.NDArray[np.int64]] = []
    gather: list[npt.NDArray[np.int64]] = []
    coef: list[FloatArray] = []

    def frame_block(row0: npt.NDArray[np.int64], frame: npt.NDArray[np.int64], sign: float) -> None:
        """Rows ``row0[i] + jc`` take the point Jacobian of ``frame[i]``, scaled by sign · s_p."""
        rows.append((row0[:, None] + jc[None, :]).ravel())
        cols.append((frame[:, None] * D + dd[None, :]).ravel())
        gather.append(((frame[:, None] * 3 * N_JOINTS + jc[None, :]) * D + dd[None, :]).ravel())
        coef.append(np.broadcast_to(sign * s_p[jc // 3], (frame.size, jc.size)).ravel())

    n_row = 3 * N_JOINTS
    if n > 1:  # 1. displacements
        k = np.arange(n - 1, dtype=np.int64)
        frame_block(k * n_row, k + 1, 1.0)
        frame_block(k * n_row, k, -1.0)
    offset = (n - 1) * n_row
    if problem.continuity_target is not None:  # 2.
        frame_block(np.array([offset]), np.array([0], dtype=np.int64), 1.0)
        offset += n_row
    const_rows: list[npt.NDArray[np.int64]] = []
    const_cols: list[npt.NDArray[np.int64]] = []
    const_vals: list[FloatArray] = []
    if problem.anchor_trans is not None:  # 3.
        const_rows.append(offset + np.arange(3))
        const_cols.append(np.arange(3))
        const_vals.append(np.full(3, s_a))
        offset += 3
    # 4. constraints: rows 3i + c for the point Jacobian of joint j_i at frame f_i
    for i, (f, j) in enumerate(zip(problem.constraint_frames, problem.constraint_joints, strict=True)):
        sel = jc // 3 == j
        rows.append(offset + 3 * i + jc[sel] % 3)
        cols.append(int(f) * D + dd[sel])
        gather.append((int(f) * 3 * N_JOINTS + jc[sel]) * D + dd[sel])
        coef.append(np.full(int(sel.sum()), problem.constraint_scales[i]))
    offset += 3 * problem.constraint_frames.shape[0]
    # 5. regulariser: diagonal on the e columns
    n_reg = n * 3 * N_JOINTS
    const_rows.append(offset + np.arange(n_reg))
    const_cols.append((np.arange(n)[:, None] * D + 3 + np.arange(3 * N_JOINTS)[None, :]).ravel())
    const_vals.append(np.tile(np.repeat(s_w, 3), n))
    offset += n_reg
    all_rows = np.concatenate(rows + const_rows)
    all_cols = np.concatenate(cols + const_cols)
    # Sort the entries into CSR order once; every evaluation then only permutes its values.
    order = np.lexsort((all_cols, all_rows)).astype(np.int64)
    indptr = np.concatenate([[0], np.cumsum(np.bincount(all_rows, minlength=offset))])
    return _Pattern(
        gather=np.concatenate(gather) if gather else np.zeros(0, dtype=np.int64),
        coef=np.concatenate(coef) if coef else np.zeros(0),
        constant=np.concatenate(const_vals),
        order=order,
        indices=all_cols[order].astype(np.int32),
        indptr=indptr.astype(np.int32),
        shape=(offset, n * D),
    )


def _assemble(pattern: _Pattern, blocks: FloatArray | None) -> sp.csr_matrix:
    if blocks is None:
        data = np.ones(pattern.order.size)
    else:
        data = np.concatenate([blocks.ravel()[pattern.gather] * pattern.coef, pattern.constant])[
            pattern.order
        ]
    return sp.csr_matrix((data, pattern.indices, pattern.indptr), shape=pattern.shape)


def jacobian(x: npt.ArrayLike, problem: WindowProblem) -> sp.csr_matrix:
    """Exact sparse Jacobian of :func:`residuals`.

    ``θ^t = θ^s + e`` makes ``dθ^t / de`` the identity, so the derivative of the target joints by e is
    the FK point Jacobian at θ^t (:func:`solvers.body.kinematic_jacobian.point_jacobian`).

    Args:
        x: (n · 75,) parameters.
        problem: the window.

    Returns:
        (R, n · 75) float64 CSR; metres per metre (translation columns), metres per radian (e columns),
        scaled by the residual weights.
    """
    xx = np.asarray(x, dtype=np.float64)
    e, t = unpack(xx, problem.n_frames)
    theta = problem.source_pose + e
    fk = forward_kinematics(PARENTS, problem.target_rest, theta, t)
    return _assemble(problem._pattern, point_jacobian(PARENTS, theta, fk, _ALL_JOINTS))


def jacobian_sparsity(problem: WindowProblem) -> sp.csr_matrix:
    """(R, n · 75) float64 CSR with ones where :func:`jacobian` may be nonzero."""
    return _assemble(problem._pattern, None)


def energy(x: npt.ArrayLike, problem: WindowProblem) -> float:
    """Eq. 6 energy ``|r|²`` of one window (twice scipy's least-squares ``cost``)."""
    r = residuals(x, problem)
    return float(r @ r)


class BlockNormalEquations(NamedTuple):
    """Gauss-Newton normal equations ``H = JᵀJ``, ``g = Jᵀr`` of one window in block-tridiagonal form.

    Attributes:
        diag: (n, m, m) float64, ``H[k, k]`` (m = 75, or the columns kept by :func:`normal_equations`).
        off: (n − 1, m, m) float64, ``H[k, k + 1]`` (``H[k + 1, k]`` is its transpose).
        gradient: (n · m,) float64, ``Jᵀ r``.
        energy: ``|r|²`` at the linearisation point.
    """

    diag: FloatArray
    off: FloatArray
    gradient: FloatArray
    energy: float


def normal_equations(
    x: npt.ArrayLike, problem: WindowProblem, columns: npt.NDArray[np.bool_] | None = None
) -> BlockNormalEquations:
    """:class:`BlockNormalEquations` formed from the per-frame point Jacobians, without building J.

    Equal to ``J.T @ J`` and ``J.T @ r`` of :func:`jacobian` and :func:`residuals` (tested); the blocks
    come from batched dense products, which is several times faster than the sparse product.

    Args:
        x: (n · 75,) parameters.
        problem: the window.
        columns: (75,) bool, keep only these parameters of each frame (the blocks are then (m, m) and the
            gradient (n · m,)); None for all.
    """
    xx = np.asarray(x, dtype=np.float64)
    n = problem.n_frames
    e, t = unpack(xx, n)
    theta = problem.source_pose + e
    fk = forward_kinematics(PARENTS, problem.target_rest, theta, t)
    pos = fk.joints
    pj = point_jacobian(PARENTS, theta, fk, _ALL_JOINTS).reshape(n, 3 * N_JOINTS, D)  # (n, 72, 75)
    cols = np.ones(D, dtype=bool) if columns is None else np.asarray(columns, dtype=bool)
    if cols.shape != (D,) or not cols[:3].all():
        raise SolverInputError(f"columns must be ({D},) bool keeping the three translation columns")
    pj = pj[..., cols]
    dd = int(cols.sum())
    s_p, s_w, s_a = problem._scales
    sp_rows = np.repeat(s_p, 3)  # (72,)
    q = pj * sp_rows[None, :, None]  # (n, 72, 75)
    qt = q.transpose(0, 2, 1)
    m = qt @ q  # (n, 75, 75)
    diag = np.zeros((n, dd, dd))
    off = np.zeros((max(n - 1, 0), dd, dd))
    grad = np.zeros((n, dd))
    energy = 0.0
    if n > 1:
        r = ((pos[1:] - pos[:-1] - problem.source_steps) * s_p[:, None]).reshape(n - 1, -1)  # (n-1, 72)
        energy += float(np.sum(r * r))
        diag[1:] += m[1:]
        diag[:-1] += m[:-1]
        off[:] = -(qt[:-1] @ q[1:])
        grad[1:] += (qt[1:] @ r[..., None])[..., 0]
        grad[:-1] -= (qt[:-1] @ r[..., None])[..., 0]
    if problem.continuity_target is not None:
        r0 = ((pos[0] - problem.continuity_target) * s_p[:, None]).ravel()
        energy += float(r0 @ r0)
        diag[0] += m[0]
        grad[0] += qt[0] @ r0
    if problem.anchor_trans is not None:
        ra = (xx[:3] - problem.anchor_trans) * s_a
        energy += float(ra @ ra)
        diag[0, :3, :3] += s_a**2 * np.eye(3)  # the translation columns are always kept
        grad[0, :3] += s_a * ra
    cf, cj = problem.constraint_frames, problem.constraint_joints
    if cf.size:
        rows = pj.reshape(n, N_JOINTS, 3, dd)[cf, cj] * problem.constraint_scales[:, None, None]  # (C, 3, m)
        rc = (pos[cf, cj] - problem.constraint_targets) * problem.constraint_scales[:, None]  # (C, 3)
        energy += float(np.sum(rc * rc))
        # Stack each frame's constraint rows (zero-padded to the busiest frame), one batched product.
        order = np.argsort(cf, kind="stable")
        frames, first, count = np.unique(cf[order], return_index=True, return_counts=True)
        slot = np.arange(cf.size) - np.repeat(first, count)
        stack = np.zeros((frames.size, int(count.max()), 3, dd))
        res = np.zeros((frames.size, int(count.max()), 3))
        which = np.repeat(np.arange(frames.size), count)
        stack[which, slot] = rows[order]
        res[which, slot] = rc[order]
        stack = stack.reshape(frames.size, -1, dd)
        st_t = stack.transpose(0, 2, 1)
        diag[frames] += st_t @ stack
        grad[frames] += (st_t @ res.reshape(frames.size, -1)[..., None])[..., 0]
    rw = (e * s_w[:, None]).reshape(n, -1)
    energy += float(np.sum(rw * rw))
    keep_e = cols[3:]
    idx = 3 + np.arange(int(keep_e.sum()))
    w2 = np.repeat(s_w, 3)[keep_e]
    diag[:, idx, idx] += w2[None, :] ** 2
    grad[:, 3:] += w2[None, :] * rw[:, keep_e]
    return BlockNormalEquations(diag, off, grad.ravel(), energy)


def block_tridiagonal_matrix(eq: BlockNormalEquations) -> FloatArray:
    """The dense (n · m, n · m) H of :class:`BlockNormalEquations` with (m, m) blocks (tests, debugging)."""
    n, m = eq.diag.shape[:2]
    h = np.zeros((n * m, n * m))
    for k in range(n):
        h[k * m : (k + 1) * m, k * m : (k + 1) * m] = eq.diag[k]
        if k + 1 < n:
            h[k * m : (k + 1) * m, (k + 1) * m : (k + 2) * m] = eq.off[k]
            h[(k + 1) * m : (k + 2) * m, k * m : (k + 1) * m] = eq.off[k].T
    return h


# --------------------------------------------------------------------------------------------------
# Solvers
# --------------------------------------------------------------------------------------------------


#: Parameters that move some joint: the translation and every joint with children. The five leaves of the
#: SMPL tree (feet, head, hands) move no joint, so eq. 6 sees their corrections only through the
#: regulariser and their optimum is e = 0 exactly; the LM solves for the other 60 per frame.
_LEAVES = tuple(j for j in range(N_JOINTS) if j not in set(PARENTS.tolist()))
ACTIVE = np.ones(D, dtype=bool)
for _leaf in _LEAVES:
    ACTIVE[3 + 3 * _leaf : 6 + 3 * _leaf] = False
_M = int(ACTIVE.sum())

#: The lm solver's defaults (those of ``RetargetSettings``): λ starts at 1e-4 of max(diag JᵀJ).
DEFAULT_OPTIONS = LMOptions(max_iterations=50, ftol=1e-5, xtol=1e-10, gtol=1e-10, damping0=1e-4)


class _BandLinearisation(BlockLinearisation):
    """A window's reduced block-tridiagonal normal equations for the LM core (block Cholesky solves)."""

    def __init__(self, eq: BlockNormalEquations) -> None:
        super().__init__(eq.diag, eq.gradient)
        self.eq = eq

    def solve(self, damping: FloatArray | float) -> FloatArray:
        return solve_block_tridiagonal(self.damped_blocks(damping), self.eq.off, -self.gradient)

    def predicted_decrease(self, step: FloatArray, damping: FloatArray | float) -> float:
        """``|r|² − |r + J h|²`` at the damped step (the energy is ``|r|²``, not half of it)."""
        h = step.reshape(-1, D)[:, ACTIVE].ravel()
        if isinstance(damping, float):
            return float(damping * (h @ h) - self.gradient @ h)
        return float((damping * h) @ h - self.gradient @ h)


@dataclass(frozen=True)
class _WindowModel:
    """Eq. 6 over one window for :func:`levenberg_marquardt`, on the :data:`ACTIVE` parameters."""

    problem: WindowProblem

    def evaluate(self, x: FloatArray) -> tuple[FloatArray, float]:
        r = residuals(x, self.problem)
        return r, float(r @ r)

    def linearise(self, x: FloatArray, state: FloatArray) -> _BandLinearisation:
        return _BandLinearisation(normal_equations(x, self.problem, ACTIVE))

    def apply(self, x: FloatArray, step: FloatArray) -> tuple[FloatArray, FloatArray]:
        h = np.zeros((self.problem.n_frames, D))
        h[:, ACTIVE] = step.reshape(-1, _M)
        full = h.ravel()
        return x + full, full


def _solve_lm(
    problem: WindowProblem, x0: FloatArray, options: LMOptions
) -> tuple[FloatArray, int, int, SolveStatus]:
    """Levenberg-Marquardt on ``(JᵀJ + λ max(diag JᵀJ) I) h = −Jᵀr``; x, linearisations, evaluations, status.

    The normal equations come as dense blocks (:func:`normal_equations`), reduced to the parameters that
    move a joint (:data:`ACTIVE`; the leaves' corrections stay at their optimum, 0).
    """
    x = x0.copy()
    x.reshape(problem.n_frames, D)[:, ~ACTIVE] = 0.0  # the leaves' optimum (a warm start may carry others)
    res = levenberg_marquardt(_WindowModel(problem), x, options)
    return res.x, res.n_linearisations, res.n_evaluations, res.status


def solve_window(
    problem: WindowProblem,
    x0: npt.ArrayLike,
    solver: SolverName = "lm",
    options: LMOptions = DEFAULT_OPTIONS,
    *,
    start: int = 0,
) -> tuple[FloatArray, WindowReport]:
    """Minimise eq. 6 over one window.

    Args:
        problem: the window.
        x0: (n · 75,) warm start.
        solver: "lm" (:func:`solvers.optim.lm.levenberg_marquardt`), "scipy" (least_squares TRF with
            :func:`jacobian` and LSMR) or "scipy-fd" (2-point finite differences; benchmarks only).
        options: stopping tolerances; ``max_iterations`` is lm's linearisations and scipy's max_nfev.
        start: the window's first clip frame (reported back).

    Returns:
        The (n · 75,) solution and its report.

    Raises:
        SolverInputError: bad shapes.
    """
    problem.check()
    x = np.asarray(x0, dtype=np.float64).copy()
    if x.shape != (problem.n_params,):
        raise SolverInputError(f"initial parameters have shape {x.shape}, expected ({problem.n_params},)")
    tic = time.perf_counter()
    initial = energy(x, problem)
    if solver == "lm":
        x, n_lin, n_eval, status = _solve_lm(problem, x, options)
    else:
        sol = least_squares(
            residuals,
            x,
            jac=jacobian if solver == "scipy" else "2-point",
            args=(problem,),
            method="trf",
            tr_solver="lsmr",
            max_nfev=options.max_iterations,
            ftol=options.ftol or None,
            xtol=options.xtol or None,
            gtol=options.gtol or None,
        )
        x = np.asarray(sol.x, dtype=np.float64)
        n_lin, n_eval = int(sol.njev or 0), int(sol.nfev)
        status = (
            SolveStatus.CONVERGED
            if sol.status > 0
            else SolveStatus.MAX_ITERATIONS
            if sol.status == 0
            else SolveStatus.FAILED
        )
    final = energy(x, problem)
    if not (np.all(np.isfinite(x)) and np.isfinite(final)):
        status = SolveStatus.FAILED
    report = WindowReport(
        start=start,
        stop=start + problem.n_frames,
        status=status,
        iterations=n_lin,
        n_evaluations=n_eval,
        initial_cost=initial,
        final_cost=final,
        solve_s=time.perf_counter() - tic,
    )
    return x, report
