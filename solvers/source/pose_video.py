"""Run BlazePose over a clip and follow one person: frames in, a :class:`PoseTrack` out.

No bpy. Frames are (H, W, 3) uint8 BGR arrays (``cv2.VideoCapture.read`` order), all the same size.
The work is a generator of steps (house style section 10): :meth:`PoseVideoJob.steps` yields one
:class:`PoseStep` per processed frame so a UI can show progress and cancel; :meth:`PoseVideoJob.result`
then builds the track. :meth:`PoseVideoJob.run` drains it in one call.

How the person is found and followed:
    1. Start-up scan: the first ``options.init_frames`` frames that contain anyone plausible are
       buffered. In each, the detector runs and every person already found is followed by ROI tracking;
       when the detector finds no plausible person in the first frame of the scan, a coarse grid of
       upright ROI proposals is tried (the Sports2D case: the detector fires on a sun flare,
       ``pose-models.md`` 10.1). :func:`solvers.source.tracking.select_target` picks the most persistent
       large person, or the pinned one.
    2. The seed frame is tracked backwards through the buffer and forwards to the end with
       :class:`solvers.source.tracking.PersonTracker` (ROI tracking from landmarks 33/34, the detector and
       recovery ROIs when needed, identity gates).
    3. Lost frames are filled by linear interpolation and flagged.

Work done once: the start-up frames' model work (detections, landmark runs per ROI) is kept for the
tracking passes through the buffer, and :func:`read_ahead` decodes and checks frames in a worker thread
while the caller's thread runs the models (``solvers.pipeline.pose_pass`` uses it).

Outputs and frames:
    * ``keypoints_2d``: image pixels, x right, y down, origin at the top-left corner.
    * ``world``: metres, hip-centred, BlazePose's camera-like frame (x right, y down, z forward, away
      from the camera), see ``solvers.source.blazepose``.
    * ``masks``: person probability x 255 at ``mask_scale`` of the image resolution (the long side is at
      most ``options.mask_max_side`` pixels).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar, cast

import cv2
import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, FloatArray, UInt8Array
from ..errors import SolverInputError, TrackingError
from ..io.atomic import write_atomically
from .blazepose import (
    NUM_LANDMARKS,
    BlazePose,
    Roi,
    check_image,
    detection_roi,
)
from .pose_frame import FrameWork, box_factor, dedupe, frame_hsv
from .tracking import (
    Candidate,
    PersonTracker,
    Pin,
    Source,
    StepStatus,
    TargetChoice,
    TrackerParams,
    TrackStep,
    check_plausible,
    fill_gaps,
    select_target,
)

log = logging.getLogger(__name__)

_T = TypeVar("_T")


FORMAT_VERSION = 1


@dataclass(frozen=True)
class PoseVideoOptions:
    """Settings of the video pose pass.

    Attributes:
        init_frames: frames scanned at the start to choose whom to follow.
        max_buffer: most frames held in memory for the start-up scan and the backward pass.
        max_detections: detections per frame that get a landmark run.
        grid: start-up ROI grid proposals: "if_needed" (when the detector finds nobody plausible in the
            first scanned frame), "always" or "never".
        grid_sides: proposal ROI sides as fractions of the image's long side.
        grid_refine: landmark passes from points 33/34 after a grid proposal.
        mask_max_side: long side of the stored masks, pixels.
        tracker: identity-tracker gates.
    """

    init_frames: int = 12
    max_buffer: int = 48
    max_detections: int = 3
    grid: str = "if_needed"
    grid_sides: tuple[float, ...] = (0.9, 0.55, 0.34, 0.22)
    grid_refine: int = 2
    mask_max_side: int = 480
    tracker: TrackerParams = field(default_factory=TrackerParams)

    def __post_init__(self) -> None:
        if self.grid not in ("if_needed", "always", "never"):
            raise SolverInputError(f"grid must be 'if_needed', 'always' or 'never', got {self.grid!r}")
        if self.init_frames < 1 or self.max_buffer < self.init_frames:
            raise SolverInputError(
                f"need 1 <= init_frames <= max_buffer, got init_frames={self.init_frames}, "
                f"max_buffer={self.max_buffer}"
            )


@dataclass(frozen=True)
class PoseStep:
    """Progress of the video pass, yielded once per processed frame.

    Attributes:
        phase: "scan" (start-up), "backward" or "forward".
        frame: the frame just processed.
        frames_read: frames read from the input so far.
        status: the tracker's outcome ("SCAN" during the start-up scan).
    """

    phase: str
    frame: int
    frames_read: int
    status: str


@dataclass(frozen=True)
class PoseTimings:
    """Per-frame wall-clock cost of each stage, milliseconds (all calls of the stage in that frame).

    Attributes:
        detector_ms: (F,) letterbox + detector + decoding + NMS.
        landmark_ms: (F,) ROI crops + landmark model runs.
        post_ms: (F,) landmark decoding, heatmap refinement, mask warps, appearance descriptors.
        landmark_calls: (F,) int landmark-model runs.
    """

    detector_ms: FloatArray
    landmark_ms: FloatArray
    post_ms: FloatArray
    landmark_calls: npt.NDArray[np.int64]

    def summary(self) -> str:
        """One line of medians and means, e.g. for a log or a report."""
        total = self.detector_ms + self.landmark_ms + self.post_ms
        return (
            f"{total.size} frames: total median {np.median(total):.1f} ms/frame (mean {np.mean(total):.1f}); "
            f"detector mean {np.mean(self.detector_ms):.1f}, landmarks mean {np.mean(self.landmark_ms):.1f} "
            f"({np.mean(self.landmark_calls):.2f} runs/frame), "
            f"post-processing mean {np.mean(self.post_ms):.1f}"
        )


@dataclass(frozen=True)
class PoseTrack:
    """One person's BlazePose results through a clip.

    Attributes:
        keypoints_2d: (F, 33, 2) float64 image pixels (x right, y down).
        visibility: (F, 33) float64 in [0, 1]; interpolated frames carry interpolated values.
        presence: (F,) float64 person-presence flag, [0, 1]; 0 in lost frames.
        world: (F, 33, 3) float64 metres, hip-centred, x right, y down, z forward (BlazePose frame).
        masks: (F, h, w) uint8 person probability x 255 at ``mask_scale``; zeros in lost frames.
        roi: (F, 5) float64 (cx, cy, side, rotation, score) of the ROI the landmarks came from: pixels,
            radians clockwise on screen, score = presence flag.
        detected: (F,) bool, the accepted pose came from a detector, recovery or proposal ROI.
        tracked: (F,) bool, the accepted pose came from ROI tracking (landmarks 33/34).
        interpolated: (F,) bool, lost frames filled by linear interpolation between observed frames.
        lost: (F,) bool, no accepted pose (interpolated frames included; the others copy the nearest
            observed frame).
        fps: frames per second of the clip.
        image_size: (width, height) pixels.
        mask_scale: mask pixels per image pixel.
        cache_key: the caller's key (e.g. footage hash + options) this track belongs to.
        timings: per-frame stage costs.
    """

    keypoints_2d: FloatArray
    visibility: FloatArray
    presence: FloatArray
    world: FloatArray
    masks: UInt8Array
    roi: FloatArray
    detected: BoolArray
    tracked: BoolArray
    interpolated: BoolArray
    lost: BoolArray
    fps: float
    image_size: tuple[int, int]
    mask_scale: float
    cache_key: str
    timings: PoseTimings

    @property
    def n_frames(self) -> int:
        """Number of frames F."""
        return int(self.keypoints_2d.shape[0])

    @property
    def hip_centre(self) -> FloatArray:
        """(F, 2) float64 midpoint of the hips (landmarks 23/24), image pixels."""
        return np.asarray(0.5 * (self.keypoints_2d[:, 23] + self.keypoints_2d[:, 24]))

    def person_box(self, min_visibility: float = 0.5) -> tuple[int, tuple[float, float, float, float]] | None:
        """Who was followed: the first observed frame (from 0) and the box of its visible keypoints.

        Args:
            min_visibility: keypoints below this visibility are left out (all are used if none passes).

        Returns:
            (frame, (xmin, ymin, xmax, ymax) image pixels), or None when the person was never observed.
        """
        observed = np.flatnonzero(~self.lost & ~self.interpolated)
        if observed.size == 0:
            return None
        f = int(observed[0])
        kp, vis = self.keypoints_2d[f], self.visibility[f]
        sel = vis >= min_visibility
        pts = kp[sel] if np.any(sel) else kp
        x0, y0 = (float(v) for v in pts.min(axis=0))
        x1, y1 = (float(v) for v in pts.max(axis=0))
        return f, (x0, y0, x1, y1)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the track as a compressed .npz without pickles (atomically: temp file, then rename).

        Args:
            path: destination file; ``.npz`` is not appended.

        Returns:
            The path written.
        """
        dest = Path(path)
        dest.parent.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, npt.NDArray[np.generic]] = {
            "format_version": np.array(FORMAT_VERSION),
            "cache_key": np.array(self.cache_key),
            "fps": np.array(self.fps),
            "image_size": np.array(self.image_size, dtype=np.int64),
            "mask_scale": np.array(self.mask_scale),
            "keypoints_2d": self.keypoints_2d,
            "visibility": self.visibility,
            "presence": self.presence,
            "world": self.world,
            "masks": self.masks,
            "roi": self.roi,
            "detected": self.detected,
            "tracked": self.tracked,
            "interpolated": self.interpolated,
            "lost": self.lost,
            "timing_detector_ms": self.timings.detector_ms,
            "timing_landmark_ms": self.timings.landmark_ms,
            "timing_post_ms": self.timings.post_ms,
            "timing_landmark_calls": self.timings.landmark_calls,
        }

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **arrays)

        write_atomically(dest, write, mode=None)
        return dest


def load_pose_track(path: str | os.PathLike[str], cache_key: str) -> PoseTrack | None:
    """Read a track written by :meth:`PoseTrack.save` if it belongs to ``cache_key``.

    Args:
        path: the .npz file.
        cache_key: the key the caller expects.

    Returns:
        The track, or None when the file is absent, unreadable, of another format version, or was made
        for another key (a stale cache).
    """
    p = Path(path)
    if not p.is_file():
        return None
    try:
        with np.load(p, allow_pickle=False) as z:
            if int(z["format_version"]) != FORMAT_VERSION or str(z["cache_key"]) != cache_key:
                return None
            w, h = (int(v) for v in z["image_size"])
            return PoseTrack(
                keypoints_2d=z["keypoints_2d"],
                visibility=z["visibility"],
                presence=z["presence"],
                world=z["world"],
                masks=z["masks"],
                roi=z["roi"],
                detected=z["detected"],
                tracked=z["tracked"],
                interpolated=z["interpolated"],
                lost=z["lost"],
                fps=float(z["fps"]),
                image_size=(w, h),
                mask_scale=float(z["mask_scale"]),
                cache_key=cache_key,
                timings=PoseTimings(
                    z["timing_detector_ms"],
                    z["timing_landmark_ms"],
                    z["timing_post_ms"],
                    z["timing_landmark_calls"],
                ),
            )
    except (OSError, KeyError, ValueError) as err:
        log.warning("ignoring unreadable pose cache %s: %s", p, err)
        return None


# ---------------------------------------------------------------------------------------------------
# The job


@dataclass
class _FrameRecord:
    candidate: Candidate | None
    status: StepStatus
    detector_ms: float = 0.0
    landmark_ms: float = 0.0
    post_ms: float = 0.0
    landmark_calls: int = 0


class PoseVideoJob:
    """Pose estimation + one-person tracking over a clip, as a generator of steps.

    Args:
        frames: iterable of (H, W, 3) uint8 BGR frames, all the same size, or of :class:`PreparedFrame`
            (:func:`read_ahead`: decoded and downscaled ahead in a worker thread). Consumed in the
            calling thread.
        model: the BlazePose sessions (:meth:`solvers.source.blazepose.BlazePose.from_models`).
        fps: frames per second of the clip.
        cache_key: stored on the result (see :func:`load_pose_track`).
        pin: the person to follow, or None for the most persistent large person. ``pin.frame`` must lie
            within the first ``options.max_buffer`` frames.
        options: settings.
    """

    def __init__(
        self,
        frames: Iterable[npt.NDArray[np.uint8] | PreparedFrame],
        model: BlazePose,
        *,
        fps: float,
        cache_key: str = "",
        pin: Pin | None = None,
        options: PoseVideoOptions | None = None,
    ) -> None:
        if not fps > 0.0:
            raise SolverInputError(f"fps must be positive, got {fps}")
        self.options = options if options is not None else PoseVideoOptions()
        if pin is not None and not 0 <= pin.frame < self.options.max_buffer:
            raise SolverInputError(
                f"pin.frame must be in [0, {self.options.max_buffer}) (options.max_buffer), got {pin.frame}"
            )
        self._frames = iter(frames)
        self.model = model
        self.fps = float(fps)
        self.cache_key = cache_key
        self.pin = pin
        self._records: dict[int, _FrameRecord] = {}
        self._n_read = 0
        self._image_size: tuple[int, int] | None = None
        self._mask_scale = 1.0
        self.target: TargetChoice | None = None
        self._done = False

    # -- frame input ------------------------------------------------------------------------------

    def _read(self) -> FrameWork | None:
        try:
            raw = next(self._frames)
        except StopIteration:
            return None
        prepared = raw if isinstance(raw, PreparedFrame) else None
        img = check_image(raw.image if isinstance(raw, PreparedFrame) else raw)
        h, w = img.shape[:2]
        if self._image_size is None:
            self._image_size = (w, h)
            self._mask_scale = min(1.0, self.options.mask_max_side / max(w, h))
        elif self._image_size != (w, h):
            raise SolverInputError(
                f"frame {self._n_read} is {w}x{h} but the clip started at "
                f"{self._image_size[0]}x{self._image_size[1]}; all frames must have the same size"
            )
        self._n_read += 1
        hsv = prepared.hsv_small if prepared is not None and prepared.mask_scale == self._mask_scale else None
        return FrameWork(self.model, img, self._mask_scale, hsv)

    def _record(self, index: int, work: FrameWork, cand: Candidate | None, status: StepStatus) -> None:
        rec = self._records.get(index)
        if rec is None:
            rec = _FrameRecord(cand, status)
            self._records[index] = rec
        rec.candidate, rec.status = cand, status
        detector_ms, landmark_ms, post_ms, calls = work.take_timings()
        rec.detector_ms += detector_ms
        rec.landmark_ms += landmark_ms
        rec.post_ms += post_ms
        rec.landmark_calls += calls

    # -- phases -----------------------------------------------------------------------------------

    def steps(self) -> Iterator[PoseStep]:
        """Process the clip, yielding after every frame; call :meth:`result` afterwards.

        Raises:
            TrackingError: nobody plausible in any frame (or nobody at the pin).
            SolverInputError: bad frames.
        """
        opt = self.options
        params = opt.tracker
        # The start-up frames' work (frame, detections, landmark runs per ROI) is kept for the tracking
        # passes through the buffer, so a ROI met again there is not run twice.
        buffer: list[tuple[int, FrameWork]] = []
        scan: list[tuple[int, list[Candidate]]] = []
        first_found = -1
        grid_done = False
        # 1. start-up scan
        while True:
            scanned_enough = first_found >= 0 and self._n_read - first_found >= opt.init_frames
            if scanned_enough and (self.pin is None or self._n_read > self.pin.frame):
                break
            work = self._read()
            if work is None:
                break
            index = self._n_read - 1
            if len(buffer) >= opt.max_buffer:
                dropped, _ = buffer.pop(0)
                scan = [s for s in scan if s[0] != dropped]
            buffer.append((index, work))
            cands = work.detection_candidates(opt.max_detections)
            if scan:
                prev = [c for c in scan[-1][1] if check_plausible(c, params).ok]
                cands += [work.candidate(c.next_roi, Source.TRACKED) for c in prev[:4]]
            want_grid = opt.grid == "always" or (
                opt.grid == "if_needed" and not any(check_plausible(c, params).ok for c in cands)
            )
            if want_grid and not grid_done:
                cands += work.grid_candidates(opt.grid_sides, opt.grid_refine, params)
                grid_done = True
            if self.pin is not None and index == self.pin.frame:
                cands += self._pin_candidates(work, self.pin)
            cands = dedupe([c for c in cands if check_plausible(c, params).ok])
            scan.append((index, cands))
            if cands and first_found < 0:
                first_found = index
            self._record(index, work, None, StepStatus.LOST)
            yield PoseStep("scan", index, self._n_read, "SCAN")
        n_total_scanned = self._n_read
        if first_found < 0:
            raise TrackingError(
                f"no person found in any of {n_total_scanned} frames; check that a whole person is visible "
                f"(most of the body, not cut off by the image edge), or pin the person with a point or box"
            )
        target = select_target([s for s in scan if s[0] >= first_found], params, pin=self.pin)
        self.target = target
        log.info(
            "following the person seen in %.0f%% of the start-up frames (seed frame %d, %d people)",
            100 * target.persistence,
            target.frame,
            target.n_people,
        )
        self._records[target.frame].candidate = target.candidate
        self._records[target.frame].status = StepStatus.DETECTED
        # 2a. backward through the buffer
        by_index = dict(buffer)
        tracker = PersonTracker(params)
        tracker.start(target.frame, target.candidate)
        for index in range(target.frame - 1, buffer[0][0] - 1, -1):
            step = self._track_frame(tracker, index, by_index[index])
            yield PoseStep("backward", index, self._n_read, step.status.value)
        # 2b. forward through the buffer, then the rest of the stream
        tracker = PersonTracker(params)
        tracker.start(target.frame, target.candidate)
        for index, work in buffer:
            if index > target.frame:
                step = self._track_frame(tracker, index, work)
                yield PoseStep("forward", index, self._n_read, step.status.value)
        buffer.clear()
        by_index.clear()
        while True:
            work = self._read()
            if work is None:
                break
            index = self._n_read - 1
            step = self._track_frame(tracker, index, work)
            yield PoseStep("forward", index, self._n_read, step.status.value)
        self._done = True

    def _pin_candidates(self, work: FrameWork, pin: Pin) -> list[Candidate]:
        w, h = work.image_size
        rois: list[Roi] = []
        if pin.point is not None:
            x, y = pin.point
            rois = [Roi(float(x), float(y), f * max(w, h), 0.0) for f in self.options.grid_sides]
        if pin.box is not None:
            x0, y0, x1, y1 = pin.box
            rois = [Roi(0.5 * (x0 + x1), 0.5 * (y0 + y1), 1.4 * max(x1 - x0, y1 - y0), 0.0)]
        return [work.candidate(r, Source.PROPOSAL, refine=self.options.grid_refine) for r in rois]

    def _track_frame(self, tracker: PersonTracker, index: int, work: FrameWork) -> TrackStep:
        cands: list[Candidate] = []
        roi = tracker.tracking_roi()
        if roi is not None:
            cands.append(work.candidate(roi, Source.TRACKED))
        cands += [work.candidate(r, Source.RECOVERY) for r in tracker.recovery_rois()]
        for r in tracker.search_rois(work.image_size):
            res = work.landmarks(r)
            if res.flag >= self.options.tracker.min_flag:
                cands.append(work.candidate(res.next_roi, Source.RECOVERY))
        if tracker.needs_detection() or not any(tracker.score(c).accepted for c in cands):
            # Landmarks only for detections that could pass the identity gates (saves runs on bystanders).
            hip, reach = tracker.predicted_hip(), tracker.reach()
            for det in work.detections()[: self.options.max_detections]:
                if float(np.hypot(*(det.keypoints[0] - hip))) <= reach:
                    cands.append(work.candidate(detection_roi(det), Source.DETECTED))
        step = tracker.update(index, cands)
        if step.status is StepStatus.LOST:
            why = "; ".join(f"{c.source.value}: {s.reason}" for c, s in zip(cands, step.scores, strict=True))
            log.debug("frame %d lost: %s", index, why)
        self._record(index, work, step.chosen, step.status)
        return step

    def run(self) -> PoseTrack:
        """Run :meth:`steps` to the end and return :meth:`result` (the headless / test path)."""
        for _ in self.steps():
            pass
        return self.result()

    # -- result -----------------------------------------------------------------------------------

    def result(self) -> PoseTrack:
        """Build the track from the processed frames (after :meth:`steps` is exhausted).

        Raises:
            TrackingError: :meth:`steps` was not run to the end, or the person was never accepted.
        """
        if not self._done or self._image_size is None:
            raise TrackingError("the video pass was not run to the end: exhaust PoseVideoJob.steps() first")
        n = self._n_read
        w, h = self._image_size
        mh, mw = max(1, round(h * self._mask_scale)), max(1, round(w * self._mask_scale))
        kp = np.zeros((n, NUM_LANDMARKS, 2))
        vis = np.zeros((n, NUM_LANDMARKS))
        presence = np.zeros(n)
        world = np.zeros((n, NUM_LANDMARKS, 3))
        masks = np.zeros((n, mh, mw), dtype=np.uint8)
        roi = np.zeros((n, 5))
        detected = np.zeros(n, dtype=bool)
        tracked = np.zeros(n, dtype=bool)
        timings = np.zeros((n, 4))
        for i in range(n):
            rec = self._records.get(i)
            if rec is None:
                continue
            timings[i] = (rec.detector_ms, rec.landmark_ms, rec.post_ms, rec.landmark_calls)
            c = rec.candidate
            if c is None:
                continue
            world_i, mask_small = c.payload
            kp[i] = c.keypoints
            vis[i] = c.visibility
            presence[i] = c.flag
            world[i] = world_i
            masks[i] = mask_small
            r = c.roi
            roi[i] = (r.cx, r.cy, r.side, r.rotation, c.flag)
            tracked[i] = c.source is Source.TRACKED
            detected[i] = not tracked[i]
        observed = detected | tracked
        if not observed.any():
            raise TrackingError(f"no person found in any of {n} frames; pin the person with a point or box")
        filled_kp = fill_gaps(kp, observed)
        return PoseTrack(
            keypoints_2d=filled_kp.values,
            visibility=fill_gaps(vis, observed).values,
            presence=presence,
            world=fill_gaps(world, observed).values,
            masks=masks,
            roi=_fill_roi(roi, observed),
            detected=detected,
            tracked=tracked,
            interpolated=filled_kp.interpolated,
            lost=~observed,
            fps=self.fps,
            image_size=(w, h),
            mask_scale=self._mask_scale,
            cache_key=self.cache_key,
            timings=PoseTimings(
                timings[:, 0].copy(),
                timings[:, 1].copy(),
                timings[:, 2].copy(),
                timings[:, 3].astype(np.int64),
            ),
        )


def _fill_roi(roi: FloatArray, observed: BoolArray) -> FloatArray:
    """Interpolate ROIs, the rotation through its unit vector; the score stays 0 in lost frames."""
    vec = np.stack([roi[:, 0], roi[:, 1], roi[:, 2], np.cos(roi[:, 3]), np.sin(roi[:, 3])], axis=1)
    f = fill_gaps(vec, observed).values
    out = roi.copy()
    out[:, :3] = f[:, :3]
    out[:, 3] = np.arctan2(f[:, 4], f[:, 3])
    out[~observed, 4] = 0.0
    return out


def read_video(path: str | os.PathLike[str], *, max_frames: int | None = None) -> Iterator[UInt8Array]:
    """Yield the frames of a video file as (H, W, 3) uint8 BGR arrays (cv2.VideoCapture).

    Args:
        path: the video file.
        max_frames: stop after this many frames.

    Raises:
        SolverInputError: the file cannot be opened.
    """
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise SolverInputError(f"cannot open video {path!s}: check the path and that OpenCV can decode it")
    try:
        n = 0
        while max_frames is None or n < max_frames:
            ok, frame = cap.read()
            if not ok:
                break
            n += 1
            yield np.asarray(frame, dtype=np.uint8)
    finally:
        cap.release()


def prefetch(frames: Iterable[UInt8Array], depth: int = 4) -> Iterator[UInt8Array]:
    """Read frames ahead in a worker thread, so decoding overlaps inference (both release the GIL).

    Args:
        frames: the frame source (e.g. JPEG reads); iterated in the worker thread.
        depth: frames held ahead.

    Yields:
        The same frames, in order. Exceptions of the source are re-raised here. Closing the generator
        early (a cancelled job) stops the worker within a fraction of a second.
    """
    for f in _ahead(frames, depth):
        yield np.asarray(f, dtype=np.uint8)


@dataclass(frozen=True)
class PreparedFrame:
    """A frame with the per-frame work that needs no model done ahead (:func:`read_ahead`).

    Attributes:
        image: (H, W, 3) uint8 BGR, C-contiguous.
        mask_scale: mask pixels per image pixel it was prepared for.
        hsv_small: (h, w, 3) uint8 HSV of the frame at ``mask_scale``
            (:func:`solvers.source.pose_frame.frame_hsv`), or None where the job makes only the windows
            its descriptors read (:func:`solvers.source.pose_frame.box_factor`).
    """

    image: UInt8Array
    mask_scale: float
    hsv_small: UInt8Array | None


def prepare_frame(frame: npt.ArrayLike, mask_max_side: int = PoseVideoOptions.mask_max_side) -> PreparedFrame:
    """Check a frame and make its mask-resolution HSV copy, as :class:`PoseVideoJob` would.

    Args:
        frame: (H, W, 3) uint8 BGR image.
        mask_max_side: the job's ``options.mask_max_side``, pixels.

    Raises:
        SolverInputError: not an (H, W, 3) uint8 array.
    """
    img = check_image(frame)
    h, w = img.shape[:2]
    scale = min(1.0, mask_max_side / max(w, h))
    return PreparedFrame(img, scale, None if box_factor((w, h), scale) is not None else frame_hsv(img, scale))


def read_ahead(
    frames: Iterable[npt.ArrayLike], depth: int = 4, mask_max_side: int = PoseVideoOptions.mask_max_side
) -> Iterator[PreparedFrame]:
    """Decode and prepare frames (:func:`prepare_frame`) ahead in a worker thread, for :class:`PoseVideoJob`.

    The worker decodes (``frames`` is iterated there), checks and, where the job needs the whole HSV frame,
    downscales, while the calling thread runs the models.

    Args:
        frames: the frame source, (H, W, 3) uint8 BGR images; iterated in the worker thread.
        depth: frames held ahead.
        mask_max_side: the job's ``options.mask_max_side``, pixels.

    Yields:
        The prepared frames, in order. Exceptions (of the source, or a bad frame's SolverInputError) are
        re-raised here; closing the generator early stops the worker within a fraction of a second.
    """
    yield from _ahead((prepare_frame(f, mask_max_side) for f in frames), depth)


def _ahead(items: Iterable[_T], depth: int) -> Iterator[_T]:
    """Iterate ``items`` in a worker thread, ``depth`` items ahead (see :func:`prefetch`)."""
    import queue
    import threading

    q: queue.Queue[tuple[str, object]] = queue.Queue(max(1, depth))
    stop = threading.Event()

    def work() -> None:
        try:
            for f in items:
                while not stop.is_set():
                    try:
                        q.put(("frame", f), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            item: tuple[str, object] = ("end", None)
        except Exception as err:  # handed to the consumer, which re-raises it
            item = ("error", err)
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return
            except queue.Full:
                continue

    thread = threading.Thread(target=work, name="doasido-prefetch", daemon=True)
    thread.start()
    try:
        while True:
            kind, value = q.get()
            if kind == "end":
                return
            if kind == "error":
                assert isinstance(value, BaseException)
                raise value
            yield cast(_T, value)
    finally:
        stop.set()
