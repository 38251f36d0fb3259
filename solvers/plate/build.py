"""Clean background plate: remove the source actor from the footage (issue #6 §1).

No bpy; numpy and OpenCV (``cv2``, with ``cv2.xphoto`` from opencv-contrib for the FSR and shift-map
inpainters). Images are (H, W, 3) uint8 **BGR** (OpenCV order), pixel (row, column) = (y, x) with the
origin at the top-left corner, x right, y down. Frame ``t`` is 0-based here (scene frame ``t + 1``);
the written plate sequence is numbered from 1 like the footage cache (``frame_000001.jpg``).

Pipeline:
    1. :func:`actor_masks`: the person's segmentation from the pose pass (:attr:`PoseTrack.masks`,
       probability x 255 at ``mask_scale``) upsampled to the image, thresholded with hysteresis (weak
       pixels are kept only in blobs that hold a strong one), united with an optional caller-rendered
       mask (the projected source body), then dilated by a margin in pixels.
    2. :func:`build_plate`: a per-pixel temporal median over the frames where the pixel is not masked
       (static camera), exact (the lower middle sample), streamed over row bands so memory stays under
       ``PlateOptions.memory_mb``; the per-pixel ``seen`` count says how many frames saw the background.
       Optionally a sliding window (``window_s``) follows slow lighting changes; the default is the
       global median. Measured on the Sports2D clip (``bench/bench_plate.py``): a ±2 s window lowered
       the mean |frame - plate| outside the actor from 3.77 to 3.24 grey levels (of 255), at most by
       1.7 levels where the exposure drifts late in the clip, for 4x the build time (85 s, not 21 s).

Cost (2-core VM, ``bench/bench_plate.py``): 10 s of 720p (300 JPEG frames) builds in 20 s, 67 ms a
frame (decode 10 ms, actor mask 3 ms, camera step 11 ms, median 32 ms), in one pass under the default
1 GiB budget, peak RSS 1.07 GB.
    3. Pixels no frame ever saw are filled once by spatial inpainting (:func:`inpaint`), so every
       per-frame plate shares the same fill: temporally consistent by construction. The default is
       our Criminisi-style exemplar inpainter; see :class:`InpaintMethod` for the measurements.
    4. :func:`detect_camera_motion`: features on the background (outside the actor), each frame's
       similarity transform against a reference frame with RANSAC; a moving camera smears the median
       plate, so the result carries a one-line warning for the caller.
    5. :func:`write_plate_sequence`: the per-frame plates as an image sequence in the cache,
       ``cache_dir()/plates/<footage hash>-<key>/``, content-addressed by the masks, size and settings,
       built in a temporary folder and renamed into place. A global plate is encoded once and
       hard-linked per frame (one file's worth of disk).

How the masked median is exact and fast: in each pixel, the k-th masked sample (k = 1, 2, … in time)
is replaced by 255 when k is odd and by 0 when k is even. Within any run of frames the substitutes are
then split evenly (to within one) between the bottom and the top of the sorted samples, so the median
of the valid samples sits within one rank of the middle of the run: one ``np.partition`` per block
with the same three ranks for every pixel, then a per-pixel pick from the known counts. ``np.partition``
releases the GIL, so blocks run on ``PlateOptions.threads`` threads.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import math
import os
import shutil
import tempfile
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from enum import Enum, StrEnum
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np
import numpy.typing as npt

from ..body.assets import cache_dir
from ..errors import FootageError, SolverInputError
from ..io.video import FootageInfo

log = logging.getLogger(__name__)

UInt8Array = npt.NDArray[np.uint8]
BoolArray = npt.NDArray[np.bool_]
FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int32]

#: Bump when the plate cache layout or the algorithm changes; old cache folders are then ignored.
PLATE_FORMAT_VERSION = 1
PLATE_MANIFEST_NAME = "plate.json"
PLATE_PREFIX = "frame_"
#: Default dilation margin of the actor mask, as a fraction of the image's long side (1 % is 13 px
#: at 1280x720 and 18 px at 1768x994): covers the segmentation's soft edge, hair and motion blur.
DEFAULT_MARGIN_FRACTION = 0.01
#: Default camera-drift threshold as a fraction of the image diagonal (0.25 %: 3.7 px at 720p).
DEFAULT_DRIFT_FRACTION = 0.0025
#: Camera-motion analysis runs on frames halved until the long side is at most this, pixels.
MOTION_MAX_SIDE = 640
#: :class:`FootageFrames` decodes a JPEG at a reduced scale only while it stays this many times the
#: asked size on both axes (the final ``cv2.INTER_AREA`` step then still averages 4x4 pixels or more).
REDUCED_DECODE_MARGIN = 4
_STALE_PART_S = 3600.0
_BLOCK_BYTES = 16 << 20


# ------------------------------------------------------------------------------------------ inputs
class FrameSequence(Protocol):
    """Random-access frames: ``len(seq)`` and ``seq[t]`` -> (H, W, 3) uint8 BGR (0-based ``t``).

    A (F, H, W, 3) uint8 array is one; :class:`FootageFrames` reads the footage cache lazily.
    """

    def __len__(self) -> int: ...

    def __getitem__(self, t: int, /) -> Any: ...


class MaskSequence(Protocol):
    """Random-access masks: ``len(seq)`` and ``seq[t]`` -> (H, W) bool, True on the actor.

    A (F, H, W) bool array is one; :class:`ActorMasks` computes them lazily from the pose masks.
    """

    def __len__(self) -> int: ...

    def __getitem__(self, t: int, /) -> Any: ...


def _plate_size(size: tuple[int, int] | None, full: tuple[int, int]) -> tuple[int, int]:
    """The plate's (width, height): ``size``, or the footage's ``full`` size when None.

    Raises:
        SolverInputError: ``size`` is not positive or is larger than the footage.
    """
    got = full if size is None else _check_size(size)
    if got[0] > full[0] or got[1] > full[1]:
        raise SolverInputError(
            f"a {got[0]}x{got[1]} plate asked of {full[0]}x{full[1]} footage: the plate is built at the "
            "footage's size or smaller"
        )
    return got


class FootageFrames:
    """The frames of imported footage, read lazily from its cache folder (``frame_000001.jpg`` …).

    ``frames[t]`` is footage frame ``t + 1`` as (H, W, 3) uint8 BGR, where (W, H) is ``size``: the
    footage's own size (the default: the file as decoded), or a smaller one (the render's, so a plate
    for a small output costs what its pixels cost), reached by ``cv2.INTER_AREA``. A JPEG is then
    decoded at 1/2, 1/4 or 1/8 scale first (libjpeg's scaled IDCT, itself a block average), as far as
    that stays at least :data:`REDUCED_DECODE_MARGIN` times ``size``: a 3840x2160 frame for 426x240
    decodes at 1920x1080 in a third of the time, and (on a frame upscaled from the Sports2D clip)
    the 426x240 result differs from the full decode's by 0.16 grey levels on average, at most 3.
    """

    def __init__(self, footage: FootageInfo, size: tuple[int, int] | None = None) -> None:
        """Describe the frames; nothing is read yet.

        Args:
            footage: the imported footage.
            size: (width, height) of the frames returned, pixels, at most the footage's; None for the
                footage's own size.

        Raises:
            SolverInputError: ``size`` is not positive or is larger than the footage.
        """
        self.footage = footage
        full = (int(footage.width), int(footage.height))
        self.size: tuple[int, int] = _plate_size(size, full)
        self._flag = cv2.IMREAD_COLOR
        if self.size != full and footage.frame_path(1).suffix.lower() in (".jpg", ".jpeg"):
            for k, flag in (
                (8, cv2.IMREAD_REDUCED_COLOR_8),
                (4, cv2.IMREAD_REDUCED_COLOR_4),
                (2, cv2.IMREAD_REDUCED_COLOR_2),
            ):
                if min(full[0] // k / self.size[0], full[1] // k / self.size[1]) >= REDUCED_DECODE_MARGIN:
                    self._flag = flag
                    break

    def __len__(self) -> int:
        return self.footage.n_frames

    def __getitem__(self, t: int, /) -> UInt8Array:
        if not 0 <= t < self.footage.n_frames:
            raise SolverInputError(f"frame index {t} out of range 0-{self.footage.n_frames - 1}")
        path = self.footage.frame_path(t + 1)
        try:
            data = np.fromfile(path, dtype=np.uint8)  # not cv2.imread: non-ASCII paths on Windows
        except OSError as err:
            raise FootageError(
                f"footage frame {path.name} is missing from the cache ({err.strerror or err}): "
                "import the footage again"
            ) from err
        img = cv2.imdecode(data, self._flag)
        if img is None:
            raise FootageError(f"footage frame {path} is unreadable: import the footage again")
        if (img.shape[1], img.shape[0]) != self.size:
            img = cv2.resize(img, self.size, interpolation=cv2.INTER_AREA)
        return np.asarray(img, dtype=np.uint8)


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
    width, height = _check_size(image_size)
    margin = mask_margin_px(
        opts, (width, height), None if footage_size is None else _check_size(footage_size)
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
        self.image_size = _check_size(image_size)
        self.footage_size = self.image_size if footage_size is None else _check_size(footage_size)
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
        from ..target.shape import render_silhouette

        self.image_size = _check_size(image_size)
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


def _check_size(image_size: tuple[int, int]) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in image_size)
    except (TypeError, ValueError):
        raise SolverInputError(f"image size must be (width, height) pixels, got {image_size!r}") from None
    if width < 1 or height < 1:
        raise SolverInputError(f"image size must be positive, got {width}x{height}")
    return width, height


def _check_aspect(w: int, h: int, width: int, height: int) -> None:
    if w < 1 or h < 1 or abs(math.log((w / h) / (width / height))) > 0.05 + 2.0 / min(w, h):
        raise SolverInputError(
            f"person masks are {w}x{h}, which is not the aspect ratio of the {width}x{height} footage: "
            "pass the pose track of this footage"
        )


# ------------------------------------------------------------------------------------------ inpainting
class InpaintMethod(StrEnum):
    """Spatial inpainting of never-seen pixels.

    Measured by ``bench/bench_plate.py`` (person-shaped holes with known answers, 2-core VM): PSNR /
    SSIM in the hole, the gradient-energy ratio in the hole (result / truth; < 1 = blurred), and time.

    PSNR dB / SSIM / gradient ratio, mean of 6 real 256 px crops | of 2 real 600 px crops | time for
    the 4 k | 29 k pixel holes::

        EXEMPLAR   23.1 / 0.53 / 1.09 | 18.8 / 0.49 / 1.27 | 0.27 s | 2.7 s
        FSR_FAST   25.7 / 0.67 / 0.69 | 21.2 / 0.61 / 0.55 | 0.95 s | 5.7 s
        SHIFTMAP   23.4 / 0.54 / 0.81 | 16.4 / 0.41 / 1.23 | 1.8 s  | 14 s
        TELEA      22.7 / 0.59 / 0.51 | 21.3 / 0.54 / 0.38 | 0.01 s | 0.14 s
        NS         22.7 / 0.60 / 0.55 | 21.2 / 0.55 / 0.43 | 0.01 s | 0.14 s

    FSR_BEST took 6-10 s on a 256 px crop and scored no better than FSR_FAST. The per-pixel scores
    favour fills near the local mean (FSR_FAST, TELEA, NS): on grass, foliage or bark they leave a
    blurred, person-shaped ghost (gradient ratio 0.4-0.6) in the place the actor stood, the artefact a
    clean plate must avoid. The exemplar fill keeps the texture (ratio about 1), continues regular
    structure (procedural stripes 51 dB, SHIFTMAP 54, FSR_FAST 44, TELEA 20), and is 2-3x faster than
    FSR_FAST on large holes, so it is the default; pick FSR_FAST for the highest PSNR / SSIM.
    """

    EXEMPLAR = "EXEMPLAR"  #: ours: Criminisi-style exemplar (patch) inpainting, keeps texture
    TELEA = "TELEA"  #: cv2.inpaint, fast marching (smooth, blurs texture)
    NS = "NS"  #: cv2.inpaint, Navier-Stokes (smooth, blurs texture)
    FSR_FAST = "FSR_FAST"  #: cv2.xphoto frequency-selective reconstruction, fast preset
    FSR_BEST = "FSR_BEST"  #: cv2.xphoto frequency-selective reconstruction, best preset (very slow)
    SHIFTMAP = "SHIFTMAP"  #: cv2.xphoto shift-map (He & Sun 2012), in CIELab


DEFAULT_INPAINT = InpaintMethod.EXEMPLAR


def inpaint(
    image: npt.ArrayLike,
    hole: npt.ArrayLike,
    method: InpaintMethod | str = DEFAULT_INPAINT,
    *,
    patch_size: int = 9,
    search_radius: int | None = None,
    context_px: int | None = None,
) -> UInt8Array:
    """Fill the ``hole`` pixels of an image from the rest of it.

    Each connected hole is filled inside a crop: its bounding box grown by ``context_px`` (all methods
    only see that context; it keeps FSR and shift-map fast on large frames).

    Args:
        image: (H, W, 3) uint8 BGR; values under the hole are ignored.
        hole: (H, W) bool, True where to fill.
        method: an :class:`InpaintMethod` or its name.
        patch_size: exemplar patch side, pixels (odd, >= 3); also the TELEA/NS radius is patch_size // 2.
        search_radius: exemplar search window half-size around each target, pixels; None for
            ``max(5 * patch_size, 2.5 % of the image's long side)`` (45 px up to 1800 px wide images).
        context_px: context around each hole's bounding box, pixels; None for
            ``search_radius + patch_size``.

    Returns:
        (H, W, 3) uint8 BGR, a copy with the hole filled (the other pixels unchanged).

    Raises:
        SolverInputError: bad shapes or options; FootageError: nothing outside the hole to fill from.
    """
    img = np.asarray(image)
    mask = np.asarray(hole)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise SolverInputError(f"image must be (H, W, 3) uint8 BGR, got {img.dtype} {img.shape}")
    if mask.shape != img.shape[:2]:
        raise SolverInputError(f"hole mask is {mask.shape}, expected (H, W) = {img.shape[:2]}")
    try:
        meth = InpaintMethod(method)
    except ValueError:
        raise SolverInputError(
            f"unknown inpainting method {method!r}; available: {', '.join(m.value for m in InpaintMethod)}"
        ) from None
    if patch_size < 3 or patch_size % 2 == 0:
        raise SolverInputError(f"patch_size must be odd and >= 3 pixels, got {patch_size}")
    mask = mask.astype(bool)
    out: UInt8Array = np.array(img, dtype=np.uint8, copy=True)
    if not mask.any():
        return out
    if mask.all():
        raise FootageError("nothing to inpaint from: the hole covers the whole image")
    h, w = mask.shape
    radius = search_radius if search_radius is not None else max(5 * patch_size, round(0.025 * max(h, w)))
    if radius < 1:
        raise SolverInputError(f"search_radius must be >= 1 pixel, got {radius}")
    context = context_px if context_px is not None else radius + patch_size
    _, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    for i in np.argsort(-stats[1:, cv2.CC_STAT_AREA]) + 1:
        x, y, bw, bh = (int(v) for v in stats[i, :4])
        y0, y1 = max(0, y - context), min(h, y + bh + context)
        x0, x1 = max(0, x - context), min(w, x + bw + context)
        comp = labels[y0:y1, x0:x1] == i
        # Pixels of the other, still unfilled holes in this crop are neither source nor target.
        usable = ~(mask[y0:y1, x0:x1] & ~comp)
        crop = out[y0:y1, x0:x1]
        out[y0:y1, x0:x1] = _inpaint_crop(crop, comp, usable, meth, patch_size, radius)
        mask[y0:y1, x0:x1] &= ~comp
    return out


def _inpaint_crop(
    crop: UInt8Array, hole: BoolArray, usable: BoolArray, meth: InpaintMethod, patch: int, radius: int
) -> UInt8Array:
    """Fill ``hole`` in one crop; ``usable`` False marks pixels that are neither source nor target."""
    if not (usable & ~hole).any():
        raise FootageError("nothing to inpaint from: no known pixels around the hole")
    if meth is InpaintMethod.EXEMPLAR:
        work = crop.astype(np.float32)
        _criminisi(work, hole, usable, patch, radius)
        res = np.clip(np.rint(work), 0, 255).astype(np.uint8)
    elif meth in (InpaintMethod.TELEA, InpaintMethod.NS):
        flag = cv2.INPAINT_TELEA if meth is InpaintMethod.TELEA else cv2.INPAINT_NS
        res = np.asarray(cv2.inpaint(crop, hole.astype(np.uint8) * 255, patch // 2, flag), dtype=np.uint8)
    else:
        valid = (~hole).astype(np.uint8) * 255
        src = crop.copy()
        src[hole] = 0
        dst = np.zeros_like(src)
        if meth is InpaintMethod.SHIFTMAP:
            lab = cv2.cvtColor(src, cv2.COLOR_BGR2Lab)
            cv2.xphoto.inpaint(lab, valid, dst, cv2.xphoto.INPAINT_SHIFTMAP)
            dst = np.asarray(cv2.cvtColor(dst, cv2.COLOR_Lab2BGR), dtype=np.uint8)
        else:
            flag = (
                cv2.xphoto.INPAINT_FSR_FAST if meth is InpaintMethod.FSR_FAST else cv2.xphoto.INPAINT_FSR_BEST
            )
            cv2.xphoto.inpaint(src, valid, dst, flag)
        res = dst
    out = crop.copy()
    out[hole] = res[hole]
    return out


_GRAY_BGR = np.array([0.114, 0.587, 0.299], dtype=np.float32)


def _criminisi(
    img: npt.NDArray[np.float32], hole: BoolArray, usable: BoolArray, patch: int, radius: int
) -> None:
    """Exemplar-based inpainting (Criminisi, Pérez & Toyama 2004), in place.

    Args:
        img: (h, w, 3) float32 BGR in [0, 255]; the hole pixels are overwritten.
        hole: (h, w) bool, pixels to fill.
        usable: (h, w) bool, pixels that exist (False: neither source nor target).
        patch: patch side, pixels (odd).
        radius: the best source patch is searched within this many pixels of the target, widened
            (doubling) when no complete source patch lies inside.

    The fill order follows priority = confidence x data term: the mean confidence of the target patch
    times the strength of the isophote (image gradient turned 90°) flowing into the fill front along
    its normal, so linear structures are continued first. The isophote at a front pixel comes from the
    known pixels by normalised Gaussian smoothing. The source patch minimises the SSD over the target's
    known pixels (``cv2.matchTemplate`` with a mask), among patches wholly inside the known region,
    ties broken towards the target. Priorities are updated only around each filled patch.
    """
    half = patch // 2
    pad = ((half, half), (half, half))
    padded = np.pad(img, (*pad, (0, 0)))
    hole_p = np.pad(hole & usable, pad)
    known = np.pad(usable & ~hole, pad)
    conf = known.astype(np.float32)
    kernel = np.ones((patch, patch), np.uint8)
    src_ok = cv2.erode(known.astype(np.uint8), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=(0.0,)) > 0
    hp, wp = known.shape
    pri = np.full((hp, wp), -1.0, np.float32)
    conf_mean = np.zeros((hp, wp), np.float32)
    _update_priority(padded, known, conf, hole_p, pri, conf_mean, (0, hp, 0, wp), patch)
    reach = half + 8  # a fill changes priorities this far outside its patch (box filter, blur, Sobel)
    while True:
        k = int(np.argmax(pri))
        py, px = divmod(k, wp)
        if pri[py, px] < 0:
            break  # no front left: done (or the rest is unreachable from any known pixel)
        ty, tx = slice(py - half, py + half + 1), slice(px - half, px + half + 1)
        templ = np.ascontiguousarray(padded[ty, tx])
        tmask = known[ty, tx].astype(np.uint8)
        src = _best_source(padded, templ, tmask, src_ok, py, px, half, radius, hp, wp)
        if src is None:
            # No complete source patch anywhere: fall back to a smooth fill of what is left.
            rest = hole_p[half : hp - half, half : wp - half]
            crop = np.clip(np.rint(padded[half : hp - half, half : wp - half]), 0, 255).astype(np.uint8)
            filled = cv2.inpaint(crop, rest.astype(np.uint8) * 255, half, cv2.INPAINT_TELEA)
            img[:] = padded[half : hp - half, half : wp - half]
            img[rest] = np.asarray(filled, dtype=np.float32)[rest]
            log.warning("exemplar inpainting found no complete source patch: smooth fill (TELEA) used")
            return
        sy, sx = src
        fill = hole_p[ty, tx].copy()
        spatch = padded[sy - half : sy + half + 1, sx - half : sx + half + 1]
        padded[ty, tx][fill] = spatch[fill]
        conf[ty, tx][fill] = conf_mean[py, px]
        known[ty, tx] |= fill
        hole_p[ty, tx] &= ~fill
        region = (max(0, py - reach), min(hp, py + reach + 1), max(0, px - reach), min(wp, px + reach + 1))
        _update_priority(padded, known, conf, hole_p, pri, conf_mean, region, patch)
    img[:] = padded[half : hp - half, half : wp - half]


def _update_priority(
    padded: npt.NDArray[np.float32],
    known: BoolArray,
    conf: npt.NDArray[np.float32],
    hole_p: BoolArray,
    pri: npt.NDArray[np.float32],
    conf_mean: npt.NDArray[np.float32],
    region: tuple[int, int, int, int],
    patch: int,
) -> None:
    """Recompute ``pri`` (-1 off the fill front) and ``conf_mean`` inside ``region`` (y0, y1, x0, x1)."""
    y0, y1, x0, x1 = region
    hp, wp = known.shape
    m = patch // 2 + 8  # filter support: box filter, Gaussian (radius 5) and Sobel (radius 1)
    ey0, ey1, ex0, ex1 = max(0, y0 - m), min(hp, y1 + m), max(0, x0 - m), min(wp, x1 + m)
    kn = known[ey0:ey1, ex0:ex1]
    kf = kn.astype(np.float32)
    cm = cv2.boxFilter(
        conf[ey0:ey1, ex0:ex1], -1, (patch, patch), normalize=True, borderType=cv2.BORDER_CONSTANT
    )
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    front = hole_p[ey0:ey1, ex0:ex1] & (cv2.dilate(kn.astype(np.uint8), cross) > 0)
    wk = cv2.GaussianBlur(kf, (0, 0), 1.5)
    gray = (padded[ey0:ey1, ex0:ex1] @ _GRAY_BGR) * kf
    gs = cv2.GaussianBlur(gray, (0, 0), 1.5) / np.maximum(wk, 1e-6)
    gx = cv2.Sobel(gs, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(gs, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    nx = cv2.Sobel(wk, cv2.CV_32F, 1, 0, ksize=3)
    ny = cv2.Sobel(wk, cv2.CV_32F, 0, 1, ksize=3)
    data = np.abs(-gy * nx + gx * ny) / (np.hypot(nx, ny) + 1e-6) / 255.0
    p = np.where(front, cm * (data + 1e-3), np.float32(-1.0))
    iy, ix = slice(y0 - ey0, y1 - ey0), slice(x0 - ex0, x1 - ex0)
    pri[y0:y1, x0:x1] = p[iy, ix]
    conf_mean[y0:y1, x0:x1] = cm[iy, ix]


def _best_source(
    padded: npt.NDArray[np.float32],
    templ: npt.NDArray[np.float32],
    tmask: UInt8Array,
    src_ok: BoolArray,
    py: int,
    px: int,
    half: int,
    radius: int,
    hp: int,
    wp: int,
) -> tuple[int, int] | None:
    """Centre (row, col) of the best complete source patch near (py, px), or None if there is none."""
    r = radius
    while True:
        y0, y1 = max(0, py - r - half), min(hp, py + r + half + 1)
        x0, x1 = max(0, px - r - half), min(wp, px + r + half + 1)
        ok = src_ok[y0 + half : y1 - half, x0 + half : x1 - half]
        if ok.any():
            res = cv2.matchTemplate(padded[y0:y1, x0:x1], templ, cv2.TM_SQDIFF, mask=tmask)
            cy = np.arange(y0 + half, y1 - half, dtype=np.float32)[:, None] - py
            cx = np.arange(x0 + half, x1 - half, dtype=np.float32)[None, :] - px
            res = np.where(ok, res + 1e-3 * (cy * cy + cx * cx), np.inf)
            i, j = np.unravel_index(int(np.argmin(res)), res.shape)
            return int(y0 + half + i), int(x0 + half + j)
        if y0 == 0 and x0 == 0 and y1 == hp and x1 == wp:
            return None
        r *= 2


# ------------------------------------------------------------------------------------------ metrics
def hole_psnr(result: npt.ArrayLike, truth: npt.ArrayLike, hole: npt.ArrayLike) -> float:
    """PSNR over the hole pixels (all channels), dB; inf for an exact fill.

    Args:
        result: (H, W, C) uint8, the inpainted image.
        truth: (H, W, C) uint8, the ground truth.
        hole: (H, W) bool, the pixels that were filled.
    """
    r, g, m = _metric_inputs(result, truth, hole)
    mse = float(np.mean((r[m] - g[m]) ** 2))
    return math.inf if mse == 0.0 else 10.0 * math.log10(255.0**2 / mse)


def hole_ssim(result: npt.ArrayLike, truth: npt.ArrayLike, hole: npt.ArrayLike) -> float:
    """Mean SSIM (Wang et al. 2004: luma, Gaussian window σ = 1.5 px) over the hole pixels, in [-1, 1].

    Args:
        result: (H, W, 3) uint8 BGR, the inpainted image.
        truth: (H, W, 3) uint8 BGR, the ground truth.
        hole: (H, W) bool, the pixels that were filled.
    """
    r, g, m = _metric_inputs(result, truth, hole)
    a = r @ _GRAY_BGR.astype(np.float64) if r.ndim == 3 else r
    b = g @ _GRAY_BGR.astype(np.float64) if g.ndim == 3 else g
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2

    def blur(x: FloatArray) -> FloatArray:
        return np.asarray(cv2.GaussianBlur(x, (11, 11), 1.5, borderType=cv2.BORDER_REFLECT))

    mu_a, mu_b = blur(a), blur(b)
    va, vb, cov = blur(a * a) - mu_a**2, blur(b * b) - mu_b**2, blur(a * b) - mu_a * mu_b
    ssim = ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / ((mu_a**2 + mu_b**2 + c1) * (va + vb + c2))
    return float(np.mean(ssim[m]))


def _metric_inputs(
    result: npt.ArrayLike, truth: npt.ArrayLike, hole: npt.ArrayLike
) -> tuple[FloatArray, FloatArray, BoolArray]:
    r = np.asarray(result, dtype=np.float64)
    g = np.asarray(truth, dtype=np.float64)
    m = np.asarray(hole, dtype=bool)
    if r.shape != g.shape or m.shape != r.shape[:2]:
        raise SolverInputError(f"result {r.shape}, truth {g.shape} and hole {m.shape} must match")
    if not m.any():
        raise SolverInputError("the hole is empty: nothing to score")
    return r, g, m


# ------------------------------------------------------------------------------------------ camera
@dataclass(frozen=True)
class CameraMotion:
    """Whether the camera moves, measured on the background (outside the actor masks).

    Attributes:
        moving: True when ``drift_px`` exceeds ``threshold_px``: a median plate would smear.
        drift_px: largest displacement of an image corner from its place in the first frame over the
            clip, pixels of the frames given (not of the downscaled analysis; in a plate build, the
            plate's), from each frame's similarity transform against a reference frame, the reference
            re-anchored along a pan.
        median_px_per_frame: median over frame pairs of the mean corner displacement, pixels/frame.
        threshold_px: the drift above which ``moving`` is set, pixels.
        per_frame_px: (F - 1,) float64 mean corner displacement from frame t to t + 1, pixels; NaN
            where either frame could not be measured (taken as not moving).
        n_pairs: consecutive frame pairs, F - 1.
        n_failed: frames that could not be matched (too few background features).
        warning: a one-line message for the user, or None.
    """

    moving: bool
    drift_px: float
    median_px_per_frame: float
    threshold_px: float
    per_frame_px: FloatArray
    n_pairs: int
    n_failed: int
    warning: str | None

    def summary(self) -> dict[str, Any]:
        """The scalar fields as a JSON-friendly dict."""
        return {
            "moving": self.moving,
            "drift_px": round(self.drift_px, 2),
            "median_px_per_frame": round(self.median_px_per_frame, 3),
            "threshold_px": round(self.threshold_px, 2),
            "n_pairs": self.n_pairs,
            "n_failed": self.n_failed,
            "warning": self.warning,
        }


class _MotionEstimator:
    """Background motion against a reference frame, fed one frame (and its actor mask) at a time.

    Each frame is matched directly to the reference frame (not to its predecessor), so a static camera
    accumulates no random-walk drift from frame-to-frame errors (on Sports2D, chaining 229 pairs made
    4.9 px of drift out of a camera that moves less than 0.7 px). The reference moves to the previous
    frame when fewer than half of its features survive (a pan leaving the overlap) or matching fails.
    """

    MIN_INLIERS = 12
    MAX_FEATURES = 300

    def __init__(self, image_size: tuple[int, int], threshold_px: float | None) -> None:
        w, h = image_size
        # Halve (cv2.pyrDown: fast, anti-aliased, coordinates scale by exactly 1/2) down to the size.
        self.levels = 0
        while max(w, h) / 2**self.levels > MOTION_MAX_SIDE:
            self.levels += 1
        self.scale = 0.5**self.levels
        diag = math.hypot(w, h)
        self.threshold = threshold_px if threshold_px is not None else max(2.0, DEFAULT_DRIFT_FRACTION * diag)
        self.corners_h = np.array([[0, 0, 1], [w, 0, 1], [0, h, 1], [w, h, 1]], dtype=np.float64)
        self.prev: tuple[UInt8Array, UInt8Array] | None = None
        self.ref: tuple[UInt8Array, npt.NDArray[np.float32]] | None = None
        self.ref_index = -1
        self.ref_features = 0
        #: T_frame_from_first per frame (3x3, full-resolution pixels), None where unmeasured.
        self.poses: list[FloatArray | None] = []
        self.last_pose: FloatArray = np.eye(3)
        self.ref_pose: FloatArray = np.eye(3)

    def _prepare(self, frame: UInt8Array, mask: BoolArray | None) -> tuple[UInt8Array, UInt8Array]:
        gray: UInt8Array = np.asarray(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY), dtype=np.uint8)
        actor: UInt8Array | None = None if mask is None else np.where(mask, np.uint8(255), np.uint8(0))
        for _ in range(self.levels):
            gray = np.asarray(cv2.pyrDown(gray), dtype=np.uint8)
            if actor is not None:
                actor = np.asarray(cv2.pyrDown(actor), dtype=np.uint8)
        bg: UInt8Array = np.full(gray.shape, 255, np.uint8)
        if actor is not None:
            bg[actor > 0] = 0  # background = no actor pixel within the blur footprint
        return gray, bg

    def _set_ref(self, gray: UInt8Array, bg: UInt8Array, index: int, pose: FloatArray) -> None:
        pts = cv2.goodFeaturesToTrack(
            gray, maxCorners=self.MAX_FEATURES, qualityLevel=0.01, minDistance=7, mask=bg, blockSize=7
        )
        feats = np.zeros((0, 1, 2), np.float32) if pts is None else np.asarray(pts, dtype=np.float32)
        self.ref = (gray, feats)
        self.ref_index = index
        self.ref_features = len(feats)
        self.ref_pose = pose

    def _match(self, gray: UInt8Array, bg: UInt8Array) -> tuple[FloatArray, int] | None:
        """(T_frame_from_ref 3x3 in full-resolution pixels, inliers), or None when too few features."""
        if self.ref is None or len(self.ref[1]) < self.MIN_INLIERS:
            return None
        g0, p0 = self.ref
        p1, st, _ = cv2.calcOpticalFlowPyrLK(g0, gray, p0, p0.copy(), winSize=(15, 15), maxLevel=3)
        pb, stb, _ = cv2.calcOpticalFlowPyrLK(gray, g0, p1, p1.copy(), winSize=(15, 15), maxLevel=3)
        fb = np.linalg.norm((p0 - pb).reshape(-1, 2), axis=1)
        ok = (st.ravel() == 1) & (stb.ravel() == 1) & (fb < 0.5)
        q0, q1 = p0.reshape(-1, 2)[ok], p1.reshape(-1, 2)[ok]
        xi = np.clip(np.rint(q1[:, 0]).astype(int), 0, gray.shape[1] - 1)
        yi = np.clip(np.rint(q1[:, 1]).astype(int), 0, gray.shape[0] - 1)
        keep = bg[yi, xi] > 0  # not on the actor in this frame either
        q0, q1 = q0[keep], q1[keep]
        if len(q0) < self.MIN_INLIERS:
            return None
        t_small, inl = cv2.estimateAffinePartial2D(q0, q1, method=cv2.RANSAC, ransacReprojThreshold=1.0)
        if t_small is None or inl is None or int(inl.sum()) < self.MIN_INLIERS:
            return None
        t_full = np.eye(3)
        t_full[:2] = np.asarray(t_small, dtype=np.float64)
        t_full[:2, 2] /= self.scale  # the linear part is scale-free
        return t_full, int(inl.sum())

    def add(self, frame: UInt8Array, mask: BoolArray | None) -> None:
        gray, bg = self._prepare(frame, mask)
        index = len(self.poses)
        if index == 0:
            self._set_ref(gray, bg, 0, np.eye(3))
            self.poses.append(np.eye(3))
        else:
            found = self._match(gray, bg)
            if (found is None or found[1] < 0.5 * self.ref_features) and self.prev is not None:
                if self.ref_index != index - 1:
                    self._set_ref(*self.prev, index - 1, self.last_pose)
                    found = self._match(gray, bg)
            if found is None:
                self.poses.append(None)  # unmeasured: taken as no motion since the previous frame
                self._set_ref(gray, bg, index, self.last_pose)
            else:
                self.last_pose = found[0] @ self.ref_pose
                self.poses.append(self.last_pose)
        self.prev = (gray, bg)

    def result(self) -> CameraMotion:
        n = max(len(self.poses) - 1, 0)
        per = np.full(n, np.nan)
        drift = 0.0
        corners = self.corners_h[:, :2]
        prev_pts = corners
        for i, pose in enumerate(self.poses):
            if pose is None:
                continue
            pts = (self.corners_h @ pose.T)[:, :2]
            if i > 0 and self.poses[i - 1] is not None:
                per[i - 1] = float(np.mean(np.linalg.norm(pts - prev_pts, axis=1)))
            prev_pts = pts
            drift = max(drift, float(np.max(np.linalg.norm(pts - corners, axis=1))))
        failed = sum(p is None for p in self.poses)
        median = float(np.nanmedian(per)) if np.isfinite(per).any() else math.nan
        moving = drift > self.threshold
        warning = None
        if moving:
            warning = (
                f"the camera moves ({drift:.0f} px over the clip): the background plate will smear; "
                "use footage from a fixed camera (tripod) for a clean plate"
            )
        elif n and failed > 0.2 * n:
            warning = (
                f"camera motion could not be measured in {failed} of {n + 1} frames (too little "
                "texture outside the actor): if the camera moves, the background plate will smear"
            )
        return CameraMotion(moving, drift, median, self.threshold, per, n, failed, warning)


def detect_camera_motion(
    frames: FrameSequence,
    masks: MaskSequence | None = None,
    *,
    threshold_px: float | None = None,
) -> CameraMotion:
    """Detect a moving camera from background features.

    Shi-Tomasi corners outside the actor in a reference frame (frames downscaled to
    :data:`MOTION_MAX_SIDE`), tracked into each frame by pyramidal Lucas-Kanade flow with a
    forward-backward check (features landing on the actor dropped), and a RANSAC similarity transform
    per frame. Frames are matched to the reference directly, so a static camera shows no accumulated
    drift; the reference moves on when a pan leaves too few of its features.

    Args:
        frames: F >= 2 frames, (H, W, 3) uint8 BGR each.
        masks: F actor masks, (H, W) bool each (features on the actor are ignored), or None.
        threshold_px: drift, full-resolution pixels, above which the camera counts as moving; None for
            ``max(2, 0.25 % of the image diagonal)``.

    Returns:
        :class:`CameraMotion`.
    """
    n = len(frames)
    if n < 2:
        raise SolverInputError(f"camera motion needs at least 2 frames, got {n}")
    if masks is not None and len(masks) != n:
        raise SolverInputError(f"{len(masks)} masks for {n} frames: pass one actor mask per frame")
    first = _check_frame(frames[0], 0, None)
    est = _MotionEstimator((first.shape[1], first.shape[0]), threshold_px)
    for t in range(n):
        frame = first if t == 0 else _check_frame(frames[t], t, first.shape)
        mask = _check_mask(masks[t], t, first.shape[:2]) if masks is not None else None
        est.add(frame, mask)
    return est.result()


def _check_frame(frame: Any, t: int, shape: tuple[int, ...] | None) -> UInt8Array:
    arr = np.asarray(frame)
    if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3:
        raise SolverInputError(f"frame {t} must be (H, W, 3) uint8 BGR, got {arr.dtype} {arr.shape}")
    if shape is not None and arr.shape != shape:
        raise SolverInputError(
            f"frame {t} is {arr.shape[1]}x{arr.shape[0]} but frame 0 is {shape[1]}x{shape[0]}: "
            "all frames must have the same size"
        )
    return arr


def _check_mask(mask: Any, t: int, shape: tuple[int, ...]) -> BoolArray:
    arr = np.asarray(mask)
    if arr.shape != shape:
        raise SolverInputError(
            f"actor mask {t} is {arr.shape}, expected (H, W) = {shape} like the frames: pass masks at "
            "the footage resolution"
        )
    return arr if arr.dtype == np.bool_ else arr.astype(bool)


# ------------------------------------------------------------------------------------------ plate
@dataclass(frozen=True)
class PlateOptions:
    """How the background plate is built and written.

    All but ``threads`` and ``memory_mb`` are part of the cache key.

    Attributes:
        window_s: half-width of a sliding temporal window, seconds, so slow lighting changes follow;
            None for one global median (the default: on Sports2D a ±2 s window changed the plate by
            under 2 grey levels for 4x the cost). Windowed medians are computed at keyframes
            every ``keyframe_s`` and blended linearly between them; a pixel its window never saw
            takes the global plate.
        keyframe_s: spacing of the windowed keyframes, seconds.
        min_seen: a pixel seen in fewer frames than this is inpainted.
        inpaint: the spatial inpainting method for never-seen pixels.
        patch_size: exemplar patch side, pixels (odd).
        search_radius: exemplar search half-window, pixels; None for the default of :func:`inpaint`.
        detect_camera: measure camera motion during the first pass (adds ~3 ms a frame).
        image_format: ``'jpg'`` (quality ``jpeg_quality``) or ``'png'`` (compression 1) for the
            written plates. JPEG is the default: on the 1768x994 Sports2D plate, q95 encoded in 10 ms
            to 0.53 MB at 47 dB PSNR against the plate, PNG in 190 ms to 2.5 MB (the footage frames
            are q95 JPEG already).
        jpeg_quality: 1-100.
        keep_footage: write each frame as the footage with only the actor replaced by the plate (the
            mask feathered over ``feather_px``), so the rest of the scene stays alive (leaves, passers-by,
            light changes); False writes the plate itself (a static plate is then one hard-linked file).
        feather_px: width of the soft edge between footage and plate, footage pixels (scaled with a
            plate built smaller than the footage; ``keep_footage`` only).
        memory_mb: budget for the band of samples held at once, MiB: the frames are read
            ``ceil(F * H * W * 3 / budget)`` times (10 s of 720p, 830 MB of samples, in one pass;
            each extra pass decodes every frame again).
        threads: worker threads for the median.
    """

    window_s: float | None = None
    keyframe_s: float = 1.0
    min_seen: int = 1
    inpaint: InpaintMethod = DEFAULT_INPAINT
    patch_size: int = 9
    search_radius: int | None = None
    detect_camera: bool = True
    image_format: str = "jpg"
    jpeg_quality: int = 95
    keep_footage: bool = False
    feather_px: float = 6.0
    memory_mb: int = 1024
    threads: int = 2

    def __post_init__(self) -> None:
        if self.window_s is not None and not (math.isfinite(self.window_s) and self.window_s > 0):
            raise SolverInputError(f"window_s must be > 0 seconds or None, got {self.window_s}")
        if not (math.isfinite(self.keyframe_s) and self.keyframe_s > 0):
            raise SolverInputError(f"keyframe_s must be > 0 seconds, got {self.keyframe_s}")
        if self.min_seen < 1:
            raise SolverInputError(f"min_seen must be >= 1 frame, got {self.min_seen}")
        try:
            InpaintMethod(self.inpaint)
        except ValueError:
            raise SolverInputError(
                f"unknown inpainting method {self.inpaint!r}; available: "
                f"{', '.join(m.value for m in InpaintMethod)}"
            ) from None
        if self.image_format not in ("jpg", "png"):
            raise SolverInputError(f"image_format must be 'jpg' or 'png', got {self.image_format!r}")
        if not 1 <= self.jpeg_quality <= 100:
            raise SolverInputError(f"jpeg_quality must be 1-100, got {self.jpeg_quality}")
        if self.memory_mb < 1 or self.threads < 1:
            raise SolverInputError(
                f"memory_mb and threads must be >= 1, got {self.memory_mb}, {self.threads}"
            )
        if self.patch_size < 3 or self.patch_size % 2 == 0:
            raise SolverInputError(f"patch_size must be odd and >= 3 pixels, got {self.patch_size}")

    def tag(self) -> str:
        """The result-changing options as a short string (part of the cache key)."""
        from ..io.cache_key import fmt_float as g

        win = "global" if self.window_s is None else f"w{g(self.window_s)}k{g(self.keyframe_s)}"
        fmt = f"jpg{self.jpeg_quality}" if self.image_format == "jpg" else "png"
        return (
            f"{win}-s{self.min_seen}-{InpaintMethod(self.inpaint).value}-p{self.patch_size}"
            f"-r{self.search_radius if self.search_radius is not None else 'auto'}-{fmt}"
            + (f"-keep{g(self.feather_px)}" if self.keep_footage else "")
        )


@dataclass(frozen=True)
class PlateProgress:
    """One step of :meth:`PlateBuild.steps` / :meth:`PlateSequenceJob.steps`.

    Attributes:
        phase: ``'read'`` (frames into the sample band), ``'median'``, ``'inpaint'``, ``'write'`` or
            ``'done'``.
        done: units done in this phase (frames, blocks).
        total: units in this phase, >= 1.
        fraction: overall progress in [0, 1].
    """

    phase: str
    done: int
    total: int
    fraction: float


@dataclass(frozen=True)
class BackgroundPlate:
    """The clean background of a clip.

    Attributes:
        plate: (H, W, 3) uint8 BGR, the global masked median, never-seen pixels inpainted.
        seen: (H, W) int32, frames in which each pixel was outside the actor mask, 0 … F.
        inpainted: (H, W) bool, pixels filled by spatial inpainting (``seen < min_seen``).
        n_frames: F.
        keyframes: (K,) int32 0-based frame indices of the windowed keyframes, ascending; empty for a
            global plate.
        key_plates: (K, H, W, 3) uint8 BGR windowed plates at ``keyframes`` (pixels their window
            never saw come from ``plate``), or None.
        camera: camera motion measured during the build, or None.
        warnings: one-line messages for the user.
        timings_s: seconds per phase (``read``, ``median``, ``inpaint``).
    """

    plate: UInt8Array
    seen: IntArray
    inpainted: BoolArray
    n_frames: int
    keyframes: IntArray
    key_plates: UInt8Array | None
    camera: CameraMotion | None
    warnings: tuple[str, ...] = ()
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def seen_fraction(self) -> float:
        """Fraction of pixels seen in at least one frame."""
        return float(np.mean(self.seen > 0))

    @property
    def inpainted_fraction(self) -> float:
        """Fraction of pixels filled by inpainting."""
        return float(np.mean(self.inpainted))

    @property
    def static(self) -> bool:
        """True when every frame's plate is :attr:`plate` (no windowed keyframes)."""
        return self.key_plates is None

    def frame(self, t: int) -> UInt8Array:
        """The plate for frame ``t`` (0-based), (H, W, 3) uint8 BGR."""
        if not 0 <= t < self.n_frames:
            raise SolverInputError(f"frame index {t} out of range 0-{self.n_frames - 1}")
        if self.key_plates is None:
            return np.asarray(self.plate)
        ks = self.keyframes
        j = int(np.searchsorted(ks, t, side="right")) - 1
        if j < 0:
            return np.asarray(self.key_plates[0])
        if j >= len(ks) - 1 or ks[j] == t:
            return np.asarray(self.key_plates[j])
        w = (t - int(ks[j])) / float(ks[j + 1] - ks[j])
        a = self.key_plates[j].astype(np.float32)
        b = self.key_plates[j + 1].astype(np.float32)
        blend: UInt8Array = np.clip(np.rint(a + w * (b - a)), 0, 255).astype(np.uint8)
        return blend


class PlateBuild:
    """One plate build, as a generator of steps (house style section 10).

    Usage::

        job = PlateBuild(frames, masks, fps=30.0)
        for step in job.steps():   # PlateProgress
            ...
        plate = job.result
    """

    def __init__(
        self,
        frames: FrameSequence,
        masks: MaskSequence,
        *,
        fps: float,
        options: PlateOptions | None = None,
    ) -> None:
        """Validate sizes and options (raises :class:`SolverInputError`); reads only frame 0."""
        self.frames = frames
        self.masks = masks
        self.options = options or PlateOptions()
        if not (math.isfinite(fps) and fps > 0):
            raise SolverInputError(f"frame rate must be positive, got {fps}")
        self.fps = float(fps)
        n = len(frames)
        if n < 1:
            raise SolverInputError("no frames: import the footage first")
        if len(masks) != n:
            raise SolverInputError(
                f"{len(masks)} actor masks for {n} frames: pass one mask per footage frame"
            )
        first = _check_frame(frames[0], 0, None)
        self._first = first
        self.shape: tuple[int, int, int] = (first.shape[0], first.shape[1], 3)
        if isinstance(masks, ActorMasks):
            if masks.image_size != (first.shape[1], first.shape[0]):
                raise SolverInputError(
                    f"actor masks are for {masks.image_size[0]}x{masks.image_size[1]} footage but the "
                    f"frames are {first.shape[1]}x{first.shape[0]}"
                )
        else:
            _check_mask(masks[0], 0, first.shape[:2])
        self._result: BackgroundPlate | None = None

    @property
    def result(self) -> BackgroundPlate:
        """The plate; only after :meth:`steps` has been exhausted."""
        if self._result is None:
            raise SolverInputError("the plate build has not finished: exhaust steps() first")
        return self._result

    def run(self) -> BackgroundPlate:
        """Drain :meth:`steps` synchronously and return :attr:`result`."""
        for _ in self.steps():
            pass
        return self.result

    def windows(self) -> tuple[IntArray, list[tuple[int, int]]]:
        """Keyframe indices (K,) and their [start, end) frame windows; empty for a global plate."""
        n = len(self.frames)
        if self.options.window_s is None:
            return np.zeros(0, np.int32), []
        step = max(1, round(self.options.keyframe_s * self.fps))
        half = max(1, round(self.options.window_s * self.fps))
        keys = list(range(0, n, step))
        if keys[-1] != n - 1:
            keys.append(n - 1)
        wins = [(max(0, k - half), min(n, k + half + 1)) for k in keys]
        return np.asarray(keys, dtype=np.int32), wins

    def steps(self) -> Iterator[PlateProgress]:
        """Read the frames band by band, take the medians, inpaint the never-seen pixels.

        Yields:
            :class:`PlateProgress`, one per frame read and one per median block.

        Raises:
            FootageError: the actor covers every pixel in every frame (no background to show), or a
                footage frame is unreadable. SolverInputError: a frame or mask has the wrong size.
        """
        opts = self.options
        n = len(self.frames)
        h, w, _ = self.shape
        keys, wins = self.windows()
        all_wins = [(0, n), *wins]
        bounds = {b for win in all_wins for b in win}
        row_bytes = n * w * 3
        rows = int(max(1, min(h, (opts.memory_mb << 20) // row_bytes)))
        n_bands = math.ceil(h / rows)
        total_read = n_bands * n
        median = np.zeros((h, w, 3), np.uint8)
        seen = np.zeros((h, w), np.int32)
        key_med = np.zeros((len(keys), h, w, 3), np.uint8) if len(keys) else None
        key_seen = np.zeros((len(keys), h, w), np.int32) if len(keys) else None
        packed: list[UInt8Array] = []
        motion = _MotionEstimator((w, h), None) if opts.detect_camera and n >= 2 else None
        timings = {"read": 0.0, "median": 0.0, "inpaint": 0.0}
        done = 0
        first = self._first
        for band in range(n_bands):
            r0, r1 = band * rows, min(h, (band + 1) * rows)
            t_read = time.perf_counter()
            buf = np.empty((n, r1 - r0, w, 3), np.uint8)
            counter = np.zeros((r1 - r0, w), np.uint32)
            snaps = {0: counter.copy()}
            for t in range(n):
                frame = first if t == 0 else _check_frame(self.frames[t], t, self.shape)
                if band == 0:
                    mask = _check_mask(self.masks[t], t, (h, w))
                    if n_bands > 1:
                        packed.append(np.packbits(mask, axis=1))
                    if motion is not None:
                        motion.add(frame, mask)
                    mb = mask[r0:r1]
                else:
                    mb = np.unpackbits(packed[t][r0:r1], axis=1, count=w).astype(bool)
                buf[t] = frame[r0:r1]
                ys, xs = np.nonzero(mb)
                if ys.size:
                    counter[ys, xs] += 1
                    # The k-th masked sample of a pixel becomes 255 for odd k, 0 for even k.
                    buf[t, ys, xs] = ((counter[ys, xs] & 1) * 255).astype(np.uint8)[:, None]
                if t + 1 in bounds:
                    snaps[t + 1] = counter.copy()
                done += 1
                yield PlateProgress("read", done, total_read, 0.8 * done / total_read)
            timings["read"] += time.perf_counter() - t_read
            t_med = time.perf_counter()
            flat = buf.reshape(n, -1)
            med, m = _window_median(flat, snaps[0], snaps[n], 0, n, opts.threads)
            median[r0:r1] = med.reshape(r1 - r0, w, 3)
            seen[r0:r1] = m
            if key_med is not None and key_seen is not None:
                for j, (s, e) in enumerate(wins):
                    med, m = _window_median(flat, snaps[s], snaps[e], s, e, opts.threads)
                    key_med[j, r0:r1] = med.reshape(r1 - r0, w, 3)
                    key_seen[j, r0:r1] = m
            del buf, flat
            timings["median"] += time.perf_counter() - t_med
            yield PlateProgress("median", band + 1, n_bands, 0.8 + 0.1 * (band + 1) / n_bands)
        hole = seen < opts.min_seen
        if hole.all():
            where = (
                "in every frame" if opts.min_seen == 1 else f"in all but at most {opts.min_seen - 1} frames"
            )
            raise FootageError(
                f"the actor mask covers every pixel {where} ({n} frames): no background to build a plate "
                "from; check the masks or lower the mask margin"
            )
        warnings: list[str] = []
        if float(np.mean(hole)) > 0.2:
            warnings.append(
                f"{100 * float(np.mean(hole)):.0f} % of the background is never visible behind the actor: "
                "the plate there is invented by inpainting"
            )
        t_inp = time.perf_counter()
        plate = median.copy()
        plate[hole] = 0
        if hole.any():
            plate = inpaint(
                plate, hole, opts.inpaint, patch_size=opts.patch_size, search_radius=opts.search_radius
            )
        if key_med is not None and key_seen is not None:
            for j in range(len(keys)):
                holes_j = key_seen[j] < opts.min_seen
                key_med[j][holes_j] = plate[holes_j]
        timings["inpaint"] = time.perf_counter() - t_inp
        camera = motion.result() if motion is not None else None
        if camera is not None and camera.warning:
            warnings.append(camera.warning)
        for msg in warnings:
            log.warning("plate: %s", msg)
        self._result = BackgroundPlate(
            plate=plate,
            seen=seen,
            inpainted=hole,
            n_frames=n,
            keyframes=keys,
            key_plates=key_med,
            camera=camera,
            warnings=tuple(warnings),
            timings_s=timings,
        )
        yield PlateProgress("inpaint", 1, 1, 1.0)


def _window_median(
    flat: UInt8Array,
    c_start: npt.NDArray[np.uint32],
    c_end: npt.NDArray[np.uint32],
    s: int,
    e: int,
    threads: int,
) -> tuple[UInt8Array, IntArray]:
    """Lower median of the unmasked samples of frames [s, e) per pixel-channel.

    Args:
        flat: (F, P) uint8, P = rows * W * 3 pixel-channels; masked samples already replaced by the
            alternating 255 / 0 substitutes (see the module docstring).
        c_start: (rows, W) masked-sample count before frame ``s``.
        c_end: (rows, W) masked-sample count before frame ``e``.
        s: first frame.
        e: end frame (exclusive).
        threads: worker threads.

    Returns:
        (P,) uint8 medians (garbage where nothing was seen) and (rows, W) int32 seen counts.
    """
    length = e - s
    cs = c_start.astype(np.int64)
    ce = c_end.astype(np.int64)
    n_masked = ce - cs
    n_top = (ce + 1) // 2 - (cs + 1) // 2  # odd ranks were replaced by 255
    n_bottom = n_masked - n_top
    m = length - n_masked
    c = (length - 1) // 2
    pos = np.clip(n_bottom + (m - 1) // 2, 0, length - 1)
    pos3 = np.repeat(pos.reshape(-1), 3)
    kth = sorted({max(c - 1, 0), c, min(c + 1, length - 1)})
    p_total = flat.shape[1]
    cols = max(4096, _BLOCK_BYTES // max(length, 1))
    out = np.empty(p_total, np.uint8)

    def block(j0: int) -> None:
        j1 = min(p_total, j0 + cols)
        part = np.partition(flat[s:e, j0:j1], kth, axis=0)
        out[j0:j1] = part[pos3[j0:j1], np.arange(j1 - j0)]

    starts = range(0, p_total, cols)
    if threads > 1 and p_total > cols:
        with ThreadPoolExecutor(threads) as ex:
            list(ex.map(block, starts))
    else:
        for j0 in starts:
            block(j0)
    return out, m.astype(np.int32)


def build_plate(
    frames: FrameSequence,
    masks: MaskSequence,
    *,
    fps: float,
    options: PlateOptions | None = None,
) -> BackgroundPlate:
    """Build the clean background plate synchronously: ``PlateBuild(...).run()``.

    Args:
        frames: F frames, (H, W, 3) uint8 BGR each (an array, or :class:`FootageFrames`).
        masks: F actor masks, (H, W) bool each, True on the actor (an array, or :func:`actor_masks`).
        fps: frames per second (for the windowed keyframes).
        options: settings; None for the defaults.

    Returns:
        :class:`BackgroundPlate`.
    """
    return PlateBuild(frames, masks, fps=fps, options=options).run()


# ------------------------------------------------------------------------------------------ cache
@dataclass(frozen=True)
class PlateSequence:
    """A plate image sequence in the cache.

    Attributes:
        frames_dir: the folder holding ``frame_000001.jpg`` … (``.png`` for PNG plates).
        first_frame: the first file (Blender's image-sequence start).
        n_frames: number of files, the footage's frame count; file ``i`` is footage frame ``i``.
        key: the content key of the masks and settings.
        cached: True when the sequence came from the cache without being built.
        seen_fraction: fraction of pixels some frame saw.
        inpainted_fraction: fraction of pixels filled by inpainting.
        camera: camera-motion summary (see :meth:`CameraMotion.summary`), or None.
        warnings: one-line messages for the user.
    """

    frames_dir: Path
    first_frame: Path
    n_frames: int
    key: str
    cached: bool
    seen_fraction: float
    inpainted_fraction: float
    camera: dict[str, Any] | None
    warnings: tuple[str, ...] = ()


def plate_cache_root(cache_root: str | os.PathLike[str] | None = None) -> Path:
    """Where plate sequences live: ``cache_root`` or ``cache_dir()/plates``."""
    return Path(cache_root) if cache_root is not None else cache_dir() / "plates"


def plate_cache_dir(footage_hash: str, key: str, *, cache_root: str | os.PathLike[str] | None = None) -> Path:
    """The cache folder of one plate sequence: ``<root>/<footage_hash>-<key>``.

    Args:
        footage_hash: :attr:`FootageInfo.hash` (hex).
        key: :func:`plate_cache_key` of the masks and options.
        cache_root: None for ``cache_dir()/plates``.
    """
    for name, v in (("footage hash", footage_hash), ("plate key", key)):
        if not v or not all(ch in "0123456789abcdef" for ch in v):
            raise SolverInputError(f"{name} must be lower-case hex, got {v!r}")
    return plate_cache_root(cache_root) / f"{footage_hash}-{key}"


def masks_digest(masks: MaskSequence) -> str:
    """SHA-256 hex of the masks: :meth:`ActorMasks.digest`, or of every packed (H, W) mask."""
    if isinstance(masks, ActorMasks):
        return masks.digest()
    h = hashlib.sha256(b"masks")
    for t in range(len(masks)):
        m = np.asarray(masks[t], dtype=bool)
        h.update(f"{m.shape}".encode())
        h.update(np.packbits(m).tobytes())
    return h.hexdigest()


def plate_cache_key(
    masks: MaskSequence, options: PlateOptions | None = None, size: tuple[int, int] | None = None
) -> str:
    """20 hex digits naming the plate of these masks and options (the footage hash is separate).

    Args:
        masks: the actor masks.
        options: settings; None for the defaults.
        size: (width, height) of the plate, pixels; None for the masks' size. Part of the key, so
            plates of one footage at different sizes never share a folder.
    """
    opts = options or PlateOptions()
    if size is None:
        if isinstance(masks, ActorMasks):
            size = masks.image_size
        else:
            first = np.asarray(masks[0])
            size = (int(first.shape[1]), int(first.shape[0]))
    w, h = _check_size(size)
    text = f"plate-v{PLATE_FORMAT_VERSION}|{w}x{h}|{opts.tag()}|{masks_digest(masks)}|{_plate_code_digest()}"
    return hashlib.sha256(text.encode()).hexdigest()[:20]


@functools.cache
def _plate_code_digest() -> str:
    """Digest of this module's code (and what it imports) and the numpy/OpenCV versions.

    Part of the plate key, so a changed plate builder never reuses the old one's plates (issue #12).
    """
    from ..io.cache_key import code_digest, library_versions, stable_digest

    versions = library_versions("numpy", "opencv-contrib-python-headless")
    return stable_digest(code_digest("solvers/plate/build.py"), versions)[:16]


def plate_frame_name(i: int, image_format: str = "jpg") -> str:
    """File name of plate frame ``i`` (1-based): ``frame_000001.jpg``."""
    return f"{PLATE_PREFIX}{i:06d}.{image_format}"


def _read_plate_manifest(folder: Path) -> PlateSequence | None:
    try:
        data = json.loads((folder / PLATE_MANIFEST_NAME).read_text(encoding="utf-8"))
        n = int(data["n_frames"])
        fmt = str(data["image_format"])
        if (
            not (folder / plate_frame_name(1, fmt)).is_file()
            or not (folder / plate_frame_name(n, fmt)).is_file()
        ):
            return None
        return PlateSequence(
            frames_dir=folder,
            first_frame=folder / plate_frame_name(1, fmt),
            n_frames=n,
            key=str(data["key"]),
            cached=True,
            seen_fraction=float(data["seen_fraction"]),
            inpainted_fraction=float(data["inpainted_fraction"]),
            camera=data["camera"],
            warnings=tuple(str(x) for x in data["warnings"]),
        )
    except (OSError, ValueError, KeyError, TypeError):
        return None


class PlateSequenceJob:
    """Build (unless cached) and write the plate sequence of imported footage, as steps.

    Usage::

        job = PlateSequenceJob(footage, masks)
        for step in job.steps():      # PlateProgress; stop iterating to cancel
            ...
        seq = job.result

    Cancelling, or an error, removes the temporary folder: the cache holds only complete sequences.

    The plate is built at :attr:`size`: the footage's own, or the render's when that is smaller (a 4K
    clip rendered at 240p then costs a 240p plate). The frames are then read downscaled
    (:class:`FootageFrames`), the masks must be made at that size (:func:`actor_masks` with
    ``footage_size``), ``options.feather_px`` (footage pixels) is scaled by the ratio of the long
    sides, and camera motion is measured on the plate's pixels; the exemplar patch and search sizes
    stay in plate pixels (texture synthesis works on the pixels it fills).
    """

    def __init__(
        self,
        footage: FootageInfo,
        masks: MaskSequence,
        *,
        options: PlateOptions | None = None,
        cache_root: str | os.PathLike[str] | None = None,
        frames: FrameSequence | None = None,
        size: tuple[int, int] | None = None,
    ) -> None:
        """Check the masks against the footage; compute the cache key (hashes the mask inputs).

        Args:
            footage: the imported footage (:func:`solvers.io.video.import_footage`).
            masks: one actor mask per footage frame, (H, W) bool each, at ``size``.
            options: settings; None for the defaults.
            cache_root: None for ``cache_dir()/plates``.
            frames: the footage frames if already in memory, at ``size``; None reads the footage cache.
            size: (width, height) of the plate, pixels, at most the footage's (the render's size);
                None for the footage's.

        Raises:
            SolverInputError: masks or frames not matching the footage or ``size``.
        """
        self.footage = footage
        self.masks = masks
        self.options = options or PlateOptions()
        full = (int(footage.width), int(footage.height))
        self.size: tuple[int, int] = _plate_size(size, full)
        #: Plate pixels per footage pixel (ratio of the long sides), 1.0 at the footage's size.
        self.scale = 1.0 if self.size == full else max(self.size) / max(full)
        self.frames: FrameSequence = frames if frames is not None else FootageFrames(footage, self.size)
        if len(masks) != footage.n_frames:
            raise SolverInputError(
                f"{len(masks)} actor masks for {footage.n_frames} footage frames: run the pose pass on the "
                "whole footage"
            )
        if len(self.frames) != footage.n_frames:
            raise SolverInputError(f"{len(self.frames)} frames given for {footage.n_frames}-frame footage")
        size = self.size
        if isinstance(masks, ActorMasks) and masks.image_size != size:
            raise SolverInputError(
                f"actor masks are {masks.image_size[0]}x{masks.image_size[1]}, the plate is "
                f"{size[0]}x{size[1]}: make the masks at the plate's size"
            )
        if isinstance(masks, ActorMasks) and masks.footage_size != full:
            raise SolverInputError(
                f"actor masks are for {masks.footage_size[0]}x{masks.footage_size[1]} footage, this "
                f"footage is {full[0]}x{full[1]}: pass footage_size={full} to actor_masks"
            )
        self.root = plate_cache_root(cache_root)
        self.key = plate_cache_key(masks, self.options, size)
        self.folder = plate_cache_dir(footage.hash, self.key, cache_root=self.root)
        self._result: PlateSequence | None = None
        self.plate: BackgroundPlate | None = None

    @property
    def result(self) -> PlateSequence:
        """The written (or cached) sequence; only after :meth:`steps` has been exhausted."""
        if self._result is None:
            raise SolverInputError("the plate sequence has not been written: exhaust steps() first")
        return self._result

    def run(self) -> PlateSequence:
        """Drain :meth:`steps` synchronously and return :attr:`result`."""
        for _ in self.steps():
            pass
        return self.result

    def steps(self) -> Iterator[PlateProgress]:
        """Return the cached sequence, or build the plate and write one file per footage frame.

        Yields:
            :class:`PlateProgress` (build steps scaled to 0-0.9, then one per file written).
        """
        hit = _read_plate_manifest(self.folder)
        if hit is not None:
            log.info("plate %s: cache hit", self.folder.name)
            self._result = hit
            yield PlateProgress("done", hit.n_frames, hit.n_frames, 1.0)
            return
        build = PlateBuild(self.frames, self.masks, fps=self.footage.fps, options=self.options)
        for st in build.steps():
            yield PlateProgress(st.phase, st.done, st.total, 0.9 * st.fraction)
        self.plate = build.result
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            _remove_stale_parts(self.root)
            tmp = Path(tempfile.mkdtemp(prefix=f".part-{self.footage.hash[:16]}-", dir=self.root))
        except OSError as err:
            raise FootageError(f"cannot write the plate cache {self.root}: {err.strerror or err}") from err
        try:
            yield from self._write(self.plate, tmp)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)

    def _write(self, plate: BackgroundPlate, tmp: Path) -> Iterator[PlateProgress]:
        opts = self.options
        n = self.footage.n_frames
        ext = opts.image_format
        feather = opts.feather_px * self.scale
        params = (
            [cv2.IMWRITE_JPEG_QUALITY, opts.jpeg_quality]
            if ext == "jpg"
            else [cv2.IMWRITE_PNG_COMPRESSION, 1]
        )
        frames_dir = tmp / "plate"
        try:
            frames_dir.mkdir()
            first_file: Path | None = None
            for i in range(1, n + 1):
                path = frames_dir / plate_frame_name(i, ext)
                if plate.static and first_file is not None and not opts.keep_footage:
                    _link_or_copy(first_file, path)  # one encoded image, hard-linked n times
                else:
                    img = plate.frame(i - 1)
                    if opts.keep_footage:
                        img = keep_footage_outside(self.frames[i - 1], img, self.masks[i - 1], feather)
                    ok, buf = cv2.imencode(f".{ext}", img, params)
                    if not ok:
                        raise FootageError(f"cannot encode plate frame {i} as {ext.upper()}")
                    path.write_bytes(buf.tobytes())
                    first_file = first_file or path
                yield PlateProgress("write", i, n, 0.9 + 0.1 * i / n)
            manifest = {
                "format_version": PLATE_FORMAT_VERSION,
                "footage_hash": self.footage.hash,
                "key": self.key,
                "n_frames": n,
                "width": self.size[0],
                "height": self.size[1],
                "footage_size": [int(self.footage.width), int(self.footage.height)],
                "image_format": ext,
                "seen_fraction": plate.seen_fraction,
                "inpainted_fraction": plate.inpainted_fraction,
                "camera": plate.camera.summary() if plate.camera is not None else None,
                "warnings": list(plate.warnings),
                "options": {k: (v.value if isinstance(v, Enum) else v) for k, v in asdict(opts).items()},
            }
            (frames_dir / PLATE_MANIFEST_NAME).write_text(json.dumps(manifest, indent=1), encoding="utf-8")
            os.rename(frames_dir, self.folder)
        except OSError:
            hit = _read_plate_manifest(self.folder)  # another build of the same plate finished first
            if hit is None:
                raise FootageError(
                    f"cannot write the plate sequence into the cache at {self.folder}"
                ) from None
            self._result = hit
        else:
            res = _read_plate_manifest(self.folder)
            if res is None:
                raise FootageError(f"the plate cache at {self.folder} is unreadable right after writing it")
            self._result = replace(res, cached=False)
        yield PlateProgress("done", n, n, 1.0)


def keep_footage_outside(
    frame: npt.ArrayLike, plate: npt.ArrayLike, mask: npt.ArrayLike, feather_px: float = 6.0
) -> UInt8Array:
    """The footage frame with the actor (``mask``) replaced by the plate, over a soft edge.

    Args:
        frame: (H, W, 3) uint8 BGR footage frame.
        plate: (H, W, 3) uint8 BGR plate for that frame.
        mask: (H, W) bool, True on the actor (already dilated).
        feather_px: Gaussian sigma of the edge, pixels; 0 for a hard edge.

    Returns:
        (H, W, 3) uint8 BGR: the plate where the mask is (fully inside it, by ``2 * feather_px``
        eroded first so the soft edge stays within the mask), the footage elsewhere.
    """
    f = _check_frame(frame, 0, None)
    p = _check_frame(plate, 0, f.shape)
    m = _check_mask(mask, 0, f.shape[:2])
    if not m.any():
        return f.copy()
    a: Any = m.astype(np.float32)
    if feather_px > 0:
        r = max(1, round(2 * feather_px))
        a = cv2.erode(a, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
        a = cv2.GaussianBlur(a, (0, 0), float(feather_px))
        a = np.maximum(a, cv2.erode(m.astype(np.float32), np.ones((3, 3), np.float32), iterations=r + 2))
        a[~m] = 0.0  # the footage is exact outside the mask
    a3 = a[..., None]
    out = f.astype(np.float32) * (1.0 - a3) + p.astype(np.float32) * a3
    res: UInt8Array = np.clip(out + 0.5, 0, 255).astype(np.uint8)
    return res


def _link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def _remove_stale_parts(root: Path) -> None:
    """Delete temporary folders that interrupted builds left behind."""
    now = time.time()
    for p in root.glob(".part-*"):
        try:
            if now - p.stat().st_mtime > _STALE_PART_S:
                shutil.rmtree(p, ignore_errors=True)
        except OSError:
            pass


def write_plate_sequence(
    footage: FootageInfo,
    masks: MaskSequence,
    *,
    options: PlateOptions | None = None,
    cache_root: str | os.PathLike[str] | None = None,
    frames: FrameSequence | None = None,
    size: tuple[int, int] | None = None,
) -> PlateSequence:
    """Write the per-frame background plates of the footage into the cache (or reuse them).

    Args:
        footage: the imported footage (its hash keys the cache; its frames are read unless given).
        masks: F actor masks, (H, W) bool each at ``size``, True on the actor (:func:`actor_masks`).
        options: settings (part of the cache key); None for the defaults.
        cache_root: None for ``cache_dir()/plates``.
        frames: the footage's frames if already in memory (at ``size``); None reads them from the
            footage cache.
        size: (width, height) of the plate, pixels, at most the footage's; None for the footage's
            (see :class:`PlateSequenceJob`).

    Returns:
        :class:`PlateSequence`; ``cached`` is True when nothing was built or written.

    Raises:
        SolverInputError: masks not matching the footage. FootageError: no visible background, an
            unreadable footage frame, or an unwritable cache.
    """
    return PlateSequenceJob(
        footage, masks, options=options, cache_root=cache_root, frames=frames, size=size
    ).run()
