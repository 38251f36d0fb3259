"""Estimate the source motion from the imported footage and key it on a "Source" body.

The numerical work (pose tracking, eq. 1 fit, eq. 3 smoothing) is
``solvers.pipeline.source_motion.SourceMotionJob``, which touches no bpy and runs in a worker thread
(:func:`source_motion_job` makes one with the preferences' body model); :func:`apply_estimate` then
builds the Blender side on the main thread: a Source body whose armature carries ``T_world_from_fit``
(so its root motion plays in the world, Z up, floor at z = 0), and the Source Camera moved to
``T_world_from_cam``.
"""

from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np
from mathutils import Matrix

from ...solvers.errors import FootageError, SceneError
from . import body

#: OpenCV camera axes (x right, y down, z forward) -> Blender camera axes (x right, y up, looking down -Z).
_CV_TO_BLENDER_CAMERA = np.diag([1.0, -1.0, -1.0, 1.0])


def footage_from_scene(scene):
    """The imported footage recorded on ``scene.doasido``, as a ``solvers.pipeline.source_motion.FootageRef``.

    Raises:
        SceneError: no footage was imported.
        FootageError: its cached frames are gone.
    """
    from ...solvers.pipeline.source_motion import FootageRef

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


def source_motion_job(context, footage, shape, pose_model="full", pin=None, fit_shape=False):
    """A ``solvers.pipeline.source_motion.SourceMotionJob`` with the body model the preferences choose."""
    from ...solvers.pipeline import source_motion

    return source_motion.SourceMotionJob(footage, body.get_model(context), shape, pose_model, pin=pin,
                                         fit_shape=fit_shape)  # fmt: skip


def apply_estimate(context, job):
    """Build the Source body from a finished ``SourceMotionJob``: keyed motion, world placement, camera.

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
