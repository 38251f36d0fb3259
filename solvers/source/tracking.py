"""Follow one person through a clip by identity, from per-frame candidate poses.

No bpy, no models: everything here works on :class:`Candidate` poses (33 image keypoints with
visibility, the ROI they came from, an optional appearance descriptor), so it is deterministic and
testable with synthetic detections. ``solvers.source.pose_video`` makes the candidates with BlazePose.

Per frame the caller offers candidates from
    (a) ROI tracking: landmarks computed in the ROI that the previous frame's landmarks 33/34 gave
        (:meth:`PersonTracker.tracking_roi`, ``pose-models.md`` 7.9);
    (b) the detector, when :meth:`PersonTracker.needs_detection` says so (re-detect schedule, presence
        flag < 0.5, the person lost) or when no ROI-tracked candidate is accepted;
    (c) recovery ROIs around the last accepted position while the person is lost.
Each candidate is checked for plausibility (presence flag, torso visibility, and the "sun-flare" rule:
an ROI rotated far from upright with low landmark visibility is rejected) and scored against the track
(keypoint distance normalised by body size, box IoU, appearance similarity). The best candidate within
the gates is accepted; otherwise the frame is lost. :func:`fill_gaps` interpolates lost frames later.

Frames: image pixels, x right, y down. Body size is the ROI side (pixels).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, FloatArray
from ..errors import SolverInputError, TrackingError
from .blazepose import Roi, box_iou, wrap_angle

TORSO = (11, 12, 23, 24)  # shoulders and hips, BlazePose order


class Source(StrEnum):
    """Where a candidate's ROI came from."""

    TRACKED = "TRACKED"  # previous frame's landmarks 33/34
    DETECTED = "DETECTED"  # person detector
    RECOVERY = "RECOVERY"  # last accepted ROI while lost
    PROPOSAL = "PROPOSAL"  # grid / caller proposals (start-up)


class StepStatus(StrEnum):
    """Outcome of one frame."""

    TRACKED = "TRACKED"
    DETECTED = "DETECTED"
    LOST = "LOST"


@dataclass(frozen=True)
class Candidate:
    """One person pose hypothesis in one frame.

    Attributes:
        keypoints: (33, 2) float64 image pixels.
        visibility: (33,) float64 in [0, 1].
        flag: presence flag of the crop, [0, 1].
        roi: the ROI the landmarks were computed in.
        next_roi: the ROI for the next frame (from landmarks 33/34).
        source: where ``roi`` came from.
        descriptor: (D,) float64 appearance histogram summing to 1, or None.
        payload: anything the caller wants back with the chosen candidate (not compared).
    """

    keypoints: FloatArray
    visibility: FloatArray
    flag: float
    roi: Roi
    next_roi: Roi
    source: Source = Source.DETECTED
    descriptor: FloatArray | None = None
    payload: Any = field(default=None, compare=False, repr=False)

    @property
    def hip_centre(self) -> FloatArray:
        """(2,) float64 midpoint of the hips (landmarks 23/24), image pixels."""
        return np.asarray(0.5 * (self.keypoints[23] + self.keypoints[24]))

    @property
    def size(self) -> float:
        """Body size, pixels: the side of the ROI the landmarks propose for the next frame."""
        return float(max(self.next_roi.side, 1.0))

    @property
    def mean_visibility(self) -> float:
        """Mean visibility of the 33 landmarks."""
        return float(np.mean(self.visibility))

    def box(self, min_visibility: float = 0.5) -> FloatArray:
        """(4,) float64 (xmin, ymin, xmax, ymax) around the visible keypoints (all if fewer than 4)."""
        sel = self.visibility >= min_visibility
        pts = self.keypoints[sel] if int(sel.sum()) >= 4 else self.keypoints
        return np.concatenate([pts.min(axis=0), pts.max(axis=0)])


@dataclass(frozen=True)
class TrackerParams:
    """Gates and weights of the identity tracker.

    Attributes:
        min_flag: candidates with a lower presence flag are implausible (MediaPipe's 0.5).
        min_torso_visibility: mean visibility of shoulders and hips a candidate needs.
        flare_rotation: radians; an ROI rotated more than this from upright ...
        flare_visibility: ... is implausible unless its mean visibility reaches this (sun-flare rule) ...
        rotation_continuity: ... or its rotation is within this (radians) of the track's last frame.
        max_distance: accepted mean keypoint distance to the prediction, in body sizes, while tracking.
        distance_growth: while lost, the hip centre must lie within max_distance + this much per lost
            frame (body sizes) of the predicted hip centre ...
        max_distance_cap: ... up to this.
        velocity_frames: while lost, the prediction extrapolates the velocity for at most this many frames.
        search_every: while lost, propose a local grid of ROIs every this many frames (0: never) ...
        search_radius: ... out to this many body sizes from the predicted hip centre.
        min_appearance: minimum appearance similarity (1 - Bhattacharyya distance), when both have one.
        w_iou: weight of (1 - box IoU) in the matching cost.
        w_appearance: weight of (1 - appearance similarity).
        redetect_every: run the detector every this many frames even while tracking (0: never).
        descriptor_rate: exponential update rate of the track's appearance descriptor.
        velocity_rate: exponential update rate of the hip-centre velocity.
    """

    min_flag: float = 0.5
    min_torso_visibility: float = 0.4
    flare_rotation: float = math.radians(60.0)
    flare_visibility: float = 0.8
    rotation_continuity: float = math.radians(45.0)
    max_distance: float = 0.35
    distance_growth: float = 0.08
    max_distance_cap: float = 2.0
    velocity_frames: int = 5
    search_every: int = 4
    search_radius: float = 1.5
    min_appearance: float = 0.35
    w_iou: float = 0.3
    w_appearance: float = 0.5
    redetect_every: int = 15
    descriptor_rate: float = 0.1
    velocity_rate: float = 0.5


@dataclass(frozen=True)
class Plausibility:
    """Whether a candidate looks like a real person, and why not."""

    ok: bool
    reason: str


def check_plausible(
    c: Candidate, params: TrackerParams = TrackerParams(), *, rotation_ref: float | None = None
) -> Plausibility:
    """Plausibility of a candidate on its own (no track needed).

    Args:
        c: the candidate.
        params: thresholds.
        rotation_ref: the rotation (radians) of the track's ROI in the previous frame, or None. A
            candidate whose ROI rotation is within ``params.rotation_continuity`` of it is exempt from
            the sun-flare rule: a person turning a somersault rotates gradually, a false detection does not.

    Returns:
        ok and a reason ("" when ok).
    """
    if c.flag < params.min_flag:
        return Plausibility(False, f"presence flag {c.flag:.2f} < {params.min_flag}")
    torso = float(np.mean(c.visibility[list(TORSO)]))
    if torso < params.min_torso_visibility:
        return Plausibility(False, f"torso visibility {torso:.2f} < {params.min_torso_visibility}")
    rot = abs(c.roi.rotation)
    continuous = rotation_ref is not None and abs(wrap_angle(c.roi.rotation - rotation_ref)) < (
        params.rotation_continuity
    )
    if rot > params.flare_rotation and c.mean_visibility < params.flare_visibility and not continuous:
        return Plausibility(
            False, f"ROI rotated {math.degrees(rot):.0f} deg with mean visibility {c.mean_visibility:.2f}"
        )
    return Plausibility(True, "")


def appearance_similarity(a: FloatArray | None, b: FloatArray | None) -> float | None:
    """1 - Bhattacharyya distance of two histograms (1 = identical), or None if either is missing."""
    if a is None or b is None:
        return None
    pa = a / max(float(a.sum()), 1e-12)
    pb = b / max(float(b.sum()), 1e-12)
    bc = float(np.sum(np.sqrt(pa * pb)))
    return 1.0 - math.sqrt(max(0.0, 1.0 - min(bc, 1.0)))


def keypoint_distance(a: FloatArray, va: FloatArray, b: FloatArray, vb: FloatArray, size: float) -> float:
    """Mean distance of keypoints visible (>= 0.5) in both poses, in body sizes.

    Args:
        a: (33, 2) image pixels.
        va: (33,) visibility of a.
        b: (33, 2) image pixels.
        vb: (33,) visibility of b.
        size: body size, pixels.

    Returns:
        The mean distance divided by ``size``; all keypoints count when fewer than 4 are visible in both.
    """
    sel = (va >= 0.5) & (vb >= 0.5)
    if int(sel.sum()) < 4:
        sel = np.ones(a.shape[0], dtype=bool)
    d = np.linalg.norm(a[sel] - b[sel], axis=1)
    return float(np.mean(d)) / max(size, 1.0)


@dataclass(frozen=True)
class CandidateScore:
    """A candidate compared with the track.

    Attributes:
        plausible: passes :func:`check_plausible`.
        distance: mean keypoint distance to the predicted pose, body sizes (gated while tracking; while
            lost the hip-centre distance is gated instead).
        iou: box IoU with the predicted box.
        appearance: similarity in [0, 1], or None without descriptors.
        gate: the distance gate applied this frame, body sizes.
        accepted: within all gates.
        cost: lower is better (meaningful among accepted candidates).
        reason: why not accepted ("" when accepted).
    """

    plausible: bool
    distance: float
    iou: float
    appearance: float | None
    gate: float
    accepted: bool
    cost: float
    reason: str


@dataclass(frozen=True)
class TrackStep:
    """What the tracker decided for one frame.

    Attributes:
        frame: frame index.
        status: TRACKED (ROI tracking), DETECTED (detector / recovery / proposal) or LOST.
        chosen: the accepted candidate, or None when lost.
        scores: one score per offered candidate, in the order offered.
        frames_lost: consecutive lost frames up to and including this one.
    """

    frame: int
    status: StepStatus
    chosen: Candidate | None
    scores: tuple[CandidateScore, ...]
    frames_lost: int


class PersonTracker:
    """Single-person identity tracker; deterministic, no models.

    Start it with :meth:`start` on a seed candidate (see :func:`select_target`), then call
    :meth:`update` once per frame, in order (forwards or backwards).

    Args:
        params: gates and weights.
    """

    def __init__(self, params: TrackerParams = TrackerParams()) -> None:
        self.params = params
        self._last: Candidate | None = None
        self._last_frame = 0
        self._velocity = np.zeros(2)
        self._descriptor: FloatArray | None = None
        self._size = 1.0
        self._frames_lost = 0
        self._since_detect = 0

    @property
    def started(self) -> bool:
        """Whether :meth:`start` was called."""
        return self._last is not None

    @property
    def last(self) -> Candidate | None:
        """The last accepted candidate."""
        return self._last

    @property
    def frames_lost(self) -> int:
        """Consecutive frames without an accepted candidate."""
        return self._frames_lost

    def start(self, frame: int, seed: Candidate) -> None:
        """Begin (or restart) the track at ``frame`` with ``seed``.

        Frames may then come in increasing order or, for a backward pass, in decreasing order.

        Args:
            frame: frame index of the seed.
            seed: the person to follow.
        """
        self._last = seed
        self._last_frame = frame
        self._velocity = np.zeros(2)
        self._descriptor = None if seed.descriptor is None else seed.descriptor.copy()
        self._size = seed.size
        self._frames_lost = 0
        self._since_detect = 0

    def _require(self) -> Candidate:
        if self._last is None:
            raise TrackingError("the tracker has no target yet: call start() with a seed candidate first")
        return self._last

    def tracking_roi(self) -> Roi | None:
        """ROI for ROI tracking this frame: the last accepted pose's next-frame ROI, if it was last frame."""
        last = self._require()
        return last.next_roi if self._frames_lost == 0 else None

    def recovery_rois(self) -> list[Roi]:
        """ROIs worth trying while the person is lost: the last accepted one moved by the velocity."""
        last = self._require()
        if self._frames_lost == 0:
            return []
        r = last.next_roi
        shift = self._velocity * self._frames_lost
        moved = Roi(r.cx + float(shift[0]), r.cy + float(shift[1]), r.side, r.rotation, r.score)
        out = [moved]
        if float(np.hypot(*shift)) > 0.1 * r.side:
            out.append(r)
        return out

    def needs_detection(self) -> bool:
        """Whether to run the detector this frame (lost, low flag, or the re-detect schedule)."""
        last = self._require()
        if self._frames_lost > 0 or last.flag < self.params.min_flag:
            return True
        every = self.params.redetect_every
        return every > 0 and self._since_detect + 1 >= every

    def _shift(self) -> FloatArray:
        steps = min(self._frames_lost + 1, max(1, self.params.velocity_frames))
        return np.asarray(self._velocity * steps)

    def predicted(self) -> FloatArray:
        """(33, 2) float64 the last accepted keypoints moved by the velocity to the current frame."""
        last = self._require()
        return np.asarray(last.keypoints + self._shift())

    def predicted_hip(self) -> FloatArray:
        """(2,) float64 predicted hip centre in the current frame, image pixels."""
        return np.asarray(self._require().hip_centre + self._shift())

    def reach(self) -> float:
        """Pixels from :meth:`predicted_hip` beyond which no candidate can be accepted this frame.

        While tracking the keypoint gate applies; a candidate whose hip centre is more than
        ``max_distance + 1`` body sizes away cannot pass it, so callers may skip its landmark run.
        """
        self._require()
        p = self.params
        if self._frames_lost == 0:
            return (p.max_distance + 1.0) * self._size
        return min(p.max_distance + p.distance_growth * self._frames_lost, p.max_distance_cap) * self._size

    def search_rois(self, image_size: tuple[int, int]) -> list[Roi]:
        """While lost, every ``search_every`` frames: a local grid of upright ROIs around the prediction.

        Args:
            image_size: (width, height) pixels; centres outside the image are dropped.

        Returns:
            ROIs with the track's body size as side, centres 0.5 body sizes apart out to
            ``search_radius`` body sizes, nearest first; empty while tracking or off-schedule.
        """
        last = self._require()
        every = self.params.search_every
        if self._frames_lost == 0 or every <= 0 or (self._frames_lost - 1) % every != 0:
            return []
        centre = last.hip_centre + self._shift()
        n = math.floor(self.params.search_radius / 0.5)
        offsets = [(i * 0.5, j * 0.5) for j in range(-n, n + 1) for i in range(-n, n + 1)]
        offsets.sort(key=lambda o: (math.hypot(*o), o[1], o[0]))
        w, h = image_size
        out: list[Roi] = []
        for dx, dy in offsets:
            x, y = centre[0] + dx * self._size, centre[1] + dy * self._size
            if 0.0 <= x < w and 0.0 <= y < h:
                out.append(Roi(float(x), float(y), self._size, 0.0, 0.0))
        return out

    def score(self, c: Candidate) -> CandidateScore:
        """Compare a candidate with the track (pure; the track is not changed).

        Args:
            c: the candidate for the current frame.

        Returns:
            The score, with ``accepted`` and ``cost``.
        """
        last = self._require()
        p = self.params
        lost = self._frames_lost
        plaus = check_plausible(c, p, rotation_ref=last.roi.rotation if lost == 0 else None)
        pred = self.predicted()
        distance = keypoint_distance(c.keypoints, c.visibility, pred, last.visibility, self._size)
        shift = self._shift()
        pred_hip = last.hip_centre + shift
        hip_distance = float(np.hypot(*(c.hip_centre - pred_hip))) / self._size
        pred_box = last.box() + np.concatenate([shift, shift])
        iou = box_iou(c.box(), pred_box)
        app = appearance_similarity(c.descriptor, self._descriptor)
        if lost == 0:
            gate, measured, what = p.max_distance, distance, "keypoints"
        else:
            gate = min(p.max_distance + p.distance_growth * lost, p.max_distance_cap)
            measured, what = hip_distance, "hip centre"
        size_ratio = c.size / self._size
        reason = plaus.reason
        if not reason and measured > gate:
            reason = f"{what} {measured:.2f} body sizes from the track (gate {gate:.2f})"
        if not reason and app is not None and app < p.min_appearance:
            reason = f"appearance similarity {app:.2f} < {p.min_appearance}"
        if not reason and not (0.5 <= size_ratio <= 2.0):
            reason = f"body size changed {size_ratio:.2f}x"
        cost = distance + p.w_iou * (1.0 - iou) + (0.0 if app is None else p.w_appearance * (1.0 - app))
        return CandidateScore(plaus.ok, distance, iou, app, gate, not reason, cost, reason)

    def update(self, frame: int, candidates: Sequence[Candidate]) -> TrackStep:
        """Accept the best candidate for ``frame`` (or none) and advance the track.

        Args:
            frame: frame index; one step in the tracker's direction from the previous call.
            candidates: this frame's candidates (any sources).

        Returns:
            The decision.
        """
        self._require()
        scores = tuple(self.score(c) for c in candidates)
        best = -1
        for i, s in enumerate(scores):
            if s.accepted and (best < 0 or s.cost < scores[best].cost):
                best = i
        if any(c.source is Source.DETECTED for c in candidates):
            self._since_detect = 0
        else:
            self._since_detect += 1
        if best < 0:
            self._frames_lost += 1
            return TrackStep(frame, StepStatus.LOST, None, scores, self._frames_lost)
        chosen = candidates[best]
        self._accept(frame, chosen)
        status = StepStatus.TRACKED if chosen.source is Source.TRACKED else StepStatus.DETECTED
        return TrackStep(frame, status, chosen, scores, 0)

    def _accept(self, frame: int, c: Candidate) -> None:
        last = self._require()
        p = self.params
        dt = max(1, abs(frame - self._last_frame))
        v = (c.hip_centre - last.hip_centre) / dt
        self._velocity = (1.0 - p.velocity_rate) * self._velocity + p.velocity_rate * v
        if c.descriptor is not None:
            if self._descriptor is None:
                self._descriptor = c.descriptor.copy()
            else:
                d = (1.0 - p.descriptor_rate) * self._descriptor + p.descriptor_rate * c.descriptor
                self._descriptor = d / max(float(d.sum()), 1e-12)
        self._size = 0.7 * self._size + 0.3 * c.size
        self._last = c
        self._last_frame = frame
        self._frames_lost = 0


# ---------------------------------------------------------------------------------------------------
# Choosing whom to follow


@dataclass(frozen=True)
class Pin:
    """The caller's choice of person: an image point or a box at one frame.

    Attributes:
        frame: frame index.
        point: (x, y) image pixels on the person, or None.
        box: (xmin, ymin, xmax, ymax) image pixels around the person, or None.
    """

    frame: int
    point: tuple[float, float] | None = None
    box: tuple[float, float, float, float] | None = None

    def __post_init__(self) -> None:
        if (self.point is None) == (self.box is None):
            raise SolverInputError("a Pin needs exactly one of point=(x, y) or box=(xmin, ymin, xmax, ymax)")


def _pin_pixels(pin: Pin) -> tuple[int, ...]:
    """The pin's point (x, y) or box (x0, y0, x1, y1) in whole pixels."""
    values = pin.point if pin.point is not None else pin.box
    return tuple(round(float(v)) for v in values or ())


def describe_pin(pin: Pin) -> str:
    """``point 640,360 in frame 1`` / ``box 10,20,300,700 in frame 5`` (whole pixels, frames from 1)."""
    what = "point" if pin.point is not None else "box"
    return f"{what} {','.join(map(str, _pin_pixels(pin)))} in frame {pin.frame + 1}"


def as_pin(pin: Pin | Sequence[float] | None) -> Pin | None:
    """A Pin from a Pin, a ``(frame from 0, x, y)`` tuple (the UI's pick), or None (unchanged)."""
    if pin is None or isinstance(pin, Pin):
        return pin
    return Pin(frame=int(pin[0]), point=(float(pin[1]), float(pin[2])))


def pin_tag(pin: Pin | Sequence[float] | None) -> str:
    """A file-name-safe text of a pin in whole pixels, ``auto`` for None (part of cache keys)."""
    pinned = as_pin(pin)
    if pinned is None:
        return "auto"
    kind = "pin" if pinned.point is not None else "box"
    return "-".join([kind, str(pinned.frame), *map(str, _pin_pixels(pinned))])


def parse_pin(text: str, *, box: bool = False, max_frame: int | None = None) -> Pin:
    """Read a pin as the command line writes it: ``X,Y[@FRAME]`` or, with ``box``, ``X0,Y0,X1,Y1[@FRAME]``.

    Args:
        text: image pixels (x right, y down, of the video as it plays, rotation applied), FRAME from 1
            (default 1), the first frame where the person is seen whole.
        box: a box instead of a point.
        max_frame: the last frame a pin may name (the tracker's start-up buffer), or None.

    Returns:
        The Pin, its frame from 0.

    Raises:
        SolverInputError: malformed, negative, an empty box, or a frame out of range; says the format.
    """
    form = "X0,Y0,X1,Y1[@FRAME]" if box else "X,Y[@FRAME]"
    head, _, tail = str(text).strip().partition("@")
    try:
        values = [float(v) for v in head.split(",")]
        frame = int(tail) if tail.strip() else 1
    except ValueError:
        raise SolverInputError(f"person {text!r}: write {form} in image pixels (frame from 1)") from None
    if len(values) != (4 if box else 2) or not all(math.isfinite(v) for v in values):
        raise SolverInputError(f"person {text!r}: write {form} in image pixels (frame from 1)")
    if min(values) < 0:
        raise SolverInputError(f"person {text!r}: pixels start at 0 (x right, y down from the top left)")
    if frame < 1 or (max_frame is not None and frame > max_frame):
        top = f"-{max_frame}" if max_frame is not None else " or later"
        raise SolverInputError(
            f"person {text!r}: frame {frame} out of range; pin the person in frame 1{top} (from 1)"
        )
    if box:
        x0, y0, x1, y1 = values
        if not (x1 > x0 and y1 > y0):
            raise SolverInputError(f"person box {text!r}: need X0 < X1 and Y0 < Y1 (top left, bottom right)")
        return Pin(frame=frame - 1, box=(x0, y0, x1, y1))
    return Pin(frame=frame - 1, point=(values[0], values[1]))


def check_pin(pin: Pin, width: int, height: int, n_frames: int) -> None:
    """Raise SolverInputError when a pin lies outside a ``width`` x ``height`` video of ``n_frames``.

    Args:
        pin: the pin (frame from 0, image pixels).
        width: the video's width, pixels (rotation applied).
        height: its height, pixels.
        n_frames: its frames.
    """
    if pin.frame >= n_frames:
        raise SolverInputError(
            f"the pinned {describe_pin(pin)} is past the video's {n_frames} frames: pin an earlier frame"
        )
    if pin.point is not None:
        outside = pin.point[0] > width or pin.point[1] > height
    else:  # a box may run past the edge, but must start inside
        x0, y0, _, _ = pin.box or (0.0, 0.0, 0.0, 0.0)
        outside = x0 >= width or y0 >= height
    if outside:
        raise SolverInputError(
            f"the pinned {describe_pin(pin)} lies outside the {width}x{height} video: give image pixels "
            f"(x 0-{width}, y 0-{height})"
        )


@dataclass(frozen=True)
class TargetChoice:
    """The person chosen to follow.

    Attributes:
        frame: frame index of the seed candidate.
        candidate: the seed.
        persistence: fraction of the scanned frames in which this person was found.
        score: the ranking score (persistence x relative size x mean visibility); 1.0 for a pin.
        n_people: distinct plausible people seen while scanning.
    """

    frame: int
    candidate: Candidate
    persistence: float
    score: float
    n_people: int


@dataclass
class _Chain:
    members: list[tuple[int, Candidate]]


def link_people(
    frames: Sequence[tuple[int, Sequence[Candidate]]],
    params: TrackerParams = TrackerParams(),
    *,
    max_gap: int = 3,
) -> list[list[tuple[int, Candidate]]]:
    """Greedily link plausible candidates across frames into per-person chains.

    Args:
        frames: (frame index, candidates) in increasing frame order.
        params: plausibility thresholds and the distance gate.
        max_gap: a chain can skip this many frames.

    Returns:
        Chains, each a list of (frame, candidate) in frame order.
    """
    chains: list[_Chain] = []
    for f, cands in frames:
        plausible = [c for c in cands if check_plausible(c, params).ok]
        plausible.sort(key=lambda c: -c.flag * c.mean_visibility)
        used: set[int] = set()
        for c in plausible:
            best, best_d = -1, math.inf
            for k, ch in enumerate(chains):
                lf, lc = ch.members[-1]
                if k in used or lf >= f or f - lf > max_gap + 1:
                    continue
                d = keypoint_distance(c.keypoints, c.visibility, lc.keypoints, lc.visibility, lc.size)
                gate = params.max_distance + params.distance_growth * (f - lf - 1)
                if d <= gate and d < best_d:
                    best, best_d = k, d
            if best >= 0:
                chains[best].members.append((f, c))
                used.add(best)
            elif all(
                keypoint_distance(c.keypoints, c.visibility, o.keypoints, o.visibility, o.size)
                > params.max_distance
                for o in (ch.members[-1][1] for k, ch in enumerate(chains) if k in used)
            ):
                chains.append(_Chain([(f, c)]))
                used.add(len(chains) - 1)
    return [ch.members for ch in chains]


def _pin_match(c: Candidate, pin: Pin) -> float:
    """How well a candidate matches a pin (higher is better; <= 0 no match)."""
    box = c.box(0.3)
    if pin.box is not None:
        return box_iou(box, pin.box)
    if pin.point is None:  # excluded by Pin.__post_init__
        return 0.0
    x, y = pin.point
    margin = 0.15 * max(box[2] - box[0], box[3] - box[1])
    inside = box[0] - margin <= x <= box[2] + margin and box[1] - margin <= y <= box[3] + margin
    if not inside:
        return 0.0
    return 1.0 / (1.0 + float(np.min(np.hypot(c.keypoints[:, 0] - x, c.keypoints[:, 1] - y))) / c.size)


def select_target(
    frames: Sequence[tuple[int, Sequence[Candidate]]],
    params: TrackerParams = TrackerParams(),
    *,
    pin: Pin | None = None,
) -> TargetChoice:
    """Choose the person to follow from candidates of the first frames.

    Without a pin: the most persistent large person, ranking chains by persistence x size relative to
    the largest person x mean visibility; the seed is the chain's most confident pose. With a pin: the
    plausible candidate at ``pin.frame`` that contains the point (or overlaps the box most).

    Args:
        frames: (frame index, candidates) in increasing frame order.
        params: plausibility thresholds.
        pin: the caller's choice, or None.

    Returns:
        The choice.

    Raises:
        TrackingError: nobody plausible in any frame, or nobody at the pin.
    """
    chains = link_people(frames, params)
    n = max(1, len(frames))
    if pin is not None:
        best: tuple[float, int, Candidate] | None = None
        for k, chain in enumerate(chains):
            for f, c in chain:
                if f == pin.frame:
                    m = _pin_match(c, pin)
                    if m > 0.0 and (best is None or m > best[0]):
                        best = (m, k, c)
        if best is None:
            raise TrackingError(
                f"no person found at the pinned {describe_pin(pin)}; pin a point on the person's "
                f"body (e.g. the hips) or a box around them in a frame where they are fully visible"
            )
        return TargetChoice(pin.frame, best[2], len(chains[best[1]]) / n, 1.0, len(chains))
    if not chains:
        raise TrackingError(
            f"no person found in any of {len(frames)} frames; check that a whole person is visible and "
            f"upright in the first frames, or pin the person with a point or box"
        )
    max_size = max(float(np.median([c.size for _, c in ch])) for ch in chains)
    ranked: list[tuple[float, int]] = []
    for k, ch in enumerate(chains):
        size = float(np.median([c.size for _, c in ch])) / max_size
        vis = float(np.mean([c.mean_visibility for _, c in ch]))
        ranked.append((len(ch) / n * size * vis, k))
    ranked.sort(key=lambda t: (-t[0], t[1]))
    score, k = ranked[0]
    f, seed = max(chains[k], key=lambda fc: (fc[1].flag * fc[1].mean_visibility, -fc[0]))
    return TargetChoice(f, seed, len(chains[k]) / n, score, len(chains))


# ---------------------------------------------------------------------------------------------------
# Filling lost frames


@dataclass(frozen=True)
class FilledSeries:
    """A per-frame series with its lost frames filled.

    Attributes:
        values: (F, ...) float64, observed frames unchanged.
        interpolated: (F,) bool, lost frames between two observed frames, linearly interpolated.
        held: (F,) bool, lost frames before the first / after the last observed frame, which copy it.
    """

    values: FloatArray
    interpolated: BoolArray
    held: BoolArray


def fill_gaps(values: npt.ArrayLike, observed: npt.ArrayLike) -> FilledSeries:
    """Linearly interpolate the unobserved frames of a series (per element, no slerp).

    Args:
        values: (F, ...) float, anything in unobserved frames.
        observed: (F,) bool.

    Returns:
        The filled series and which frames were interpolated or held.

    Raises:
        TrackingError: no observed frame at all.
    """
    v = np.array(values, dtype=np.float64)
    obs = np.asarray(observed, dtype=bool).reshape(-1)
    if v.shape[0] != obs.shape[0]:
        raise SolverInputError(f"values have {v.shape[0]} frames but observed has {obs.shape[0]}")
    idx = np.flatnonzero(obs)
    if idx.size == 0:
        raise TrackingError(f"no person found in any of {obs.shape[0]} frames; nothing to interpolate from")
    frames = np.arange(obs.shape[0])
    flat = v.reshape(v.shape[0], -1)
    for j in range(flat.shape[1]):
        flat[:, j] = np.interp(frames, idx, flat[idx, j])
    interpolated = ~obs & (frames > idx[0]) & (frames < idx[-1])
    held = ~obs & ~interpolated
    return FilledSeries(flat.reshape(v.shape), interpolated, held)
