"""Actor masks: the person segmentation thresholded with hysteresis, united with the body, dilated.

No bpy; numpy and OpenCV. :func:`actor_masks` turns the pose pass's person segmentation
(:attr:`PoseTrack.masks`, probability x 255 at ``mask_scale``) into per-frame masks at the image (or
plate) size: upsampled, thresholded with hysteresis (weak pixels are kept only in blobs that hold a
strong one), united with an optional caller-rendered mask (:class:`BodySilhouettes`, the projected
source body), then dilated by a margin in pixels. Masks are (H, W) bool, True on the actor.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, UInt8Array
from ..errors import SolverInputError
from .frames import MaskSequence, check_image_size

#: Default dilation margin of the actor mask, as a fraction of the image's long side (1 % is 13 px
#: at 1280x720 and 18 px at 1768x994): covers the segmentation's soft edge, hair and motion blur.
DEFAULT_MARGIN_FRACTION = 0.01


# ------------------------------------------------------------------------------------------ masks
@dataclass(frozen=True)
class MaskOptions:
    """How the actor mask is made from the person segmentation.

    Attributes:
        high: probability in (0, 1] that seeds the mask: a blob is kept only if it holds a pixel at
            least this likely.
        low: probability in (0, ``high``] a pixel needs to join a seeded blob.
        margin_px: dilation radius, image pixels (Euclidean); None for :data:`DEFAULT_MARGIN_FRACTION`
            of the image's long side. Masks made at a smaller size than the footage (a plate at the
            render's size) scale it with the long side (:func:`mask_margin_px`).
    """

    high: float = 0.5
    low: float = 0.2
    margin_px: float | None = None

    def __post_init__(self) -> None:
        if not (0.0 < self.low <= self.high <= 1.0):
            raise SolverInputError(
                f"mask thresholds need 0 < low <= high <= 1, got low={self.low}, high={self.high}"
            )
        if self.margin_px is not None and not (math.isfinite(self.margin_px) and self.margin_px >= 0):
            raise SolverInputError(f"mask margin must be >= 0 pixels or None, got {self.margin_px}")

    def margin_for(self, image_size: tuple[int, int]) -> float:
        """The margin in pixels for an image of (width, height) pixels."""
        if self.margin_px is not None:
            return float(self.margin_px)
        return round(DEFAULT_MARGIN_FRACTION * max(image_size), 1)

    def tag(self) -> str:
        """The options as a short string (part of the plate cache key)."""
        from ..io.cache_key import fmt_float as g

        margin = "auto" if self.margin_px is None else g(self.margin_px)
        return f"h{g(self.high)}-l{g(self.low)}-m{margin}"


def mask_margin_px(
    options: MaskOptions, image_size: tuple[int, int], footage_size: tuple[int, int] | None = None
) -> float:
    """The dilation margin of masks made at ``image_size`` for footage of ``footage_size``, pixels.

    ``options.margin_px`` (or its default) is in footage pixels; masks at another size (the plate at
    the render's size) get it scaled by the ratio of the long sides, so they cover what the
    footage-size masks cover.

    Args:
        options: the mask options.
        image_size: (width, height) of the masks, pixels.
        footage_size: (width, height) of the footage, pixels; None for ``image_size``.
    """
    if footage_size is None or tuple(footage_size) == tuple(image_size):
        return options.margin_for(image_size)
    return options.margin_for(footage_size) * max(image_size) / max(footage_size)


def actor_mask(
    person_prob: npt.ArrayLike,
    image_size: tuple[int, int],
    *,
    extra: npt.ArrayLike | None = None,
    options: MaskOptions | None = None,
    footage_size: tuple[int, int] | None = None,
) -> BoolArray:
    """The actor mask of one frame.

    Args:
        person_prob: (h, w) uint8 person probability x 255 at the pose pass's ``mask_scale`` (any
            size with the image's aspect ratio; upsampled bilinearly to the image, area-averaged
            where it is larger).
        image_size: (width, height) of the mask, pixels.
        extra: (H, W) bool, more pixels to mask (the projected source-body silhouette), or None.
        options: thresholds and margin; None for the defaults.
        footage_size: (width, height) of the footage when the mask is made at a smaller size (the
            margin is scaled, :func:`mask_margin_px`); None when ``image_size`` is the footage's.

    Returns:
        (H, W) bool, True on the actor (and its margin).
    """
    opts = options or MaskOptions()
    width, height = check_image_size(image_size)
    margin = mask_margin_px(
        opts, (width, height), None if footage_size is None else check_image_size(footage_size)
    )
    prob = np.asarray(person_prob)
    if prob.ndim != 2 or prob.dtype != np.uint8:
        raise SolverInputError(
            f"person probability must be a (h, w) uint8 image (probability x 255), got "
            f"{prob.dtype} {prob.shape}"
        )
    _check_aspect(prob.shape[1], prob.shape[0], width, height)
    extra_arr = None
    if extra is not None:
        extra_arr = np.asarray(extra)
        if extra_arr.shape != (height, width):
            raise SolverInputError(
                f"extra mask is {extra_arr.shape}, expected (H, W) = ({height}, {width}) like the image"
            )
    return _mask_one(prob, width, height, extra_arr, opts, margin)


def _mask_one(
    prob: UInt8Array,
    width: int,
    height: int,
    extra: npt.NDArray[Any] | None,
    opts: MaskOptions,
    margin: float,
) -> BoolArray:
    lo = math.ceil(opts.low * 255.0)
    hi = math.ceil(opts.high * 255.0)
    weak = prob >= lo
    if weak.any():
        n, labels = cv2.connectedComponents(weak.astype(np.uint8), connectivity=8)
        keep = np.zeros(int(n), dtype=bool)
        keep[np.unique(labels[prob >= hi])] = True
        keep[0] = False
        kept = np.where(keep[labels], prob, 0).astype(np.uint8)
        # Upsampled bilinearly; area-averaged where a small plate's mask is smaller than the probabilities.
        shrink = kept.shape[1] > width or kept.shape[0] > height
        up = cv2.resize(kept, (width, height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
        mask: BoolArray = np.asarray(up >= lo)
    else:
        mask = np.zeros((height, width), dtype=bool)
    if extra is not None:
        mask |= extra.astype(bool)
    if margin > 0 and mask.any():
        # Euclidean dilation inside the mask's bounding box grown by the margin (the actor is small).
        ys, xs = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
        grow = math.ceil(margin) + 1
        y0, y1 = max(0, int(ys[0]) - grow), min(height, int(ys[-1]) + grow + 1)
        x0, x1 = max(0, int(xs[0]) - grow), min(width, int(xs[-1]) + grow + 1)
        crop = mask[y0:y1, x0:x1]
        dist = cv2.distanceTransform((~crop).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_5)
        mask[y0:y1, x0:x1] = dist <= margin
    return mask


class ActorMasks:
    """Per-frame actor masks, computed on access (a :class:`MaskSequence`).

    ``masks[t]`` is (H, W) bool for frame ``t`` (0-based); :meth:`array` gives all of them,
    (F, H, W) bool (about 276 MB for 300 frames of 720p, so :func:`build_plate` reads them one by one).
    (W, H) is :attr:`image_size`; :attr:`footage_size` is the footage's, larger when the masks are
    made for a plate at the render's size.
    """

    def __init__(
        self,
        person_probs: npt.ArrayLike,
        image_size: tuple[int, int],
        *,
        extra: MaskSequence | npt.ArrayLike | None = None,
        options: MaskOptions | None = None,
        footage_size: tuple[int, int] | None = None,
    ) -> None:
        """Validate the inputs (see :func:`actor_masks`); nothing is computed yet."""
        self.options = options or MaskOptions()
        self.image_size = check_image_size(image_size)
        self.footage_size = self.image_size if footage_size is None else check_image_size(footage_size)
        if self.image_size[0] > self.footage_size[0] or self.image_size[1] > self.footage_size[1]:
            raise SolverInputError(
                f"masks of {self.image_size[0]}x{self.image_size[1]} asked for "
                f"{self.footage_size[0]}x{self.footage_size[1]} footage: make them at its size or smaller"
            )
        #: The dilation margin at :attr:`image_size`, pixels.
        self.margin_px = mask_margin_px(self.options, self.image_size, self.footage_size)
        probs = np.asarray(person_probs)
        if probs.ndim != 3 or probs.dtype != np.uint8:
            raise SolverInputError(
                f"person masks must be (F, h, w) uint8 (PoseTrack.masks), got {probs.dtype} {probs.shape}"
            )
        if probs.shape[0] < 1:
            raise SolverInputError("person masks hold no frames: run the pose pass on the footage first")
        _check_aspect(probs.shape[2], probs.shape[1], *self.image_size)
        self.person_probs: UInt8Array = probs
        self.extra: Any = None
        if extra is not None:
            ex: Any = extra if hasattr(extra, "__getitem__") and hasattr(extra, "__len__") else None
            if ex is None:
                ex = np.asarray(extra)
            if len(ex) != probs.shape[0]:
                raise SolverInputError(
                    f"extra masks have {len(ex)} frames but the person masks have {probs.shape[0]}: "
                    "render the silhouette for every footage frame"
                )
            w, h = self.image_size
            first = np.asarray(ex[0])
            if first.shape != (h, w):
                raise SolverInputError(
                    f"extra masks are {first.shape} per frame, expected (H, W) = ({h}, {w}) like the image"
                )
            self.extra = ex

    def __len__(self) -> int:
        return int(self.person_probs.shape[0])

    def __getitem__(self, t: int, /) -> BoolArray:
        if not 0 <= t < len(self):
            raise SolverInputError(f"mask index {t} out of range 0-{len(self) - 1}")
        w, h = self.image_size
        extra = None
        if self.extra is not None:
            extra = np.asarray(self.extra[t])
            if extra.shape != (h, w):
                raise SolverInputError(f"extra mask {t} is {extra.shape}, expected ({h}, {w})")
        return _mask_one(self.person_probs[t], w, h, extra, self.options, self.margin_px)

    def array(self) -> BoolArray:
        """All masks, (F, H, W) bool."""
        return np.stack([self[t] for t in range(len(self))])

    def digest(self) -> str:
        """SHA-256 of the inputs and options (cheap: the low-resolution pose masks, packed extras)."""
        h = hashlib.sha256()
        (w, ht), (fw, fh) = self.image_size, self.footage_size
        h.update(f"actor|{w}x{ht}|of{fw}x{fh}|{self.options.tag()}|{self.person_probs.shape}".encode())
        h.update(np.ascontiguousarray(self.person_probs).tobytes())
        if self.extra is not None:
            for t in range(len(self)):
                h.update(np.packbits(np.asarray(self.extra[t], dtype=bool)).tobytes())
        return h.hexdigest()


def actor_masks(
    person_probs: npt.ArrayLike,
    image_size: tuple[int, int],
    *,
    extra: MaskSequence | npt.ArrayLike | None = None,
    options: MaskOptions | None = None,
    footage_size: tuple[int, int] | None = None,
) -> ActorMasks:
    """Per-frame actor masks: hysteresis-thresholded person segmentation ∪ ``extra``, dilated.

    Args:
        person_probs: (F, h, w) uint8 person probability x 255 at ``mask_scale`` of the image
            (:attr:`solvers.source.pose_video.PoseTrack.masks`); zeros in frames where the pose was lost (the
            actor is then not masked there unless ``extra`` covers it; the median tolerates a few).
        image_size: (width, height) of the masks, pixels: the footage's (:attr:`PoseTrack.image_size`),
            or a smaller size with its aspect ratio (a plate at the render's size).
        extra: (F, H, W) bool (an array or a :class:`MaskSequence`), more pixels to mask in each frame
            (the projected source body silhouette, rendered by the caller) at ``image_size``, or None.
        options: thresholds and margin (in footage pixels); None for the defaults.
        footage_size: (width, height) of the footage when ``image_size`` is smaller (the margin is
            scaled to it, :func:`mask_margin_px`); None when ``image_size`` is the footage's.

    Returns:
        :class:`ActorMasks`, a lazy sequence of (H, W) bool masks, True on the actor.

    Raises:
        SolverInputError: wrong dtype, shape, frame count or aspect ratio.
    """
    return ActorMasks(person_probs, image_size, extra=extra, options=options, footage_size=footage_size)


class BodySilhouettes:
    """The projected silhouettes of a posed body, one per frame (a :class:`MaskSequence`).

    The ``extra`` masks of :func:`actor_masks`: the source body as fitted, seen through the footage
    camera, so the actor is masked where the segmentation missed part of them. Rendered once at
    ``scale`` of the image (the mask is dilated afterwards anyway), upsampled on access.
    ``masks[t]`` is (H, W) bool for frame ``t`` (0-based).
    """

    def __init__(
        self,
        model: Any,
        rest: Any,
        pose: npt.ArrayLike,
        trans: npt.ArrayLike,
        T_cam_from_fit: npt.ArrayLike,  # noqa: N803 (the house's transform naming)
        k_matrix: npt.ArrayLike,
        image_size: tuple[int, int],
        *,
        scale: float = 0.25,
    ) -> None:
        """Render every frame's silhouette.

        Args:
            model: the body model (``solvers.body.body_model.BodyModel``).
            rest: the body's rest (``model.rest(shape)``).
            pose: (F, 24, 3) radians, axis-angle per joint.
            trans: (F, 3) metres, fit frame: root translation.
            T_cam_from_fit: (4, 4) rigid transform, fit frame -> OpenCV camera frame (x right, y down,
                z forward), metres.
            k_matrix: (3, 3) intrinsics of the footage, pixels.
            image_size: (width, height) of the footage, pixels.
            scale: render scale in (0, 1].

        Raises:
            SolverInputError: bad shapes or scale.
        """
        from ..target.silhouette import render_silhouette

        self.image_size = check_image_size(image_size)
        p = np.asarray(pose, dtype=np.float64)
        tr = np.asarray(trans, dtype=np.float64)
        t = np.asarray(T_cam_from_fit, dtype=np.float64)
        k = np.asarray(k_matrix, dtype=np.float64)
        if p.ndim != 3 or p.shape[1:] != (24, 3) or tr.shape != (p.shape[0], 3):
            raise SolverInputError(f"pose (F, 24, 3) and trans (F, 3) expected, got {p.shape} and {tr.shape}")
        if t.shape != (4, 4) or k.shape != (3, 3):
            raise SolverInputError(f"T_cam_from_fit (4, 4) and K (3, 3) expected, got {t.shape}, {k.shape}")
        if not 0.0 < scale <= 1.0:
            raise SolverInputError(f"silhouette scale {scale}: use (0, 1]")
        w, h = self.image_size
        sw, sh = max(1, round(w * scale)), max(1, round(h * scale))
        ks = np.diag([sw / w, sh / h, 1.0]) @ k
        faces = np.asarray(model.faces)
        small = np.zeros((p.shape[0], sh, sw), dtype=bool)
        chunk = 32
        for a in range(0, p.shape[0], chunk):
            verts = model.pose(rest, p[a : a + chunk], tr[a : a + chunk]).vertices  # (n, V, 3) fit frame
            cam = verts @ t[:3, :3].T + t[:3, 3]
            for i, v in enumerate(cam):
                small[a + i] = render_silhouette(v, faces, ks, (sw, sh), closed=True) > 0
        self.small: BoolArray = small

    def __len__(self) -> int:
        return int(self.small.shape[0])

    def __getitem__(self, t: int, /) -> BoolArray:
        w, h = self.image_size
        m = cv2.resize(self.small[t].astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST)
        out: BoolArray = m.astype(bool)
        return out


def _check_aspect(w: int, h: int, width: int, height: int) -> None:
    if w < 1 or h < 1 or abs(math.log((w / h) / (width / height))) > 0.05 + 2.0 / min(w, h):
        raise SolverInputError(
            f"person masks are {w}x{h}, which is not the aspect ratio of the {width}x{height} footage: "
            "pass the pose track of this footage"
        )
