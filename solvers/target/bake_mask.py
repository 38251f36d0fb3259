"""The person mask of one baked frame, with the background kept out (#15).

No bpy; numpy and OpenCV. BlazePose's person mask is soft and a little wide: at its 0.5 level it
reaches a pixel or two past the person into the background, and at a backlit person's edges the
image itself blends the bright background into the body. Baked as is, those pixels tint the texture
(the Sports2D man's maroon shirt came out pale lavender). :func:`clean_bake_mask` therefore

1. works at a scale where the person is at most ``work_px`` tall (full resolution below that, never
   coarser than the mask), on the mask resized bilinearly, as the bake resizes it;
2. erodes the person (mask >= 0.5) by ``erode_frac`` of the person's height;
3. labels the person's pixels by body part (torso, arms, legs, head: the nearest bone of the 2D
   keypoints) and builds each part's colour model from its confident core: pixels where the mask is
   sure (>= ``core_level``; BlazePose is not sure where it fills a gap, say between an arm and the
   body), at least ``core_frac`` of the height inside the sure part's edge or, on a thin limb,
   ``core_share`` of its bone's largest depth there. A model is at most ``person_clusters`` CIELAB
   clusters (k-means), each with a robust spread; the background's is fitted on a ring of
   ``ring_frac`` of the height just outside the mask;
4. drops an outlier of its part's model (farther than ``outlier_sigma`` spreads from every cluster)
   unless it is another part's colour (the neck's skin by the shirt) closer to the person's model than
   to the background's: within ``band_frac`` of the height of the sure part's edge, or outside it (blends
   of person and background, background in a filled gap), or anywhere when it is also closer to the
   background's model (background seen through the mask).

It also measures the light, for :func:`solvers.target.checks.colour_warnings`: how much brighter the
kept torso's rim (``rim_frac`` of the height) is than its core (:attr:`BakeMaskStats.rim_l`), and the
person's own contrast (:attr:`BakeMaskStats.contrast_l`).

The cleaned mask's height is taken from its width (h = round(H w / W)): the bake reads its scale as
w / W and needs h within a pixel of H w / W, which rounding both sides on their own misses on portrait
footage (Pose2Sim's 1080 × 1920 at 0.74: 802 × 1427, 1.2 px off).

Images: (H, W, 3) uint8 RGB. Masks: (h, w) uint8 person probability × 255 (>= 128 is the person) at
the image's size or a reduced scale with its aspect ratio. Keypoints: BlazePose's 33, image pixels, x
right, y down, origin at the top-left corner of the top-left pixel; a mask pixel (row i, column j) at
scale s is centred on image pixel ((j + ½) / s, (i + ½) / s). Colours: CIELAB
(:func:`solvers.quality.appearance.bgr_to_lab`), distances CIE76 ΔE.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, Float32Array, FloatArray, UInt8Array
from ..errors import SolverInputError
from ..quality.appearance import bgr_to_lab
from ..source.blazepose import NUM_LANDMARKS

#: Body parts; :data:`BONES` and :func:`bone_labels` map pixels to them.
PARTS = ("torso", "arms", "legs", "head")
_TORSO_QUAD = (11, 12, 24, 23)  # left shoulder, right shoulder, right hip, left hip
#: (part index into PARTS, keypoint, keypoint) of each bone; the torso's first.
BONES: tuple[tuple[int, int, int], ...] = (
    *((0, a, b) for a, b in ((11, 12), (12, 24), (24, 23), (23, 11))),
    *((1, a, b) for a, b in ((11, 13), (13, 15), (12, 14), (14, 16), (15, 19), (16, 20))),
    *((2, a, b) for a, b in ((23, 25), (25, 27), (24, 26), (26, 28), (27, 31), (28, 32), (27, 29), (28, 30))),
    *((3, a, b) for a, b in ((0, 7), (0, 8), (7, 8), (9, 10))),
)
#: Median of the length of a 3D standard normal vector: a cluster's spread is its members' median
#: distance from the centre over this.
_CHI3_MEDIAN = 1.5382


@dataclass(frozen=True)
class BakeMaskSettings:
    """How :func:`clean_bake_mask` cleans a mask (fractions are of the person's height).

    Attributes:
        work_px: the person is cleaned at a scale where it is at most this tall, pixels (never coarser
            than the mask's own scale).
        erode_frac: erosion of the person (mask >= 0.5); 0 for none.
        core_frac: the colour models' core lies at least this far inside the sure part's edge, or
        core_share: at least this share of its bone's largest depth there (a thin limb: its middle).
        band_frac: within this of the sure part's edge (or outside it) any outlier of the person's
            colours is dropped.
        ring_frac: width of the background ring outside the mask.
        outlier_sigma: a colour farther than this many spreads from every cluster of a model is its
            outlier.
        min_sigma: smallest cluster spread, ΔE (compression noise and shading).
        person_clusters: most colour clusters per body part.
        background_clusters: most colour clusters of the background.
        min_cluster_share: a person cluster with fewer of its part's core samples is dropped (a speck of
            background in the core).
        max_samples: most core or ring pixels a model is fitted on (an even stride through them).
        min_core_pixels: a part with fewer core pixels uses the whole person's model (all parts' clusters).
        core_level: the sure part of the mask: values at least this (0..255).
        rim_frac: the torso's rim, whose lightness is measured against its core's (the backlight
            warning), is the kept torso within this of the kept mask's edge (at least 1.5 pixels).
    """

    work_px: float = 512.0
    erode_frac: float = 0.006
    core_frac: float = 0.04
    core_share: float = 0.6
    band_frac: float = 0.03
    ring_frac: float = 0.03
    outlier_sigma: float = 3.0
    min_sigma: float = 2.5
    person_clusters: int = 3
    background_clusters: int = 4
    min_cluster_share: float = 0.05
    max_samples: int = 2000
    min_core_pixels: int = 40
    core_level: int = 230
    rim_frac: float = 0.01

    def check(self) -> None:
        """Raise SolverInputError when a setting is out of range."""
        fracs = (self.erode_frac, self.core_frac, self.band_frac, self.ring_frac, self.rim_frac,
                 0.5 * self.core_share)  # fmt: skip
        if not (self.work_px >= 32 and all(0.0 <= f < 0.5 for f in fracs) and self.ring_frac > 0):
            raise SolverInputError(
                "need work_px >= 32, 0 <= erode/core/band/rim fractions < 0.5, core_share < 1 and "
                f"0 < ring_frac < 0.5; got {self}"
            )
        ok = self.outlier_sigma > 0 and self.min_sigma > 0 and 0 <= self.min_cluster_share < 1
        if not (ok and self.person_clusters >= 1 and self.background_clusters >= 1):
            raise SolverInputError(f"need outlier_sigma, min_sigma > 0 and at least one cluster; got {self}")
        if self.max_samples < 8 or self.min_core_pixels < 1 or not 128 <= self.core_level <= 255:
            raise SolverInputError(
                f"need max_samples >= 8, min_core_pixels >= 1 and 128 <= core_level <= 255; got {self}"
            )


@dataclass(frozen=True)
class BakeMaskStats:
    """What :func:`clean_bake_mask` measured on one frame.

    Attributes:
        height_px: the person's height the fractions are of, image pixels (visible keypoints' extent,
            else the mask's box).
        scale: mask pixels per image pixel of the cleaned mask.
        person_pixels: mask >= 0.5 at that scale.
        eroded_pixels: of those, removed by the erosion.
        rejected_pixels: of those, removed as colour outliers.
        person_l: median L* of the person's core (all parts).
        person_l_low: its 10th percentile: the person's darkest parts.
        person_l_high: its 90th percentile: the person's brightest parts (skin, light clothes).
        ring_l: median L* of the background ring; None when the ring is empty (the person fills the
            frame).
        ring_l_high: its 90th percentile (the sky, a lit wall); None with no ring.
        torso_rim_l: median L* of the kept torso's rim: its pixels within ``rim_frac`` of the person's
            height of an edge of the kept mask (the silhouette, and the holes the cleaning made); None
            when the rim or the core has fewer than ``min_core_pixels``.
        torso_core_l: median L* of the kept torso's core (at least ``core_frac`` of the height inside
            the sure part's edge); None with ``torso_rim_l``.
    """

    height_px: float
    scale: float
    person_pixels: int
    eroded_pixels: int
    rejected_pixels: int
    person_l: float
    person_l_low: float
    person_l_high: float
    ring_l: float | None
    ring_l_high: float | None
    torso_rim_l: float | None
    torso_core_l: float | None

    @property
    def rim_l(self) -> float | None:
        """How much brighter the torso's rim is than its core, L* (medians); None when not measured.

        A light from behind (the sky, a window), and the haze and the background's blend it brings,
        brighten a person's silhouette edge; a light from the front or above darkens it (the surfaces
        there turn away from the camera and the light).
        """
        if self.torso_rim_l is None or self.torso_core_l is None:
            return None
        return self.torso_rim_l - self.torso_core_l

    @property
    def contrast_l(self) -> float:
        """The person's own contrast, L*: the 90th minus the 10th percentile of the core's L*.

        Backlight's haze and flare lift the darks and flatten the person; a lit person shows shading,
        dark clothes and lit skin.
        """
        return self.person_l_high - self.person_l_low

    @property
    def kept_share(self) -> float:
        """Share of the person's pixels kept, [0, 1]."""
        kept = self.person_pixels - self.eroded_pixels - self.rejected_pixels
        return kept / self.person_pixels if self.person_pixels else 0.0


@dataclass(frozen=True)
class BakeMask:
    """A cleaned person mask.

    Attributes:
        mask: (h', w') uint8 person probability × 255 at ``stats.scale`` (the input's where nothing
            was cleaned): the input's values where kept, 0 where removed.
        stats: the measurements, or None when the mask had no person pixel (returned unchanged).
    """

    mask: UInt8Array
    stats: BakeMaskStats | None


@dataclass(frozen=True)
class ColourModel:
    """Clusters of CIELAB colours with a robust spread each (m clusters, m >= 0).

    Attributes:
        centres: (m, 3) float64 L*, a*, b*.
        sigma: (m,) float64 ΔE, each cluster's spread (>= the settings' ``min_sigma``).
    """

    centres: FloatArray
    sigma: FloatArray

    @property
    def empty(self) -> bool:
        """No cluster."""
        return self.centres.shape[0] == 0

    def distance(self, lab: npt.ArrayLike) -> FloatArray:
        """(n,) float64: each colour's distance to its nearest cluster, in that cluster's spreads.

        Args:
            lab: (n, 3) float CIELAB colours.

        Returns:
            Infinite everywhere for an empty model.
        """
        x = np.asarray(lab, dtype=np.float64).reshape(-1, 3)
        if self.empty:
            return np.full(x.shape[0], np.inf)
        d = np.sqrt(((x[:, None, :] - self.centres[None]) ** 2).sum(axis=2)) / self.sigma[None]
        out: FloatArray = d.min(axis=1)
        return out


def _nearest(x: FloatArray, centres: FloatArray) -> npt.NDArray[np.intp]:
    """(n,) index of each colour's nearest centre (squared Euclidean)."""
    d = (x * x).sum(axis=1)[:, None] - 2.0 * x @ centres.T + (centres * centres).sum(axis=1)[None]
    out: npt.NDArray[np.intp] = d.argmin(axis=1)
    return out


def fit_colour_model(
    lab: npt.ArrayLike, clusters: int, *, min_sigma: float = 2.5, min_share: float = 0.0, iterations: int = 12
) -> ColourModel:
    """Deterministic k-means of CIELAB colours and each cluster's robust spread.

    Initial centres: the colours at the L*-quantiles (i + ½) / k. A cluster's spread is the median of
    its members' distances from the centre / 1.5382 (the median length of a 3D standard normal vector),
    at least ``min_sigma``.

    Args:
        lab: (n, 3) float CIELAB colours.
        clusters: k, the most clusters (fewer when there are fewer distinct colours).
        min_sigma: smallest spread, ΔE.
        min_share: clusters holding less than this share of the colours are dropped.
        iterations: most Lloyd iterations.

    Returns:
        The model; empty when ``lab`` is.
    """
    x = np.asarray(lab, dtype=np.float64).reshape(-1, 3)
    if x.shape[0] == 0:
        return ColourModel(np.zeros((0, 3)), np.zeros(0))
    k = max(1, min(int(clusters), x.shape[0]))
    order = np.argsort(x[:, 0], kind="stable")
    centres = x[order[((np.arange(k) + 0.5) * x.shape[0] / k).astype(np.int64)]]
    for _ in range(iterations):
        assign = _nearest(x, centres)
        counts = np.bincount(assign, minlength=k)
        sums = np.stack([np.bincount(assign, weights=x[:, c], minlength=k) for c in range(3)], axis=1)
        new = np.where(counts[:, None] > 0, sums / np.maximum(counts, 1)[:, None], centres)
        done = bool(np.allclose(new, centres, atol=1e-3))
        centres = new
        if done:
            break
    assign = _nearest(x, centres)
    counts = np.bincount(assign, minlength=k)
    keep = counts >= max(1.0, min_share * x.shape[0])
    dist = np.linalg.norm(x - centres[assign], axis=1)
    sigma = np.array(
        [float(np.median(dist[assign == j])) / _CHI3_MEDIAN if counts[j] else 0.0 for j in range(k)]
    )
    sigma = np.maximum(sigma, min_sigma)
    return ColourModel(centres[keep], sigma[keep])


def bone_labels(keypoints: npt.ArrayLike, points: npt.ArrayLike, scale: float = 1.0) -> npt.NDArray[np.int16]:
    """(n,) int16: per point the index into :data:`BONES` of the nearest bone (-1: no bone).

    A point inside the shoulder-hip quadrilateral belongs to the torso's first bone; elsewhere to the
    nearest bone (a segment between two keypoints). Bones with an end that is not finite are left out.

    Args:
        keypoints: (33, 2) float BlazePose keypoints, image pixels.
        points: (n, 2) float (x, y) positions in pixels at ``scale`` (pixel (i, j)'s centre is
            (j + ½, i + ½)).
        scale: pixels of ``points`` per image pixel.
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.shape != (NUM_LANDMARKS, 2):
        raise SolverInputError(f"keypoints must be ({NUM_LANDMARKS}, 2) image pixels, got {kp.shape}")
    pts = kp * float(scale)
    xy = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    xx, yy = xy[:, 0], xy[:, 1]
    best = np.full(xy.shape[0], np.inf)
    labels = np.full(xy.shape[0], -1, dtype=np.int16)
    finite = np.isfinite(pts).all(axis=1)
    for i, (_, a, b) in enumerate(BONES):
        if not (finite[a] and finite[b]):
            continue
        d = pts[b] - pts[a]
        t = np.clip(((xx - pts[a, 0]) * d[0] + (yy - pts[a, 1]) * d[1]) / max(float(d @ d), 1e-12), 0.0, 1.0)
        dist = np.hypot(xx - pts[a, 0] - t * d[0], yy - pts[a, 1] - t * d[1])
        closer = dist < best
        best[closer], labels[closer] = dist[closer], i
    if finite[list(_TORSO_QUAD)].all():  # inside the quadrilateral: the torso
        quad = np.zeros(xy.shape[0], dtype=bool)
        q = pts[list(_TORSO_QUAD)]
        for (x1, y1), (x2, y2) in zip(q, np.roll(q, -1, axis=0), strict=True):  # even-odd rule
            dy = y2 - y1 if y2 != y1 else 1e-12
            quad ^= ((y1 > yy) != (y2 > yy)) & (xx < x1 + (yy - y1) * (x2 - x1) / dy)
        labels[quad] = 0
    return labels


def person_height_of_frame(
    keypoints: npt.ArrayLike, visibility: npt.ArrayLike, mask: npt.ArrayLike, scale: float
) -> float:
    """The person's height in one frame, image pixels: the visible keypoints' vertical extent.

    As :func:`solvers.target.checks.person_height_px` (keypoints at visibility >= 0.5, at least 8 of
    them); with fewer, the height of the mask's box (mask >= 128) over ``scale``.

    Args:
        keypoints: (33, 2) float image pixels.
        visibility: (33,) float in [0, 1].
        mask: (h, w) uint8 person probability × 255.
        scale: mask pixels per image pixel.
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    seen = (np.asarray(visibility, dtype=np.float64) >= 0.5) & np.isfinite(kp).all(axis=1)
    if seen.sum() >= 8:
        y = kp[seen, 1]
        return float(y.max() - y.min())
    rows = np.flatnonzero((np.asarray(mask) >= 128).any(axis=1))
    return float(rows[-1] - rows[0] + 1) / scale if rows.size else 0.0


def _check(image: npt.ArrayLike, mask: npt.ArrayLike) -> tuple[UInt8Array, UInt8Array, float]:
    img, m = np.asarray(image), np.asarray(mask)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8 or img.size == 0:
        raise SolverInputError(f"image must be (H, W, 3) uint8 RGB, got {img.dtype} {img.shape}")
    if m.ndim != 2 or m.dtype != np.uint8 or m.size == 0:
        raise SolverInputError(f"mask must be (h, w) uint8 probability x 255, got {m.dtype} {m.shape}")
    (big_h, big_w), (h, w) = img.shape[:2], m.shape
    scale = w / big_w
    if scale > 1.0 + 1e-9 or abs(h - big_h * scale) > 1.0 + 1e-9:
        raise SolverInputError(
            f"mask {w}x{h} is not the image {big_w}x{big_h} at the same or a reduced scale "
            "(same aspect ratio)"
        )
    return img, m, scale


def _depth(inside: BoolArray) -> Float32Array:
    """(h, w) float32 distance of each pixel of ``inside`` to the nearest pixel outside (0 outside), pixels.

    The image's border is not an edge: beyond it the mask is taken to go on.
    """
    padded = np.pad(inside.astype(np.uint8), 1, mode="edge")
    return np.asarray(cv2.distanceTransform(padded, cv2.DIST_L2, 5), dtype=np.float32)[1:-1, 1:-1]


def _stride(n: int, cap: int) -> slice:
    return slice(None, None, max(1, math.ceil(n / cap)))


def clean_bake_mask(
    image_rgb: npt.ArrayLike,
    mask: npt.ArrayLike,
    keypoints: npt.ArrayLike,
    visibility: npt.ArrayLike,
    *,
    settings: BakeMaskSettings | None = None,
) -> BakeMask:
    """The person mask of one frame with the background kept out (see the module docstring).

    Args:
        image_rgb: (H, W, 3) uint8 RGB frame, in the mask's geometry (before any undistortion).
        mask: (h, w) uint8 person probability × 255 at the image's size or a reduced scale.
        keypoints: (33, 2) float BlazePose keypoints of the frame, image pixels.
        visibility: (33,) float in [0, 1].
        settings: None for the defaults.

    Returns:
        The cleaned mask at a scale between the mask's and the image's (the bake resizes it to the
        image), and what was measured.

    Raises:
        SolverInputError: bad shapes or dtypes.
    """
    st = settings or BakeMaskSettings()
    st.check()
    img, m, mask_scale = _check(image_rgb, mask)
    kp = np.asarray(keypoints, dtype=np.float64)
    vis = np.asarray(visibility, dtype=np.float64)
    if kp.shape != (NUM_LANDMARKS, 2) or vis.shape != (NUM_LANDMARKS,):
        raise SolverInputError(
            f"keypoints must be ({NUM_LANDMARKS}, 2) and visibility ({NUM_LANDMARKS},), "
            f"got {kp.shape}, {vis.shape}"
        )
    if int(m.max()) < 128:
        return BakeMask(m, None)
    height = person_height_of_frame(kp, vis, m, mask_scale)
    big_h, big_w = img.shape[:2]
    scale = max(mask_scale, min(1.0, st.work_px / max(height, 1.0)))
    w_work = max(1, round(big_w * scale))  # the height from the width: the bake's scale is w / W, and
    size = (w_work, max(1, round(big_h * w_work / big_w)))  # its height must be within a pixel of H w / W
    scale = size[0] / big_w
    prob = m if size == (m.shape[1], m.shape[0]) else cv2.resize(m, size, interpolation=cv2.INTER_LINEAR)
    prob = np.asarray(prob, dtype=np.uint8)
    frame = img if size == (big_w, big_h) else cv2.resize(img, size, interpolation=cv2.INTER_AREA)
    person = prob >= 128
    h_work = max(height * scale, 1.0)
    r_ring = max(2.0, st.ring_frac * h_work)
    # the person's box, grown by the ring
    rows, cols = np.flatnonzero(person.any(axis=1)), np.flatnonzero(person.any(axis=0))
    pad = math.ceil(r_ring) + 1
    r0, r1 = max(0, rows[0] - pad), min(size[1], rows[-1] + pad + 1)
    c0, c1 = max(0, cols[0] - pad), min(size[0], cols[-1] + pad + 1)
    box = (slice(r0, r1), slice(c0, c1))
    inside = person[box]
    # distances to the mask's edge: inside (to the nearest non-person pixel) and outside; the image's
    # border is not an edge of the person
    dist_in = _depth(inside)
    sure = _depth(prob[box] >= st.core_level)  # depth inside the part BlazePose is sure of
    if not sure.any():  # nowhere sure (a mask of another model): all of it
        sure = dist_in
    dist_out = np.asarray(cv2.distanceTransform((~inside).astype(np.uint8), cv2.DIST_L2, 5), dtype=np.float32)
    ring = ~inside & (dist_out <= r_ring)
    ring_lab = bgr_to_lab(np.ascontiguousarray(frame[box][ring][:, ::-1])).astype(np.float64)
    background = fit_colour_model(ring_lab[_stride(len(ring_lab), st.max_samples)], st.background_clusters,
                                  min_sigma=st.min_sigma)  # fmt: skip
    # the person's pixels, flattened: bone, part, depth inside the mask, colour
    iy, ix = np.nonzero(inside)
    depth = dist_in[iy, ix]
    x_lab = bgr_to_lab(np.ascontiguousarray(frame[box][iy, ix][:, ::-1])).astype(np.float64)
    kp_box = kp - np.array([c0, r0]) / scale  # image pixels, relative to the box's corner
    # bones on blocks of q x q pixels (about 1/100 of the height): the parts need no finer grid
    q = max(1, int(h_work // 100))
    _, block = np.unique((iy // q) * (inside.shape[1] // q + 1) + ix // q, return_inverse=True)
    block_xy = np.zeros((int(block.max()) + 1, 2))
    block_xy[block] = np.stack([(ix // q) * q + 0.5 * q, (iy // q) * q + 0.5 * q], axis=1)
    bone = bone_labels(kp_box, block_xy, scale)[block]
    part = np.where(bone >= 0, np.array([b[0] for b in BONES])[bone], -1)
    # core: inside the sure part of the mask (gaps the mask fills are not sure), at least core_frac of the
    # height inside its edge or core_share of its bone's largest depth there
    r_core = st.core_frac * h_work
    sure_depth = sure[iy, ix]
    thick = np.zeros(len(BONES) + 1)
    np.maximum.at(thick, bone, sure_depth)  # bone -1: the last entry, the pixels of no bone
    core = sure_depth >= np.maximum(1.0, np.minimum(r_core, st.core_share * thick[bone]))
    d_background = background.distance(x_lab)
    models: dict[int, ColourModel] = {}  # per part, from its core
    for p in range(len(PARTS)):
        own_core = core & (part == p)
        if own_core.sum() >= st.min_core_pixels:
            models[p] = fit_colour_model(x_lab[own_core][_stride(int(own_core.sum()), st.max_samples)],
                                         st.person_clusters, min_sigma=st.min_sigma,
                                         min_share=st.min_cluster_share)  # fmt: skip
    if models:  # every part's colours: the person's model
        anyone = ColourModel(np.concatenate([m.centres for m in models.values()]),
                             np.concatenate([m.sigma for m in models.values()]))  # fmt: skip
    else:
        anyone = fit_colour_model(x_lab[core][_stride(int(core.sum()), st.max_samples)], st.person_clusters,
                                  min_sigma=st.min_sigma, min_share=st.min_cluster_share)  # fmt: skip
    kept = depth > st.erode_frac * h_work
    band = sure_depth <= st.band_frac * h_work  # near the edge of the sure part, or outside it
    d_own = np.full(len(depth), np.inf)
    for p in (*range(len(PARTS)), -1):
        sel = kept & (part == p)
        if sel.any():
            d_own[sel] = models.get(p, anyone).distance(x_lab[sel])
    # an outlier of its own part may be another part's colour (the neck's skin by the shirt): kept when it
    # is a person's colour closer to the person than to the background
    outlier = kept & (d_own > st.outlier_sigma)
    d_anyone = anyone.distance(x_lab[outlier])
    person_colour = (d_anyone <= st.outlier_sigma) & (d_anyone < d_background[outlier])
    outlier[np.flatnonzero(outlier)[person_colour]] = False
    reject = outlier & (band | (d_background < d_own))
    n_eroded = int((~kept).sum())
    kept &= ~reject
    keep_box = np.zeros(inside.shape, dtype=bool)
    keep_box[iy[kept], ix[kept]] = True
    # the light (for the backlight warning): the kept torso's rim, within rim_frac of an edge of the kept
    # mask, against the kept torso's core
    torso = kept & (part == 0)
    r_rim = max(1.5, st.rim_frac * h_work)
    rim = torso & (_depth(keep_box)[iy, ix] <= r_rim)
    torso_core = torso & (sure_depth >= r_core)
    enough = min(int(rim.sum()), int(torso_core.sum())) >= st.min_core_pixels
    out_mask = np.zeros(prob.shape, dtype=np.uint8)
    out_mask[box] = np.where(keep_box, prob[box], 0)
    stats = BakeMaskStats(
        height_px=height,
        scale=scale,
        person_pixels=int(person.sum()),
        eroded_pixels=n_eroded,
        rejected_pixels=int(reject.sum()),
        person_l=float(np.median(x_lab[core, 0])),
        person_l_low=float(np.percentile(x_lab[core, 0], 10)),
        person_l_high=float(np.percentile(x_lab[core, 0], 90)),
        ring_l=float(np.median(ring_lab[:, 0])) if len(ring_lab) else None,
        ring_l_high=float(np.percentile(ring_lab[:, 0], 90)) if len(ring_lab) else None,
        torso_rim_l=float(np.median(x_lab[rim, 0])) if enough else None,
        torso_core_l=float(np.median(x_lab[torso_core, 0])) if enough else None,
    )
    return BakeMask(out_mask, stats)
