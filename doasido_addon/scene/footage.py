"""Scene set-up from imported source footage (:class:`solvers.io.video.FootageInfo`).

The scene gets the footage's frame rate (``render.fps / render.fps_base``, e.g. 30 / 1.001 for 29.97),
frame range 1..N, render resolution = video resolution at 100 %, and a camera "Source Camera" whose
intrinsics are :func:`solvers.io.video.K_from_focal` (lens = the 35 mm-equivalent focal length, a 36 mm
sensor on the image's long side, ``sensor_fit`` HORIZONTAL or VERTICAL by aspect, zero shift). The
decoded JPEG sequence is the camera's background image (scene frame *f* shows file *f*; after the last
frame it holds the last one) and a MovieClip (``scene.active_clip``, for Blender's tracker).

A new Source Camera stands at (0, -4, 1) m looking along +Y (towards a body at the origin, which faces
−Y); on re-import the existing one keeps its transform and gets new camera data. Everything is built
first and committed last: on failure the datablocks created so far are removed and the scene is
unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import bpy

from ...solvers.errors import FootageError
from ...solvers.io.video import FootageInfo, blender_camera_settings, blender_fps

CAMERA_NAME = "Source Camera"
#: Where a new Source Camera is placed: metres, world Z up; looking along +Y.
CAMERA_LOCATION = (0.0, -4.0, 1.0)
CAMERA_ROTATION = (math.pi / 2, 0.0, 0.0)


@dataclass(frozen=True)
class FootageObjects:
    """What :func:`setup_scene` made or reused."""

    camera: bpy.types.Object
    image: bpy.types.Image
    clip: bpy.types.MovieClip


def source_camera(scene):
    """The scene's Source Camera object (a camera linked to ``scene``), or None."""
    ob = scene.doasido.source_camera
    if ob is None or ob.type != "CAMERA" or scene.objects.get(ob.name) is None:
        return None
    return ob


def apply_focal_length(scene):
    """Copy ``Scene.doasido.source_focal_mm`` into the Source Camera's lens (the property's update)."""
    ob = source_camera(scene)
    if ob is not None:
        ob.data.lens = scene.doasido.source_focal_mm


def _configure_camera_data(cam, info, focal_mm):
    s = blender_camera_settings(info.width, info.height, focal_mm)
    cam.lens_unit = "MILLIMETERS"
    cam.lens = s.lens
    cam.sensor_width = s.sensor_width
    cam.sensor_height = s.sensor_height
    cam.sensor_fit = s.sensor_fit
    cam.shift_x = s.shift_x
    cam.shift_y = s.shift_y
    cam.show_background_images = True


def _add_background(cam, image, n_frames):
    bg = cam.background_images.new()
    bg.source = "IMAGE"
    bg.image = image
    bg.image_user.frame_start = 1
    bg.image_user.frame_duration = n_frames
    bg.image_user.frame_offset = 0
    bg.image_user.use_auto_refresh = True
    bg.image_user.use_cyclic = False
    bg.display_depth = "BACK"
    bg.frame_method = "FIT"
    bg.alpha = 1.0
    return bg


def _load_new(collection, path):
    """``collection.load(path, check_existing=True)``; also says whether the datablock is new."""
    before = set(collection)
    try:
        idb = collection.load(str(path), check_existing=True)
    except RuntimeError as err:
        raise FootageError(
            f"cannot load the decoded frames {path}: {err}; delete the folder and import again"
        ) from None
    return idb, idb not in before


def setup_scene(scene, info: FootageInfo, *, focal_mm: float | None = None) -> FootageObjects:
    """Set up ``scene`` for the footage: rate, range, resolution, Source Camera, background, MovieClip.

    Args:
        scene: the ``bpy.types.Scene``.
        info: the imported footage.
        focal_mm: 35 mm-equivalent focal length; None for :data:`solvers.io.video.DEFAULT_FOCAL_MM`.

    Returns:
        The camera object, the image sequence and the movie clip.

    Raises:
        FootageError: the cached frames cannot be loaded (the scene is left unchanged).
    """
    if not info.first_frame.is_file():
        raise FootageError(f"decoded frames missing at {info.frames_dir}: import the video again")
    created: list = []
    try:
        image, new = _load_new(bpy.data.images, info.first_frame)
        if new:
            created.append(image)
            image.name = info.path.name
        image.source = "SEQUENCE"
        clip, new = _load_new(bpy.data.movieclips, info.first_frame)
        if new:
            created.append(clip)
            clip.name = info.path.name
        clip.frame_start = 1
        clip.frame_offset = 0
        if clip.frame_duration != info.n_frames or tuple(clip.size) != (info.width, info.height):
            raise FootageError(
                f"the frame cache {info.frames_dir} holds {clip.frame_duration} frames of "
                f"{clip.size[0]}x{clip.size[1]}, expected {info.n_frames} of {info.width}x{info.height}: "
                "delete the folder and import again"
            )
        cam = bpy.data.cameras.new(CAMERA_NAME)
        created.append(cam)
        _configure_camera_data(cam, info, focal_mm)
        _add_background(cam, image, info.n_frames)
        ob = source_camera(scene)
        if ob is None:
            ob = bpy.data.objects.new(CAMERA_NAME, cam)
            created.append(ob)
            ob.location = CAMERA_LOCATION
            ob.rotation_euler = CAMERA_ROTATION
            scene.collection.objects.link(ob)
    except BaseException:
        for idb in reversed(created):
            _remove(idb)
        raise
    # Commit: from here on nothing is expected to fail.
    if ob.data is not cam:
        old = ob.data
        ob.data = cam
        if old is not None and old.users == 0:
            bpy.data.cameras.remove(old)
    fps, fps_base = blender_fps(info.fps)
    r = scene.render
    r.fps = fps
    r.fps_base = fps_base
    r.resolution_x = info.width
    r.resolution_y = info.height
    r.resolution_percentage = 100
    r.pixel_aspect_x = r.pixel_aspect_y = 1.0
    scene.frame_start = 1
    scene.frame_end = info.n_frames
    scene.frame_current = 1
    scene.camera = ob
    scene.active_clip = clip
    d = scene.doasido
    d.source_camera = ob
    d.source_path = str(info.path)
    d.source_hash = info.hash
    d.source_frames_dir = str(info.frames_dir)
    d.source_fps = info.fps
    d.source_frames = info.n_frames
    d.source_width = info.width
    d.source_height = info.height
    d.source_focal_mm = cam.lens  # the update callback sets the same lens again
    d.source_status = "; ".join(info.warnings)
    return FootageObjects(camera=ob, image=image, clip=clip)


def _remove(idb):
    for kind, coll in (
        (bpy.types.Object, bpy.data.objects),
        (bpy.types.Camera, bpy.data.cameras),
        (bpy.types.Image, bpy.data.images),
        (bpy.types.MovieClip, bpy.data.movieclips),
    ):
        if isinstance(idb, kind):
            coll.remove(idb)
            return
