"""Space-time retargeting of a source motion onto a differently shaped target body (paper §3.4, eq. 4-6).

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
blocks); the default solver ("lm") is Levenberg-Marquardt on them, formed from batched dense per-frame
products (:func:`normal_equations`), reduced to the 60 parameters per frame that move a joint (the five
leaf joints' corrections stay at their optimum, 0) and solved by block Cholesky, frame by frame.

The clip is solved in overlapping windows (:func:`iter_windows`) and stitched by cross-fading e and t^t in
the overlaps (:attr:`RetargetSettings.crossfade`). The blend is linear on the axis-angle *corrections* e,
not a rotation interpolation: both windows solve nearly the same problem in the overlap, so their
corrections are close (within 0.06 rad on the hand-on-box unit test) and a linear blend of them is a blend
of nearby rotations; no quaternion is involved.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from functools import cached_property
from typing import Literal, NamedTuple

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
from scipy.optimize import least_squares

from ..body.kinematic_jacobian import AttachedPoints, ancestors, point_jacobian
from ..body.kinematics import FloatArray, forward_kinematics
from ..body.skeleton import JOINT_NAMES, N_JOINTS, PARENTS, joint_index
from ..errors import SolverInputError
from .contacts import mask_to_intervals

logger = logging.getLogger(__name__)

D = 3 + 3 * N_JOINTS

#: Foot joints (ankles, feet): the floor reference and the naive start's height match.
FOOT_JOINTS: tuple[int, ...] = tuple(
    JOINT_NAMES.index(n) for n in ("left_ankle", "right_ankle", "left_foot", "right_foot")
)
_LEGS = tuple(
    tuple(JOINT_NAMES.index(f"{side}_{part}") for part in ("hip", "knee", "ankle"))
    for side in ("left", "right")
)
_ALL_JOINTS = AttachedPoints.joint_centres(np.arange(N_JOINTS), JOINT_NAMES)

ConstraintKind = Literal["fixed", "moving", "floor"]
SolverName = Literal["lm", "scipy", "scipy-fd"]
_KINDS: tuple[str, ...] = ("fixed", "moving", "floor")
_SOLVERS: tuple[str, ...] = ("lm", "scipy", "scipy-fd")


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


def leg_length(rest_joints: npt.ArrayLike) -> float:
    """Mean hip-knee-ankle chain length of the two legs, metres.

    Args:
        rest_joints: (24, 3) float, metres, body space, rest joint positions.
    """
    r = np.asarray(rest_joints, dtype=np.float64)
    total = 0.0
    for hip, knee, ankle in _LEGS:
        total += float(np.linalg.norm(r[knee] - r[hip]) + np.linalg.norm(r[ankle] - r[knee]))
    return total / len(_LEGS)


class SolveStatus(StrEnum):
    """How a window's solve ended."""

    CONVERGED = "CONVERGED"
    MAX_ITERATIONS = "MAX_ITERATIONS"
    FAILED = "FAILED"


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


@dataclass(frozen=True, eq=False)
class Constraint:
    """A positional constraint on one target joint over an interval of frames (eq. 5).

    Kinds:
        * ``"fixed"``: the joint stays at one body-space point (e.g. a hand on a box); ``position`` (3,).
        * ``"moving"``: the joint follows a path (e.g. a keyed empty); ``position`` (end - start + 1, 3).
        * ``"floor"``: a planted foot. The joint stays at one spot ``(x, y, z)`` with
          ``y = floor_height + height``; ``position`` is the spot's (x, z) (2,) or None for the mean over
          the interval of the *scaled source* joint (the source motion scaled by s about the source pelvis
          at frame 0, at floor level; :func:`scaled_source_joints`).

    Heights are measured from the *foot-joint level*, not the mesh sole: the rest skeleton has no sole, so
    the floor is where the lowest foot joint (ankles, feet) is when standing.

    Attributes:
        kind: one of "fixed", "moving", "floor".
        joint: SMPL joint index (a joint name is accepted and converted).
        start: first constrained frame, clip index (inclusive).
        end: last constrained frame, clip index (inclusive).
        weight: w_c > 0, multiplies α2 W_R[joint]. The default 100 meets hand and foot constraints within a
            few millimetres on walking and reaching motions (W_R is 1/9 at the hands, 1/5 at the feet).
        position: see the kinds; metres, body space. Stored as a read-only float64 array.
        floor_height: "floor" only: body-space y of the foot-joint level, metres; None for the scaled
            source's lowest foot-joint y over the whole clip.
        height: "floor" only: the joint's height above the foot-joint level, metres; None for its target
            rest height above the target's lowest rest foot joint (0 for that joint, about 6 cm for an
            ankle above the foot joint).
    """

    kind: ConstraintKind
    joint: int | str
    start: int
    end: int
    weight: float = 100.0
    position: npt.ArrayLike | None = field(default=None, compare=False)
    floor_height: float | None = None
    height: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise SolverInputError(f"unknown constraint kind {self.kind!r}; available: {', '.join(_KINDS)}")
        j = self.joint
        if isinstance(j, str):
            j = joint_index(j)
        elif isinstance(j, int | np.integer) and not isinstance(j, bool):
            if not 0 <= int(j) < N_JOINTS:
                raise SolverInputError(f"constraint joint {j} is not an SMPL joint index (0-{N_JOINTS - 1})")
        else:
            raise SolverInputError(f"constraint joint must be an index or a joint name, got {j!r}")
        object.__setattr__(self, "joint", int(j))
        if not (isinstance(self.start, int | np.integer) and isinstance(self.end, int | np.integer)):
            raise SolverInputError(f"constraint frames must be integers, got {self.start!r}-{self.end!r}")
        object.__setattr__(self, "start", int(self.start))
        object.__setattr__(self, "end", int(self.end))
        if self.start < 0 or self.end < self.start:
            raise SolverInputError(
                f"constraint frames {self.start}-{self.end} must satisfy 0 <= start <= end (inclusive)"
            )
        for name in ("weight", "floor_height", "height"):
            v = getattr(self, name)
            if v is not None:
                try:
                    object.__setattr__(self, name, float(v))
                except (TypeError, ValueError):
                    raise SolverInputError(f"constraint {name} must be a number, got {v!r}") from None
        if not (np.isfinite(self.weight) and self.weight > 0.0):
            raise SolverInputError(f"constraint weight must be a finite number > 0, got {self.weight}")
        n = self.end - self.start + 1
        expect = {"fixed": (3,), "moving": (n, 3), "floor": (2,)}[self.kind]
        if self.position is None:
            if self.kind != "floor":
                raise SolverInputError(f"a '{self.kind}' constraint needs a position of shape {expect}")
        else:
            p = np.array(self.position, dtype=np.float64)
            if p.shape != expect:
                what = "(x, z) spot" if self.kind == "floor" else "position"
                raise SolverInputError(
                    f"'{self.kind}' constraint on frames {self.start}-{self.end} needs a {what} of shape "
                    f"{expect}, got {p.shape}"
                )
            if not np.all(np.isfinite(p)):
                raise SolverInputError("constraint positions must be finite (found NaN or inf)")
            p.setflags(write=False)
            object.__setattr__(self, "position", p)
        for name in ("floor_height", "height"):
            v = getattr(self, name)
            if v is not None:
                if self.kind != "floor":
                    raise SolverInputError(f"'{name}' applies to 'floor' constraints only, not '{self.kind}'")
                if not np.isfinite(v):
                    raise SolverInputError(f"constraint {name} must be finite, got {v}")

    @property
    def joint_id(self) -> int:
        """The joint index (``joint`` after validation)."""
        return int(self.joint)

    @property
    def n_frames(self) -> int:
        """Number of constrained frames."""
        return self.end - self.start + 1

    def describe(self) -> str:
        """Short label for messages, e.g. ``floor on left_foot, frames 0-44``."""
        return f"{self.kind} on {JOINT_NAMES[self.joint_id]}, frames {self.start}-{self.end}"


@dataclass(frozen=True)
class RetargetSettings:
    """Windowing, solver and stopping settings of :func:`retarget_motion`.

    Attributes:
        window_s: window length, seconds (n = round(window_s · fps) frames, at most the clip).
        overlap: fraction of a window shared with the next, in [0, 0.5).
        weights: term weights.
        scale_displacements: scale the source displacements by the target/source leg ratio s (else s = 1).
        solver: "lm" (own Levenberg-Marquardt on the sparse normal equations, the default), "scipy"
            (least_squares TRF with our sparse Jacobian and LSMR) or "scipy-fd" (least_squares TRF with
            dense 2-point finite-difference Jacobians and LSMR; only for benchmarks: it is very slow).
        max_iterations: lm: linearisations; scipy: residual evaluations (max_nfev); scipy-fd: Jacobian
            evaluations (max_nfev, each costing D·n residual evaluations).
        ftol: stop when an accepted step lowers the energy by less than ftol times the energy.
        xtol: stop when the step is below ``xtol (|x| + xtol)``.
        gtol: stop when ``max |Jᵀ r|`` falls below gtol (lm) or scipy's scaled gradient test (scipy).
        crossfade: weight profile of the new window across an overlap of m frames, at its q-th frame
            ``w = (q + 1) / (m + 1)`` ("linear") or ``3w² − 2w³`` of it ("smoothstep", the default: the blend
            then adds no velocity kink at either end of the overlap; with "linear" the previous window's
            free tail left a visible acceleration spike at the overlap's end). Either way e and t^t are
            blended linearly.
    """

    window_s: float = 2.0
    overlap: float = 0.25
    weights: RetargetWeights = field(default_factory=RetargetWeights)
    scale_displacements: bool = True
    solver: SolverName = "lm"
    max_iterations: int = 50
    ftol: float = 1e-5
    xtol: float = 1e-10
    gtol: float = 1e-10
    crossfade: Literal["smoothstep", "linear"] = "smoothstep"

    def __post_init__(self) -> None:
        if self.crossfade not in ("smoothstep", "linear"):
            raise SolverInputError(f"unknown crossfade {self.crossfade!r}; available: 'smoothstep', 'linear'")
        if not (np.isfinite(self.window_s) and self.window_s > 0.0):
            raise SolverInputError(f"window_s must be a positive number of seconds, got {self.window_s}")
        if not 0.0 <= self.overlap < 0.5:
            raise SolverInputError(f"overlap must be a fraction in [0, 0.5), got {self.overlap}")
        if self.solver not in _SOLVERS:
            raise SolverInputError(f"unknown solver {self.solver!r}; available: {', '.join(_SOLVERS)}")
        if self.max_iterations < 1:
            raise SolverInputError(f"max_iterations must be >= 1, got {self.max_iterations}")
        for name in ("ftol", "xtol", "gtol"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0.0):
                raise SolverInputError(f"{name} must be a finite number >= 0, got {v}")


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


@dataclass(frozen=True)
class WindowSolution:
    """One solved window, as yielded by :func:`iter_windows`.

    Attributes:
        report: the solve's report.
        correction: (n, 24, 3) float64 radians, e = θ^t − θ^s per frame and joint.
        trans: (n, 3) float64 metres, body space, target root translation.
    """

    report: WindowReport
    correction: FloatArray
    trans: FloatArray


@dataclass(frozen=True)
class ConstraintResidual:
    """Distance of a constrained joint from its target on the final motion.

    Attributes:
        constraint: index in the constraint list.
        mean_m: mean distance over the constrained frames, metres.
        max_m: maximum distance, metres.
        frames: number of constrained frames.
    """

    constraint: int
    mean_m: float
    max_m: float
    frames: int


@dataclass(frozen=True)
class RetargetTimings:
    """Wall-clock seconds of the phases of a retarget."""

    prepare_s: float
    solve_s: float
    stitch_s: float
    total_s: float


@dataclass(frozen=True)
class RetargetResult:
    """A retargeted motion.

    Attributes:
        pose: (F, 24, 3) float64 radians, target axis-angle per joint (parent frame).
        trans: (F, 3) float64 metres, body space, target root translation.
        windows: one report per window (empty for :func:`naive_retarget`).
        constraint_residuals: one per constraint, in the order given.
        timings_s: phase timings.
        scale: s, the target/source leg-length ratio used (1 when displacements are not scaled).
    """

    pose: FloatArray
    trans: FloatArray
    windows: tuple[WindowReport, ...]
    constraint_residuals: tuple[ConstraintResidual, ...]
    timings_s: RetargetTimings
    scale: float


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


def pack(correction: npt.ArrayLike, trans: npt.ArrayLike) -> FloatArray:
    """(n, 24, 3) correction e and (n, 3) translation -> (n · 75,) parameter vector."""
    e = np.asarray(correction, dtype=np.float64)
    t = np.asarray(trans, dtype=np.float64)
    return np.concatenate([t, e.reshape(e.shape[0], -1)], axis=1).ravel()


def unpack(x: npt.ArrayLike, n_frames: int) -> tuple[FloatArray, FloatArray]:
    """(n · 75,) parameter vector -> (n, 24, 3) correction e (radians), (n, 3) translation (metres)."""
    a = np.asarray(x, dtype=np.float64).reshape(n_frames, D)
    return a[:, 3:].reshape(n_frames, N_JOINTS, 3), a[:, :3]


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
_ACTIVE = np.ones(D, dtype=bool)
for _leaf in _LEAVES:
    _ACTIVE[3 + 3 * _leaf : 6 + 3 * _leaf] = False


def _solve_band(diag: FloatArray, off: FloatArray, rhs: FloatArray) -> FloatArray:
    """Solve the SPD block-tridiagonal system (``H[k, k+1] = off[k]``) by block Cholesky, frame by frame.

    numpy's LAPACK only: scipy.linalg's banded Cholesky is as fast alone (9.8 vs 10.0 ms for 60 frames x
    60 parameters, 2 cores) but its separate OpenBLAS thread pool then fights numpy's, and the batched
    products of :func:`normal_equations` became 5x slower; SuperLU took 18.8 ms.

    Raises:
        numpy.linalg.LinAlgError: not positive definite.
    """
    n, m = diag.shape[:2]
    inv_l = np.empty_like(diag)  # L[k, k]^-1
    low = np.empty_like(off)  # L[k+1, k]
    y = rhs.reshape(n, m).copy()
    for k in range(n):
        a = diag[k]
        if k:
            c = off[k - 1].T @ inv_l[k - 1].T  # L[k, k-1] = H[k, k-1] L[k-1, k-1]^-T
            low[k - 1] = c
            a = a - c @ c.T
            y[k] -= c @ y[k - 1]
        inv_l[k] = np.linalg.inv(np.linalg.cholesky(a))
        y[k] = inv_l[k] @ y[k]
    for k in range(n - 1, -1, -1):
        if k < n - 1:
            y[k] -= low[k].T @ y[k + 1]
        y[k] = inv_l[k].T @ y[k]
    out: FloatArray = y.ravel()
    return out


def _solve_lm(
    problem: WindowProblem, x0: FloatArray, settings: RetargetSettings
) -> tuple[FloatArray, int, int, SolveStatus]:
    """Levenberg-Marquardt on ``(JᵀJ + λ max(diag JᵀJ) I) h = −Jᵀr`` with Nielsen's damping update.

    The normal equations come as dense blocks (:func:`normal_equations`), reduced to the parameters that
    move a joint (:data:`_ACTIVE`; the leaves' corrections stay at their optimum, 0) and factorised by
    SuperLU in frame order. Returns x, linearisations, residual evaluations, status.
    """
    n = problem.n_frames
    act = _ACTIVE
    x = x0.copy()
    x.reshape(n, D)[:, ~act] = 0.0  # the leaves' optimum (a warm start may carry other values)
    r = residuals(x, problem)
    cost = float(r @ r)
    n_eval, n_lin = 1, 0
    lam, nu = 1e-4, 2.0
    dmax = 0.0
    m = int(act.sum())
    idx = np.arange(m)
    while n_lin < settings.max_iterations:
        eq = normal_equations(x, problem, act)
        n_lin += 1
        g = eq.gradient
        if float(np.max(np.abs(g), initial=0.0)) < settings.gtol:
            return x, n_lin, n_eval, SolveStatus.CONVERGED
        diag, off = eq.diag, eq.off
        dmax = max(dmax, float(diag[:, idx, idx].max()), 1e-12)
        while True:
            mu = lam * dmax
            damped = diag.copy()
            damped[:, idx, idx] += mu
            try:
                h_act = _solve_band(damped, off, -g)
            except np.linalg.LinAlgError:  # not positive definite
                lam, nu = lam * nu, nu * 2.0
                if lam > 1e16:
                    return x, n_lin, n_eval, SolveStatus.FAILED
                continue
            h = np.zeros((n, D))
            h[:, act] = h_act.reshape(n, m)
            h = h.ravel()
            x_new = x + h
            r_new = residuals(x_new, problem)
            n_eval += 1
            cost_new = float(r_new @ r_new)
            predicted = float(mu * (h_act @ h_act) - g @ h_act)  # |r|² − |r + J h|² at the damped step
            rho = (cost - cost_new) / predicted if predicted > 0.0 else -1.0
            if rho > 0.0 and np.isfinite(cost_new):
                small_step = np.linalg.norm(h) <= settings.xtol * (np.linalg.norm(x) + settings.xtol)
                small_gain = cost - cost_new <= settings.ftol * cost
                x, r, cost = x_new, r_new, cost_new
                lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
                if small_step or small_gain:
                    return x, n_lin, n_eval, SolveStatus.CONVERGED
                break
            lam, nu = lam * nu, nu * 2.0
            if lam > 1e16:
                return x, n_lin, n_eval, SolveStatus.CONVERGED
    return x, n_lin, n_eval, SolveStatus.MAX_ITERATIONS


def solve_window(
    problem: WindowProblem, x0: npt.ArrayLike, settings: RetargetSettings | None = None, *, start: int = 0
) -> tuple[FloatArray, WindowReport]:
    """Minimise eq. 6 over one window.

    Args:
        problem: the window.
        x0: (n · 75,) warm start.
        settings: solver choice and stopping tolerances (None for the defaults).
        start: the window's first clip frame (reported back).

    Returns:
        The (n · 75,) solution and its report.

    Raises:
        SolverInputError: bad shapes.
    """
    cfg = settings or RetargetSettings()
    problem.check()
    x = np.asarray(x0, dtype=np.float64).copy()
    if x.shape != (problem.n_params,):
        raise SolverInputError(f"initial parameters have shape {x.shape}, expected ({problem.n_params},)")
    tic = time.perf_counter()
    initial = energy(x, problem)
    if cfg.solver == "lm":
        x, n_lin, n_eval, status = _solve_lm(problem, x, cfg)
    else:
        sol = least_squares(
            residuals,
            x,
            jac=jacobian if cfg.solver == "scipy" else "2-point",
            args=(problem,),
            method="trf",
            tr_solver="lsmr",
            max_nfev=cfg.max_iterations,
            ftol=cfg.ftol or None,
            xtol=cfg.xtol or None,
            gtol=cfg.gtol or None,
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


# --------------------------------------------------------------------------------------------------
# The clip: validation, scaled source, naive start, windows, stitching
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Clip:
    """Validated inputs and everything derived from them once per clip."""

    target_rest: FloatArray  # (24, 3)
    source_pose: FloatArray  # (F, 24, 3)
    scaled_source: FloatArray  # (F, 24, 3) metres, body space
    naive_trans: FloatArray  # (F, 3)
    scale: float
    constraint_frames: npt.NDArray[np.int64]  # (C,) clip frames, one per constraint row triple
    constraint_joints: npt.NDArray[np.int64]  # (C,)
    constraint_targets: FloatArray  # (C, 3)
    constraint_weights: FloatArray  # (C,) w_c
    constraint_owner: npt.NDArray[np.int64]  # (C,) index of the constraint of each row

    @property
    def n_frames(self) -> int:
        return int(self.source_pose.shape[0])


def _array(name: str, value: npt.ArrayLike, shape: tuple[int | None, ...]) -> FloatArray:
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise SolverInputError(f"{name} must be a numeric array of shape {shape}") from None
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape, strict=True)):
        want = "(" + ", ".join("F" if s is None else str(s) for s in shape) + ")"
        raise SolverInputError(f"{name} must have shape {want}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise SolverInputError(f"{name} must be finite (found NaN or inf)")
    return a


def scaled_source_joints(
    source_rest: npt.ArrayLike, source_pose: npt.ArrayLike, source_trans: npt.ArrayLike, scale: float
) -> FloatArray:
    """The source joints scaled by s about a floor-level point under the source pelvis at frame 0.

    ``S_k = o + s (P^s_k − o)`` with ``o = (pelvis^s_0,x, y_floor, pelvis^s_0,z)`` and y_floor the lowest
    source foot-joint y (ankles, feet) over the clip. Its displacements are ``s ΔP^s`` (eq. 4) and it keeps
    the source's floor at y_floor; "floor" constraints take their default spot from it.

    Args:
        source_rest: (24, 3) float, metres, body space, source rest joints.
        source_pose: (F, 24, 3) float, radians.
        source_trans: (F, 3) float, metres, body space.
        scale: s.

    Returns:
        (F, 24, 3) float64 metres, body space.
    """
    pos = forward_kinematics(PARENTS, source_rest, source_pose, source_trans).joints
    origin = pos[0, 0].copy()
    origin[1] = pos[:, FOOT_JOINTS, 1].min()
    out: FloatArray = origin + scale * (pos - origin)
    return out


def _prepare(
    source_rest: npt.ArrayLike,
    source_pose: npt.ArrayLike,
    source_trans: npt.ArrayLike,
    target_rest: npt.ArrayLike,
    constraints: Sequence[Constraint],
    scale_displacements: bool,
) -> _Clip:
    src_rest = _array("source_rest", source_rest, (N_JOINTS, 3))
    tgt_rest = _array("target_rest", target_rest, (N_JOINTS, 3))
    pose = _array("source_pose", source_pose, (None, N_JOINTS, 3))
    n = pose.shape[0]
    trans = _array("source_trans", source_trans, (n, 3))
    if n < 2:
        raise SolverInputError(f"retargeting needs a motion of at least 2 frames, got {n}")
    l_src, l_tgt = leg_length(src_rest), leg_length(tgt_rest)
    if l_src < 1e-6 or l_tgt < 1e-6:
        raise SolverInputError("rest joints have zero-length legs; pass (24, 3) SMPL-order joint positions")
    scale = l_tgt / l_src if scale_displacements else 1.0
    scaled = scaled_source_joints(src_rest, pose, trans, scale)
    # Naive root translation: the pelvis moves by s times the source pelvis's displacement from frame 0,
    # starting at the source pelvis's (x, z) and at the height that puts the lowest foot joint of frame 0
    # (source rotations) on the scaled source's.
    tgt0 = forward_kinematics(PARENTS, tgt_rest, pose[:1], trans[:1]).joints[0]
    delta = scaled[0, 0] - tgt0[0]
    delta[1] = scaled[0, FOOT_JOINTS, 1].min() - tgt0[FOOT_JOINTS, 1].min()
    naive = trans[0] + delta + scale * (trans - trans[0])
    floor_default = float(scaled[:, FOOT_JOINTS, 1].min())
    rest_foot = float(tgt_rest[FOOT_JOINTS, 1].min())

    frames: list[npt.NDArray[np.int64]] = [np.zeros(0, dtype=np.int64)]
    joints: list[npt.NDArray[np.int64]] = [np.zeros(0, dtype=np.int64)]
    owner: list[npt.NDArray[np.int64]] = [np.zeros(0, dtype=np.int64)]
    targets: list[FloatArray] = [np.zeros((0, 3))]
    weights: list[FloatArray] = [np.zeros(0)]
    if isinstance(constraints, Constraint) or not isinstance(constraints, Sequence):
        raise SolverInputError("constraints must be a list of Constraint objects (an empty list for none)")
    for i, c in enumerate(constraints):
        if not isinstance(c, Constraint):
            raise SolverInputError(f"constraint {i} is a {type(c).__name__}, expected a Constraint")
        if c.end >= n:
            raise SolverInputError(
                f"constraint {i} ({c.describe()}) ends after the clip's last frame {n - 1}; "
                f"use frames 0-{n - 1}"
            )
        k = np.arange(c.start, c.end + 1, dtype=np.int64)
        j = c.joint_id
        if c.kind != "floor" and c.position is not None:  # Constraint checked the shapes
            tgt = np.broadcast_to(c.position, (k.size, 3))
        else:
            spot = scaled[k, j].mean(axis=0)
            if c.position is not None:
                spot[[0, 2]] = c.position
            floor = floor_default if c.floor_height is None else c.floor_height
            height = float(tgt_rest[j, 1] - rest_foot) if c.height is None else c.height
            spot[1] = floor + height
            tgt = np.broadcast_to(spot, (k.size, 3))
        frames.append(k)
        joints.append(np.full(k.size, j, dtype=np.int64))
        targets.append(np.array(tgt, dtype=np.float64))
        weights.append(np.full(k.size, float(c.weight)))
        owner.append(np.full(k.size, i, dtype=np.int64))

    return _Clip(
        target_rest=tgt_rest,
        source_pose=pose,
        scaled_source=scaled,
        naive_trans=naive,
        scale=scale,
        constraint_frames=np.concatenate(frames),
        constraint_joints=np.concatenate(joints),
        constraint_targets=np.concatenate(targets),
        constraint_weights=np.concatenate(weights),
        constraint_owner=np.concatenate(owner),
    )


def window_starts(n_frames: int, window: int, overlap: int) -> tuple[int, ...]:
    """First frames of the windows covering a clip.

    Windows of ``window`` frames start every ``window - overlap`` frames; the last one ends at the clip's
    end and may be shorter, but always has at least one frame beyond its overlap.

    Args:
        n_frames: F.
        window: n, frames per window (clipped to F).
        overlap: m, frames shared by consecutive windows, ``2 m < n``.
    """
    n = min(window, n_frames)
    step = n - overlap
    starts = [0]
    while starts[-1] + n < n_frames:
        starts.append(starts[-1] + step)
    return tuple(starts)


def _window_sizes(clip: _Clip, fps: float, settings: RetargetSettings) -> tuple[int, int]:
    n = min(round(settings.window_s * fps), clip.n_frames)
    if n < 2:
        raise SolverInputError(
            f"window of {settings.window_s} s at {fps} fps has {n} frames; use a window of at least 2 frames"
        )
    m = min(round(settings.overlap * n), (n - 1) // 2)
    return n, m


def _window_problem(
    clip: _Clip,
    a: int,
    b: int,
    weights: RetargetWeights,
    committed: tuple[FloatArray, FloatArray] | None,
) -> WindowProblem:
    """The window of clip frames [a, b); ``committed`` is the previous frame's (pose, trans) or None."""
    sel = (clip.constraint_frames >= a) & (clip.constraint_frames < b)
    w_r = joint_weights()[clip.constraint_joints[sel]]
    cont = None
    anchor = None
    if committed is None:
        anchor = clip.naive_trans[a].copy()
    else:
        prev = forward_kinematics(PARENTS, clip.target_rest, committed[0][None], committed[1][None]).joints[0]
        cont = prev + clip.scaled_source[a] - clip.scaled_source[a - 1]
    return WindowProblem(
        target_rest=clip.target_rest,
        source_pose=clip.source_pose[a:b],
        source_steps=np.diff(clip.scaled_source[a:b], axis=0),
        constraint_frames=clip.constraint_frames[sel] - a,
        constraint_joints=clip.constraint_joints[sel],
        constraint_targets=clip.constraint_targets[sel],
        constraint_scales=np.sqrt(weights.constraint * clip.constraint_weights[sel] * w_r),
        weights=weights,
        continuity_target=cont,
        anchor_trans=anchor,
    )


def window_problem(
    source_rest: npt.ArrayLike,
    source_pose: npt.ArrayLike,
    source_trans: npt.ArrayLike,
    target_rest: npt.ArrayLike,
    constraints: Sequence[Constraint] = (),
    *,
    start: int = 0,
    stop: int | None = None,
    previous: tuple[npt.ArrayLike, npt.ArrayLike] | None = None,
    weights: RetargetWeights | None = None,
    scale_displacements: bool = True,
) -> WindowProblem:
    """The eq. 6 problem of clip frames [start, stop) as :func:`iter_windows` builds it (tests, benchmarks).

    Constraints are resolved over the whole clip first ("floor" spots are means over their whole interval).
    Its warm start at e = 0 is ``pack(zeros, naive_retarget(...).trans[start:stop])``.

    Args:
        source_rest: (24, 3) float, metres, body space, source rest joints.
        source_pose: (F, 24, 3) float, radians.
        source_trans: (F, 3) float, metres, body space.
        target_rest: (24, 3) float, metres, body space, target rest joints.
        constraints: positional constraints, clip frame indices.
        start: first clip frame of the window.
        stop: one past its last clip frame; None for the clip's end.
        previous: the committed target (pose (24, 3) radians, trans (3,) metres) of frame ``start - 1``,
            for the continuity residual; None for a first window (with the anchor instead).
        weights: term weights (None for the defaults).
        scale_displacements: scale the source displacements by the leg ratio s.

    Raises:
        SolverInputError: bad shapes or frame range.
    """
    clip = _prepare(source_rest, source_pose, source_trans, target_rest, constraints, scale_displacements)
    end = clip.n_frames if stop is None else stop
    if not 0 <= start < end <= clip.n_frames:
        raise SolverInputError(
            f"window frames {start}-{end} must satisfy 0 <= start < stop <= {clip.n_frames}"
        )
    committed = None
    if previous is not None:
        if start < 1:
            raise SolverInputError("a window with a previous frame must start at frame 1 or later")
        committed = (
            _array("previous pose", previous[0], (N_JOINTS, 3)),
            _array("previous trans", previous[1], (3,)),
        )
    return _window_problem(clip, start, end, weights or RetargetWeights(), committed)


def _blend(
    e_buf: FloatArray,
    t_buf: FloatArray,
    start: int,
    prev_stop: int,
    e_new: FloatArray,
    t_new: FloatArray,
    crossfade: str,
) -> None:
    """Write a window's solution into the clip buffers, cross-fading the ``prev_stop - start`` overlap.

    In the overlap the new window's weight rises from 0 to 1 (:attr:`RetargetSettings.crossfade`).
    """
    m = max(prev_stop - start, 0)
    w = np.arange(1, m + 1) / (m + 1)
    if crossfade == "smoothstep":
        w = w * w * (3.0 - 2.0 * w)
    w = w[:, None]
    stop = start + e_new.shape[0]
    e_buf[start : start + m] = (1.0 - w[..., None]) * e_buf[start : start + m] + w[..., None] * e_new[:m]
    t_buf[start : start + m] = (1.0 - w) * t_buf[start : start + m] + w * t_new[:m]
    e_buf[start + m : stop] = e_new[m:]
    t_buf[start + m : stop] = t_new[m:]


def _iter_clip(clip: _Clip, fps: float, settings: RetargetSettings) -> Iterator[WindowSolution]:
    n, m = _window_sizes(clip, fps, settings)
    f = clip.n_frames
    e_buf = np.zeros((f, N_JOINTS, 3))
    t_buf = clip.naive_trans.copy()
    prev_stop = 0
    prev: tuple[int, FloatArray, FloatArray] | None = None  # start, e, t of the previous window
    for a in window_starts(f, n, m):
        b = min(a + n, f)
        e0 = np.zeros((b - a, N_JOINTS, 3))
        t0 = clip.naive_trans[a:b].copy()
        committed = None
        if prev is not None:
            pa, pe, pt = prev
            ov = prev_stop - a
            e0[:ov] = pe[a - pa :]
            t0[:ov] = pt[a - pa :]
            t0[ov:] += pt[-1] - clip.naive_trans[prev_stop - 1]  # continue from the overlap's last frame
            committed = (clip.source_pose[a - 1] + e_buf[a - 1], t_buf[a - 1].copy())
        problem = _window_problem(clip, a, b, settings.weights, committed)
        x, report = solve_window(problem, pack(e0, t0), settings, start=a)
        logger.debug(
            "window %d-%d: %s after %d iterations, energy %.3g -> %.3g",
            a,
            b,
            report.status,
            report.iterations,
            report.initial_cost,
            report.final_cost,
        )
        e_sol, t_sol = unpack(x, b - a)
        _blend(e_buf, t_buf, a, prev_stop, e_sol, t_sol, settings.crossfade)
        prev, prev_stop = (a, e_sol, t_sol), b
        yield WindowSolution(report=report, correction=e_sol.copy(), trans=t_sol.copy())


def iter_windows(
    source_rest: npt.ArrayLike,
    source_pose: npt.ArrayLike,
    source_trans: npt.ArrayLike,
    target_rest: npt.ArrayLike,
    fps: float,
    constraints: Sequence[Constraint] = (),
    settings: RetargetSettings | None = None,
) -> Iterator[WindowSolution]:
    """Solve the clip window by window, each warm-started from and continuous with the previous one.

    Windows have n = round(window_s · fps) frames and overlap by m = round(overlap · n). A window's overlap
    frames start from the previous window's solution; its other frames from e = 0 and the naive root
    translation, shifted to continue from the overlap's last frame (the first window: e = 0 and the naive
    translation, :func:`naive_retarget`). Each window after the first also gets the continuity residual to
    the committed frame before it. :func:`stitch` joins the yielded windows.

    Args:
        source_rest: (24, 3) float, metres, body space, source rest joints (β^s).
        source_pose: (F, 24, 3) float, radians, source axis-angle per joint (parent frame).
        source_trans: (F, 3) float, metres, body space, source root translation.
        target_rest: (24, 3) float, metres, body space, target rest joints (β^t).
        fps: frames per second of the clip.
        constraints: positional constraints, clip frame indices.
        settings: windowing and solver settings (None for the defaults).

    Yields:
        One WindowSolution per window, in clip order.

    Raises:
        SolverInputError: bad shapes, non-finite values, constraints outside the clip, bad settings.
    """
    cfg = settings or RetargetSettings()
    if not (np.isfinite(fps) and fps > 0):
        raise SolverInputError(f"fps must be a positive number, got {fps}")
    clip = _prepare(source_rest, source_pose, source_trans, target_rest, constraints, cfg.scale_displacements)
    yield from _iter_clip(clip, float(fps), cfg)


def stitch(
    windows: Sequence[WindowSolution],
    source_pose: npt.ArrayLike,
    crossfade: Literal["smoothstep", "linear"] = "smoothstep",
) -> tuple[FloatArray, FloatArray]:
    """Join solved windows into one motion, cross-fading e and t^t linearly in each overlap.

    Args:
        windows: the windows of one clip in order (from :func:`iter_windows`), covering frames 0..F-1.
        source_pose: (F, 24, 3) float, radians, the source pose the corrections apply to.
        crossfade: the weight profile (:attr:`RetargetSettings.crossfade`); use the one the windows were
            solved with.

    Returns:
        pose (F, 24, 3) float64 radians and trans (F, 3) float64 metres, body space.
    """
    src = np.asarray(source_pose, dtype=np.float64)
    f = src.shape[0]
    if not windows or windows[-1].report.stop != f:
        raise SolverInputError(f"the windows must cover all {f} frames of the source pose")
    e_buf = np.zeros((f, N_JOINTS, 3))
    t_buf = np.zeros((f, 3))
    prev_stop = 0
    for w in windows:
        _blend(e_buf, t_buf, w.report.start, prev_stop, w.correction, w.trans, crossfade)
        prev_stop = w.report.stop
    return src + e_buf, t_buf


def _constraint_residuals(
    clip: _Clip, pose: FloatArray, trans: FloatArray, n_constraints: int
) -> tuple[ConstraintResidual, ...]:
    pos = forward_kinematics(PARENTS, clip.target_rest, pose, trans).joints
    dist = np.linalg.norm(
        pos[clip.constraint_frames, clip.constraint_joints] - clip.constraint_targets, axis=1
    )
    out = []
    for i in range(n_constraints):
        d = dist[clip.constraint_owner == i]
        out.append(
            ConstraintResidual(constraint=i, mean_m=float(d.mean()), max_m=float(d.max()), frames=d.size)
        )
    return tuple(out)


def retarget_motion(
    source_rest: npt.ArrayLike,
    source_pose: npt.ArrayLike,
    source_trans: npt.ArrayLike,
    target_rest: npt.ArrayLike,
    fps: float,
    constraints: Sequence[Constraint] = (),
    settings: RetargetSettings | None = None,
) -> RetargetResult:
    """Retarget a motion onto the target body by minimising eq. 6 window by window (paper §3.4).

    Args:
        source_rest: (24, 3) float, metres, body space, source rest joints (β^s).
        source_pose: (F, 24, 3) float, radians, source axis-angle per joint (parent frame).
        source_trans: (F, 3) float, metres, body space, source root translation.
        target_rest: (24, 3) float, metres, body space, target rest joints (β^t).
        fps: frames per second of the clip.
        constraints: positional constraints on target joints (clip frame indices).
        settings: windowing and solver settings (None for the defaults).

    Returns:
        RetargetResult: the target pose and translation, per-window reports, per-constraint residuals.

    Raises:
        SolverInputError: bad shapes, non-finite values, constraints outside the clip, bad settings.
    """
    tic = time.perf_counter()
    cfg = settings or RetargetSettings()
    if not (np.isfinite(fps) and fps > 0):
        raise SolverInputError(f"fps must be a positive number, got {fps}")
    clip = _prepare(source_rest, source_pose, source_trans, target_rest, constraints, cfg.scale_displacements)
    t_prep = time.perf_counter()
    windows = list(_iter_clip(clip, float(fps), cfg))
    t_solve = time.perf_counter()
    pose, trans = stitch(windows, clip.source_pose, cfg.crossfade)
    residual = _constraint_residuals(clip, pose, trans, len(constraints))
    t_end = time.perf_counter()
    return RetargetResult(
        pose=pose,
        trans=trans,
        windows=tuple(w.report for w in windows),
        constraint_residuals=residual,
        timings_s=RetargetTimings(t_prep - tic, t_solve - t_prep, t_end - t_solve, t_end - tic),
        scale=clip.scale,
    )


def retarget_grounded(
    source_rest: npt.ArrayLike,
    source_pose: npt.ArrayLike,
    source_trans: npt.ArrayLike,
    target_rest: npt.ArrayLike,
    fps: float,
    constraints: Sequence[Constraint] = (),
    settings: RetargetSettings | None = None,
    *,
    floor_height: float | None = None,
    joints: Sequence[int] = FOOT_JOINTS,
    tolerance_m: float = 0.003,
    rounds: int = 4,
) -> RetargetResult:
    """The "grounding" foot lock: feet may slide but not sink into the floor (an active set).

    Eq. 6 is solved; wherever a foot joint ends below its lowest allowed height (the floor plus the joint's
    target rest height above the lowest rest foot joint, the "floor" constraint's default) by more than
    ``tolerance_m``, those frames get a "moving" constraint holding the joint where it was but lifted to
    that height, and eq. 6 is solved again, up to ``rounds`` times. The inequality becomes equalities on
    the frames where it is active, as an active-set method does.

    Args:
        source_rest: (24, 3) float, metres, body space, source rest joints.
        source_pose: (F, 24, 3) float, radians.
        source_trans: (F, 3) float, metres, body space.
        target_rest: (24, 3) float, metres, body space, target rest joints.
        fps: frames per second.
        constraints: the user's constraints (as :func:`retarget_motion`).
        settings: as :func:`retarget_motion`.
        floor_height: body-space y of the foot-joint level, metres (None: the scaled source's lowest foot
            joint over the clip, as for "floor" constraints).
        joints: the joints kept above the floor.
        tolerance_m: penetration tolerated before a frame is constrained, metres.
        rounds: most re-solves.

    Returns:
        RetargetResult of the last solve; ``constraint_residuals`` cover the given constraints only.

    Raises:
        SolverInputError: as :func:`retarget_motion`, or a bad tolerance / round count.
    """
    if not (np.isfinite(tolerance_m) and tolerance_m >= 0.0) or rounds < 0:
        raise SolverInputError(f"tolerance_m must be >= 0 and rounds >= 0, got {tolerance_m}, {rounds}")
    user = list(constraints)
    cfg = settings or RetargetSettings()
    clip = _prepare(source_rest, source_pose, source_trans, target_rest, user, cfg.scale_displacements)
    src = _array("source_rest", source_rest, (N_JOINTS, 3))
    pose, trans = clip.source_pose, _array("source_trans", source_trans, (clip.n_frames, 3))
    tgt = clip.target_rest
    # The "floor" constraints' defaults: the scaled source's lowest foot joint, each joint's rest height.
    floor = (
        float(clip.scaled_source[:, FOOT_JOINTS, 1].min()) if floor_height is None else float(floor_height)
    )
    rest_foot = float(tgt[FOOT_JOINTS, 1].min())
    lowest = {j: floor + float(tgt[j, 1] - rest_foot) for j in joints}
    extra: list[Constraint] = []
    res = retarget_motion(src, pose, trans, tgt, fps, user, cfg)
    for _ in range(rounds):
        pos = forward_kinematics(PARENTS, tgt, res.pose, res.trans).joints
        added = 0
        for j, y_min in lowest.items():
            for a, b in mask_to_intervals(pos[:, j, 1] < y_min - tolerance_m):
                held = pos[a : b + 1, j].copy()
                held[:, 1] = y_min
                extra.append(Constraint("moving", int(j), a, b, position=held))
                added += 1
        if not added:
            break
        res = retarget_motion(src, pose, trans, tgt, fps, user + extra, cfg)
    return RetargetResult(
        pose=res.pose,
        trans=res.trans,
        windows=res.windows,
        constraint_residuals=res.constraint_residuals[: len(user)],
        timings_s=res.timings_s,
        scale=res.scale,
    )


def naive_retarget(
    source_rest: npt.ArrayLike,
    source_pose: npt.ArrayLike,
    source_trans: npt.ArrayLike,
    target_rest: npt.ArrayLike,
    constraints: Sequence[Constraint] = (),
    *,
    scale_displacements: bool = True,
) -> RetargetResult:
    """The baseline: copy the joint rotations and scale the root translation by the leg ratio.

    The target pelvis moves by s times the source pelvis's displacement from frame 0; at frame 0 it sits at
    the source pelvis's (x, z) and at the height that puts its lowest foot joint (ankles, feet) where the
    scaled source's is (:func:`scaled_source_joints`). This is also the solver's warm start (e = 0).

    Args:
        source_rest: (24, 3) float, metres, body space, source rest joints.
        source_pose: (F, 24, 3) float, radians.
        source_trans: (F, 3) float, metres, body space.
        target_rest: (24, 3) float, metres, body space, target rest joints.
        constraints: only measured (``constraint_residuals``), not enforced.
        scale_displacements: scale by the leg ratio s (else s = 1).

    Returns:
        RetargetResult with no windows.

    Raises:
        SolverInputError: bad shapes, non-finite values, constraints outside the clip.
    """
    tic = time.perf_counter()
    clip = _prepare(source_rest, source_pose, source_trans, target_rest, constraints, scale_displacements)
    pose = clip.source_pose.copy()
    trans = clip.naive_trans.copy()
    residual = _constraint_residuals(clip, pose, trans, len(constraints))
    total = time.perf_counter() - tic
    return RetargetResult(
        pose=pose,
        trans=trans,
        windows=(),
        constraint_residuals=residual,
        timings_s=RetargetTimings(total, 0.0, 0.0, total),
        scale=clip.scale,
    )
