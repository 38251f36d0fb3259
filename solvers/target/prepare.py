"""Input checks and preparation of the target shape fit: view checks, label swaps, frames, height evidence.

No bpy. Frames and units as in :mod:`solvers.target.shape`.
"""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray, IntArray
from ..body.landmarks import N_LANDMARKS
from ..body.makehuman import MakeHumanBody
from ..errors import SolverInputError, TrackingError
from .checks import person_height_px
from .data import TargetSettings, TargetView
from .label_agreement import MAX_AGREEMENT_VIEWS, resolve_label_agreement
from .label_swaps import FIRST_LOWER_LANDMARK, MIRROR_LANDMARKS, LabelSwaps, resolve_label_swaps
from .problem import LandmarkTemplates
from .silhouette import MASK_THRESHOLD, MIN_MASK_PIXELS

log = logging.getLogger(__name__)


def check_view(i: int, v: TargetView) -> None:
    """Check one view's arrays.

    Raises:
        SolverInputError: bad shapes, intrinsics, transform, masks or non-finite keypoints.
        TrackingError: the person is not tracked in any frame, or every tracked frame's mask is empty.
    """
    name = f"view {i}"
    f = v.n_frames
    k = np.asarray(v.k_matrix)
    if k.shape != (3, 3) or not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise SolverInputError(
            f"{name}: k_matrix must be a finite (3, 3) intrinsic matrix, got shape {k.shape}"
        )
    if v.T_cam_from_world is not None:
        t = np.asarray(v.T_cam_from_world)
        if t.shape != (4, 4) or not np.allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3), atol=1e-6):
            raise SolverInputError(f"{name}: T_cam_from_world must be a (4, 4) rigid transform (metres)")
    expect = {
        "keypoints": (np.shape(v.keypoints), (f, N_LANDMARKS, 2)),
        "visibility": (np.shape(v.visibility), (f, N_LANDMARKS)),
        "valid": (np.shape(v.valid), (f,)),
    }
    if v.world is not None:
        expect["world"] = (np.shape(v.world), (f, N_LANDMARKS, 3))
    for arr, (got, want) in expect.items():
        if got != want:
            raise SolverInputError(f"{name}: {arr} has shape {got}, expected {want} (F = {f} frames)")
    m = np.asarray(v.masks)
    if m.ndim != 3 or m.shape[0] != f or m.dtype != np.uint8:
        raise SolverInputError(f"{name}: masks must be (F = {f}, h, w) uint8, got {m.shape} {m.dtype}")
    w, h = v.image_size
    if w <= 0 or h <= 0 or not v.mask_scale > 0:
        raise SolverInputError(
            f"{name}: image_size {v.image_size} and mask_scale {v.mask_scale} must be positive"
        )
    exp_h, exp_w = h * v.mask_scale, w * v.mask_scale
    if abs(m.shape[1] - exp_h) > 1.5 or abs(m.shape[2] - exp_w) > 1.5:
        raise SolverInputError(
            f"{name}: masks are {m.shape[2]}x{m.shape[1]} px, but image_size {w}x{h} at mask_scale "
            f"{v.mask_scale:g} gives {exp_w:.0f}x{exp_h:.0f}; pass the scale the masks were made at"
        )
    if m.shape[1] < 8 or m.shape[2] < 8:
        raise SolverInputError(f"{name}: masks of {m.shape[2]}x{m.shape[1]} px are too small (need >= 8x8)")
    if f < 1 or not np.any(v.valid):
        raise TrackingError(
            f"{name}: the person is not tracked in any frame (valid is all False); nothing to fit"
        )
    if not np.all(np.isfinite(np.asarray(v.keypoints)[np.asarray(v.valid)])):
        raise SolverInputError(f"{name}: keypoints of valid frames must be finite (found NaN or inf)")
    area = np.count_nonzero(m >= MASK_THRESHOLD, axis=(1, 2))
    if not np.any(area[np.asarray(v.valid)] >= MIN_MASK_PIXELS):
        raise TrackingError(
            f"{name}: every person mask of the tracked frames is empty; track with segmentation masks on "
            "(or check mask_scale / thresholding: the person is >= 128)"
        )


def frame_scores(
    v: TargetView, lms: LandmarkTemplates, st: TargetSettings, swaps: LabelSwaps | None = None
) -> FloatArray:
    """(F,) usefulness of each frame: mean visibility of the used landmarks, 0 if unusable.

    With ``swaps``, a frame whose landmarks jump away from its neighbours' and back is worth less:
    the score is divided by ``1 + (jitter / (2 swap_sigma))²``.
    """
    vis = np.asarray(v.visibility, dtype=np.float64)[:, lms.ids]
    seen = vis >= st.min_visibility
    area = np.count_nonzero(np.asarray(v.masks) >= MASK_THRESHOLD, axis=(1, 2))
    ok = np.asarray(v.valid) & (seen.sum(axis=1) >= 8) & (area >= MIN_MASK_PIXELS)
    score = np.where(seen, vis, 0.0).mean(axis=1) + 1e-3
    if swaps is not None:
        score = score / (1.0 + (swaps.jitter / (2.0 * st.swap_sigma)) ** 2)
    out: FloatArray = np.where(ok, score, 0.0)
    return out


def select_frames(scores: npt.ArrayLike, max_frames: int) -> IntArray:
    """Up to ``max_frames`` frames spread evenly over the usable ones, the best-scored in each bin.

    Args:
        scores: (F,) float >= 0, 0 = unusable.
        max_frames: the most frames to keep (>= 1).

    Returns:
        (F_sel,) int64 increasing frame indices; empty when no frame is usable.
    """
    s = np.asarray(scores, dtype=np.float64)
    cand = np.flatnonzero(s > 0)
    if cand.size == 0:
        return np.zeros(0, dtype=np.int64)
    n = min(max(1, max_frames), cand.size)
    out = [int(b[np.argmax(s[b])]) for b in np.array_split(cand, n)]
    return np.asarray(out, dtype=np.int64)


def scaled_sigmas(views: tuple[TargetView, ...], settings: TargetSettings) -> TargetSettings:
    """``settings`` with the keypoint and silhouette σ scaled to the person's image size.

    See :attr:`solvers.target.data.TargetSettings.sigma_reference_px`: factor max(1, h / reference), h the
    median over views of :func:`solvers.target.checks.person_height_px`.
    """
    if settings.sigma_reference_px is None:
        return settings
    if settings.sigma_reference_px <= 0:
        raise SolverInputError(f"sigma_reference_px must be > 0 or None, got {settings.sigma_reference_px}")
    heights = [h for h in (person_height_px(v.keypoints, v.visibility, v.valid) for v in views) if h > 0]
    factor = max(1.0, float(np.median(heights)) / settings.sigma_reference_px) if heights else 1.0
    return replace(
        settings,
        sigma_keypoint_px=settings.sigma_keypoint_px * factor,
        sigma_silhouette_px=settings.sigma_silhouette_px * factor,
    )


def world_height_evidence(
    model: MakeHumanBody, views: tuple[TargetView, ...], shape0: FloatArray, st: TargetSettings
) -> tuple[float | None, str]:
    """The height BlazePose's world landmarks give, pooled over the views' tracked frames.

    :func:`solvers.source.shape_estimation.estimate_shape` (height, gender and proportions fitted to the
    median limb lengths) from ``shape0``. Returns (metres, "") or (None, why it is not available).
    """
    if not st.world_height:
        return None, "the world-landmark height evidence is off (TargetSettings.world_height)"
    seen = [v for v in views if v.world is not None]
    if not seen:
        return None, "the views carry no BlazePose world landmarks"
    from ..source.shape_estimation import estimate_shape, measure_segments

    world = np.concatenate([np.asarray(v.world, dtype=np.float64) for v in seen])
    vis = np.concatenate([np.asarray(v.visibility, dtype=np.float64) for v in seen])
    vis = np.where(np.isfinite(world).all(axis=-1), vis, 0.0)
    world = np.nan_to_num(world)
    valid = np.concatenate([np.asarray(v.valid, dtype=bool) for v in seen])
    measured, _ = measure_segments(world, vis, valid)
    if len(measured) < 2:
        return None, (
            f"BlazePose's world landmarks measured only {len(measured)} limb segment(s) (need 2 seen "
            "clearly in 5+ frames)"
        )
    est = estimate_shape(model, world, vis, valid, shape0=shape0)
    log.info(
        "target shape: height %.3f m from the world landmarks' limb lengths (%d frames; %s)",
        est.height_m,
        est.frames_used,
        ", ".join(f"{k} {100 * v:.1f} cm" for k, v in sorted(est.measured_m.items())),
    )
    return est.height_m, ""


def fix_label_swaps(
    views: tuple[TargetView, ...], st: TargetSettings, synchronized: bool | None = None
) -> tuple[tuple[TargetView, ...], list[LabelSwaps | None]]:
    """The views with their swapped left/right labels exchanged back, and the swaps found per view.

    Each view's labels come from :func:`solvers.target.label_swaps.resolve_label_swaps` on its own frames.
    With ``swap_cross_view``, two or more calibrated views and ``synchronized`` not False (frame k of every
    view is one instant), the cells (view, frame, body half) that
    :func:`solvers.target.label_agreement.resolve_label_agreement` decides in the calibrated views' common
    frames take its labels instead (up to :data:`solvers.target.label_agreement.MAX_AGREEMENT_VIEWS`
    calibrated views; more keep the single-view labels). A combined labelling's ``jitter`` and ``cost`` are
    those of the single-view path that keeps it.
    """
    if not st.fix_label_swaps:
        return views, [None] * len(views)
    found = [
        resolve_label_swaps(
            v.keypoints,
            v.visibility,
            v.valid,
            sigma=st.swap_sigma,
            swap_cost=st.swap_cost,
            agreement=st.swap_agreement,
        )
        for v in views
    ]
    calibrated = [i for i, v in enumerate(views) if v.T_cam_from_world is not None]
    n_cross = dict.fromkeys(range(len(views)), 0)
    if st.swap_cross_view and synchronized is not False and 2 <= len(calibrated) <= MAX_AGREEMENT_VIEWS:
        cams = [views[i].calibration(f"view {i}") for i in calibrated]
        agree = resolve_label_agreement(
            cams,
            [views[i].keypoints for i in calibrated],
            [views[i].visibility for i in calibrated],
            [views[i].valid for i in calibrated],
            mirror=MIRROR_LANDMARKS,
            lower=np.arange(N_LANDMARKS) >= FIRST_LOWER_LANDMARK,
            min_visibility=st.min_visibility,
        )
        keep_labels = 1e9  # a swap_cost that lets the single-view path relabel nothing
        for n, i in enumerate(calibrated):
            v, sw = views[i], found[i]
            upper = np.where(agree.decided_upper[n], agree.upper[n], sw.upper)
            lower = np.where(agree.decided_lower[n], agree.lower[n], sw.lower)
            n_cross[i] = int(np.count_nonzero(agree.decided_upper[n] | agree.decided_lower[n]))
            kp, vis = LabelSwaps(upper, lower, sw.jitter, sw.cost).apply(v.keypoints, v.visibility)
            path = resolve_label_swaps(
                kp, vis, v.valid, sigma=st.swap_sigma, swap_cost=keep_labels, agreement=st.swap_agreement
            )
            found[i] = LabelSwaps(upper, lower, path.jitter, path.cost)
    out: list[TargetView] = []
    for i, (v, sw) in enumerate(zip(views, found, strict=True)):
        if sw.n_swapped:
            kp, vis = sw.apply(v.keypoints, v.visibility)
            v = replace(v, keypoints=kp, visibility=vis)
            log.info(
                "target shape: view %d, left/right labels exchanged back in %d of %d frames (upper body "
                "%d, lower body %d; %d frames decided across views)",
                i,
                sw.n_swapped,
                v.n_frames,
                int(sw.upper.sum()),
                int(sw.lower.sum()),
                n_cross[i],
            )
        out.append(v)
    return tuple(out), [*found]
