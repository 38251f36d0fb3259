"""The BlazePose work on one frame of the video pass: detector, landmark runs, candidates, timers.

No bpy. Frames are (H, W, 3) uint8 BGR arrays; ROIs and keypoints are image pixels (x right, y down).
:class:`FrameWork` runs the models lazily (the detector only when asked) and turns landmark results into
:class:`solvers.source.tracking.Candidate` records with an appearance descriptor
(:func:`hsv_descriptor`); :func:`dedupe` keeps one candidate per person. Used by
:class:`solvers.source.pose_video.PoseVideoJob`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import cv2
import numpy as np

from ..arrays import FloatArray, UInt8Array
from .blazepose import (
    BlazePose,
    Detection,
    LandmarkResult,
    Roi,
    crop_roi,
    decode_detections,
    decode_landmarks,
    detection_roi,
    downscale,
    letterbox,
    weighted_nms,
)
from .tracking import Candidate, Source, TrackerParams, check_plausible, keypoint_distance


def hsv_descriptor(hsv_small: UInt8Array, mask_small: UInt8Array, box_small: FloatArray) -> FloatArray | None:
    """Appearance descriptor: an 8x4x4 HSV histogram of the masked person inside their box.

    Args:
        hsv_small: (h, w, 3) uint8 HSV frame at mask resolution.
        mask_small: (h, w) uint8 person probability x 255.
        box_small: (4,) (xmin, ymin, xmax, ymax) at mask resolution.

    Returns:
        (128,) float64 histogram summing to 1, or None when fewer than 30 pixels are inside.
    """
    window = descriptor_window(mask_small.shape, box_small)
    if window is None:
        return None
    x0, y0, x1, y1 = window
    sel = _selection(mask_small[y0:y1, x0:x1])
    return None if sel is None else _histogram(hsv_small[y0:y1, x0:x1], sel)


def descriptor_window(mask_shape: tuple[int, ...], box_small: FloatArray) -> tuple[int, int, int, int] | None:
    """The pixels :func:`hsv_descriptor` reads: (x0, y0, x1, y1), end-exclusive, at mask resolution.

    Args:
        mask_shape: (h, w) of the mask.
        box_small: (4,) (xmin, ymin, xmax, ymax) at mask resolution.

    Returns:
        The window clipped to the mask, or None when it is narrower or lower than 2 pixels.
    """
    h, w = mask_shape[:2]
    x0, y0 = max(0, int(box_small[0])), max(0, int(box_small[1]))
    x1, y1 = min(w, math.ceil(box_small[2]) + 1), min(h, math.ceil(box_small[3]) + 1)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return None
    return x0, y0, x1, y1


def _selection(mask_window: UInt8Array) -> UInt8Array | None:
    sel = (mask_window > 127).astype(np.uint8) * 255
    return None if int(np.count_nonzero(sel)) < 30 else np.asarray(sel, dtype=np.uint8)


def _histogram(hsv_window: UInt8Array, sel: UInt8Array) -> FloatArray:
    hist = cv2.calcHist(
        [np.ascontiguousarray(hsv_window)], [0, 1, 2], sel, [8, 4, 4], [0, 180, 0, 256, 0, 256]
    )
    hist = hist.reshape(-1).astype(np.float64)
    return np.asarray(hist / max(float(hist.sum()), 1e-12))


def mask_size(image_size: tuple[int, int], mask_scale: float) -> tuple[int, int]:
    """(width, height) of the masks and of :func:`frame_hsv` for an image of ``image_size`` (w, h)."""
    w, h = image_size
    return max(1, round(w * mask_scale)), max(1, round(h * mask_scale))


def box_factor(image_size: tuple[int, int], mask_scale: float) -> int | None:
    """The factor k where :func:`frame_hsv`'s downscale is exactly a k x k box average (1: no resampling).

    Then any window of the mask-resolution frame can be made from its k-aligned block of the image alone,
    with the same numbers (:func:`window_hsv`).

    Args:
        image_size: (width, height) of the image, pixels.
        mask_scale: mask pixels per image pixel.

    Returns:
        k, or None when the downscale also resamples bilinearly (the whole frame is needed then).
    """
    w, h = image_size
    nw, nh = mask_size(image_size, mask_scale)
    k = int(min(w / nw, h / nh))  # as downscale() chooses it
    if k >= 2 and (w // k, h // k) == (nw, nh):
        return k
    return 1 if (nw, nh) == (w, h) else None


def window_hsv(frame: UInt8Array, k: int, window: tuple[int, int, int, int]) -> UInt8Array:
    """HSV of a window of the mask-resolution frame, from the image's block under it (see :func:`box_factor`).

    Args:
        frame: (H, W, 3) uint8 BGR image.
        k: :func:`box_factor` of the image and mask scale.
        window: (x0, y0, x1, y1) end-exclusive, mask pixels.

    Returns:
        (y1 - y0, x1 - x0, 3) uint8 HSV, equal to that window of :func:`frame_hsv`.
    """
    x0, y0, x1, y1 = window
    block = frame[y0 * k : y1 * k, x0 * k : x1 * k]
    if k > 1:
        block = np.asarray(
            cv2.resize(block, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA), dtype=np.uint8
        )
    return np.asarray(cv2.cvtColor(block, cv2.COLOR_BGR2HSV), dtype=np.uint8)


def frame_hsv(frame: UInt8Array, mask_scale: float) -> UInt8Array:
    """The frame at mask resolution in HSV, for :func:`hsv_descriptor`.

    Args:
        frame: (H, W, 3) uint8 BGR image.
        mask_scale: mask pixels per image pixel.

    Returns:
        (round(H * mask_scale), round(W * mask_scale), 3) uint8 HSV (OpenCV ranges: H 0-179).
    """
    h, w = frame.shape[:2]
    small = downscale(frame, mask_size((w, h), mask_scale))
    return np.asarray(cv2.cvtColor(small, cv2.COLOR_BGR2HSV), dtype=np.uint8)


class FrameWork:
    """The model work for one frame, with stage timers.

    Landmark runs and candidates are memoised per ROI: the same ROI of the same frame (e.g. the start-up
    scan's ROI-tracking candidate met again when the buffered frames are tracked) is computed once. The
    appearance descriptors read the frame's HSV copy at mask resolution: made whole (:func:`frame_hsv`) only
    when the downscale resamples; when it is a plain k x k box average (:func:`box_factor`, e.g. 1080x1920
    at mask scale 1/4) each descriptor makes just its own window (:func:`window_hsv`), the same numbers.

    Args:
        model: the BlazePose sessions.
        frame: (H, W, 3) uint8 BGR image.
        mask_scale: mask pixels per image pixel.
        hsv_small: :func:`frame_hsv` of the frame if already made (e.g. in a read-ahead thread), or None.
    """

    def __init__(
        self, model: BlazePose, frame: UInt8Array, mask_scale: float, hsv_small: UInt8Array | None = None
    ) -> None:
        self.model = model
        self.frame = frame
        h, w = frame.shape[:2]
        self.image_size = (w, h)
        self.mask_scale = mask_scale
        self.detector_ms = 0.0
        self.landmark_ms = 0.0
        self.post_ms = 0.0
        self.landmark_calls = 0
        self._box_k = None if hsv_small is not None else box_factor((w, h), mask_scale)
        if hsv_small is None and self._box_k is None:
            t = time.perf_counter()
            hsv_small = frame_hsv(frame, mask_scale)
            self.post_ms += (time.perf_counter() - t) * 1000.0
        #: (h, w, 3) uint8 HSV at mask resolution, or None: made per descriptor window.
        self.hsv_small = hsv_small
        self._detections: list[Detection] | None = None
        self._landmarks: dict[Roi, LandmarkResult] = {}
        self._candidates: dict[tuple[Roi, Source, int], Candidate] = {}

    def take_timings(self) -> tuple[float, float, float, int]:
        """(detector ms, landmark ms, post-processing ms, landmark runs) since the last call; resets them."""
        out = (self.detector_ms, self.landmark_ms, self.post_ms, self.landmark_calls)
        self.detector_ms = self.landmark_ms = self.post_ms = 0.0
        self.landmark_calls = 0
        return out

    def detections(self) -> list[Detection]:
        """The person detector's detections of this frame (run once, on the first call), after NMS."""
        if self._detections is None:
            t = time.perf_counter()
            m = self.model
            tensor, lb = letterbox(self.frame)
            boxes, scores = m.detector.run(m.detector_outputs, {m.input_name: tensor})[:2]
            self._detections = weighted_nms(decode_detections(boxes, scores, lb))
            self.detector_ms += (time.perf_counter() - t) * 1000.0
        return self._detections

    def landmarks(self, roi: Roi) -> LandmarkResult:
        """One landmark-model run on the crop of ``roi`` (image pixels); once per ROI and frame."""
        memo = self._landmarks.get(roi)
        if memo is not None:
            return memo
        m = self.model
        t0 = time.perf_counter()
        crop = crop_roi(self.frame, roi)
        out = m.raw_landmarks(crop.tensor)
        t1 = time.perf_counter()
        lm, flag, mask, heat, world = out
        res = decode_landmarks(lm, flag, mask, heat if m.refine else None, world, crop)
        self.landmark_ms += (t1 - t0) * 1000.0
        self.post_ms += (time.perf_counter() - t1) * 1000.0
        self.landmark_calls += 1
        self._landmarks[roi] = res
        return res

    def candidate(self, roi: Roi, source: Source, refine: int = 0) -> Candidate:
        """A tracker candidate from the landmarks in ``roi``, re-run ``refine`` times from points 33/34."""
        key = (roi, source, refine)
        memo = self._candidates.get(key)
        if memo is not None:
            return memo
        res = self.landmarks(roi)
        for _ in range(refine):
            if res.flag < 0.5:
                break
            res = self.landmarks(
                Roi(res.next_roi.cx, res.next_roi.cy, res.next_roi.side, res.next_roi.rotation)
            )
        t = time.perf_counter()
        mask_small = res.mask_image(self.image_size, self.mask_scale)
        desc = self.descriptor(mask_small, res.box(0.5) * self.mask_scale)
        self.post_ms += (time.perf_counter() - t) * 1000.0
        cand = Candidate(
            keypoints=res.keypoints[:, :2].copy(),
            visibility=res.visibility,
            flag=res.flag,
            roi=res.roi,
            next_roi=res.next_roi,
            source=source,
            descriptor=desc,
            payload=(res.world, mask_small),  # not the 256x256 float ROI mask: keeps memory per frame small
        )
        self._candidates[key] = cand
        return cand

    def descriptor(self, mask_small: UInt8Array, box_small: FloatArray) -> FloatArray | None:
        """:func:`hsv_descriptor` of this frame (from the window alone when :func:`box_factor` allows).

        Args:
            mask_small: (h, w) uint8 person probability x 255 at mask resolution.
            box_small: (4,) (xmin, ymin, xmax, ymax) at mask resolution.
        """
        if self.hsv_small is not None:
            return hsv_descriptor(self.hsv_small, mask_small, box_small)
        window = descriptor_window(mask_small.shape, box_small)
        if window is None or self._box_k is None:
            return None
        x0, y0, x1, y1 = window
        sel = _selection(mask_small[y0:y1, x0:x1])
        return None if sel is None else _histogram(window_hsv(self.frame, self._box_k, window), sel)

    def detection_candidates(self, limit: int) -> list[Candidate]:
        """Candidates from the first ``limit`` detections."""
        return [self.candidate(detection_roi(d), Source.DETECTED) for d in self.detections()[:limit]]

    def grid_candidates(self, sides: Sequence[float], refine: int, params: TrackerParams) -> list[Candidate]:
        """Plausible candidates from a grid of upright ROIs of ``sides`` x the long side, deduplicated."""
        w, h = self.image_size
        long_side = max(w, h)
        found: list[Candidate] = []
        for frac in sides:
            side = frac * long_side
            nx, ny = max(1, math.ceil(w / (0.5 * side)) - 1), max(1, math.ceil(h / (0.5 * side)) - 1)
            for j in range(ny):
                for i in range(nx):
                    roi = Roi((i + 1) * w / (nx + 1), (j + 1) * h / (ny + 1), side, 0.0)
                    res = self.landmarks(roi)
                    if res.flag < params.min_flag:
                        continue
                    c = self.candidate(res.next_roi, Source.PROPOSAL, refine=max(0, refine - 1))
                    if check_plausible(c, params).ok:
                        found.append(c)
        return dedupe(found)


def dedupe(cands: Sequence[Candidate], max_distance: float = 0.25) -> list[Candidate]:
    """Drop candidates whose keypoints lie within ``max_distance`` body sizes of a better one.

    Args:
        cands: candidates of one frame.
        max_distance: mean keypoint distance, body sizes, under which two candidates are the same person.

    Returns:
        The best of each group (highest flag x mean visibility), best first.
    """
    ordered = sorted(cands, key=lambda c: -c.flag * c.mean_visibility)
    out: list[Candidate] = []
    for c in ordered:
        if all(
            keypoint_distance(c.keypoints, c.visibility, o.keypoints, o.visibility, min(c.size, o.size))
            > max_distance
            for o in out
        ):
            out.append(c)
    return out
