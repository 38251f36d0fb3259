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
    h, w = mask_small.shape
    x0, y0 = max(0, int(box_small[0])), max(0, int(box_small[1]))
    x1, y1 = min(w, math.ceil(box_small[2]) + 1), min(h, math.ceil(box_small[3]) + 1)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return None
    sel = np.zeros_like(mask_small)
    sel[y0:y1, x0:x1] = (mask_small[y0:y1, x0:x1] > 127).astype(np.uint8) * 255
    if int(np.count_nonzero(sel)) < 30:
        return None
    hist = cv2.calcHist([hsv_small], [0, 1, 2], sel, [8, 4, 4], [0, 180, 0, 256, 0, 256]).reshape(-1)
    hist = hist.astype(np.float64)
    return np.asarray(hist / max(float(hist.sum()), 1e-12))


class FrameWork:
    """The model work for one frame, with stage timers."""

    def __init__(self, model: BlazePose, frame: UInt8Array, mask_scale: float) -> None:
        self.model = model
        self.frame = frame
        h, w = frame.shape[:2]
        self.image_size = (w, h)
        self.mask_scale = mask_scale
        self.detector_ms = 0.0
        self.landmark_ms = 0.0
        self.post_ms = 0.0
        self.landmark_calls = 0
        t = time.perf_counter()
        small = downscale(frame, (max(1, round(w * mask_scale)), max(1, round(h * mask_scale))))
        self.hsv_small = np.asarray(cv2.cvtColor(small, cv2.COLOR_BGR2HSV), dtype=np.uint8)
        self.post_ms += (time.perf_counter() - t) * 1000.0
        self._detections: list[Detection] | None = None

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
        """One landmark-model run on the crop of ``roi`` (image pixels)."""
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
        return res

    def candidate(self, roi: Roi, source: Source, refine: int = 0) -> Candidate:
        """A tracker candidate from the landmarks in ``roi``, re-run ``refine`` times from points 33/34."""
        res = self.landmarks(roi)
        for _ in range(refine):
            if res.flag < 0.5:
                break
            res = self.landmarks(
                Roi(res.next_roi.cx, res.next_roi.cy, res.next_roi.side, res.next_roi.rotation)
            )
        t = time.perf_counter()
        mask_small = res.mask_image(self.image_size, self.mask_scale)
        box = res.box(0.5) * self.mask_scale
        desc = hsv_descriptor(self.hsv_small, mask_small, box)
        self.post_ms += (time.perf_counter() - t) * 1000.0
        return Candidate(
            keypoints=res.keypoints[:, :2].copy(),
            visibility=res.visibility,
            flag=res.flag,
            roi=res.roi,
            next_roi=res.next_roi,
            source=source,
            descriptor=desc,
            payload=(res.world, mask_small),  # not the 256x256 float ROI mask: keeps memory per frame small
        )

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
