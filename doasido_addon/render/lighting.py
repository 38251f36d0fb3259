"""The plate's lighting, estimated and put in the scene: a shadow-catcher floor, a sun, a world (issue #6 §2).

``solvers.plate.lighting.estimate_lighting`` (no bpy) reads a plate's global light;
:func:`add_shadow_catcher` and :func:`apply_lighting` build the scene objects that carry it. The
datablocks this module and :mod:`.composite_nodes` make are marked with the ID property ``OWNER_KEY``
(value = their role), so a re-run finds and updates them (:func:`owned`). The pipeline's order of
calls is in :mod:`.composite`.

Conventions: world Z up, metres. Camera frame = Blender's: x right, y up, +z towards the viewer (the
camera looks along −z). Colours: ``*_rgb`` arrays of plates are sRGB-encoded (what a PNG/JPEG holds);
lighting quantities are linear Rec.709 (Blender's scene-linear space), luminance
``Y = 0.2126 R + 0.7152 G + 0.0722 B``.

Verified on bpy 5.0.1: ``Object.is_shadow_catcher`` is the Cycles shadow-catcher flag (how its shadow
reaches the composite: :mod:`.composite_nodes`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import bpy
import numpy as np
from mathutils import Matrix, Vector

from ...solvers.errors import SceneError
from ...solvers.plate.lighting import LightingEstimate

#: ID-property key marking the datablocks doasido's compositing owns (value = their role).
OWNER_KEY = "doasido_composite"
FLOOR_NAME = "doasido shadow catcher"
SUN_NAME = "doasido plate sun"
WORLD_NAME = "doasido plate world"

#: Sun elevations apply_lighting allows, degrees above the floor (a catcher needs a light above it).
SUN_ELEVATION_RANGE = (15.0, 75.0)


def owned(collection, role):
    """The datablock of ``collection`` marked ``OWNER_KEY = role`` by this module family, or None."""
    for idb in collection:
        if idb.get(OWNER_KEY) == role:
            return idb
    return None


def scene_camera(scene, camera):
    """``camera``, else the scene's camera.

    Raises:
        SceneError: neither is a camera.
    """
    cam = camera or scene.camera
    if cam is None or cam.type != "CAMERA":
        raise SceneError("the scene has no camera: import footage (Source Camera) or set scene.camera")
    return cam


def camera_floor_rect(scene, camera=None, *, max_distance=50.0):
    """XY rectangle of the floor z = 0 that the camera sees: ((2,) min, (2,) max), metres, world.

    Frame-corner rays that miss the floor (at or above the horizon) count up to ``max_distance``.
    """
    cam = scene_camera(scene, camera)
    world_from_cam = cam.matrix_world
    origin = world_from_cam.translation
    corners = [world_from_cam @ Vector(p) for p in cam.data.view_frame(scene=scene)]
    pts = [Vector((origin.x, origin.y))]
    for p in corners:
        d = (p - origin).normalized()
        t = -origin.z / d.z if d.z < -1e-6 else max_distance
        t = min(max(t, 0.0), max_distance)
        q = origin + d * t
        pts.append(Vector((q.x, q.y)))
    xy = np.array([list(p) for p in pts])
    return xy.min(axis=0), xy.max(axis=0)


def add_shadow_catcher(scene, camera=None, *, max_distance=50.0, margin=1.0, albedo=0.18):
    """A floor quad at z = 0 covering the camera's view, marked as a Cycles shadow catcher.

    Re-running resizes the same object. Its material (diffuse grey ``albedo``) only matters for the
    light it bounces onto the body; the catcher itself is never drawn, only the shadows on it.

    Returns:
        The floor object.

    Raises:
        SceneError: no camera.
    """
    lo, hi = camera_floor_rect(scene, camera, max_distance=max_distance)
    lo, hi = lo - margin, hi + margin
    me = bpy.data.meshes.new(FLOOR_NAME)
    me.from_pydata(
        [(lo[0], lo[1], 0.0), (hi[0], lo[1], 0.0), (hi[0], hi[1], 0.0), (lo[0], hi[1], 0.0)],
        [],
        [(0, 1, 2, 3)],
    )
    mat = owned(bpy.data.materials, "floor") or bpy.data.materials.new(FLOOR_NAME)
    mat[OWNER_KEY] = "floor"
    bsdf = mat.node_tree.nodes.get("Principled BSDF") if mat.node_tree else None
    if bsdf is not None:
        bsdf.inputs["Base Color"].default_value = (albedo, albedo, albedo, 1.0)
        bsdf.inputs["Roughness"].default_value = 1.0
    me.materials.append(mat)
    ob = owned(bpy.data.objects, "floor")
    if ob is None:
        ob = bpy.data.objects.new(FLOOR_NAME, me)
        ob[OWNER_KEY] = "floor"
    else:
        old = ob.data
        ob.data = me
        if old is not None and old.users == 0:
            bpy.data.meshes.remove(old)
    if scene.objects.get(ob.name) is None:
        scene.collection.objects.link(ob)
    ob.matrix_world = Matrix.Identity(4)
    ob.is_shadow_catcher = True
    return ob


@dataclass(frozen=True)
class LightingObjects:
    """What :func:`apply_lighting` made or updated."""

    sun: bpy.types.Object
    world: bpy.types.World
    sun_elevation_deg: float


def sun_direction_world(est: LightingEstimate, camera):
    """(3,) unit vector towards the estimated light, world frame, elevation clamped to SUN_ELEVATION_RANGE."""
    rot_world_from_cam = np.array(camera.matrix_world.to_3x3().normalized())
    d = rot_world_from_cam @ np.asarray(est.sun_direction_cam, dtype=np.float64)
    horiz = float(np.hypot(d[0], d[1]))
    elev = math.degrees(math.atan2(d[2], horiz))
    lo, hi = SUN_ELEVATION_RANGE
    elev_c = min(max(elev, lo), hi)
    if horiz < 1e-9:  # straight up or down: put it behind the camera
        az = np.array(camera.matrix_world.to_3x3().col[2])[:2]
        az = az / max(np.linalg.norm(az), 1e-9) if np.linalg.norm(az) > 1e-9 else np.array([0.0, -1.0])
    else:
        az = d[:2] / horiz
    e = math.radians(elev_c)
    return np.array([az[0] * math.cos(e), az[1] * math.cos(e), math.sin(e)])


def apply_lighting(scene, est: LightingEstimate, camera=None, *, sun_angle_deg=3.0) -> LightingObjects:
    """Light the scene as estimated: a world of uniform colour/strength and one sun.

    World Background = ``illuminant_rgb`` (scaled to max 1) × strength ``ambient`` (× the scale); sun
    colour likewise with strength ``sun_strength``, pointing from :func:`sun_direction_world`.
    Re-running updates the same world and sun. Other lights in the scene are left alone (they add up).

    Raises:
        SceneError: no camera.
    """
    cam = scene_camera(scene, camera)
    illum = np.asarray(est.illuminant_rgb, dtype=np.float64)
    scale = float(illum.max())
    col = tuple(float(x) for x in illum / scale)
    world = owned(bpy.data.worlds, "world") or bpy.data.worlds.new(WORLD_NAME)
    world[OWNER_KEY] = "world"
    world.color = col
    bg = world.node_tree.nodes.get("Background") if world.node_tree else None
    if bg is None:
        raise SceneError(f"world '{world.name}' has no Background node: delete it and run again")
    bg.inputs["Color"].default_value = (*col, 1.0)
    bg.inputs["Strength"].default_value = float(est.ambient) * scale
    scene.world = world

    sun = owned(bpy.data.objects, "sun")
    if sun is None:
        sun = bpy.data.objects.new(SUN_NAME, bpy.data.lights.new(SUN_NAME, "SUN"))
        sun[OWNER_KEY] = "sun"
    if scene.objects.get(sun.name) is None:
        scene.collection.objects.link(sun)
    sun.data.color = col
    sun.data.energy = float(est.sun_strength) * scale
    sun.data.angle = math.radians(sun_angle_deg)
    to_light = Vector(sun_direction_world(est, cam))
    sun.rotation_mode = "QUATERNION"
    sun.rotation_quaternion = to_light.to_track_quat("Z", "Y")  # a sun shines along its −Z
    sun.location = cam.matrix_world.translation + to_light * 3.0
    elev = math.degrees(math.asin(max(-1.0, min(1.0, to_light.z))))
    return LightingObjects(sun=sun, world=world, sun_elevation_deg=elev)
