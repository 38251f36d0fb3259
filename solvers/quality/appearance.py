"""How the person looks per body region (median CIELAB of torso and legs) and blown highlights (#15).

No bpy; numpy and OpenCV. :func:`region_masks` cuts out the torso (person pixels inside the
shoulder-hip quadrilateral) and legs (person pixels near the hip->knee->ankle segments, outside it)
from the BlazePose person mask (probability >= 0.5, eroded so that background bleed stays out);
:class:`RegionStats` / :func:`appearance_of_track` keep a bounded, deterministic subsample of CIELAB
pixels per region and count blown pixels; :func:`compare_appearance` gives the report's figures.

Images: (H, W, 3) uint8 **BGR**. Keypoints: BlazePose's 33 (``LANDMARK_NAMES`` order), image pixels,
x right, y down, origin at the top-left corner; mask pixel (row i, column j) is centred on image pixel
``(j + ½, i + ½) / s``, s = ``mask_scale``. Colours: CIELAB (:func:`bgr_to_lab`); ΔE is CIE76. Regions
are read on the frame area-averaged (``INTER_AREA``) to the mask's size; blown pixels (any channel
>= 250) are counted at full resolution, on the person upsampled bilinearly, thresholded at 0.5 and
eroded by ``round(erode_px / s)`` pixels (averaging would dilute a clipped highlight).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable
from dataclasses import astuple, dataclass

import cv2
import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, Float32Array, FloatArray, UInt8Array
from ..errors import SolverInputError
from ..source.blazepose import NUM_LANDMARKS
from ..source.pose_video import PoseTrack

REGIONS = ("torso", "legs")
BLOWN_LEVEL = 250  # any BGR channel at this value or above makes a pixel blown
# goals of #15: L* ratio to the source actor ±10 %, a*b* distance to the target <= 5, blown <= 2x target
LUMINANCE_TOLERANCE, CHROMA_DELTA_MAX, BLOWN_FACTOR_MAX = 0.10, 5.0, 2.0

_QUAD = [11, 12, 24, 23]  # left shoulder, right shoulder, right hip, left hip: a closed loop
_LEGS = ((23, 25, 27), (24, 26, 28))  # (hip, knee, ankle), left then right


@dataclass(frozen=True)
class AppearanceOptions:
    """How the regions are cut out and sampled.

    ``leg_radius``: half-thickness of the leg segments over the body scale, the torso length (shoulder
    midpoint to hip midpoint) or without shoulders the longest seen thigh (hip to knee). 0.15 is a
    design choice (about a thigh's half-width by eye, not measured) that keeps hands hanging beside
    the thighs mostly out; the person mask trims the rest.
    """

    min_visibility: float = 0.5  # a keypoint is seen at this BlazePose visibility or more
    erode_px: int = 2  # erosion radius of the person mask, mask pixels (elliptical kernel; 0: none)
    leg_radius: float = 0.15  # fraction of the body scale (above)
    max_samples: int = 100_000  # most CIELAB pixels kept per region (12 bytes each)

    def __post_init__(self) -> None:
        ok = 0 <= self.min_visibility <= 1 and self.erode_px >= 0 and self.max_samples >= 1
        if not (ok and 0 < self.leg_radius < math.inf):
            raise SolverInputError(
                f"need 0 <= min_visibility <= 1, erode_px >= 0, leg_radius > 0, max_samples >= 1; got {self}"
            )


@dataclass(frozen=True)
class RegionMasks:
    """The body regions of one frame, (h, w) bool at the mask's resolution."""

    torso: BoolArray  # eroded person pixels inside the shoulder-hip quadrilateral
    legs: BoolArray  # eroded person pixels near the hip->knee->ankle segments, outside the quadrilateral


@dataclass(frozen=True)
class RegionAppearance:
    """One region's colour over a clip."""

    median_lab: tuple[float, float, float] | None  # per-channel medians (L*, a*, b*); None: no pixel
    pixel_count: int  # the region's pixels over the clip, mask resolution
    samples: int  # pixels kept for the medians: every k-th (k a power of 2) of a per-frame shuffle
    frames_used: int  # frames in which the region had a pixel
    lstar_spread: float | None = None  # P80 - P20 of L* over the kept pixels (the light's contrast on it)


@dataclass(frozen=True)
class AppearanceStats:
    """How the person looks in one clip."""

    torso: RegionAppearance
    legs: RegionAppearance
    blown_share: float | None  # blown_pixels / person_pixels; None when the person had no pixel
    person_pixels: int  # the person's pixels over the clip, full frame resolution
    blown_pixels: int  # those with any BGR channel >= 250
    frames: int  # frames measured


@dataclass(frozen=True)
class RegionPair:
    """One figure per region; None where it could not be measured."""

    torso: float | None
    legs: float | None

    def rounded(self, ndigits: int) -> dict[str, float | None]:
        """``{"torso": ..., "legs": ...}`` rounded to ``ndigits`` decimals."""
        return {"torso": _round(self.torso, ndigits), "legs": _round(self.legs, ndigits)}


@dataclass(frozen=True)
class AppearanceGoals:
    """The goals of #15, each None where it could not be judged."""

    luminance: bool | None  # every measured region's L* ratio to the source actor within ±10 %
    chroma: bool | None  # every measured region's a*b* distance to the target footage <= 5
    blown: bool | None  # the output's blown share <= 2x the target footage's

    @property
    def all_met(self) -> bool | None:
        """False if a goal fails, True if every judged goal holds, None if none was judged."""
        judged = [g for g in (self.luminance, self.chroma, self.blown) if g is not None]
        return all(judged) if judged else None


@dataclass(frozen=True)
class AppearanceComparison:
    """The output against the source actor (luminance) and the target footage (chroma)."""

    luminance_ratio_vs_source_actor: RegionPair  # median L* of the output / of the source actor
    chroma_delta_vs_target: RegionPair  # sqrt(Δa*² + Δb*²) between the output's and target's medians
    delta_e_vs_target: RegionPair  # CIE76 ΔE (L* included) between the same medians, for information
    blown_share: float | None  # the output's
    blown_share_target: float | None  # the target footage's

    def as_report(self) -> dict[str, object]:
        """The report's ``appearance`` entry, JSON-ready (ratios to 3 decimals, ΔE 2, shares 5)."""
        return {
            "luminance_ratio_vs_source_actor": self.luminance_ratio_vs_source_actor.rounded(3),
            "chroma_delta_vs_target": self.chroma_delta_vs_target.rounded(2),
            "blown_share": _round(self.blown_share, 5),
            "blown_share_target": _round(self.blown_share_target, 5),
        }

    def as_full_report(self) -> dict[str, object]:
        """:meth:`as_report` with the CIE76 ``delta_e_vs_target`` and ``goals_met`` (None: not judged)."""
        goals = self.goals_met()
        return {
            **self.as_report(),
            "delta_e_vs_target": self.delta_e_vs_target.rounded(2),
            "goals_met": {
                "luminance": goals.luminance,
                "chroma": goals.chroma,
                "blown": goals.blown,
                "all": goals.all_met,
            },
        }

    def goals_met(self) -> AppearanceGoals:
        """The goals of #15, judged on the unrounded figures."""
        ratios = [r for r in astuple(self.luminance_ratio_vs_source_actor) if r is not None]
        chroma = [c for c in astuple(self.chroma_delta_vs_target) if c is not None]
        out, tgt = self.blown_share, self.blown_share_target
        blown = None if out is None or tgt is None else out <= BLOWN_FACTOR_MAX * tgt
        return AppearanceGoals(
            luminance=all(abs(r - 1.0) <= LUMINANCE_TOLERANCE for r in ratios) if ratios else None,
            chroma=all(c <= CHROMA_DELTA_MAX for c in chroma) if chroma else None,
            blown=blown,
        )


def _round(value: float | None, ndigits: int) -> float | None:
    return None if value is None else round(float(value), ndigits)


_LINEAR = np.array(
    [c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4 for c in np.arange(256) / 255]
)
_XYZ_FROM_RGB = np.array([[0.4124564, 0.3575761, 0.1804375], [0.2126729, 0.7151522, 0.0721750],
                          [0.0193339, 0.1191920, 0.9503041]])  # fmt: skip
_WHITE = _XYZ_FROM_RGB.sum(axis=1)  # D65 white, XYZ


def linear_to_lab(linear_rgb: npt.ArrayLike) -> FloatArray:
    """CIELAB (D65) of (..., 3) linear Rec.709 RGB, clipped to 0..1 first (as an 8-bit sRGB file holds it)."""
    x = np.clip(np.asarray(linear_rgb, dtype=np.float64), 0.0, 1.0)
    t = (x @ _XYZ_FROM_RGB.T) / _WHITE
    f = np.where(t > (6 / 29) ** 3, np.cbrt(t), t / (3 * (6 / 29) ** 2) + 4 / 29)
    out: FloatArray = np.stack(
        [116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])], -1
    )
    return out


def lab_to_linear(lab: npt.ArrayLike) -> FloatArray:
    """(..., 3) linear Rec.709 RGB of CIELAB (D65) colours (may leave 0..1 for out-of-gamut colours)."""
    c = np.asarray(lab, dtype=np.float64)
    fy = (c[..., 0] + 16) / 116
    f = np.stack([fy + c[..., 1] / 500, fy, fy - c[..., 2] / 200], -1)
    t = np.where(f > 6 / 29, f**3, 3 * (6 / 29) ** 2 * (f - 4 / 29))
    out: FloatArray = (t * _WHITE) @ np.linalg.inv(_XYZ_FROM_RGB).T
    return out


def bgr_to_lab(pixels_bgr: npt.ArrayLike) -> Float32Array:
    """CIELAB of 8-bit sRGB pixels by the CIE formulas.

    Not ``cv2.cvtColor``: OpenCV 4.11's float BGR2Lab is off the formulas by up to 0.18 L*, 0.32 a*
    over 2000 random colours (grey 119: 49.85, not 50.03); its 8-bit path scales L* and offsets a*b*.

    Args:
        pixels_bgr: (..., 3) uint8 BGR, sRGB-encoded (an image or a list of pixels).

    Returns:
        (..., 3) float32 L* (0..100), a*, b* (signed); white (255, 255, 255) is (100, 0, 0).
    """
    px = np.asarray(pixels_bgr)
    if px.dtype != np.uint8 or px.ndim < 1 or px.shape[-1] != 3:
        raise SolverInputError(f"pixels must be (..., 3) uint8 BGR, got {px.dtype} {px.shape}")
    return np.asarray(linear_to_lab(_LINEAR[px[..., ::-1]]), dtype=np.float32)


def region_masks(
    keypoints: npt.ArrayLike,
    visibility: npt.ArrayLike,
    person_mask: npt.ArrayLike,
    mask_scale: float,
    *,
    options: AppearanceOptions | None = None,
) -> RegionMasks:
    """The torso and legs of one frame, at the mask's resolution.

    Args:
        keypoints: (33, 2) float image pixels, BlazePose order.
        visibility: (33,) float in [0, 1].
        person_mask: (h, w) uint8 person probability x 255 at ``mask_scale``.
        mask_scale: mask pixels per image pixel, > 0.
        options: visibility threshold, erosion and leg thickness; None for the defaults.

    Returns:
        The regions. The torso is empty unless both shoulders and hips are seen; a leg segment is left
        out unless both its ends are seen.
    """
    opts = options or AppearanceOptions()
    kp, vis, prob, scale = _check_pose(keypoints, visibility, person_mask, mask_scale)
    seen = (vis >= opts.min_visibility) & np.isfinite(kp).all(axis=1)
    pts, torso, legs = kp * scale, np.zeros(prob.shape, dtype=bool), np.zeros(prob.shape, dtype=bool)
    has_quad = bool(seen[_QUAD].all())  # body scale: the torso length, or the longest seen thigh
    body = float(np.linalg.norm(pts[[11, 12]].mean(0) - pts[[23, 24]].mean(0))) if has_quad else 0.0
    thighs = [float(np.linalg.norm(pts[h] - pts[k])) for h, k, _ in _LEGS if seen[h] and seen[k]]
    body = body if body > 0.0 else max(thighs, default=0.0)
    segs = [(a, b) for c in _LEGS for a, b in itertools.pairwise(c) if seen[a] and seen[b] and body > 0.0]
    used = pts[(_QUAD if has_quad else []) + [i for seg in segs for i in seg]]
    radius = opts.leg_radius * body
    if used.size == 0:
        return RegionMasks(torso=torso, legs=legs)
    # one window around the keypoints used; pixel centres (x, y) = (j + 0.5, i + 0.5)
    c0, r0 = np.clip(np.floor(used.min(0) - radius), 0, None).astype(int)
    c1, r1 = np.clip(np.ceil(used.max(0) + radius) + 1, 0, prob.shape[::-1]).astype(int)
    yy, xx = np.mgrid[r0:r1, c0:c1].astype(np.float64) + 0.5
    quad = np.zeros(xx.shape, dtype=bool)
    if has_quad:  # even-odd rule over the closed loop
        for (x1, y1), (x2, y2) in zip(pts[_QUAD], np.roll(pts[_QUAD], -1, axis=0), strict=True):
            dy = y2 - y1 if y2 != y1 else 1.0
            quad ^= ((y1 > yy) != (y2 > yy)) & (xx < x1 + (yy - y1) * (x2 - x1) / dy)
    zone = np.zeros(xx.shape, dtype=bool)
    for a, b in segs:  # within radius of the segment p-q
        p, d = pts[a], pts[b] - pts[a]
        t = np.clip(((xx - p[0]) * d[0] + (yy - p[1]) * d[1]) / max(float(d @ d), 1e-12), 0.0, 1.0)
        zone |= np.hypot(xx - p[0] - t * d[0], yy - p[1] - t * d[1]) <= radius
    person = _person(prob, opts.erode_px)[r0:r1, c0:c1]
    torso[r0:r1, c0:c1], legs[r0:r1, c0:c1] = person & quad, person & zone & ~quad
    return RegionMasks(torso=torso, legs=legs)


def _person(prob: UInt8Array, erode_px: int) -> BoolArray:
    """Probability >= 0.5, eroded by ``erode_px`` pixels (the image border does not erode)."""
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * erode_px + 1,) * 2)  # 1x1 at 0: none
    return np.asarray(cv2.erode((prob >= 128).astype(np.uint8), kernel), dtype=bool)


class _Subsample:
    """Every ``stride``-th value of a per-batch shuffled stream; the stride doubles when full."""

    def __init__(self, cap: int) -> None:
        self.cap, self.stride, self.seen, self.size, self.frames = cap, 1, 0, 0, 0
        self.chunks: list[Float32Array] = []
        self.rng = np.random.default_rng(15)  # fixed seed; shuffled, a stride cannot pick one column

    def add(self, values: Float32Array) -> None:
        kept = values[self.rng.permutation(len(values))[(-self.seen) % self.stride :: self.stride]]
        self.seen, self.frames = self.seen + len(values), self.frames + 1
        self.chunks.append(kept)
        self.size += len(kept)
        while self.size > self.cap:  # every other one of 0, s, 2s, ... is 0, 2s, 4s, ...
            buf = np.concatenate(self.chunks)[::2]
            self.chunks, self.size, self.stride = [buf], len(buf), 2 * self.stride

    def median(self) -> tuple[float, float, float] | None:
        med = np.median(np.concatenate(self.chunks).astype(np.float64), axis=0) if self.size else None
        return None if med is None else (float(med[0]), float(med[1]), float(med[2]))

    def spread(self) -> float | None:
        """P80 - P20 of L* over the kept pixels (None without any)."""
        if not self.size:
            return None
        p20, p80 = np.percentile(np.concatenate(self.chunks)[:, 0].astype(np.float64), [20.0, 80.0])
        return float(p80 - p20)


class RegionStats:
    """Accumulates how the person looks, frame by frame (``options``: None for the defaults)."""

    def __init__(self, options: AppearanceOptions | None = None) -> None:
        self.options = options or AppearanceOptions()
        self._samples = {r: _Subsample(self.options.max_samples) for r in REGIONS}
        self._person = self._blown = self._frames = 0

    def add(
        self,
        frame_bgr: npt.ArrayLike,
        keypoints: npt.ArrayLike,
        visibility: npt.ArrayLike,
        person_mask: npt.ArrayLike,
        mask_scale: float,
    ) -> RegionMasks:
        """Measure one frame.

        Args:
            frame_bgr: (H, W, 3) uint8 BGR.
            keypoints: (33, 2) float image pixels of the frame, BlazePose order.
            visibility: (33,) float in [0, 1].
            person_mask: (h, w) uint8 person probability x 255, (h, w) = round((H, W) x mask_scale) ±1.
            mask_scale: mask pixels per image pixel, > 0.

        Returns:
            The frame's regions (mask resolution), for inspection.
        """
        frame = np.asarray(frame_bgr)
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8 or frame.size == 0:
            raise SolverInputError(f"frames must be (H, W, 3) uint8 BGR, got {frame.dtype} {frame.shape}")
        _, _, prob, s = _check_pose(keypoints, visibility, person_mask, mask_scale)
        (big_h, big_w), (h, w) = frame.shape[:2], prob.shape
        if abs(h - round(big_h * s)) > 1 or abs(w - round(big_w * s)) > 1:
            raise SolverInputError(
                f"person mask is (h, w) = {prob.shape}, expected about ({round(big_h * s)}, "
                f"{round(big_w * s)}) for a {big_w}x{big_h} frame at mask_scale {s:g}"
            )
        same = (h, w) == (big_h, big_w)
        masks = region_masks(keypoints, visibility, prob, s, options=self.options)
        small = frame if same else cv2.resize(frame, (w, h), interpolation=cv2.INTER_AREA)
        for name, region in zip(REGIONS, (masks.torso, masks.legs), strict=True):
            if region.any():
                self._samples[name].add(bgr_to_lab(small[region]))
        full = prob if same else cv2.resize(prob, (big_w, big_h), interpolation=cv2.INTER_LINEAR)
        x, y, bw, bh = cv2.boundingRect((full >= 128).astype(np.uint8))  # work on the person's box
        r = round(self.options.erode_px / s)
        box = (slice(max(0, y - r), y + bh + r), slice(max(0, x - r), x + bw + r))
        person, f = _person(np.asarray(full[box], dtype=np.uint8), r), frame[box]
        lit = np.maximum(np.maximum(f[..., 0], f[..., 1]), f[..., 2]) >= BLOWN_LEVEL
        self._person, self._blown = self._person + int(person.sum()), self._blown + int((person & lit).sum())
        self._frames += 1
        return masks

    def result(self) -> AppearanceStats:
        """The figures of the frames added so far."""
        torso, legs = (
            RegionAppearance(sub.median(), sub.seen, sub.size, sub.frames, sub.spread())
            for sub in self._samples.values()
        )
        share = self._blown / self._person if self._person else None
        return AppearanceStats(torso, legs, share, self._person, self._blown, self._frames)


def appearance_of_track(
    frames: Iterable[npt.ArrayLike],
    track: PoseTrack,
    *,
    every: int = 1,
    options: AppearanceOptions | None = None,
) -> AppearanceStats:
    """How the tracked person looks over a clip: its :class:`AppearanceStats`.

    Args:
        frames: the clip's (H, W, 3) uint8 BGR frames, one per track frame (streamed, read once).
        track: the person's pose track on these frames; its lost frames are skipped.
        every: measure frames 0, every, 2 x every, ...
        options: region and sampling settings; None for the defaults.
    """
    if every < 1:
        raise SolverInputError(f"every must be >= 1, got {every}")
    stats, n = RegionStats(options), -1
    for n, frame in enumerate(frames):
        if n >= track.n_frames:
            raise SolverInputError(f"the clip has more frames than its pose track ({track.n_frames})")
        if n % every or track.lost[n]:
            continue
        stats.add(frame, track.keypoints_2d[n], track.visibility[n], track.masks[n], track.mask_scale)
    if n + 1 != track.n_frames:
        raise SolverInputError(f"the clip has {n + 1} frames, its pose track {track.n_frames}")
    return stats.result()


def compare_appearance(
    output: AppearanceStats, source_actor: AppearanceStats, target: AppearanceStats
) -> AppearanceComparison:
    """The output's luminance against the source actor's, its chroma against the target footage's.

    Args:
        output: the rendered character in the output frames.
        source_actor: the actor in the source footage.
        target: the person in the target footage.

    Returns:
        Per-region figures; None where a clip involved has no pixel of the region (or L* source = 0).
    """
    figures: list[list[float | None]] = [[], [], []]  # ratio, chroma, delta E; torso then legs
    for r in REGIONS:
        out, src, tgt = (getattr(stats, r).median_lab for stats in (output, source_actor, target))
        ok = out is not None and tgt is not None
        figures[0].append(out[0] / src[0] if out is not None and src is not None and src[0] > 0 else None)
        figures[1].append(math.hypot(out[1] - tgt[1], out[2] - tgt[2]) if ok else None)
        figures[2].append(math.dist(out, tgt) if ok else None)
    ratio, chroma, delta_e = (RegionPair(*v) for v in figures)
    return AppearanceComparison(ratio, chroma, delta_e, output.blown_share, target.blown_share)


def _check_pose(
    keypoints: npt.ArrayLike, visibility: npt.ArrayLike, person_mask: npt.ArrayLike, mask_scale: float
) -> tuple[FloatArray, FloatArray, UInt8Array, float]:
    kp, vis = np.asarray(keypoints, dtype=np.float64), np.asarray(visibility, dtype=np.float64)
    prob = np.asarray(person_mask)
    if kp.shape != (NUM_LANDMARKS, 2):
        raise SolverInputError(f"keypoints must be ({NUM_LANDMARKS}, 2) image pixels, got {kp.shape}")
    if vis.shape != (NUM_LANDMARKS,):
        raise SolverInputError(f"visibility must be ({NUM_LANDMARKS},), got {vis.shape}")
    if prob.ndim != 2 or prob.dtype != np.uint8 or prob.size == 0:
        raise SolverInputError(
            f"person mask must be (h, w) uint8 probability x 255, not {prob.dtype} {prob.shape}"
        )
    if not (math.isfinite(mask_scale) and mask_scale > 0):
        raise SolverInputError(f"mask_scale must be > 0 mask pixels per image pixel, got {mask_scale}")
    return kp, vis, prob, float(mask_scale)


def appearance_record(stats: AppearanceStats) -> dict[str, object]:
    """JSON-ready :class:`AppearanceStats` (medians to 3 decimals): a cached record or a report entry."""

    def region(r: RegionAppearance) -> dict[str, object]:
        lab = None if r.median_lab is None else [round(float(v), 3) for v in r.median_lab]
        return {
            "median_lab": lab,
            "pixel_count": r.pixel_count,
            "samples": r.samples,
            "frames_used": r.frames_used,
        }

    return {
        "torso": region(stats.torso),
        "legs": region(stats.legs),
        "blown_share": _round(stats.blown_share, 6),
        "person_pixels": stats.person_pixels,
        "blown_pixels": stats.blown_pixels,
        "frames": stats.frames,
    }


def appearance_from_record(rec: object) -> AppearanceStats | None:
    """The :class:`AppearanceStats` of :func:`appearance_record`; None for a missing or malformed one."""

    def count(d: dict[str, object], key: str) -> int:
        v = d.get(key)
        if not isinstance(v, int):
            raise ValueError(key)
        return v

    def region(d: object) -> RegionAppearance:
        if not isinstance(d, dict):
            raise ValueError("region")
        lab = d.get("median_lab")
        if lab is not None and not (isinstance(lab, list) and len(lab) == 3):
            raise ValueError("median_lab")
        median = None if lab is None else (float(lab[0]), float(lab[1]), float(lab[2]))
        spread = d.get("lstar_spread")
        if spread is not None and not isinstance(spread, int | float):
            raise ValueError("lstar_spread")
        return RegionAppearance(median, count(d, "pixel_count"), count(d, "samples"), count(d, "frames_used"),
                                None if spread is None else float(spread))  # fmt: skip

    if not isinstance(rec, dict):
        return None
    try:
        share = rec.get("blown_share")
        if share is not None and not isinstance(share, int | float):
            raise ValueError("blown_share")
        return AppearanceStats(
            region(rec.get("torso")), region(rec.get("legs")), None if share is None else float(share),
            count(rec, "person_pixels"), count(rec, "blown_pixels"), count(rec, "frames"),
        )  # fmt: skip
    except (TypeError, ValueError):
        return None


def no_appearance() -> AppearanceStats:
    """Stats of nobody seen (a reference that was not measured): every figure compared with it is None."""
    empty = RegionAppearance(None, 0, 0, 0)
    return AppearanceStats(empty, empty, None, 0, 0, 0)
