"""Camera motion, measured on the background outside the actor: a moving camera smears a median plate.

No bpy; numpy and OpenCV. :func:`detect_camera_motion` (and :class:`MotionEstimator`, fed frame by
frame during the plate build's first pass) tracks features on the background into each frame and fits
each frame's similarity transform against a reference frame with RANSAC; the result carries a one-line
warning for the caller. Images are (H, W, 3) uint8 BGR, masks (H, W) bool, pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, FloatArray, UInt8Array
from ..errors import SolverInputError
from .frames import FrameSequence, MaskSequence, check_frame, check_mask

#: Default camera-drift threshold as a fraction of the image diagonal (0.25 %: 3.7 px at 720p).
DEFAULT_DRIFT_FRACTION = 0.0025
#: Camera-motion analysis runs on frames halved until the long side is at most this, pixels.
MOTION_MAX_SIDE = 640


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


class MotionEstimator:
    """Background motion against a reference frame, fed one frame (and its actor mask) at a time.

    Each frame is matched directly to the reference frame (not to its predecessor), so a static camera
    accumulates no random-walk drift from frame-to-frame errors. The reference moves to the previous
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
        """Measure the next frame, (H, W, 3) uint8 BGR, with its actor mask (H, W) bool or None."""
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
        """The camera motion of the frames added so far."""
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
    first = check_frame(frames[0], 0, None)
    est = MotionEstimator((first.shape[1], first.shape[0]), threshold_px)
    for t in range(n):
        frame = first if t == 0 else check_frame(frames[t], t, first.shape)
        mask = check_mask(masks[t], t, first.shape[:2]) if masks is not None else None
        est.add(frame, mask)
    return est.result()
