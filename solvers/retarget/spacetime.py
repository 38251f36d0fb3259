"""Space-time retargeting of a source motion onto a differently shaped target body (paper §3.4, eq. 4-6).

No bpy. Body space: metres, Y up (SMPL's canonical frame). Both bodies are SMPL 24-joint skeletons
(:data:`solvers.body.skeleton.PARENTS`) given by their rest joints; a pose is one axis-angle vector per joint
(radians, in the parent joint's frame) plus a root translation (metres, body space), as in kinematics.py.

The energy of one window, its derivatives and its solve are :mod:`.spacetime_window`'s; this module
validates the clip and its constraints (:mod:`.constraint`), builds the windows' problems, solves them in
order, each continuing from the previous one, and stitches them.

The clip is solved in overlapping windows (:func:`iter_windows`) and stitched by cross-fading e and t^t in
the overlaps (:attr:`RetargetSettings.crossfade`, :func:`solvers.optim.windows.stitch`). The blend is
linear on the axis-angle *corrections* e, not a rotation interpolation: both windows solve nearly the same
problem in the overlap, so their corrections are close (within 0.06 rad on the hand-on-box unit test) and a
linear blend of them is a blend of nearby rotations; no quaternion is involved.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray
from ..body.kinematics import forward_kinematics
from ..body.skeleton import JOINT_NAMES, N_JOINTS, PARENTS
from ..errors import SolverInputError
from ..optim.lm import LMOptions
from ..optim.windows import blend_window, window_starts
from ..optim.windows import stitch as stitch_windows
from ..source.motion_problem import pack, unpack
from .constraint import Constraint
from .contacts import mask_to_intervals
from .spacetime_window import (
    DEFAULT_OPTIONS,
    RetargetWeights,
    SolverName,
    WindowProblem,
    WindowReport,
    joint_weights,
    solve_window,
)

logger = logging.getLogger(__name__)


#: Foot joints (ankles, feet): the floor reference and the naive start's height match.
FOOT_JOINTS: tuple[int, ...] = tuple(
    JOINT_NAMES.index(n) for n in ("left_ankle", "right_ankle", "left_foot", "right_foot")
)
_LEGS = tuple(
    tuple(JOINT_NAMES.index(f"{side}_{part}") for part in ("hip", "knee", "ankle"))
    for side in ("left", "right")
)

_SOLVERS: tuple[str, ...] = ("lm", "scipy", "scipy-fd")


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

    def lm_options(self) -> LMOptions:
        """The stopping tolerances as the window solve takes them (λ starts at 1e-4 of max(diag JᵀJ))."""
        return DEFAULT_OPTIONS._replace(
            max_iterations=self.max_iterations, ftol=self.ftol, xtol=self.xtol, gtol=self.gtol
        )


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
        x, report = solve_window(problem, pack(e0, t0), settings.solver, settings.lm_options(), start=a)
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
        blend_window(e_buf, a, prev_stop, e_sol, settings.crossfade)
        blend_window(t_buf, a, prev_stop, t_sol, settings.crossfade)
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

    The corrections and translations are joined by :func:`solvers.optim.windows.stitch`, then the
    corrections are added to the source pose.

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
    e_buf, t_buf = stitch_windows([(w.report.start, (w.correction, w.trans)) for w in windows], f, crossfade)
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
