"""Measures of the output frames themselves: consecutive-frame SSIM and missed detections.

No bpy; numpy and OpenCV.

* :func:`ssim_consecutive`: temporal coherence, the SSIM between each pair of consecutive output frames
  (Wang et al. 2004 on luma, via :func:`solvers.quality.ssim.ssim`). A cut or a flicker shows as a dip.
  Luma is ``Y = 0.299 R + 0.587 G + 0.114 B`` in float64, not rounded, range 0..255.
* :func:`missed_detections`: whether a person is detectable in each output frame on its own, by running
  BlazePose (detector, then landmarks) per frame with no tracking between frames.

Images: (H, W, 3) uint8 **BGR** (OpenCV order, as ``cv2.VideoCapture.read`` gives) or (H, W) uint8
gray; pixels, origin at the top-left corner, x right, y down. Frames are indexed from 0 in the order the
iterable yields them; iterables are consumed once and streamed (only the previous frame is held), so a
generator reading a video works.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterable, Sequence, Sized
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, FloatArray, IntArray
from ..errors import SolverInputError
from ..source.blazepose import NUM_LANDMARKS, Detection, LandmarkResult, Roi, check_image, detection_roi
from .ssim import ssim

#: Gaussian window of the SSIM: 11 × 11 taps at sigma 1.5 pixels (Wang et al. 2004).
SSIM_SIGMA = 1.5
SSIM_WINDOW = 11
#: Luma weights in BGR channel order (ITU-R BT.601).
_LUMA_BGR = np.array([0.114, 0.587, 0.299], dtype=np.float64)


# ------------------------------------------------------------------------------------------------ SSIM
@dataclass(frozen=True)
class ConsecutiveSsim:
    """SSIM between consecutive frames of a clip.

    Attributes:
        per_pair: (F-1,) float64, SSIM in [−1, 1] of frames (i, i+1) at index i.
        mean: mean of ``per_pair``.
        min: smallest value of ``per_pair``.
        argmin: index i of the first frame of the worst pair (i, i+1); the first one on ties.
        n_frames: F, the number of frames read.
        size: (width, height) in pixels at which SSIM was computed (after ``max_side``).
    """

    per_pair: FloatArray
    mean: float
    min: float
    argmin: int
    n_frames: int
    size: tuple[int, int]


def _luma(frame: npt.ArrayLike, index: int) -> FloatArray:
    """(H, W) float64 luma 0..255 of one (H, W, 3) uint8 BGR or (H, W) uint8 gray frame."""
    img = np.asarray(frame)
    if img.dtype != np.uint8 or not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)):
        raise SolverInputError(
            f"frame {index} must be an (H, W, 3) uint8 BGR or (H, W) uint8 gray image, got shape "
            f"{img.shape} dtype {img.dtype}"
        )
    if img.ndim == 2:
        return np.asarray(img, dtype=np.float64)
    return np.asarray(img.astype(np.float64) @ _LUMA_BGR)


def _scaled_size(width: int, height: int, max_side: int | None) -> tuple[int, int]:
    """(width, height) after shrinking so that the long side is at most ``max_side``."""
    long_side = max(width, height)
    if max_side is None or long_side <= max_side:
        return width, height
    s = max_side / long_side
    return max(1, round(width * s)), max(1, round(height * s))


def ssim_consecutive(
    frames: Iterable[npt.ArrayLike], *, max_side: int | None = None, sigma: float = SSIM_SIGMA
) -> ConsecutiveSsim:
    """Structural similarity of each pair of consecutive frames, on luma.

    SSIM as Wang et al. 2004: Gaussian window of 11 × 11 taps at sigma 1.5 pixels, K1 = 0.01,
    K2 = 0.03, data range L = 255, the SSIM map averaged over the image. It is
    :func:`solvers.quality.ssim.ssim` (without a mask): at the image border the window is truncated to the
    image and renormalised, so border pixels are not compared against zero padding.

    Frames are streamed: only the previous frame's luma is held, so the iterable may be a generator.

    Args:
        frames: iterable of F ≥ 2 images, each (H, W, 3) uint8 BGR or (H, W) uint8 gray, all of the
            same (H, W).
        max_side: if set, the luma of each frame is first shrunk (``cv2.INTER_AREA``, aspect ratio
            kept) so that its longer side is at most this many pixels; ≥ 11 (the window). None (the
            default) compares at full resolution. Shrinking makes it faster and less sensitive to
            noise; values at different ``max_side`` are not comparable.
        sigma: Gaussian window standard deviation, pixels (the window is 11 × 11 at 1.5).

    Returns:
        Per-pair values and their summary.

    Raises:
        SolverInputError: fewer than 2 frames, frames of differing size or of the wrong shape or dtype,
            ``max_side`` < 11.
    """
    if max_side is not None and (isinstance(max_side, bool) or int(max_side) != max_side or max_side < 11):
        raise SolverInputError(f"max_side must be an integer >= {SSIM_WINDOW} or None, got {max_side!r}")
    if not (math.isfinite(sigma) and sigma > 0.0):
        raise SolverInputError(f"sigma must be a positive number of pixels (1.5 is standard), got {sigma}")
    values: list[float] = []
    prev: FloatArray | None = None
    shape: tuple[int, ...] = ()
    size = (0, 0)
    n = 0
    for i, frame in enumerate(frames):
        y = _luma(frame, i)
        if prev is None:
            shape = y.shape
            size = _scaled_size(y.shape[1], y.shape[0], max_side)
        elif y.shape != shape:
            raise SolverInputError(
                f"frame {i} is {y.shape[1]}x{y.shape[0]} but frame 0 is {shape[1]}x{shape[0]}: "
                "all frames must have the same size"
            )
        if size != (y.shape[1], y.shape[0]):
            y = np.asarray(cv2.resize(y, size, interpolation=cv2.INTER_AREA), dtype=np.float64)
        if prev is not None:
            values.append(ssim(prev, y, sigma=sigma))
        prev = y
        n = i + 1
    if n < 2:
        raise SolverInputError(f"SSIM between consecutive frames needs at least 2 frames, got {n}")
    per_pair = np.asarray(values, dtype=np.float64)
    k = int(np.argmin(per_pair))
    return ConsecutiveSsim(
        per_pair=per_pair,
        mean=float(per_pair.mean()),
        min=float(per_pair[k]),
        argmin=k,
        n_frames=n,
        size=size,
    )


# ------------------------------------------------------------------------------------ missed detections
class PoseModel(Protocol):
    """The per-image slice of :class:`solvers.source.blazepose.BlazePose` used here."""

    def detect(self, image_bgr: npt.ArrayLike) -> Sequence[Detection]:
        """Person detections of a whole image, image pixels, best first."""
        ...

    def landmarks(self, image_bgr: npt.ArrayLike, roi: Roi) -> LandmarkResult:
        """The 33 landmarks (with visibility and presence flag) in one ROI."""
        ...


@dataclass(frozen=True)
class MissedDetections:
    """Per-frame person and keypoint detectability of a clip, BlazePose run on each frame alone.

    A frame "has no person" when the detector finds nobody, or when the landmark model's presence flag
    on the best detection's ROI is below ``presence_threshold``. A landmark is "missing" when its
    visibility is below ``visibility_threshold``; all 33 count as missing on a frame with no person.

    Attributes:
        per_frame_missing: (F,) int64, number of the 33 BlazePose landmarks missing in each frame, 0..33.
        person_found: (F,) bool, True where a person was detected.
        n_frames: F.
        frames_without_person: number of frames with no person.
        no_person_rate: ``frames_without_person / F``, in [0, 1].
        mean_missing_keypoints: mean of ``per_frame_missing``, 0..33.
        missed_detection_rate: the fraction of all F × 33 frame×landmark slots that are missing,
            ``sum(per_frame_missing) / (33 F)`` = ``mean_missing_keypoints / 33``, in [0, 1].
    """

    per_frame_missing: IntArray
    person_found: BoolArray
    n_frames: int
    frames_without_person: int
    no_person_rate: float
    mean_missing_keypoints: float
    missed_detection_rate: float


def check_unit(value: float, name: str) -> float:
    """``value`` as a float in [0, 1] (a threshold called ``name``); SolverInputError outside it."""
    v = float(value)
    if not (0.0 <= v <= 1.0):
        raise SolverInputError(f"{name} must be in [0, 1] (0.5 is MediaPipe's), got {value}")
    return v


def missed_detections(
    frames: Iterable[npt.ArrayLike],
    model: PoseModel,
    *,
    visibility_threshold: float = 0.5,
    presence_threshold: float = 0.5,
    total: int | None = None,
    progress: Callable[[float], None] | None = None,
    cancelled: threading.Event | None = None,
) -> MissedDetections | None:
    """How often a person and their keypoints are not detectable in the output frames.

    Each frame is processed on its own (MediaPipe's static-image mode, no tracking between frames):
    ``model.detect(frame)``; when it finds someone, ``model.landmarks(frame, roi)`` on the ROI of the
    best detection (:func:`solvers.source.blazepose.detection_roi`). Definitions in :class:`MissedDetections`.

    Args:
        frames: iterable of F ≥ 1 images, (H, W, 3) uint8 BGR; streamed (may be a generator).
        model: a :class:`solvers.source.blazepose.BlazePose` (e.g. ``BlazePose.from_models("full")``) or any
            object with its ``detect`` and ``landmarks`` methods.
        visibility_threshold: a landmark with visibility below this is missing, in [0, 1].
        presence_threshold: a landmark-model presence flag below this means no person, in [0, 1].
        total: the number of frames, for ``progress`` when ``frames`` has no ``len()`` (a generator).
        progress: called after each frame with the fraction done in [0, 1], or None.
        cancelled: when set (checked before each frame), stop and return None.

    Returns:
        The counts, or None when ``cancelled`` was set.

    Raises:
        SolverInputError: no frames, a frame of the wrong shape or dtype, a threshold outside [0, 1],
            ``progress`` given for a generator without ``total``.
    """
    vis_t, flag_t = check_counts(visibility_threshold, presence_threshold, total)
    n_total = frame_total(frames, total, progress)
    missing: list[int] = []
    found: list[bool] = []
    for i, frame in enumerate(frames):
        if cancelled is not None and cancelled.is_set():
            return None
        person, n_missing = detectability(frame_image(frame, i), model, vis_t, flag_t)
        missing.append(n_missing)
        found.append(person)
        if progress is not None and n_total is not None:
            progress(min(1.0, (i + 1) / n_total))
    return missed_summary(missing, found, "missed_detections")


def check_counts(
    visibility_threshold: float, presence_threshold: float, total: int | None
) -> tuple[float, float]:
    """The two thresholds, checked, after checking ``total`` (None or a positive number of frames)."""
    vis_t = check_unit(visibility_threshold, "visibility_threshold")
    flag_t = check_unit(presence_threshold, "presence_threshold")
    if total is not None and (isinstance(total, bool) or int(total) != total or total < 1):
        raise SolverInputError(f"total must be a positive number of frames or None, got {total!r}")
    return vis_t, flag_t


def frame_total(
    frames: Iterable[npt.ArrayLike], total: int | None, progress: Callable[[float], None] | None
) -> int | None:
    """The number of frames: ``len(frames)``, else ``total`` (None when neither is known).

    Raises:
        SolverInputError: ``progress`` is given but the number of frames is not known.
    """
    n_total = len(frames) if isinstance(frames, Sized) else total
    if progress is not None and n_total is None:
        raise SolverInputError("progress needs the number of frames: pass total=F when frames is a generator")
    return n_total


def frame_image(frame: npt.ArrayLike, index: int) -> npt.NDArray[np.uint8]:
    """Frame ``index`` as a checked (H, W, 3) uint8 BGR image."""
    try:
        return check_image(frame)
    except SolverInputError as err:
        raise SolverInputError(f"frame {index}: {err}") from None


def detectability(
    img: npt.NDArray[np.uint8], model: PoseModel, vis_t: float, flag_t: float
) -> tuple[bool, int]:
    """(person found, landmarks missing 0..33) of one image on its own (see :class:`MissedDetections`)."""
    dets = model.detect(img)
    if dets:
        res = model.landmarks(img, detection_roi(dets[0]))
        if res.flag >= flag_t:
            return True, int(np.count_nonzero(np.asarray(res.visibility)[:NUM_LANDMARKS] < vis_t))
    return False, NUM_LANDMARKS


def missed_summary(missing: Sequence[int], found: Sequence[bool], caller: str) -> MissedDetections:
    """The :class:`MissedDetections` of per-frame counts; SolverInputError when there is no frame."""
    n = len(missing)
    if n == 0:
        raise SolverInputError(f"{caller} needs at least 1 frame, got none")
    per_frame = np.asarray(missing, dtype=np.int64)
    person_found = np.asarray(found, dtype=bool)
    without = int(n - np.count_nonzero(person_found))
    return MissedDetections(
        per_frame_missing=per_frame,
        person_found=person_found,
        n_frames=n,
        frames_without_person=without,
        no_person_rate=without / n,
        mean_missing_keypoints=float(per_frame.mean()),
        missed_detection_rate=float(per_frame.sum()) / (NUM_LANDMARKS * n),
    )
