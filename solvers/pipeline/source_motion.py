"""The source motion from imported footage: pose tracking, then eq. 1 and eq. 3 (paper §3.2).

:class:`SourceMotionJob` tracks the person in the footage cache (:func:`.pose_pass.pose_track`), estimates
one body shape for the clip when asked (``solvers.source.shape_estimation``) and fits the motion
(``solvers.source.motion_estimation``). No bpy: the add-on runs it in a worker thread and builds the
Source body from its :class:`SourceMotion` on the main thread. The body model is passed in (the add-on's
preferences choose its asset file).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray
from ..body.landmarks import makehuman_correspondence
from ..body.makehuman import MakeHumanBody
from ..io.video import K_from_focal
from ..source.motion_estimation import EstimateSettings, MotionEstimate, Observations, estimate_motion
from ..source.pose_video import PoseTrack
from ..source.shape_estimation import ShapeEstimate, estimate_shape
from ..source.tracking import Pin
from .jobs import ThreadJob
from .pose_pass import pose_track


@dataclass(frozen=True)
class FootageRef:
    """The imported source footage, as the scene records it.

    Attributes:
        frames_dir: the footage cache folder (``frame_000001.jpg`` …).
        n_frames: frames in it.
        width: frame width, pixels.
        height: frame height, pixels.
        fps: frame rate, frames per second.
        focal_mm: 35 mm-equivalent focal length of the camera, millimetres.
        hash: the footage's content hash.
    """

    frames_dir: Path
    n_frames: int
    width: int
    height: int
    fps: float
    focal_mm: float
    hash: str


class SourceMotion(NamedTuple):
    """What :class:`SourceMotionJob` produced.

    Attributes:
        track: the tracked person (BlazePose per frame).
        estimate: the fitted and smoothed motion.
    """

    track: PoseTrack
    estimate: MotionEstimate


class SourceMotionJob(ThreadJob[SourceMotion]):
    """Pose tracking then motion estimation, as steps.

    Args:
        footage: the imported footage.
        model: the body model.
        shape: (6,) float body shape β of the source actor (the start of the shape fit when ``fit_shape``).
        pose_model: BlazePose landmark variant: "lite", "full" or "heavy".
        pin: the person to follow (a ``Pin``, or (frame from 0, x, y) in image pixels); None follows the
            most persistent large person.
        fit_shape: estimate one shape for the clip from the track instead of using ``shape`` as given (the
            operator does so when no height is entered).
    """

    def __init__(
        self,
        footage: FootageRef,
        model: MakeHumanBody,
        shape: npt.ArrayLike,
        pose_model: str = "full",
        pin: Pin | Sequence[float] | None = None,
        fit_shape: bool = False,
    ) -> None:
        super().__init__()
        self.footage = footage
        self.model = model
        self.pin = pin
        self.shape: FloatArray = np.asarray(shape, dtype=np.float64)
        self.fit_shape = bool(fit_shape)
        self.shape_estimate: ShapeEstimate | None = None
        self.pose_model = pose_model
        self.timings: dict[str, float] = {}

    def _pose_track(self) -> PoseTrack | None:
        def progress(frac: float) -> None:
            self.progress = 0.7 * frac

        f = self.footage
        return pose_track(f.frames_dir, f.n_frames, f.hash, f.fps, self.pose_model, pin=self.pin,
                          progress=progress, cancelled=self.cancelled)  # fmt: skip

    def steps(self) -> Iterator[float]:
        """Run, yielding after the tracking and at the end; sets :attr:`result` (nothing when cancelled)."""
        t0 = time.perf_counter()
        self.stage = "tracking the person"
        track = self._pose_track()
        yield self.progress
        if track is None:
            return
        t1 = time.perf_counter()
        self.stage = "fitting the motion"
        if self.fit_shape:
            self.shape_estimate = estimate_shape(
                self.model, track.world, track.visibility, ~track.lost, shape0=self.shape
            )
            self.shape = self.shape_estimate.shape
        rest = self.model.rest(self.shape)
        corr = makehuman_correspondence(self.model, rest)
        obs = Observations(keypoints=track.keypoints_2d, visibility=track.visibility, world=track.world,
                           valid=~track.lost, fps=self.footage.fps)  # fmt: skip
        k = K_from_focal(self.footage.width, self.footage.height, self.footage.focal_mm)
        est = estimate_motion(obs, corr, rest, k, EstimateSettings())
        self.progress = 1.0
        self.timings = {"pose_s": t1 - t0, "fit_s": time.perf_counter() - t1}
        self.result = SourceMotion(track, est)
        yield self.progress

    def run_in_thread(self, name: str = "doasido-source-motion") -> threading.Thread:
        """Start :meth:`steps` in a daemon thread named ``name``; errors land in :attr:`error`."""
        return super().run_in_thread(name)
