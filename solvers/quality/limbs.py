"""What the viewer sees of the limbs: the output person followed, and their limbs against the source's.

No bpy; numpy.

* :func:`output_pose_pass`: the output person followed by the project's video pose pass pinned at the
  source person's place, in the same pass over the output frames as
  :func:`solvers.quality.frames.missed_detections` (the model runs both need on a frame are run once).
* :func:`limb_agreement`: the image direction of the 8 limb segments of the person in the output
  against the source person's, frame by frame, in degrees.

Keypoints: BlazePose's 33 landmarks (:data:`solvers.source.blazepose.LANDMARK_NAMES` order), image
pixels, continuous coordinates with the origin at the top-left corner of the image, x right, y down.
Two pictures of one scene at different sizes are compared after :func:`rescale_pixels`. Angles:
degrees. Images: (H, W, 3) uint8 **BGR** (OpenCV order, as ``cv2.VideoCapture.read`` gives) or (H, W) uint8
gray; pixels, origin at the top-left corner, x right, y down. Frames are indexed from 0 in the order the
iterable yields them; iterables are consumed once and streamed (only the previous frame is held), so a
generator reading a video works.
"""

from __future__ import annotations

import copy
import logging
import math
import threading
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, FloatArray
from ..errors import SolverInputError, TrackingError
from ..source.blazepose import NUM_LANDMARKS, BlazePose, Session
from ..source.pose_video import PoseTrack, PoseVideoJob, PoseVideoOptions
from ..source.tracking import Pin, describe_pin
from .frames import (
    MissedDetections,
    check_counts,
    check_unit,
    detectability,
    frame_image,
    frame_total,
    missed_summary,
)

log = logging.getLogger(__name__)


# ------------------------------------------------------------------------------------ output pose pass
class _MemoSession:
    """An onnxruntime-like session that answers a repeat of one of its last inputs from memory.

    :func:`output_pose_pass` asks one model twice about a frame: for missed detections (the detector,
    then the landmarks in the best detection's ROI) and in the tracker, whose detector run and
    detection-ROI crops are bit-identical to those. The repeat is then free. The memory keeps its own
    copies of inputs and outputs, so a caller may change what it passes or gets.

    Args:
        session: the session to wrap (``run(output_names, input_feed)``).
        size: how many recent (inputs, outputs) pairs are remembered: 4 covers a frame (the count's
            call, then the tracker's own ROI before it repeats the count's; each twice when the model
            also runs the mirrored crop).
    """

    def __init__(self, session: Session, size: int = 4) -> None:
        self.session = session
        self.size = size
        self.runs = 0
        self.reused = 0
        self._memo: list[
            tuple[list[str] | None, dict[str, npt.NDArray[np.generic]], list[npt.NDArray[np.generic]]]
        ] = []

    def run(self, output_names: Sequence[str] | None, input_feed: Mapping[str, Any]) -> Sequence[Any]:
        """The session's outputs for ``input_feed``, from memory when it was one of the last inputs."""
        names = None if output_names is None else list(output_names)
        feed = {k: np.asarray(v) for k, v in input_feed.items()}
        for memo_names, memo_feed, memo_out in self._memo:
            if (
                memo_names == names
                and memo_feed.keys() == feed.keys()
                and all(
                    memo_feed[k].shape == v.shape and np.array_equal(memo_feed[k], v) for k, v in feed.items()
                )
            ):
                self.reused += 1
                return [o.copy() for o in memo_out]
        out = [np.asarray(o) for o in self.session.run(output_names, input_feed)]
        self.runs += 1
        self._memo.append((names, {k: v.copy() for k, v in feed.items()}, [o.copy() for o in out]))
        del self._memo[: -self.size]
        return out


@dataclass(frozen=True)
class OutputPoses:
    """The output frames' pose pass: detectability of each frame, and the person followed from a pin.

    Attributes:
        missed: each frame on its own, as :func:`missed_detections` counts it.
        keypoints: (F, 33, 2) float64, the followed person's landmarks, output image pixels; NaN before
            ``start`` and wherever nobody was followed; lost frames carry the track's interpolation.
        visibility: (F, 33) float64 in [0, 1], their visibility; 0 where ``keypoints`` is NaN.
        found: (F,) bool, True where the followed person was observed (not lost, not interpolated).
        start: the pin's frame, from 0: the track runs forward from it; earlier frames have none.
        note: "" when the person was followed, else why not (one line).
        detector_runs: detector model runs in the pass (one per frame when every repeat was shared).
        landmark_runs: landmark model runs in the pass.
        reused_runs: model runs answered from the shared results instead of run again.
    """

    missed: MissedDetections
    keypoints: FloatArray
    visibility: FloatArray
    found: BoolArray
    start: int
    note: str
    detector_runs: int
    landmark_runs: int
    reused_runs: int


def output_pose_pass(
    frames: Iterable[npt.ArrayLike],
    model: BlazePose,
    pin: Pin,
    *,
    fps: float,
    visibility_threshold: float = 0.5,
    presence_threshold: float = 0.5,
    total: int | None = None,
    progress: Callable[[float], None] | None = None,
    cancelled: threading.Event | None = None,
) -> OutputPoses | None:
    """Missed detections and the pinned person's track of a clip, in one pass over its frames.

    Each frame is read once. It is first counted on its own exactly as :func:`missed_detections`
    does; from the pin's frame on it then goes to the project's video pose pass
    (:class:`solvers.source.pose_video.PoseVideoJob`), which follows the person at the pin forward to the end:
    ROI tracking with the identity gates of :mod:`solvers.source.tracking`, the detector when needed. The pin
    is the only start-up proposal (no ROI grid, one start-up frame). Both share one model whose sessions
    remember their last inputs, so the tracker's detector run, and its landmark run in the best
    detection's ROI, reuse the ones the count just made: the tracking adds about one landmark run per
    frame (in the ROI the last frame's landmarks give).

    Nobody at the pin is not an error: the counts are still made, ``found`` is all False and ``note``
    says why.

    Args:
        frames: iterable of F ≥ 1 images, (H, W, 3) uint8 BGR, all the same size; streamed.
        model: a :class:`solvers.source.blazepose.BlazePose` (``BlazePose.from_models("full")``); its sessions
            are wrapped, not changed.
        pin: the person to follow: a point or a box, image pixels of these frames, at frame
            ``pin.frame`` (from 0).
        fps: frames per second of the clip, > 0.
        visibility_threshold: a landmark with visibility below this is missing, in [0, 1].
        presence_threshold: a landmark-model presence flag below this means no person, in [0, 1].
        total: the number of frames, for ``progress`` when ``frames`` has no ``len()`` (a generator).
        progress: called after each frame is counted with the fraction done in [0, 1], or None.
        cancelled: when set (checked before each frame and each tracker step), stop and return None.

    Returns:
        The counts and the track, or None when ``cancelled`` was set.

    Raises:
        SolverInputError: no frames, a frame of the wrong shape, dtype or size, a threshold outside
            [0, 1], ``fps`` not positive, ``pin`` not a :class:`solvers.source.tracking.Pin`, ``progress``
            given for a generator without ``total``.
    """
    vis_t, flag_t = check_counts(visibility_threshold, presence_threshold, total)
    if not isinstance(pin, Pin):
        raise SolverInputError(
            f"pin must be a solvers.source.tracking.Pin (a point or a box at a frame), got {pin!r}"
        )
    if not (math.isfinite(fps) and fps > 0.0):
        raise SolverInputError(f"fps must be a positive frame rate, got {fps}")
    n_total = frame_total(frames, total, progress)
    detector, landmark = _MemoSession(model.detector), _MemoSession(model.landmark)
    shared = copy.copy(model)  # the same settings, sessions that remember their last inputs
    shared.detector, shared.landmark = detector, landmark
    start = int(pin.frame)
    missing: list[int] = []
    found: list[bool] = []

    def counted() -> Iterator[npt.NDArray[np.uint8]]:
        for i, frame in enumerate(frames):
            if cancelled is not None and cancelled.is_set():
                return
            img = frame_image(frame, i)
            person, n_missing = detectability(img, shared, vis_t, flag_t)
            missing.append(n_missing)
            found.append(person)
            if progress is not None and n_total is not None:
                progress(min(1.0, (i + 1) / n_total))
            if i >= start:
                yield img

    stream = counted()
    job = PoseVideoJob(
        stream,
        shared,
        fps=fps,
        pin=replace(pin, frame=0),
        options=PoseVideoOptions(init_frames=1, grid="never"),
    )
    track: PoseTrack | None = None
    note = ""
    try:
        for _ in job.steps():
            if cancelled is not None and cancelled.is_set():
                return None
        track = job.result()
    except TrackingError as err:
        log.debug("output pose pass: %s", err)
        n = len(missing)
        note = (
            f"the pinned {describe_pin(pin)} is past the clip's {n} frames"
            if n <= start
            else f"no person found at the pinned {describe_pin(pin)}"
        )
    for _ in stream:  # the frames a failed tracker did not take still count
        pass
    if cancelled is not None and cancelled.is_set():
        return None
    return _output_poses(missing, found, track, start, note, (detector, landmark))


def _output_poses(
    missing: Sequence[int],
    found: Sequence[bool],
    track: PoseTrack | None,
    start: int,
    note: str,
    sessions: tuple[_MemoSession, _MemoSession],
) -> OutputPoses:
    """The :class:`OutputPoses` of the per-frame counts and the track from frame ``start`` (or None).

    Args:
        missing: F landmark counts missing per frame, 0..33.
        found: F flags, a person found in the frame on its own.
        track: the followed person's track of frames ``start`` … (None: nobody followed).
        start: the pin's frame, from 0.
        note: "" or why nobody was followed.
        sessions: the shared detector and landmark sessions, for their run counts.
    """
    detector, landmark = sessions
    missed = missed_summary(missing, found, "output_pose_pass")
    n = missed.n_frames
    keypoints = np.full((n, NUM_LANDMARKS, 2), np.nan)
    visibility = np.zeros((n, NUM_LANDMARKS))
    observed = np.zeros(n, dtype=bool)
    if track is not None:
        end = start + track.n_frames
        keypoints[start:end] = track.keypoints_2d
        visibility[start:end] = track.visibility
        observed[start:end] = ~track.lost
    return OutputPoses(
        missed=missed,
        keypoints=keypoints,
        visibility=visibility,
        found=observed,
        start=start,
        note=note,
        detector_runs=detector.runs,
        landmark_runs=landmark.runs,
        reused_runs=detector.reused + landmark.reused,
    )


def rescale_pixels(points: npt.ArrayLike, from_size: tuple[int, int], to_size: tuple[int, int]) -> FloatArray:
    """Image points of a picture at one size, as points of the same picture at another size.

    The picture is stretched per axis (as the transfer stretches the source footage to the render's
    size): ``x * to_w / from_w``, ``y * to_h / from_h``, about the image's top-left corner.

    Args:
        points: (..., 2) float, image pixels (x right, y down) of a ``from_size`` image.
        from_size: (width, height) pixels of the image the points are in.
        to_size: (width, height) pixels of the image to map them to.

    Returns:
        (..., 2) float64, image pixels of the ``to_size`` image.

    Raises:
        SolverInputError: points not (..., 2), a size that is not two positive numbers.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim == 0 or p.shape[-1] != 2:
        raise SolverInputError(f"points must have shape (..., 2) (x, y image pixels), got {p.shape}")
    for name, size in (("from_size", from_size), ("to_size", to_size)):
        if len(size) != 2 or not all(math.isfinite(float(v)) and float(v) > 0 for v in size):
            raise SolverInputError(f"{name} must be (width, height) in pixels, both positive, got {size!r}")
    scale = np.array([to_size[0] / from_size[0], to_size[1] / from_size[1]], dtype=np.float64)
    return np.asarray(p * scale)


# -------------------------------------------------------------------------------------- limb agreement
#: The 8 limb segments compared, as (name, (from landmark, to landmark)) in BlazePose's indexing:
#: each left limb is followed by its right twin.
LIMB_SEGMENTS: tuple[tuple[str, tuple[int, int]], ...] = (
    ("left_upper_arm", (11, 13)),
    ("right_upper_arm", (12, 14)),
    ("left_forearm", (13, 15)),
    ("right_forearm", (14, 16)),
    ("left_thigh", (23, 25)),
    ("right_thigh", (24, 26)),
    ("left_shank", (25, 27)),
    ("right_shank", (26, 28)),
)
LIMB_NAMES: tuple[str, ...] = tuple(name for name, _ in LIMB_SEGMENTS)
#: The 4 limb types, one (left, right) pair each: columns (2k, 2k + 1) of the per-limb arrays.
LIMB_TYPES: tuple[str, ...] = ("upper_arm", "forearm", "thigh", "shank")
#: A limb more than this many degrees off counts in ``frames_with_limb_over_45deg``.
LIMB_OFF_DEG = 45.0
_SEG_FROM = np.array([a for _, (a, _b) in LIMB_SEGMENTS])
_SEG_TO = np.array([b for _, (_a, b) in LIMB_SEGMENTS])
_SEG_LANDMARKS = np.unique(np.concatenate([_SEG_FROM, _SEG_TO]))
_SWAP_COLUMNS = np.array([1, 0, 3, 2, 5, 4, 7, 6])  # each left limb's column exchanged with its right's


@dataclass(frozen=True)
class LimbAgreement:
    """How far the output person's limbs point from the source person's, in the image, frame by frame.

    For each compared frame and each of the 8 limbs of :data:`LIMB_SEGMENTS`, the angle between the
    image direction (proximal → distal landmark) of the source limb and of the output limb assigned to
    it. Per frame and limb type the assignment is either straight (left to left, right to right) or
    swapped (source left to output right and source right to output left), whichever gives the smaller
    sum of the pair's two angles (straight on a tie): a detector's own left/right confusion, on either
    clip, is then not counted as disagreement. A source limb is "occluded" in a frame when the source's
    visibility of either end is below the threshold.

    Attributes:
        angle_deg: (F, 8) float64, degrees in [0, 180], column k = source limb ``LIMB_NAMES[k]``; NaN in
            frames not compared and for a segment of zero length.
        occluded: (F, 8) bool, the source limb is occluded (from the source visibility, every frame).
        swapped: (F, 4) bool, per limb type (:data:`LIMB_TYPES`), the swapped assignment was taken;
            False in frames not compared.
        compared: (F,) bool, the frames compared: the source person tracked and the output person found.
        frames_compared: number of True in ``compared``.
        visible_median_deg: median over the compared (frame, limb) samples of visible source limbs,
            degrees; NaN when there is none.
        occluded_median_deg: the same over occluded source limbs; NaN when there is none.
        frames_with_limb_over_45deg: fraction in [0, 1] of the compared frames in which any limb is more
            than :data:`LIMB_OFF_DEG` off; NaN when no frame was compared.
        per_limb_median_deg: ``LIMB_NAMES`` → median over the compared frames of that limb (visible or
            occluded), degrees; NaN when there is none.
    """

    angle_deg: FloatArray
    occluded: BoolArray
    swapped: BoolArray
    compared: BoolArray
    frames_compared: int
    visible_median_deg: float
    occluded_median_deg: float
    frames_with_limb_over_45deg: float
    per_limb_median_deg: dict[str, float]

    def as_report(self) -> dict[str, Any]:
        """The five report numbers, JSON-able: degrees to 0.01, the fraction to 1e-4, None for NaN."""
        return {
            "visible_median_deg": _rounded(self.visible_median_deg, 2),
            "occluded_median_deg": _rounded(self.occluded_median_deg, 2),
            "frames_with_limb_over_45deg": _rounded(self.frames_with_limb_over_45deg, 4),
            "per_limb_median_deg": {k: _rounded(v, 2) for k, v in self.per_limb_median_deg.items()},
            "frames_compared": int(self.frames_compared),
        }


def _rounded(value: float, digits: int) -> float | None:
    return None if not math.isfinite(value) else round(float(value), digits)


def _median(values: FloatArray) -> float:
    return float(np.median(values)) if values.size else math.nan


def _pose_array(value: npt.ArrayLike, name: str, shape: tuple[int, ...], what: str) -> FloatArray:
    """``value`` as float64 of ``shape`` (-1: the frame count F ≥ 1 to be found)."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise SolverInputError(f"{name} must be a numeric array of shape {what}") from None
    if (
        a.ndim != len(shape)
        or a.shape[0] < 1
        or any(s not in (-1, n) for s, n in zip(shape, a.shape, strict=True))
    ):
        raise SolverInputError(f"{name} must have shape {what} with F >= 1, got {a.shape}")
    return a


def _found_array(value: npt.ArrayLike, name: str, n: int) -> BoolArray:
    a = np.asarray(value)
    if a.shape != (n,) or a.dtype != np.bool_:
        raise SolverInputError(
            f"{name} must be an (F,) = ({n},) bool array (True where the person is there), got shape "
            f"{a.shape} dtype {a.dtype}"
        )
    return a


def _angles_deg(u: FloatArray, v: FloatArray) -> FloatArray:
    """(...) degrees in [0, 180] between 2D vectors (..., 2); NaN where either has zero length."""
    cross = u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]
    dot = np.sum(u * v, axis=-1)
    out = np.degrees(np.arctan2(np.abs(cross), dot))
    zero = (np.hypot(u[..., 0], u[..., 1]) == 0.0) | (np.hypot(v[..., 0], v[..., 1]) == 0.0)
    return np.asarray(np.where(zero, np.nan, out))


def limb_agreement(
    source_keypoints: npt.ArrayLike,
    source_visibility: npt.ArrayLike,
    source_found: npt.ArrayLike,
    output_keypoints: npt.ArrayLike,
    output_found: npt.ArrayLike,
    *,
    visibility_threshold: float = 0.5,
) -> LimbAgreement:
    """Compare the image directions of the 8 limbs of the output person with the source person's.

    Frame f is compared when ``source_found[f]`` and ``output_found[f]``; other frames count nowhere.
    Definitions (the left/right assignment, occlusion) in :class:`LimbAgreement`. Only directions are
    compared, so a taller or shorter output person at the same pose agrees; but both tracks must be in
    one pixel frame, a stretched one included (:func:`rescale_pixels`).

    Args:
        source_keypoints: (F, 33, 2) float, the source person's BlazePose landmarks, image pixels.
        source_visibility: (F, 33) float in [0, 1], their visibility (the source detector's).
        source_found: (F,) bool, True where the source person was tracked (not lost).
        output_keypoints: (F, 33, 2) float, the output person's landmarks, image pixels of the same
            pixel frame as the source's; anything (NaN) where ``output_found`` is False.
        output_found: (F,) bool, True where a person was found in the output frame.
        visibility_threshold: a source limb is occluded when either end's visibility is below this,
            in [0, 1].

    Returns:
        The per-frame angles and their summary.

    Raises:
        SolverInputError: bad shapes or dtypes, frame counts that differ, a visibility outside [0, 1],
            a non-finite keypoint of a limb in a compared frame.
    """
    vis_t = check_unit(visibility_threshold, "visibility_threshold")
    src = _pose_array(source_keypoints, "source_keypoints", (-1, NUM_LANDMARKS, 2), "(F, 33, 2)")
    n = src.shape[0]
    vis = _pose_array(source_visibility, "source_visibility", (n, NUM_LANDMARKS), f"(F, 33) = ({n}, 33)")
    if not np.all((vis >= 0.0) & (vis <= 1.0)):
        raise SolverInputError("source_visibility must lie in [0, 1] (the pose model's visibility)")
    out = _pose_array(output_keypoints, "output_keypoints", (-1, NUM_LANDMARKS, 2), "(F, 33, 2)")
    if out.shape[0] != n:
        raise SolverInputError(
            f"output_keypoints has {out.shape[0]} frames but source_keypoints has {n}: pass the source "
            "frames the output shows, frame for frame (e.g. source[:F_out])"
        )
    compared = _found_array(source_found, "source_found", n) & _found_array(output_found, "output_found", n)
    for name, kp in (("source_keypoints", src), ("output_keypoints", out)):
        bad = compared & ~np.all(np.isfinite(kp[:, _SEG_LANDMARKS]), axis=(1, 2))
        if bad.any():
            raise SolverInputError(
                f"{name} is NaN or inf in frame {int(np.flatnonzero(bad)[0])}, which is compared: mark the "
                "frame as not found instead"
            )
    src_dir = src[:, _SEG_TO] - src[:, _SEG_FROM]  # (F, 8, 2) pixels
    out_dir = out[:, _SEG_TO] - out[:, _SEG_FROM]
    straight = _angles_deg(src_dir, out_dir)  # (F, 8) degrees
    crossed = _angles_deg(src_dir, out_dir[:, _SWAP_COLUMNS])
    swapped = (crossed[:, 0::2] + crossed[:, 1::2]) < (straight[:, 0::2] + straight[:, 1::2])  # (F, 4)
    swapped &= compared[:, None]
    angle = np.where(np.repeat(swapped, 2, axis=1), crossed, straight)
    angle[~compared] = np.nan
    occluded = (vis[:, _SEG_FROM] < vis_t) | (vis[:, _SEG_TO] < vis_t)
    sample = np.isfinite(angle)
    n_compared = int(np.count_nonzero(compared))
    over = np.any(np.where(sample, angle, 0.0) > LIMB_OFF_DEG, axis=1)
    return LimbAgreement(
        angle_deg=angle,
        occluded=occluded,
        swapped=swapped,
        compared=compared,
        frames_compared=n_compared,
        visible_median_deg=_median(angle[sample & ~occluded]),
        occluded_median_deg=_median(angle[sample & occluded]),
        frames_with_limb_over_45deg=(
            int(np.count_nonzero(over & compared)) / n_compared if n_compared else math.nan
        ),
        per_limb_median_deg={name: _median(angle[sample[:, k], k]) for k, name in enumerate(LIMB_NAMES)},
    )
