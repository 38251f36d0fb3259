"""Body shape of the target person from video: keypoints and silhouettes of one or several views.

No bpy. Frames and units:
    * camera frame: OpenCV's, x right, y down, z forward, metres; image pixels with the origin at the
      top-left corner of the top-left pixel (u right, v down); mask pixels are image pixels times
      ``mask_scale`` (mask pixel (row i, column j) has its centre at image pixel ``(j + ½, i + ½) / s``).
    * fit frame: the frame the body's root pose lives in. For a calibrated view (``T_cam_from_world``
      given) it is the world, metres; for an uncalibrated (monocular) view it is the body space of
      :mod:`solvers.source.motion_fit`, seen by the camera as ``q_cam = R_CAM_FROM_BODY @ p_fit``.
    * body space: MakeHuman / SMPL, Y up, facing +Z, left +X, metres. Poses are SMPL axis-angle
      (24, 3) radians, each joint in its parent's frame; translations are the root translation.

Inputs: one or several :class:`solvers.target.data.TargetView`. Synchronised calibrated views share one pose
per frame (in the world); every other view has its own poses. Only up to ``max_frames`` frames per pose group
are fitted (:func:`solvers.target.prepare.select_frames`: evenly spread, the best-seen frame of each run).

Unknowns: one shape β (the six MakeHuman macros in [0, 1], :mod:`solvers.body.makehuman`) shared by every
frame and view, and per selected frame a pose block of D = 75 parameters ``(τ (3), ω_0 … ω_23 (72))``;
τ is the root translation, or for a block seen by one camera the root joint's position relative to
that camera over the body scale (:class:`solvers.target.problem.ShapeProblem`), so that a change of height
slides the body along the camera's rays. Parameters: ``x = (β (6), block_0 (75), …, block_{B-1} (75))``.

Energy (residual rows, all unitless):
    1. keypoints, (K, 2): ``s_k (π(K (R q_l + t)) − x_l) / σ_kp`` for the BlazePose landmarks the body
       carries (:func:`solvers.body.landmarks.makehuman_correspondence`), Cauchy-robust; s_k² = visibility ×
       trust. Joint-centre landmarks are the shaped joints; the mesh landmarks (nose, eyes, ears,
       heels, toes) are anchored to a rest vertex by index plus a fixed offset, so they follow β.
    2. model contour → observed silhouette, (A,): ``s_a (d(π(v_a)) − o_a) / σ_sil`` with d the signed
       distance (image pixels, + outside) to the observed mask's boundary, bilinear on the mask grid,
       over the posed mesh's contour-generator vertices that project onto the outer boundary of the
       rendered model silhouette; o_a is the vertex's own signed distance to the rendered model outline
       (contour vertices of a polygon mesh lie up to a pixel inside it; without o the term inflated the
       body). Cauchy-robust.
    3. observed silhouette → model contour, (C,): ``s_c (n_c · (π(v_c) − c) − o_c) / σ_sil`` for the
       observed boundary points c (outward normal n_c), each matched to its nearest model contour
       vertex v_c. 2 and 3 are a symmetric chamfer between the two outlines; each (frame, view) weighs
       as ``contour_points`` rows per direction whatever its sampling.
    4. pose prior, (B, 69): ``sqrt(λ_prior) ω_j`` for j ≥ 1 (joint limits are box constraints); twist
       prior, (B, T): ``sqrt(λ_twist) d_j · ω_j`` over :data:`solvers.target.data.TWIST_JOINTS`, d_j the
       joint's rest bone direction (a twist about the bone barely changes keypoints or silhouettes but turns
       the texture round the limb).
    5. shape prior, (6,): ``sqrt(λ_shape) (β − β_0)``; and when the height H is given, (1,):
       ``(height(β) − H) / σ_h`` (σ_h = 1 mm). At the end the height macro is re-solved exactly
       (:meth:`MakeHumanBody.solve_height`, the other macros kept) so the body has height H to 0.1 mm;
       the poses are not refitted after that sub-millimetre change. Without H, when no pose group is
       seen by two or more calibrated views (the images cannot measure the size), the same row holds
       the height of the views' BlazePose world landmarks instead (σ_h = 3 mm, not re-solved;
       :attr:`solvers.target.data.TargetSettings.world_height`).
    6. temporal smoothness, (M,): ``sqrt(λ / g) (x_a − x_b)`` between the same parameter (ω_1 … ω_23, and
       the root translation τ) of consecutive fitted frames of a pose group, g frames apart
       (:func:`solvers.target.problem.temporal_pairs`; off by default: the held pose below did far better).

Held poses (``TargetSettings.hold_pose``, "auto" by default): a person turning round in an A-pose keeps
every joint but the root still. Then one limb pose ω_1 … ω_23 is shared by all frames of a pose group
and each frame keeps only its root rotation and translation (a reparametrisation ``x = z[tie]``; the
damped normal equations are then solved as one sparse system instead of by the Schur complement).
"auto" runs stage 1 both ways and keeps the shared pose when it fits the keypoints nearly as well.
It brought the fitted mesh much closer to the true one on the ``bench-target`` turnaround (BENCHMARKS.md).

Solver: each frame is initialised from its keypoints alone (several headings from an A-pose, batched
per-frame LM of :func:`solvers.source.motion_fit.fit_frames`, linear root translations over all its views);
with synchronised calibrated views, each instant's start is instead fitted in 3D to the robust
triangulation of its keypoints (:func:`solvers.target.initial.pose_from_points`) where that reprojects them
better; then three stages of ICP-style Gauss-Newton / Levenberg-Marquardt: keypoints with β free; keypoints
and silhouettes with β fixed; both with β free. Each linearisation renders the model silhouettes
(:func:`solvers.target.silhouette.render_silhouette`), picks the contour vertices and the observed-to-model
matches (held fixed for that step), and forms the normal equations with exact pose derivatives (skinning × FK
× projection × distance-field gradient) and β derivatives from forward differences of the rest body; the pose
blocks are eliminated (Schur complement) to a 6 × 6 system in β. A joint step rather than an
alternation (poses by LM, β by a derivative-free search, which was not tried): β and the depths are
coupled, and each β trial would need the poses re-fitted. The τ reparametrisation lets the
monocular height macro reach its plateau in far fewer linearisations.

Size: one uncalibrated camera sees a body and a larger one farther away alike, and MakeHuman's height
macro is close to a pure scale, so the images give the shape up to scale but not the size. Give the
height, or use two or more calibrated views of one pose group; otherwise the size comes from BlazePose's
world landmarks (a guess, ``tests/unit/test_target_height.py``).

Free-form offsets (``TargetSettings.offsets``, off by default): after the shape stage, a scalar offset
per rest vertex along its normal is fitted to the silhouettes with the shape and poses held
(:func:`solvers.target.offsets.fit_offsets`: contour chamfer, Laplacian, left/right symmetry and
magnitude terms), for loose clothing and hair; ``TargetFit.offsets`` then holds them and the views'
silhouette IoU is that of the body with them.

Not done: lens distortion (undistort the keypoints and masks first).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import partial

import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, FloatArray, IntArray
from ..body.body_model import RestBody
from ..body.camera import project
from ..body.kinematic_jacobian import attached_positions
from ..body.kinematics import forward_kinematics
from ..body.makehuman import SHAPE_NAMES, MakeHumanBody
from ..body.skeleton import PARENTS
from ..errors import SolverInputError, TrackingError
from ..optim.lm import SolveStatus
from ..source.motion_problem import D
from .correspond import (
    ContourMesh,
    ObservationUnit,
    SolveContext,
    build_problem,
    contour_mesh,
    view_transform,
)
from .data import HOLD_MODES, TargetFit, TargetSettings, TargetView, ViewFit
from .initial import PoseGroup, attached_landmarks, initial_poses, linear_translation, triangulated_start
from .label_swaps import LabelSwaps
from .lm import fit_step
from .offsets import OffsetSettings, fit_offsets
from .prepare import (
    check_view,
    fix_label_swaps,
    frame_scores,
    scaled_sigmas,
    select_frames,
    world_height_evidence,
)
from .problem import (
    LandmarkTemplates,
    S,
    block_parameters,
    evaluate,
    landmark_templates,
    pack,
    physical_translation,
    temporal_pairs,
    twist_axes,
    unpack,
)
from .silhouette import render_silhouette, silhouette_iou

log = logging.getLogger(__name__)


def _principal_shifts(
    x: FloatArray, ctx: SolveContext, views: tuple[TargetView, ...], st: TargetSettings
) -> FloatArray:
    """(n_views, 2) float64 pixels: per view the median keypoint residual (observed − model) at x.

    Clipped to ``max_principal_shift`` of the image's longer side; zeros for a view with no keypoints.
    """
    prob = build_problem(x, ctx, np.zeros(S, dtype=bool), False)
    nk = prob.kp_points.size
    ev = evaluate(x, prob, jac=False)
    used = prob.kp_scale > 0
    e = -ev.r[: 2 * nk].reshape(nk, 2) / np.where(used, prob.kp_scale, 1.0)[:, None]
    view_of = np.array([u.view for u in ctx.units], dtype=np.int64)[prob.kp_points.unit]
    out = np.zeros((len(views), 2))
    for vi, v in enumerate(views):
        sel = used & (view_of == vi)
        if sel.sum() >= 20:
            lim = st.max_principal_shift * max(v.image_size)
            out[vi] = np.clip(np.median(e[sel], axis=0), -lim, lim)
    return out


def _shifted_k(k_matrix: npt.ArrayLike, shift_px: npt.ArrayLike) -> FloatArray:
    """(3, 3) intrinsics with the principal point moved by ``shift_px`` (2,) pixels."""
    k = np.array(k_matrix, dtype=np.float64)
    k[:2, 2] += np.asarray(shift_px, dtype=np.float64)
    return k


def _shift_units(units: list[ObservationUnit], shifts: FloatArray) -> list[ObservationUnit]:
    """The units with each view's principal point moved by ``shifts[view]`` (pixels)."""
    return [replace(u, k_matrix=_shifted_k(u.k_matrix, shifts[u.view])) for u in units]


def fit_target_shape(
    model: MakeHumanBody,
    views: list[TargetView] | tuple[TargetView, ...],
    *,
    height_m: float | None = None,
    shape0: npt.ArrayLike | None = None,
    synchronized: bool | None = None,
    settings: TargetSettings | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> TargetFit:
    """Fit the target person's MakeHuman shape (and a pose per selected frame) to keypoints and masks.

    Stages: select up to ``max_frames`` frames per pose group (:func:`solvers.target.prepare.select_frames`);
    initialise each frame from its keypoints alone (``yaw_hypotheses`` headings from an A-pose, batched
    per-frame LM of :func:`solvers.source.motion_fit.fit_frames` in the best-seeing view, then linear root
    translations over all of a frame's views); fit the poses with the shape fixed (``pose_iterations``);
    then shape and poses together (``iterations``). See the module docstring for the energy.

    Args:
        model: the MakeHuman body.
        views: one or more views of the same person.
        height_m: the person's standing height in metres when known (the height macro is then solved so
            the body has exactly this height); None to estimate it.
        shape0: (6,) β to start from and to regularise towards (None: MakeHuman's defaults).
        synchronized: the views film the same moments (frame k of every view is one pose in the world);
            needs every view calibrated and the same frame count. None: True when that holds and there
            are several views.
        settings: solver settings.
        should_stop: called before every linearisation; when it returns True the fit stops by raising
            :class:`~solvers.errors.Cancelled` (Esc in the UI, Ctrl-C on the command line).

    Returns:
        TargetFit.

    Raises:
        SolverInputError: inconsistent arrays, an unknown macro name, an unreachable height, or
            ``synchronized`` with uncalibrated views.
        TrackingError: a view has no tracked frame, no usable mask or too few visible keypoints.
    """
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    st = settings or TargetSettings()
    views = tuple(views)
    free, synchronized = _check_inputs(views, st, synchronized)
    st = scaled_sigmas(views, st)
    beta0 = model.check_shape(shape0)
    fit_warnings: list[str] = []
    height_prior, height_sigma, height_source, unmeasured = _height_evidence(
        model, views, beta0, st, height_m, synchronized
    )
    views, swaps = fix_label_swaps(views, st, synchronized)
    beta0 = _start_shape(model, beta0, height_m, height_prior)
    rest0 = model.rest(beta0)
    lms = landmark_templates(model, rest0)
    mesh = contour_mesh(model)
    groups = _pose_groups(views, swaps, lms, st, synchronized)
    timings["select"] = time.perf_counter() - t_start

    t0 = time.perf_counter()
    units, group_blocks, held, x, x_held, scaled, centre = _start(
        model, views, groups, lms, rest0, beta0, height_m, st
    )
    n_blocks, h_ref = scaled.size, rest0.standing_height
    timings["init"] = time.perf_counter() - t0

    tw_joints, tw_axes = twist_axes(rest0, st.twist_prior)
    base = SolveContext(
        units, lms, mesh, model, n_blocks, st, beta0, height_prior, height_sigma, scaled, centre, h_ref,
        tw_joints, tw_axes, should_stop=should_stop,
    )  # fmt: skip

    def context(us: list[ObservationUnit], held_groups: list[bool]) -> SolveContext:
        return _context(base, us, groups, group_blocks, held_groups)

    t0 = time.perf_counter()
    x, n_kp, held = _keypoint_stage(x, x_held, held, free, partial(context, units), units, group_blocks, st)
    ctx = context(units, held)
    timings["keypoints"] = time.perf_counter() - t0
    shifts = np.zeros((len(views), 2))
    refinable = _refinable_views(views, groups, st)
    principal = None if refinable is None else _PrincipalPoints(shifts, refinable, views, st, held, context)
    if principal is not None:  # alternate: shift by the residuals, refit the keypoints
        x, ctx, units, n_more = principal.rounds(x, ctx, units, free)
        n_kp += n_more
    t0 = time.perf_counter()
    x, n_pose, _, _ = fit_step(x, ctx, np.zeros(S, dtype=bool), True, st.pose_iterations)
    if principal is not None:
        ctx, units = principal.shift(x, ctx, units, last=True)
        log.info("target shape: principal points shifted by %s px", np.round(shifts, 1).tolist())
    timings["pose"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    x, n_shape, lm_status, cost = fit_step(x, ctx, free, True, st.iterations)
    timings["shape"] = time.perf_counter() - t0
    beta, pose_all, tau, status = _final_shape(model, x, n_blocks, height_m, lm_status)

    t0 = time.perf_counter()
    rest = model.rest(beta)
    trans_all = physical_translation(tau, rest, scaled, centre, h_ref)
    view_fits = _view_fits(
        model, rest, pose_all, trans_all, groups, group_blocks, units, lms, mesh, swaps, held, shifts
    )
    timings["metrics"] = time.perf_counter() - t0
    offsets = None
    if st.offsets:
        offsets, view_fits, timings["offsets"] = _offsets(model, beta, views, view_fits, st)
    timings["total"] = time.perf_counter() - t_start
    if height_source == "unmeasured":
        fit_warnings.append(_unmeasured_warning(rest, unmeasured))
    return TargetFit(
        shape=beta,
        height_m=float(rest.standing_height),
        height_source=height_source,
        views=tuple(view_fits),  # groups hold the views in order
        offsets=offsets,
        status=status,
        iterations=n_kp + n_pose + n_shape,
        cost=float(cost),
        timings_s=timings,
        warnings=tuple(fit_warnings),
    )


def _check_inputs(
    views: tuple[TargetView, ...], st: TargetSettings, synchronized: bool | None
) -> tuple[BoolArray, bool]:
    """Check the views and settings; the (6,) bool macros to fit and whether the views are synchronised.

    Raises:
        SolverInputError: no view, a bad view or setting, or ``synchronized`` that the views cannot be.
        TrackingError: a view has no tracked frame or no usable mask.
    """
    if not views:
        raise SolverInputError("give at least one TargetView")
    for i, v in enumerate(views):
        check_view(i, v)
    if st.hold_pose not in HOLD_MODES:
        raise SolverInputError(f"hold_pose '{st.hold_pose}' is not one of {', '.join(HOLD_MODES)}")
    if min(st.twist_prior, st.temporal, st.temporal_translation) < 0:
        raise SolverInputError("twist_prior, temporal and temporal_translation must be >= 0 (0: off)")
    unknown = [n for n in st.fit_macros if n not in SHAPE_NAMES]
    if unknown:
        raise SolverInputError(f"unknown macro(s) {unknown}; available: {', '.join(SHAPE_NAMES)}")
    free = np.array([n in st.fit_macros for n in SHAPE_NAMES])
    calibrated = [v.T_cam_from_world is not None for v in views]
    same_f = len({v.n_frames for v in views}) == 1
    if synchronized is None:
        synchronized = len(views) > 1 and all(calibrated) and same_f
    if synchronized and not (all(calibrated) and same_f):
        raise SolverInputError(
            "synchronized views need T_cam_from_world on every view and the same frame count; "
            "pass synchronized=False to fit each view's poses separately"
        )
    return free, synchronized


def _height_evidence(
    model: MakeHumanBody,
    views: tuple[TargetView, ...],
    beta0: FloatArray,
    st: TargetSettings,
    height_m: float | None,
    synchronized: bool,
) -> tuple[float | None, float, str, str]:
    """The size: given, measured by several calibrated views of one pose group, or BlazePose's metric guess.

    Returns:
        The height row's height in metres (None: no row), its σ_h in metres, the height source
        (:attr:`solvers.target.data.TargetFit.height_source`), and why the height is unmeasured (""
        otherwise).
    """
    height_prior, height_sigma = (None if height_m is None else float(height_m)), st.height_sigma_m
    unmeasured = ""
    if height_prior is not None:
        height_source = "given"
    elif synchronized and len(views) >= 2:
        height_source = "views"
    else:
        height_prior, unmeasured = world_height_evidence(model, views, beta0, st)
        height_source = "unmeasured" if height_prior is None else "world_landmarks"
        height_sigma = st.world_height_sigma_m
    return height_prior, height_sigma, height_source, unmeasured


def _start_shape(
    model: MakeHumanBody, beta0: FloatArray, height_m: float | None, height_prior: float | None
) -> FloatArray:
    """(6,) β of the start: ``beta0`` with the height macro solved to the given or evidenced height."""
    if height_m is not None:
        beta0 = model.solve_height(float(height_m), beta0).shape
    elif height_prior is not None:
        try:
            beta0 = model.solve_height(height_prior, beta0).shape
        except SolverInputError as err:  # the start's other macros cannot reach it: the height row pulls
            log.info("target shape: start shape not at the world landmarks' height (%s)", err)
    return beta0


def _pose_groups(
    views: tuple[TargetView, ...],
    swaps: list[LabelSwaps | None],
    lms: LandmarkTemplates,
    st: TargetSettings,
    synchronized: bool,
) -> list[PoseGroup]:
    """Frame selection: one group of shared poses (synchronised) or one group per view.

    Raises:
        TrackingError: a group has no usable frame.
    """
    scores = [frame_scores(v, lms, st, sw) for v, sw in zip(views, swaps, strict=True)]
    groups: list[PoseGroup] = []
    if synchronized:
        sel = select_frames(np.sum(scores, axis=0), st.max_frames)
        groups.append(PoseGroup(tuple(range(len(views))), sel, tuple(view_transform(v) for v in views)))
    else:
        for i, v in enumerate(views):
            groups.append(PoseGroup((i,), select_frames(scores[i], st.max_frames), (view_transform(v),)))
    for g in groups:
        if g.frames.size == 0:
            raise TrackingError(
                f"view(s) {list(g.views)}: no frame has the person tracked with >= 8 landmarks seen at "
                f"visibility >= {st.min_visibility} and a non-empty mask"
            )
    return groups


def _start(
    model: MakeHumanBody,
    views: tuple[TargetView, ...],
    groups: list[PoseGroup],
    lms: LandmarkTemplates,
    rest0: RestBody,
    beta0: FloatArray,
    height_m: float | None,
    st: TargetSettings,
) -> tuple[list[ObservationUnit], list[IntArray], list[bool], FloatArray, FloatArray, BoolArray, FloatArray]:
    """The observation units and the start parameters, with a pose per frame and with held limb poses.

    Per-frame keypoint starts (:func:`solvers.target.initial.initial_poses`), the triangulated start of
    synchronised calibrated groups (:func:`solvers.target.initial.triangulated_start`), the held groups'
    median limb poses, and linear root translations over all views.

    Returns:
        The units, per group its (n,) int64 blocks and whether its limb pose is held, x and x_held
        (6 + 75 B,), the (B,) bool scaled blocks and their (B, 3) scale centres, metres
        (:class:`solvers.target.problem.ShapeProblem`).
    """
    units, pose_all, trans_all, group_blocks = initial_poses(views, groups, lms, rest0, st)
    beta_start, rest_start = triangulated_start(
        model, views, groups, group_blocks, units, lms, rest0, beta0, height_m, st, pose_all, trans_all
    )
    held = [st.hold_pose != "never" and b.size > 1 for b in group_blocks]
    pose_held = pose_all.copy()
    for blocks, h in zip(group_blocks, held, strict=True):
        if h:  # start the shared limb pose from the per-frame fits' median
            pose_held[blocks, 1:] = np.median(pose_all[blocks, 1:], axis=0)
    trans_held = trans_all.copy()
    linear_translation(units, lms, rest_start, pose_all, trans_all)
    linear_translation(units, lms, rest_start, pose_held, trans_held)
    n_blocks = pose_all.shape[0]
    scaled = np.zeros(n_blocks, dtype=bool)
    centre = np.zeros((n_blocks, 3))
    for g, blocks in zip(groups, group_blocks, strict=True):
        if len(g.views) == 1:
            t_cf = g.T_cam_from_fit[0]
            scaled[blocks] = True
            centre[blocks] = -t_cf[:3, :3].T @ t_cf[:3, 3]
    h_ref = rest0.standing_height
    x = pack(beta_start, pose_all, block_parameters(trans_all, rest_start, scaled, centre, h_ref))
    x_held = pack(beta_start, pose_held, block_parameters(trans_held, rest_start, scaled, centre, h_ref))
    return units, group_blocks, held, x, x_held, scaled, centre


def _context(
    base: SolveContext,
    units: list[ObservationUnit],
    groups: list[PoseGroup],
    group_blocks: list[IntArray],
    held_groups: list[bool],
) -> SolveContext:
    """``base`` with these units, the temporal rows of the groups whose pose is not held, and the tie map."""
    st = base.st
    pa, pb, ps = [], [], []
    for g, blocks, h in zip(groups, group_blocks, held_groups, strict=True):
        a, b, c = temporal_pairs([blocks], [g.frames], 0.0 if h else st.temporal, st.temporal_translation)
        pa.append(a)
        pb.append(b)
        ps.append(c)
    tie = _tie_map(base.n_blocks, group_blocks, held_groups) if any(held_groups) else None
    return replace(
        base, units=units, pairs=(np.concatenate(pa), np.concatenate(pb), np.concatenate(ps)), tie=tie
    )


def _keypoint_stage(
    x: FloatArray,
    x_held: FloatArray,
    held: list[bool],
    free: BoolArray,
    context: Callable[[list[bool]], SolveContext],
    units: list[ObservationUnit],
    group_blocks: list[IntArray],
    st: TargetSettings,
) -> tuple[FloatArray, int, list[bool]]:
    """Stage 1, keypoints only: with held limb poses, a pose per frame, or both ("auto") and the better.

    Returns:
        x (6 + 75 B,), the linearisations, and per group whether its limb pose stays held.
    """
    held = list(held)
    n_kp = 0
    if any(held):
        x_held, n_kp, _, _ = fit_step(x_held, context(held), free, False, st.keypoint_iterations)
    if st.hold_pose == "auto" and any(held):
        n_groups = len(group_blocks)
        x, n_free, _, _ = fit_step(x, context([False] * n_groups), free, False, st.keypoint_iterations)
        n_kp += n_free
        ctx_free = context([False] * n_groups)
        for gi, blocks in enumerate(group_blocks):
            if not held[gi]:
                continue
            e_held = _keypoint_error_px(x_held, ctx_free, blocks)
            e_free = _keypoint_error_px(x, ctx_free, blocks)
            extent = [
                np.ptp(u.kp[u.kp_weight > 0, 1]) for u in units if u.block in blocks and u.kp_weight.any()
            ]
            height_px = float(np.median(extent)) if extent else 0.0
            held[gi] = e_held - e_free <= st.hold_tolerance * height_px
            log.info(
                "target shape: group %d, keypoint error (90th percentile) %.1f px with one limb pose, "
                "%.1f px with a pose per frame (person %.0f px tall): %s",
                gi,
                e_held,
                e_free,
                height_px,
                "one limb pose" if held[gi] else "a pose per frame",
            )
        if any(held):  # β from the shared-pose fit; each group's blocks from the reading it keeps
            x_mix = x_held.copy()
            for blocks, h in zip(group_blocks, held, strict=True):
                if not h:
                    for b in blocks:
                        x_mix[S + D * b : S + D * (b + 1)] = x[S + D * b : S + D * (b + 1)]
            x = x_mix
    elif any(held):
        x = x_held
    else:
        x, n_kp, _, _ = fit_step(x, context(held), free, False, st.keypoint_iterations)
    return x, n_kp, held


def _refinable_views(
    views: tuple[TargetView, ...], groups: list[PoseGroup], st: TargetSettings
) -> BoolArray | None:
    """(n_views,) bool, the views whose principal points are refined, or None when none is.

    See :attr:`solvers.target.data.TargetSettings.refine_principal_point`: the views of synchronised groups of
    three or more calibrated views.
    """
    refine = st.refine_principal_point and any(
        len(g.views) >= 3 and all(views[vi].T_cam_from_world is not None for vi in g.views) for g in groups
    )
    if not refine:
        return None
    refinable = np.zeros(len(views), dtype=bool)
    for g in groups:
        if len(g.views) >= 3:
            refinable[list(g.views)] = True
    return refinable


@dataclass
class _PrincipalPoints:
    """The principal-point refinement of a synchronised calibrated group (``refine_principal_point``).

    Attributes:
        shifts: (n_views, 2) float64 pixels, the total shift of each view so far (updated in place).
        refinable: (n_views,) bool, the views that are shifted.
        views: the views.
        st: the settings.
        held: per pose group, whether it holds one limb pose.
        context: the solve context of shifted units.
    """

    shifts: FloatArray
    refinable: BoolArray
    views: tuple[TargetView, ...]
    st: TargetSettings
    held: list[bool]
    context: Callable[[list[ObservationUnit], list[bool]], SolveContext]

    def shift(
        self, x: FloatArray, ctx: SolveContext, units: list[ObservationUnit], *, last: bool = False
    ) -> tuple[SolveContext, list[ObservationUnit]]:
        """Shift the refinable views by the median residuals at x; the context and units that follow.

        ``last``: the shift after the pose stage, the total clipped to ``max_principal_shift``.
        """
        st, views = self.st, self.views
        if last:
            lim = st.max_principal_shift * np.array([max(v.image_size) for v in views])[:, None]
            shifts = self.shifts
            step = np.clip(shifts + _principal_shifts(x, ctx, views, st), -lim, lim) * self.refinable[:, None]
            step = step - shifts
        else:
            step = _principal_shifts(x, ctx, views, st) * self.refinable[:, None]
        self.shifts += step
        units = _shift_units(units, step)
        return self.context(units, self.held), units

    def rounds(
        self, x: FloatArray, ctx: SolveContext, units: list[ObservationUnit], free: BoolArray
    ) -> tuple[FloatArray, SolveContext, list[ObservationUnit], int]:
        """``principal_rounds`` times: shift, then refit the keypoint stage.

        Returns x, the context and units with the shifted intrinsics, and the linearisations.
        """
        n_kp = 0
        for _ in range(self.st.principal_rounds):
            ctx, units = self.shift(x, ctx, units)
            x, n_more, _, _ = fit_step(x, ctx, free, False, self.st.keypoint_iterations)
            n_kp += n_more
        return x, ctx, units, n_kp


def _unmeasured_warning(rest: RestBody, unmeasured: str) -> str:
    """The user's warning that the height is a guess (logged too); ``unmeasured`` says why."""
    text = (
        f"the height {rest.standing_height:.2f} m is a guess: one uncalibrated camera sees a person and "
        f"a larger one farther away alike, and {unmeasured}; enter the person's height (or film them "
        "with two or more calibrated cameras)"
    )
    log.warning("target shape: %s", text)
    return text


def _final_shape(
    model: MakeHumanBody, x: FloatArray, n_blocks: int, height_m: float | None, status: SolveStatus
) -> tuple[FloatArray, FloatArray, FloatArray, SolveStatus]:
    """β (6,) (the height macro re-solved to a given height), pose (B, 24, 3), τ (B, 3) and the status."""
    beta, pose_all, tau = unpack(x, n_blocks)
    beta = np.clip(beta, 0.0, 1.0)
    if height_m is not None:
        try:
            beta = model.solve_height(float(height_m), beta).shape
        except SolverInputError as err:  # the fitted other macros cannot reach it: keep the penalised fit
            log.warning("target shape: height not re-solved exactly (%s)", err)
    if not np.all(np.isfinite(x)):
        status = SolveStatus.FAILED
    return beta, pose_all, tau, status


def _view_fits(
    model: MakeHumanBody,
    rest: RestBody,
    pose_all: FloatArray,
    trans_all: FloatArray,
    groups: list[PoseGroup],
    group_blocks: list[IntArray],
    units: list[ObservationUnit],
    lms: LandmarkTemplates,
    mesh: ContourMesh,
    swaps: list[LabelSwaps | None],
    held: list[bool],
    shifts: FloatArray,
) -> list[ViewFit]:
    """Per view (in order), its fitted poses, silhouette IoU and keypoint RMS of the final body."""
    posed = model.pose(rest, pose_all, trans_all).vertices
    view_fits = []
    for gi_group, g in enumerate(groups):
        blocks = group_blocks[gi_group]
        for gi, vi in enumerate(g.views):
            ious = np.full(g.frames.size, np.nan)
            err2, wsum = 0.0, 0.0
            for un in units:
                if un.view != vi or un.block not in blocks:
                    continue
                k = int(np.flatnonzero(blocks == un.block)[0])
                v_cam = posed[un.block] @ un.R_cam_from_fit.T + un.t_cam_from_fit
                if un.sdf.size:
                    s = un.mask_scale
                    k_mask = np.diag([s, s, 1.0]) @ un.k_matrix
                    m = render_silhouette(v_cam, mesh.faces, k_mask, un.mask_size, closed=True)
                    ious[k] = silhouette_iou(m > 0, un.observed)
                fk = forward_kinematics(PARENTS, rest.joints, pose_all[un.block], trans_all[un.block])
                q = (
                    attached_positions(fk, attached_landmarks(lms, rest))[0] @ un.R_cam_from_fit.T
                    + un.t_cam_from_fit
                )
                e2 = np.sum((project(un.k_matrix, q) - un.kp) ** 2, axis=1)
                used = un.kp_weight > 0
                err2 += float(np.sum(e2[used]))
                wsum += float(used.sum())
            view_fits.append(
                ViewFit(
                    frames=g.frames.copy(),
                    pose=pose_all[blocks].copy(),
                    trans=trans_all[blocks].copy(),
                    T_cam_from_fit=g.T_cam_from_fit[gi].copy(),
                    silhouette_iou=float(np.nanmean(ious)) if np.any(np.isfinite(ious)) else float("nan"),
                    silhouette_iou_frames=ious,
                    keypoint_rms_px=float(np.sqrt(err2 / wsum)) if wsum > 0 else float("nan"),
                    label_swaps=swaps[vi],
                    held_pose=held[gi_group],
                    principal_shift_px=shifts[vi].copy(),
                )
            )
    return view_fits


def _offsets(
    model: MakeHumanBody,
    beta: FloatArray,
    views: tuple[TargetView, ...],
    view_fits: list[ViewFit],
    st: TargetSettings,
) -> tuple[FloatArray | None, list[ViewFit], float]:
    """Free-form offsets (:func:`solvers.target.offsets.fit_offsets`) on the fitted body.

    Returns:
        (V, 3) offsets (None when they did not raise the IoU), the view fits (with the IoU of the body
        with offsets when kept), and the offsets' seconds.
    """
    off = fit_offsets(
        model,
        beta,
        tuple(
            replace(v, k_matrix=_shifted_k(v.k_matrix, vf.principal_shift_px))
            for v, vf in zip(views, view_fits, strict=True)
        ),
        view_fits,
        settings=OffsetSettings(
            iterations=st.offset_iterations,
            sigma_silhouette_px=st.sigma_silhouette_px,
            robust_silhouette=st.robust_silhouette,
            contour_points=st.contour_points,
            laplacian=st.offset_laplacian,
            symmetry=st.offset_symmetry,
            magnitude=st.offset_magnitude,
            max_outward_m=st.offset_max_m,
            max_inward_m=st.offset_max_m / 3.0,
        ),
    )
    offsets = None
    if off.accepted:
        offsets = off.offsets
        view_fits = [
            replace(vf, silhouette_iou=iou, silhouette_iou_frames=frames)
            for vf, iou, frames in zip(view_fits, off.iou_after, off.iou_frames, strict=True)
        ]
    return offsets, view_fits, off.timings_s["total"]


def _keypoint_error_px(x: FloatArray, ctx: SolveContext, blocks: IntArray) -> float:
    """90th percentile of the image distances of the weighted keypoints of ``blocks`` at x, pixels.

    A high quantile rather than the median: one moving limb moves only a few of the keypoints. inf when
    the blocks have none.
    """
    prob = build_problem(x, ctx, np.zeros(S, dtype=bool), False)
    nk = prob.kp_points.size
    ev = evaluate(x, prob, jac=False)
    e = ev.r[: 2 * nk].reshape(nk, 2) / np.maximum(prob.kp_scale, 1e-12)[:, None]
    sel = np.isin(prob.kp_points.block, blocks) & (prob.kp_scale > 0)
    return float(np.quantile(np.linalg.norm(e[sel], axis=1), 0.9)) if sel.any() else float("inf")


def _tie_map(n_blocks: int, group_blocks: list[IntArray], held: list[bool]) -> IntArray:
    """(6 + 75 B,) int64 map of the parameters onto the reduced ones (``x = z[map]``).

    β and each block's τ and ω_0 are their own; ω_1 … ω_23 are shared by all blocks of a held group.
    """
    out = np.full(S + D * n_blocks, -1, dtype=np.int64)
    out[:S] = np.arange(S)
    nxt = S
    for blocks, h in zip(group_blocks, held, strict=True):
        shared = np.arange(nxt, nxt + D - 6) if h else None
        if shared is not None:
            nxt += D - 6
        for b in blocks:
            o = S + D * int(b)
            out[o : o + 6] = np.arange(nxt, nxt + 6)
            nxt += 6
            if shared is None:
                out[o + 6 : o + D] = np.arange(nxt, nxt + D - 6)
                nxt += D - 6
            else:
                out[o + 6 : o + D] = shared
    return out
