"""The tracked person of decoded footage: BlazePose over the footage cache, through the pose cache.

:func:`pose_track` runs the project's video pose pass (``solvers.source.pose_video``) on the frames of
the footage cache, or reads its earlier result from the pose cache (``cache_dir()/pose``), keyed by
:func:`pose_cache_key`: the footage, the landmark model, the pin, the pose pass's code and model files
and the decoding and inference libraries. Frames: 0-based here; the cache's files are 1-based.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Iterable, Sequence

import numpy as np
import numpy.typing as npt

from ..body.assets import cache_dir
from ..io.cache_key import code_digest, file_digest, library_versions, stable_digest
from ..source.blazepose import BlazePose, split_variant
from ..source.pose_models import model_path
from ..source.pose_video import PoseTrack, PoseVideoJob, load_pose_track, read_ahead
from ..source.tracking import Pin, as_pin, pin_tag
from .jobs import read_frames

#: Bump when a pose track's meaning changes without a change in the pose pass's code or models.
POSE_CACHE_VERSION = 1


def pose_cache_key(footage_hash: str, pose_model: str, pin: Pin | Sequence[float] | None = None) -> str:
    """The pose cache's key: footage, model variant, pin, and the tracker's code and model files.

    Args:
        footage_hash: what identifies the frames (the footage's content hash, or a bench's file stamp).
        pose_model: a ``solvers.source.blazepose.VARIANTS`` name ("lite", "full", "heavy", "full_flip", ...).
        pin: the pin (see :func:`pose_track`), or None.
    """
    libraries = library_versions("onnxruntime", "opencv-contrib-python-headless")
    landmark = f"pose_landmark_{split_variant(pose_model)[0]}"
    models = [file_digest(model_path(n)) for n in ("pose_detection", landmark)]
    code = stable_digest(code_digest("solvers/source/pose_video.py"), libraries, models)[:16]
    return f"{footage_hash}:{pose_model}:{pin_tag(pin)}:v{POSE_CACHE_VERSION}:{code}"


def pose_track(
    frames_dir: str | os.PathLike[str],
    n_frames: int,
    footage_hash: str,
    fps: float,
    pose_model: str = "full",
    *,
    pin: Pin | Sequence[float] | None = None,
    progress: Callable[[float], None] | None = None,
    cancelled: threading.Event | None = None,
) -> PoseTrack | None:
    """The tracked person's BlazePose results for decoded footage, from the pose cache or computed.

    Args:
        frames_dir: the footage cache folder (a ``str`` or ``Path``).
        n_frames: frames in it.
        footage_hash: the footage's content hash (the cache key).
        fps: frame rate, frames per second.
        pose_model: "lite", "full" or "heavy" (or another ``VARIANTS`` name).
        pin: the person to follow: a ``solvers.source.tracking.Pin`` (a point or a box, image pixels, at a
            frame from 0), a ``(frame from 0, x, y)`` tuple, or None (the most persistent large person).
        progress: callable(fraction in [0, 1]) or None.
        cancelled: set to stop; the function then returns None.

    Returns:
        The track, or None when cancelled.
    """
    pinned = as_pin(pin)
    key = pose_cache_key(footage_hash, pose_model, pinned)
    name = f"{footage_hash[:32]}-{pose_model}-{pin_tag(pinned)}-v{POSE_CACHE_VERSION}.npz"
    path = cache_dir() / "pose" / name
    track = load_pose_track(path, key) if path.is_file() else None
    if track is not None:
        return track
    model = BlazePose.from_models(pose_model)
    frames = read_frames(frames_dir, n_frames, cancelled)
    track = run_pose_pass(
        frames,
        model,
        fps,
        cache_key=key,
        pin=pinned,
        n_frames=n_frames,
        progress=progress,
        cancelled=cancelled,
    )
    if track is not None:
        track.save(path)
    return track


def run_pose_pass(
    frames: Iterable[npt.NDArray[np.uint8]],
    model: BlazePose,
    fps: float,
    *,
    cache_key: str = "",
    pin: Pin | None = None,
    n_frames: int | None = None,
    progress: Callable[[float], None] | None = None,
    cancelled: threading.Event | None = None,
) -> PoseTrack | None:
    """The pose pass proper, as :func:`pose_track` runs it on a cache miss (and the pose speed bench).

    The frames are decoded and prepared ahead in a worker thread
    (:func:`solvers.source.pose_video.read_ahead`) while this thread runs the models.

    Args:
        frames: (H, W, 3) uint8 BGR images, all the same size (e.g. the footage cache's JPEGs).
        model: the BlazePose sessions.
        fps: frame rate, frames per second.
        cache_key: stored on the track.
        pin: the person to follow, or None.
        n_frames: frames expected, for ``progress`` (required with it).
        progress: callable(fraction in [0, 1]) or None.
        cancelled: set to stop; the function then returns None.

    Returns:
        The track, or None when cancelled.
    """
    job = PoseVideoJob(read_ahead(frames), model, fps=fps, cache_key=cache_key, pin=pin)
    for step in job.steps():
        if progress is not None and n_frames:
            progress(step.frames_read / n_frames)
        if cancelled is not None and cancelled.is_set():
            return None
    return job.result()
