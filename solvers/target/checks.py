"""Bad-input checks of Build Target: a tiny or masked-out person, another person in part of a video.

No bpy. Run after tracking and before anything is fitted or built (paper §3.3, issue #5 §5): each check
either passes, degrades the input with a one-line warning (frames or views left out), or raises a
one-line :class:`TrackingError` when nothing usable remains.

Frames: image pixels, x right, y down; mask pixels are image pixels times ``mask_scale``. Frame numbers in
messages are 1-based (the footage cache's ``frame_000001.jpg`` and Blender's first frame are frame 1).

Thresholds (:class:`CheckSettings`) and why they are where they are:

* Person height: the median vertical extent of the visible keypoints (eyes to heels, about 0.9 of the
  standing height). On MakeHuman's UV layout at 1024² a standing body seen from the front samples its
  median texel at about 0.00068 image pixels per texel per pixel of person height
  (:func:`solvers.target.uv_layout.sampling_density`): 0.52 px/texel at 700 px, 0.14 at 200 px, 0.07 at 100
  px. Below ``sharp_person_px`` = 200 px one video pixel is spread over more than 7 × 7 texels (the
  texture holds the detail of a 140² image of the body, the face is about 25 px tall): a warning. Below
  ``min_person_px`` = 100 px (15 × 15 texels per pixel, a 12 px face, and a 25 px tall mask at the ¼
  mask scale of 1080p footage, so one mask pixel is 4 % of the height and the silhouettes cannot
  constrain the shape) the view is not used; when no view is left, an error.
* Masks: a tracked frame whose person mask covers less than ``empty_mask_fraction`` = 5 % of the
  visible keypoints' box is masked out (real masks cover far more of it). Those frames give no
  silhouette and no texture, so they are left out of the fit and the bake; fewer than
  ``min_mask_frames`` = half of the tracked frames left: a warning; none: the view is not used, and
  with no view left an error.
* Identity: :func:`appearance_descriptor` is an HSV histogram (8 × 4 × 4 bins) of the confident mask
  pixels (≥ 200, eroded by one pixel) in two bands: shoulders to hips, hips to ankles (the upper and
  lower garment). :func:`split_identities` compares the mean descriptors of ``window_s`` (0.25 s)
  before and after every sampled frame: below ``identity_change`` = 0.30 the person changed. The
  threshold is set below any same-person change seen with this descriptor (BENCHMARKS.md): people in
  different clothes are told apart, two people dressed alike against the same background may not be
  (a false split would drop the right person's frames). A later segment rejoins an earlier identity
  when its first window and that identity's last window are at least ``identity_join`` = 0.45 alike
  (hysteresis: a change needs < 0.30, a return ≥ 0.45). The identity seen in the most frames is kept
  when it has at least ``dominance`` = 1.5 times the frames of the next; otherwise no identity
  dominates: an error.
* Unseen texture: more than ``unseen_warn`` = 25 % of the body's texels seen by no frame is warned
  about (a front-only clip leaves about half unseen; a turnaround a few per cent).
* Backlight (#15, :func:`colour_warnings`, on the frames baked, measured by
  :func:`solvers.target.bake_mask.clean_bake_mask`): a person lit from behind (against the sky, a
  window) comes out hazy and pale, and the light bleeds into the texture's edges. Two signs, medians
  over a view's frames, must both show: the kept torso's rim (its pixels within 1 % of the height of
  the cleaned mask's edge) is more than ``backlit_rim_l`` = 1 L* brighter than its core
  (:attr:`~solvers.target.bake_mask.BakeMaskStats.rim_l`: a light from behind brightens a silhouette's
  edge, one from the front or above darkens it), and the person's own contrast (P90 - P10 of L* in the
  core, :attr:`~solvers.target.bake_mask.BakeMaskStats.contrast_l`) is below ``backlit_contrast_l`` =
  28 L* (haze lifts the darks). Measured on every 4th frame of the whole clips (rim; contrast):
  Sports2D's man against the sky (backlit) 5.3; 21.2; Pose2Sim's man in the lab (white walls, lit
  from the ceiling and the front) cam01 -5.5; 39.1, cam02 -3.0; 35.7, cam03 -19.4; 56.6, cam04 -11.7;
  55.3. Each threshold is near the middle of the gap (rim: 5.3 and -3.0; contrast: 21.2 and 35.7),
  and either sign alone separates these clips; both are asked for because each has a confound the
  other lacks: a front-lit person in clothes of one colour is flat too, and a rim can be bright where
  the cleaning leaves blends of a bright wall (the rim taken only within 3 % of the height of the raw
  mask's edge: cam02 +2.1, cam01 -0.6, Sports2D 5.5; the edges of the holes the cleaning cuts, at
  Pose2Sim's markers and waistband, pull the whole rim down). The measure it replaces (the background
  ring's P90 of L* minus the person's: Sports2D 27.8, Pose2Sim 42.3, 35.8, 18.0, -0.6) does not tell a
  white wall behind a lit person from the sky behind a backlit one. A person between ``sharp_person_px`` and
  ``colour_person_px`` = 400 px tall is warned about too: BlazePose's mask comes at about a quarter of
  the image's scale and its soft edge spans a few of its pixels, a large share of a small person's
  limbs (the Sports2D man is 348 px tall; below ``sharp_person_px`` the soft-texture warning says it).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, FloatArray, IntArray, UInt8Array
from ..errors import SolverInputError, TrackingError
from .bake_mask import BakeMaskStats

#: Appearance bins per band (H x S x V) and bands (shoulders-hips, hips-ankles).
HSV_BINS = (8, 4, 4)
N_BANDS = 2
#: Mask pixels of a band needed for its histogram.
MIN_BAND_PIXELS = 15
SHOULDERS, HIPS, ANKLES = (11, 12), (23, 24), (27, 28)


@dataclass(frozen=True)
class CheckSettings:
    """Thresholds of the input checks (see the module docstring for how they were chosen).

    Attributes:
        min_person_px: a view whose person is shorter than this (image pixels) is not used.
        sharp_person_px: below this the texture will be soft: a warning.
        empty_mask_fraction: a mask covering less than this fraction of the visible keypoints' box is
            masked out.
        min_mask_frames: warn when fewer than this fraction of a view's tracked frames have a mask.
        identity_change: windowed appearance similarity below which the person changed.
        identity_join: similarity at or above which a later segment is the same person as an earlier one.
        dominance: the kept identity needs this many times the frames of the next.
        window_s: length of the windows compared, seconds (at least 3 sampled frames).
        max_samples: at most this many frames per view are read for the appearance (evenly spread).
        unseen_warn: warn when more than this fraction of the texture was never seen.
        backlit_rim_l: the person is backlit when the torso's rim is more than this brighter than its
            core, CIELAB L* (median over the baked frames) and
        backlit_contrast_l: the person's contrast (P90 - P10 of L*, median over the baked frames) is
            below this.
        colour_person_px: warn when the person is shorter than this (image pixels): the mask's soft
            edge is a large share of the body, the background can tint the texture.
    """

    min_person_px: float = 100.0
    sharp_person_px: float = 200.0
    empty_mask_fraction: float = 0.05
    min_mask_frames: float = 0.5
    identity_change: float = 0.30
    identity_join: float = 0.45
    dominance: float = 1.5
    window_s: float = 0.25
    max_samples: int = 300
    unseen_warn: float = 0.25
    backlit_rim_l: float = 1.0
    backlit_contrast_l: float = 28.0
    colour_person_px: float = 400.0

    def check(self) -> None:
        """Raise SolverInputError when a setting is out of range."""
        if not 0 < self.min_person_px <= self.sharp_person_px:
            raise SolverInputError("need 0 < min_person_px <= sharp_person_px (image pixels)")
        if not 0.0 <= self.identity_change < self.identity_join <= 1.0:
            raise SolverInputError("need 0 <= identity_change < identity_join <= 1 (similarities)")
        if self.dominance < 1.0 or self.window_s <= 0 or self.max_samples < 2:
            raise SolverInputError("need dominance >= 1, window_s > 0 and max_samples >= 2")
        if math.isnan(self.backlit_rim_l) or math.isnan(self.backlit_contrast_l) or self.colour_person_px < 0:
            raise SolverInputError(
                "need backlit_rim_l, backlit_contrast_l (L*) not NaN and colour_person_px >= 0 (image pixels)"
            )


# --------------------------------------------------------------------------------------------------
# Per-frame measurements
# --------------------------------------------------------------------------------------------------


def person_height_px(keypoints: npt.ArrayLike, visibility: npt.ArrayLike, valid: npt.ArrayLike) -> float:
    """Median over valid frames of the visible keypoints' vertical extent, image pixels.

    Args:
        keypoints: (F, 33, 2) float image pixels.
        visibility: (F, 33) float in [0, 1]; keypoints at >= 0.5 count.
        valid: (F,) bool, frames with the person tracked.

    Returns:
        The median extent over the frames with at least 8 visible keypoints; 0.0 when there is none.
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    seen = np.asarray(visibility, dtype=np.float64) >= 0.5
    ok = np.asarray(valid, dtype=bool) & (seen.sum(axis=1) >= 8)
    if not ok.any():
        return 0.0
    y = np.where(seen, kp[..., 1], np.nan)[ok]
    return float(np.median(np.nanmax(y, axis=1) - np.nanmin(y, axis=1)))


def mask_coverage(
    masks: npt.ArrayLike, mask_scale: float, keypoints: npt.ArrayLike, visibility: npt.ArrayLike
) -> FloatArray:
    """(F,) float64: person mask pixels (>= 128) over the area of the visible keypoints' box.

    Args:
        masks: (F, h, w) uint8 person probability x 255 at ``mask_scale``.
        mask_scale: mask pixels per image pixel.
        keypoints: (F, 33, 2) float image pixels.
        visibility: (F, 33) float; the box spans keypoints at >= 0.5 (all of them if fewer than 4).
    """
    m = np.asarray(masks)
    kp = np.asarray(keypoints, dtype=np.float64) * float(mask_scale)
    seen = np.asarray(visibility, dtype=np.float64) >= 0.5
    few = seen.sum(axis=1) < 4
    seen = seen | few[:, None]
    x = np.where(seen, kp[..., 0], np.nan)
    y = np.where(seen, kp[..., 1], np.nan)
    box = (np.nanmax(x, axis=1) - np.nanmin(x, axis=1) + 1.0) * (
        np.nanmax(y, axis=1) - np.nanmin(y, axis=1) + 1.0
    )
    area = np.count_nonzero(m >= 128, axis=(1, 2)).astype(np.float64)
    out: FloatArray = area / np.maximum(box, 1.0)
    return out


def appearance_descriptor(
    image_bgr: npt.ArrayLike, mask: npt.ArrayLike, keypoints_mask_px: npt.ArrayLike
) -> FloatArray:
    """The person's colours in two bands (shoulders to hips, hips to ankles) for identity checks.

    Args:
        image_bgr: (h, w, 3) uint8 BGR frame at the mask's resolution.
        mask: (h, w) uint8 person probability x 255.
        keypoints_mask_px: (33, 2) float BlazePose keypoints in mask pixels.

    Returns:
        (2, 128) float64: per band an HSV histogram (8 x 4 x 4) summing to 1, or NaN where the band has
        fewer than :data:`MIN_BAND_PIXELS` confident mask pixels.
    """
    img = np.asarray(image_bgr, dtype=np.uint8)
    m = np.asarray(mask, dtype=np.uint8)
    if img.shape[:2] != m.shape:
        raise SolverInputError(f"image {img.shape[:2]} and mask {m.shape} differ: resize to the mask first")
    kp = np.asarray(keypoints_mask_px, dtype=np.float64)
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    core = cv2.erode((m >= 200).astype(np.uint8), np.ones((3, 3), np.uint8))
    rows = np.arange(m.shape[0], dtype=np.float64)[:, None]
    ys = [float(np.mean(kp[list(p), 1])) for p in (SHOULDERS, HIPS, ANKLES)]
    out = np.full((N_BANDS, int(np.prod(HSV_BINS))), np.nan)
    for b, (y0, y1) in enumerate(itertools.pairwise(ys)):
        sel = (core > 0) & (rows >= min(y0, y1)) & (rows <= max(y0, y1))
        if int(np.count_nonzero(sel)) < MIN_BAND_PIXELS:
            continue
        hist = cv2.calcHist(
            [hsv], [0, 1, 2], sel.astype(np.uint8) * 255, list(HSV_BINS), [0, 180, 0, 256, 0, 256]
        ).reshape(-1)
        out[b] = hist / max(float(hist.sum()), 1e-12)
    return out


def descriptor_similarity(a: npt.ArrayLike, b: npt.ArrayLike) -> float:
    """Mean over the bands both descriptors have of 1 - Bhattacharyya distance; NaN when none is shared.

    Args:
        a: (2, 128) float descriptor (NaN rows: band missing).
        b: (2, 128) float descriptor.
    """
    pa, pb = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    both = ~np.isnan(pa[:, 0]) & ~np.isnan(pb[:, 0])
    if not both.any():
        return math.nan
    bc = np.sum(np.sqrt(np.clip(pa[both], 0, None) * np.clip(pb[both], 0, None)), axis=1)
    return float(np.mean(1.0 - np.sqrt(np.clip(1.0 - bc, 0.0, 1.0))))


def _mean_descriptor(d: FloatArray) -> FloatArray:
    """(2, 128) mean of (n, 2, 128) descriptors per band over those that have it (NaN if none)."""
    has = ~np.isnan(d[:, :, 0])  # (n, 2)
    out = np.full(d.shape[1:], np.nan)
    for b in range(d.shape[1]):
        if has[:, b].any():
            m = d[has[:, b], b].mean(axis=0)
            out[b] = m / max(float(m.sum()), 1e-12)
    return out


# --------------------------------------------------------------------------------------------------
# Identity
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class IdentitySplit:
    """Who is seen when in one view.

    Attributes:
        labels: (F,) int64 identity per frame, -1 where the frame is not tracked or not judged.
        main: the kept identity.
        frames: frames per identity (index = label).
        change_frames: frames where the appearance changed (the first frame of each new segment).
        kept: (F,) bool, tracked frames of the main identity (and tracked frames not judged).
    """

    labels: IntArray
    main: int
    frames: tuple[int, ...]
    change_frames: tuple[int, ...]
    kept: BoolArray

    @property
    def n_identities(self) -> int:
        """Distinct people seen."""
        return len(self.frames)


def sample_frames(candidates: npt.ArrayLike, max_samples: int) -> IntArray:
    """Up to ``max_samples`` of the candidate frames, evenly strided (all when there are fewer).

    Args:
        candidates: (F,) bool, frames that may be sampled.
        max_samples: the most frames to return.

    Returns:
        (n,) int64 increasing frame indices.
    """
    idx = np.flatnonzero(np.asarray(candidates, dtype=bool))
    stride = max(1, math.ceil(idx.size / max(1, max_samples)))
    out: IntArray = idx[::stride].astype(np.int64)
    return out


def split_identities(
    frames: npt.ArrayLike,
    descriptors: npt.ArrayLike,
    valid: npt.ArrayLike,
    fps: float,
    settings: CheckSettings | None = None,
    name: str = "the video",
) -> IdentitySplit:
    """Find where the tracked person's appearance changes for good and keep the dominant person.

    Change points: at each sampled frame the mean descriptor of the ``window_s`` before is compared
    with that of the ``window_s`` after (at least 3 samples each, at most that many); a local minimum
    below ``identity_change`` starts a new segment (one per window at most). Each new segment rejoins
    the earlier identity (not the one just left) whose last window it matches at ``identity_join`` or
    better, else it is a new person. Every tracked frame takes the label of its nearest sample.

    Args:
        frames: (n,) int increasing frame indices of the samples.
        descriptors: (n, 2, 128) float, :func:`appearance_descriptor` of each sample.
        valid: (F,) bool, tracked frames of the view.
        fps: frames per second.
        settings: thresholds.
        name: the view's name for messages.

    Returns:
        The split.

    Raises:
        TrackingError: no identity dominates.
    """
    st = settings or CheckSettings()
    ok_frames = np.asarray(valid, dtype=bool)
    n_frames = ok_frames.size
    f = np.asarray(frames, dtype=np.int64).reshape(-1)
    d = np.asarray(descriptors, dtype=np.float64)
    if d.shape != (f.size, N_BANDS, int(np.prod(HSV_BINS))):
        raise SolverInputError(f"descriptors must be ({f.size}, 2, 128), got {d.shape}")
    have = ~np.all(np.isnan(d[:, :, 0]), axis=1)
    f, d = f[have], d[have]
    labels = np.full(n_frames, -1, dtype=np.int64)
    if f.size == 0:
        return IdentitySplit(labels, 0, (0,), (), ok_frames.copy())
    stride = float(np.median(np.diff(f))) if f.size > 1 else 1.0
    w = max(3, round(st.window_s * fps / max(stride, 1.0)))
    stat = np.full(f.size, np.inf)
    for k in range(3, f.size - 2):
        s = descriptor_similarity(_mean_descriptor(d[max(0, k - w) : k]), _mean_descriptor(d[k : k + w]))
        if not math.isnan(s):
            stat[k] = s
    cuts: list[int] = []
    for k in np.argsort(stat, kind="stable"):
        if stat[k] >= st.identity_change:
            break
        if all(abs(int(k) - c) >= w for c in cuts):
            cuts.append(int(k))
    cuts.sort()
    bounds = [0, *cuts, f.size]
    seg_label: list[int] = []
    last_window: list[FloatArray] = []  # per identity, the mean of its latest segment's last window
    for j in range(len(bounds) - 1):
        a, b = bounds[j], bounds[j + 1]
        first = _mean_descriptor(d[a : min(b, a + w)])
        best, best_s = -1, st.identity_join
        for ident, ref in enumerate(last_window):
            if j > 0 and ident == seg_label[-1]:
                continue
            s = descriptor_similarity(first, ref)
            if not math.isnan(s) and s >= best_s:
                best, best_s = ident, s
        if best < 0:
            best = len(last_window)
            last_window.append(first)
        seg_label.append(best)
        last_window[best] = _mean_descriptor(d[max(a, b - w) : b])
    sample_label = np.repeat(np.asarray(seg_label, dtype=np.int64), np.diff(bounds))
    tracked = np.flatnonzero(ok_frames)
    pos = np.clip(np.searchsorted(f, tracked), 1, max(1, f.size - 1))
    if f.size == 1:
        nearest = np.zeros(tracked.size, dtype=np.int64)
    else:
        nearest = np.where(tracked - f[pos - 1] <= f[pos] - tracked, pos - 1, pos)
    labels[tracked] = sample_label[nearest]
    counts = tuple(int(np.count_nonzero(labels == i)) for i in range(len(last_window)))
    order = np.argsort(counts)[::-1]
    main = int(order[0])
    if len(counts) > 1 and counts[main] < st.dominance * counts[int(order[1])]:
        total = max(1, sum(counts))
        raise TrackingError(
            f"{name}: {len(counts)} different people are tracked and none dominates (the most seen is in "
            f"{100 * counts[main] / total:.0f}% of the tracked frames, the next in "
            f"{100 * counts[int(order[1])] / total:.0f}%): trim the video to the target person"
        )
    changes = tuple(int(f[c]) for c in cuts)
    return IdentitySplit(labels, main, counts, changes, ok_frames & (labels == main))


def frame_runs(frames: npt.ArrayLike) -> list[tuple[int, int]]:
    """Runs of (0-based) frame indices as (first, last) pairs, consecutive indices merged.

    Args:
        frames: (n,) int increasing frame indices.
    """
    f = np.asarray(frames, dtype=np.int64).reshape(-1)
    if f.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(f) > 1)
    starts = np.concatenate([[0], breaks + 1])
    ends = np.concatenate([breaks, [f.size - 1]])
    return [(int(f[s]), int(f[e])) for s, e in zip(starts, ends, strict=True)]


def describe_runs(runs: Sequence[tuple[int, int]], fps: float, limit: int = 3) -> str:
    """'frames 81–121 (1.33–2.02 s), 301–341 (…)' at 60 fps: 1-based frames and seconds, ``limit`` runs.

    Args:
        runs: (first, last) 0-based frame indices.
        fps: frames per second.
        limit: runs listed before '…'.
    """
    parts = []
    for a, b in runs[:limit]:
        t = f"{a / fps:.2f}–{(b + 1) / fps:.2f} s"
        parts.append(f"{a + 1}–{b + 1} ({t})" if b > a else f"{a + 1} ({t})")
    more = ", …" if len(runs) > limit else ""
    word = "frames" if len(runs) > 1 or (runs and runs[0][1] > runs[0][0]) else "frame"
    return f"{word} {', '.join(parts)}{more}"


# --------------------------------------------------------------------------------------------------
# Views
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ViewInput:
    """One view's tracked person, as the checks need it.

    Attributes:
        name: the video's file name (for messages).
        keypoints: (F, 33, 2) float64 image pixels.
        visibility: (F, 33) float64 in [0, 1].
        valid: (F,) bool, frames with the person tracked.
        masks: (F, h, w) uint8 person probability x 255 at ``mask_scale``.
        mask_scale: mask pixels per image pixel.
        fps: frames per second.
    """

    name: str
    keypoints: FloatArray
    visibility: FloatArray
    valid: BoolArray
    masks: UInt8Array
    mask_scale: float
    fps: float


@dataclass(frozen=True)
class ViewCheck:
    """What the checks found in one view.

    Attributes:
        name: the video's file name.
        used: the view is fitted and baked.
        reason: why it is not used ("" when used).
        person_height_px: median height of the person's visible keypoints, image pixels.
        tracked_frames: frames with the person tracked.
        mask_frames: tracked frames with a usable (not masked-out) mask.
        keep: (F,) bool, the frames left for the fit and the bake (tracked, a usable mask, the main
            person).
        masked_out: (F,) bool, tracked frames whose mask is (near-)empty.
        identity: the identity split, or None when it was not judged (the view is not used).
        other_person_frames: tracked frames showing another person (left out).
        warnings: one-line messages about this view.
    """

    name: str
    used: bool
    reason: str
    person_height_px: float
    tracked_frames: int
    mask_frames: int
    keep: BoolArray
    masked_out: BoolArray
    identity: IdentitySplit | None
    other_person_frames: int
    warnings: tuple[str, ...]

    def summary(self) -> dict[str, object]:
        """JSON-ready numbers for a report."""
        return {
            "video": self.name,
            "used": self.used,
            "reason": self.reason,
            "person_height_px": round(self.person_height_px, 1),
            "tracked_frames": self.tracked_frames,
            "mask_frames": self.mask_frames,
            "other_person_frames": self.other_person_frames,
            "frames_kept": int(np.count_nonzero(self.keep)),
        }


@dataclass(frozen=True)
class InputCheck:
    """The checks of all views.

    Attributes:
        views: one per input view, in order.
        warnings: one-line messages, view by view.
    """

    views: tuple[ViewCheck, ...]
    warnings: tuple[str, ...]

    @property
    def used(self) -> tuple[int, ...]:
        """Indices of the views that are fitted and baked."""
        return tuple(i for i, v in enumerate(self.views) if v.used)


#: ``descriptors(view index, frame indices) -> (n, 2, 128)``: the appearance of the sampled frames.
DescriptorSource = Callable[[int, IntArray], FloatArray]


def check_views(
    views: Sequence[ViewInput],
    descriptors: DescriptorSource | None = None,
    settings: CheckSettings | None = None,
) -> InputCheck:
    """Check every view's person: size, masks, identity; decide which frames and views are used.

    Order per view: the person's height (below ``min_person_px``: the view is not used), the masks
    (no usable mask: the view is not used), then, when ``descriptors`` is given, the identity on up to
    ``max_samples`` frames with a usable mask. Degraded views get a warning each.

    Args:
        views: the tracked views, in input order.
        descriptors: the appearance source, called only for views still in use; None skips identity.
        settings: thresholds.

    Returns:
        The check.

    Raises:
        TrackingError: no view is usable (one line naming why for each: no person, too small, masked
            out, or several people and none dominating).
    """
    st = settings or CheckSettings()
    st.check()
    if not views:
        raise SolverInputError("give at least one view to check")
    out: list[ViewCheck] = []
    warnings: list[str] = []
    for i, v in enumerate(views):
        valid = np.asarray(v.valid, dtype=bool)
        n_tracked = int(np.count_nonzero(valid))
        height = person_height_px(v.keypoints, v.visibility, valid)
        if n_tracked:
            cover = mask_coverage(v.masks, v.mask_scale, v.keypoints, v.visibility)
            masked_out = valid & (cover < st.empty_mask_fraction)
        else:  # nobody in this view (its arrays may have no frames at all)
            masked_out = valid.copy()
        has_mask = valid & ~masked_out
        n_mask = int(np.count_nonzero(has_mask))
        mask_px = height * v.mask_scale
        reason = ""
        if n_tracked == 0:
            reason = "no person found: film the target person, whole and upright"
        elif height < st.min_person_px:
            reason = (
                f"the person is only {height:.0f} px tall (need at least {st.min_person_px:.0f} px, "
                f"{st.sharp_person_px:.0f}+ for a sharp texture): film closer or at a higher resolution"
            )
        elif n_mask == 0:
            reason = (
                "the person's mask is empty in every tracked frame (masked out or hidden): film the whole "
                "person, unoccluded"
            )
        view_warn: list[str] = []
        ident: IdentitySplit | None = None
        keep = has_mask.copy()
        n_other = 0
        if not reason:
            if height < st.sharp_person_px:
                view_warn.append(
                    f"{v.name}: the person is only {height:.0f} px tall ({mask_px:.0f} px in the masks): the "
                    f"texture will be soft and the silhouettes coarse; film closer or at a higher "
                    f"resolution ({st.sharp_person_px:.0f}+ px) for a sharp target"
                )
            if n_mask < st.min_mask_frames * n_tracked:
                view_warn.append(
                    f"{v.name}: the person's mask is empty in {100 * (n_tracked - n_mask) / n_tracked:.0f}% "
                    f"of the tracked frames (masked out or hidden): the silhouettes and texture come from "
                    f"the other {n_mask} frames"
                )
            if descriptors is not None:
                sel = sample_frames(has_mask, st.max_samples)
                try:
                    ident = split_identities(sel, descriptors(i, sel), has_mask, v.fps, st, v.name)
                except TrackingError as err:  # no identity dominates: this view is not used
                    reason = str(err).removeprefix(f"{v.name}: ")
                    keep[:] = False
                other = has_mask & ~ident.kept if ident is not None else np.zeros_like(has_mask)
                n_other = int(np.count_nonzero(other))
                if n_other and ident is not None:
                    keep &= ident.kept
                    runs = frame_runs(np.flatnonzero(other))
                    view_warn.append(
                        f"{v.name}: {describe_runs(runs, v.fps)} show a different person; not used"
                    )
        else:
            keep[:] = False
        used = not reason
        if not used:
            view_warn.append(f"{v.name}: not used: {reason}")
        out.append(
            ViewCheck(
                v.name,
                used,
                reason,
                height,
                n_tracked,
                n_mask,
                keep,
                masked_out,
                ident,
                n_other,
                tuple(view_warn),
            )
        )
        warnings += view_warn
    if not any(c.used for c in out):
        if len(out) == 1:
            raise TrackingError(f"{out[0].name}: {out[0].reason}")
        raise TrackingError("no usable video: " + "; ".join(f"{c.name}: {c.reason}" for c in out))
    return InputCheck(tuple(out), tuple(warnings))


def unseen_warning(unseen_fraction: float, threshold: float = CheckSettings.unseen_warn) -> str | None:
    """The warning for a texture with more than ``threshold`` of its body texels never seen, or None.

    Args:
        unseen_fraction: fraction of the covered texels no observation saw, [0, 1].
        threshold: warn above this fraction.
    """
    if not unseen_fraction > threshold:
        return None
    return (
        f"{100 * unseen_fraction:.0f}% of the body was never seen (filled by mirroring and inpainting): "
        "film the person from all sides (front, back, both profiles) for a better texture"
    )


def colour_warnings(
    name: str,
    light: Sequence[BakeMaskStats],
    height_px: float,
    settings: CheckSettings | None = None,
) -> list[str]:
    """The warnings of a view whose light may tint the texture (#15): backlit, or a small person.

    Backlit: the median over the frames of the torso's rim against its core
    (:attr:`~solvers.target.bake_mask.BakeMaskStats.rim_l`, frames where it was measured) above
    ``backlit_rim_l`` and the median of the person's contrast
    (:attr:`~solvers.target.bake_mask.BakeMaskStats.contrast_l`) below ``backlit_contrast_l``.

    Args:
        name: the video's file name (for messages).
        light: what :func:`solvers.target.bake_mask.clean_bake_mask` measured on each baked frame;
            empty when nothing was measured.
        height_px: the person's height, image pixels (:func:`person_height_px`).
        settings: thresholds; None for the defaults.

    Returns:
        Zero, one or two one-line messages, each saying how to film it better.
    """
    st = settings or CheckSettings()
    st.check()
    out = []
    rims = np.array([s.rim_l for s in light if s.rim_l is not None], dtype=np.float64)
    contrasts = np.array([s.contrast_l for s in light], dtype=np.float64)
    rims, contrasts = rims[np.isfinite(rims)], contrasts[np.isfinite(contrasts)]
    if rims.size and contrasts.size:
        rim, contrast = float(np.median(rims)), float(np.median(contrasts))
        if rim > st.backlit_rim_l and contrast < st.backlit_contrast_l:
            out.append(
                f"{name}: the person looks backlit (the body's edges {rim:.0f} L* brighter than its middle, "
                f"a flat, hazy {contrast:.0f} L* of contrast): the light behind bleeds into the texture and "
                "pales it; film with the light behind the camera, against a darker background"
            )
    if st.sharp_person_px <= height_px < st.colour_person_px:
        out.append(
            f"{name}: the person is only {height_px:.0f} px tall: the mask's soft edge is a large share of "
            f"the body and the background can tint the texture; film closer ({st.colour_person_px:.0f}+ px)"
        )
    return out
