"""Estimate the source motion from the imported footage and key it on a "Source" body.

The numerical work (pose tracking, eq. 1 fit, eq. 3 smoothing) is :class:`SourceMotionJob`, which
touches no bpy and can run in a worker thread; :func:`apply_estimate` then builds the Blender side on
the main thread: a Source body whose armature carries ``T_world_from_fit`` (so its root motion plays
in the world, Z up, floor at z = 0), and the Source Camera moved to ``T_world_from_cam``.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np
from mathutils import Matrix

from ...solvers.errors import FootageError, SceneError
from . import body

#: OpenCV camera axes (x right, y down, z forward) -> Blender camera axes (x right, y up, looking down -Z).
_CV_TO_BLENDER_CAMERA = np.diag([1.0, -1.0, -1.0, 1.0])
POSE_CACHE_VERSION = 1


@dataclass(frozen=True)
class FootageRef:
    """The imported footage as Scene.doasido records it."""

    frames_dir: Path
    n_frames: int
    width: int
    height: int
    fps: float
    focal_mm: float
    hash: str

    @staticmethod
    def from_scene(scene):
        """Read it from ``scene.doasido``.

        Raises:
            SceneError: no footage was imported, or its cached frames are gone.
        """
        d = scene.doasido
        if d.source_frames < 2 or not d.source_frames_dir:
            raise SceneError("import a source video first (Source › Import Source Video)")
        ref = FootageRef(
            Path(d.source_frames_dir), d.source_frames, d.source_width, d.source_height, d.source_fps,
            d.source_focal_mm, d.source_hash,
        )  # fmt: skip
        if not ref.frames_dir.is_dir():
            raise FootageError(f"the decoded frames at {ref.frames_dir} are gone: import the video again")
        return ref


def read_frames(frames_dir, n_frames, cancelled=None, indices=None):
    """Yield the cached JPEG frames (BGR uint8) 1..n, or only the 0-based ``indices``; stop when cancelled.

    Raises:
        FootageError: a frame is unreadable (the cache was damaged: import again).
    """
    import cv2

    from ...solvers.io.video import frame_name

    for i in range(n_frames) if indices is None else indices:
        if cancelled is not None and cancelled.is_set():
            return
        img = cv2.imread(str(Path(frames_dir) / frame_name(int(i) + 1)), cv2.IMREAD_COLOR)
        if img is None:
            raise FootageError(f"frame {int(i) + 1} of {frames_dir} is unreadable: import the video again")
        yield img


def pose_cache_key(footage_hash, pose_model, pin=None):
    """The pose cache's key: footage, model variant, pin, and the tracker's code and model files.

    Args:
        footage_hash: what identifies the frames (the footage's content hash, or a bench's file stamp).
        pose_model: a ``solvers.source.blazepose.VARIANTS`` name ("lite", "full", "heavy", "full_flip", ...).
        pin: the pin (see :func:`pose_track`), or None.
    """
    from ...solvers.io.cache_key import code_digest, file_digest, library_versions, stable_digest
    from ...solvers.source.blazepose import split_variant
    from ...solvers.source.pose_models import model_path
    from ...solvers.source.tracking import pin_tag

    libraries = library_versions("onnxruntime", "opencv-contrib-python-headless")
    landmark = f"pose_landmark_{split_variant(pose_model)[0]}"
    models = [file_digest(model_path(n)) for n in ("pose_detection", landmark)]
    code = stable_digest(code_digest("solvers/source/pose_video.py"), libraries, models)[:16]
    return f"{footage_hash}:{pose_model}:{pin_tag(pin)}:v{POSE_CACHE_VERSION}:{code}"


def pose_track(frames_dir, n_frames, footage_hash, fps, pose_model="full", *, pin=None, progress=None,
               cancelled=None):  # fmt: skip
    """The tracked person's BlazePose results for decoded footage, from the pose cache or computed (no bpy).

    Args:
        frames_dir: the footage cache folder.
        n_frames: frames in it.
        footage_hash: the footage's content hash (the cache key).
        fps: frame rate.
        pose_model: "lite", "full" or "heavy".
        pin: the person to follow: a ``solvers.source.tracking.Pin`` (a point or a box, image pixels, at a
            frame from 0), a ``(frame from 0, x, y)`` tuple, or None (the most persistent large person).
        progress: callable(fraction in [0, 1]) or None.
        cancelled: threading.Event or None; when set, returns None.

    Returns:
        solvers.source.pose_video.PoseTrack, or None when cancelled.
    """
    from ...solvers.body.assets import cache_dir
    from ...solvers.source.blazepose import BlazePose
    from ...solvers.source.pose_video import PoseVideoJob, load_pose_track, prefetch
    from ...solvers.source.tracking import as_pin, pin_tag

    pinned = as_pin(pin)
    key = pose_cache_key(footage_hash, pose_model, pinned)
    name = f"{footage_hash[:32]}-{pose_model}-{pin_tag(pinned)}-v{POSE_CACHE_VERSION}.npz"
    path = cache_dir() / "pose" / name
    track = load_pose_track(path, key) if path.is_file() else None
    if track is not None:
        return track
    model = BlazePose.from_models(pose_model)
    frames = prefetch(read_frames(frames_dir, n_frames, cancelled))
    job = PoseVideoJob(frames, model, fps=fps, cache_key=key, pin=pinned)
    for step in job.steps():
        if progress is not None:
            progress(step.frames_read / n_frames)
        if cancelled is not None and cancelled.is_set():
            return None
    track = job.result()
    track.save(path)
    return track


class SourceMotionJob:
    """Pose tracking then motion estimation, as steps (no bpy: safe in a worker thread).

    Args:
        footage: the imported footage.
        shape: (6,) body shape of the source actor (the start of the shape fit when ``fit_shape``).
        pose_model: BlazePose landmark variant: "lite", "full" or "heavy".
        pin: (frame index from 0, x, y) with x, y in image pixels: follow the person under that point;
            None follows the most persistent large person.
        fit_shape: estimate one shape for the clip from the track (``solvers.source.shape_estimation``)
        instead
            of using ``shape`` as given (the operator does so when no height is entered).
    """

    def __init__(self, footage: FootageRef, shape, pose_model: str = "full", pin=None, fit_shape=False):
        self.footage = footage
        self.pin = pin
        self.shape = np.asarray(shape, dtype=np.float64)
        self.fit_shape = bool(fit_shape)
        self.shape_estimate = None
        self.pose_model = pose_model
        self.progress = 0.0
        self.stage = "starting"
        self.cancelled = threading.Event()
        self.result = None
        self.error: Exception | None = None
        self.timings: dict[str, float] = {}

    def _pose_track(self):
        def progress(frac):
            self.progress = 0.7 * frac

        return pose_track(
            self.footage.frames_dir, self.footage.n_frames, self.footage.hash, self.footage.fps,
            self.pose_model, pin=self.pin, progress=progress, cancelled=self.cancelled,
        )  # fmt: skip

    def steps(self):
        """Run, yielding after each frame / window; sets :attr:`result` (or stops early when cancelled)."""
        from ...solvers.body.landmarks import makehuman_correspondence
        from ...solvers.io.video import K_from_focal
        from ...solvers.source.motion_estimation import EstimateSettings, Observations, estimate_motion

        t0 = time.perf_counter()
        self.stage = "tracking the person"
        track = self._pose_track()
        yield self.progress
        if track is None:
            return
        t1 = time.perf_counter()
        self.stage = "fitting the motion"
        model = body.get_model()
        if self.fit_shape:
            from ...solvers.source.shape_estimation import estimate_shape

            self.shape_estimate = estimate_shape(
                model, track.world, track.visibility, ~track.lost, shape0=self.shape
            )
            self.shape = self.shape_estimate.shape
        rest = model.rest(self.shape)
        corr = makehuman_correspondence(model, rest)
        obs = Observations(
            keypoints=track.keypoints_2d, visibility=track.visibility, world=track.world,
            valid=~track.lost, fps=self.footage.fps,
        )  # fmt: skip
        k = K_from_focal(self.footage.width, self.footage.height, self.footage.focal_mm)
        est = estimate_motion(obs, corr, rest, k, EstimateSettings())
        self.progress = 1.0
        self.timings = {"pose_s": t1 - t0, "fit_s": time.perf_counter() - t1}
        self.result = (track, est)
        yield self.progress

    def run_in_thread(self):
        """Start :meth:`steps` in a daemon thread; errors land in :attr:`error`."""
        return run_steps_in_thread(self, "doasido-source-motion")


def run_steps_in_thread(job, name):
    """Drain ``job.steps()`` in a daemon thread until done or cancelled; errors go to ``job.error``."""

    def work():
        try:
            for _ in job.steps():
                if job.cancelled.is_set():
                    return
        except Exception as err:  # handed to the main thread, which reports or re-raises it
            job.error = err

    thread = threading.Thread(target=work, name=name, daemon=True)
    thread.start()
    return thread


def apply_estimate(context, job: SourceMotionJob):
    """Build the Source body from a finished job: keyed motion, world placement, camera.

    Returns:
        (armature object, summary string).
    """
    track, est = job.result
    rms = float(np.median([w.reprojection_rms_px for w in est.windows]))
    fitted = job.shape_estimate
    size = f"height {fitted.height_m:.2f} m (estimated), " if fitted is not None else ""
    summary = (
        f"Source motion: {est.pose.shape[0]} frames, {int(np.sum(~track.lost))} tracked, {size}"
        f"reprojection {rms:.1f} px (median window), "
        f"jitter {est.jitter_before:.2f} -> {est.jitter_after:.2f} m/s², "
        f"pose {job.timings.get('pose_s', 0):.1f} s, fit {job.timings.get('fit_s', 0):.1f} s"
    )
    arm = apply_source_motion(
        context, job.shape, est.pose, est.trans, job.footage.fps, est.T_world_from_fit, est.T_world_from_cam,
        summary,
    )  # fmt: skip
    arm["doasido_footage_hash"] = job.footage.hash  # Run All keeps this Source for the same footage
    return arm, summary


def apply_source_motion(context, shape, pose, trans, fps, T_world_from_fit, T_world_from_cam, summary=""):  # noqa: N803
    """Build (or replace) the "Source" body keyed with a motion, and move the Source Camera (main thread).

    Args:
        context: Blender context.
        shape: (6,) body shape β.
        pose: (F, 24, 3) radians, keyed from scene frame 1.
        trans: (F, 3) metres, fit frame: root translation.
        fps: frames per second.
        T_world_from_fit: (4, 4) the armature's object transform (world Z up, floor z = 0).
        T_world_from_cam: (4, 4) the OpenCV camera frame in the world (the Source Camera's placement).
        summary: the status line stored on the body.

    Returns:
        The armature object. On failure the scene keeps its earlier Source body.
    """
    from ...solvers.body.poses import Motion

    scene = context.scene
    old = bpy.data.objects.get("Source")
    if old is not None and old.doasido.role == "BODY":
        body.remove_body(old)
    objs = body.add_body(context, shape, name="Source", color=(0.35, 0.55, 0.85))
    arm = objs.armature
    try:
        arm.matrix_world = Matrix(np.asarray(T_world_from_fit).tolist())
        body.apply_motion(arm, Motion(pose, trans, fps), frame_start=1, action_name="Source motion")
        cam = scene.doasido.source_camera
        if cam is not None:
            cam.matrix_world = Matrix((np.asarray(T_world_from_cam) @ _CV_TO_BLENDER_CAMERA).tolist())
    except BaseException:
        body.remove_body(arm)
        raise
    arm.doasido.status = summary
    return arm


def lost_frame_ranges(lost) -> str:
    """'12-20, 31' style list of the 1-based scene frames where the person was lost ('' if none)."""
    idx = np.flatnonzero(np.asarray(lost, dtype=bool)) + 1
    if idx.size == 0:
        return ""
    runs, start, prev = [], idx[0], idx[0]
    for i in idx[1:]:
        if i != prev + 1:
            runs.append(f"{start}-{prev}" if prev > start else f"{start}")
            start = i
        prev = i
    runs.append(f"{start}-{prev}" if prev > start else f"{start}")
    return ", ".join(runs)
