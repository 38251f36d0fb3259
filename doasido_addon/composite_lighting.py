"""The plate's lighting, estimated and put in the scene: a shadow-catcher floor, a sun, a world (issue #6 §2).

:func:`estimate_lighting` (numpy only) reads a plate's global light; :func:`add_shadow_catcher` and
:func:`apply_lighting` build the scene objects that carry it. The datablocks this module and
:mod:`.composite_nodes` make are marked with the ID property ``OWNER_KEY`` (value = their role), so a
re-run finds and updates them (:func:`owned`). The pipeline's order of calls is in :mod:`.composite`.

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

from ..solvers.errors import SceneError, SolverInputError

#: ID-property key marking the datablocks doasido's compositing owns (value = their role).
OWNER_KEY = "doasido_composite"
FLOOR_NAME = "doasido shadow catcher"
SUN_NAME = "doasido plate sun"
WORLD_NAME = "doasido plate world"

#: Rec.709 / sRGB-primaries luminance weights for linear RGB.
LUMA = np.array([0.2126, 0.7152, 0.0722])
#: Sun elevations apply_lighting allows, degrees above the floor (a catcher needs a light above it).
SUN_ELEVATION_RANGE = (15.0, 75.0)
#: Camera-frame direction of the light when the plate shows no brightness gradient: above and in front.
DEFAULT_LIGHT_DIR_CAM = (0.0, 0.707106781, 0.707106781)
#: Angles between the view axis (towards the camera) and the estimated light that estimate_lighting allows.
OFF_AXIS_RANGE_DEG = (30.0, 75.0)
#: The darkest black lift estimate_lighting reports, linear (sRGB ≈ 0.13).
MAX_BLACK_LEVEL = 0.02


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


@dataclass(frozen=True)
class LightingEstimate:
    """Global lighting of a plate, as Blender light settings; see :func:`estimate_lighting`.

    Attributes:
        illuminant_rgb: (3,) float64, linear Rec.709, luminance 1: the light's colour (white balance).
        mean_luminance: plate mean luminance, linear (0..1).
        ambient: world background radiance (Background strength for the colour ``illuminant_rgb``).
        sun_strength: sun irradiance, W/m² (Blender's Sun "Strength"); 0 for a flat plate.
        sun_direction_cam: (3,) float64 unit vector towards the light, camera frame (x right, y up,
            +z towards the viewer).
        black_rgb: (3,) float64, linear: the plate's black lift (0.5th percentile, at most
            ``MAX_BLACK_LEVEL``); the compositor lifts the character's blacks to it.
        fit_r2: share of the plate's luminance variance the order-1 shading model explains (0..1).
        mean_albedo: the average scene reflectance assumed to turn brightness into light.
    """

    illuminant_rgb: np.ndarray
    mean_luminance: float
    ambient: float
    sun_strength: float
    sun_direction_cam: np.ndarray
    black_rgb: np.ndarray
    fit_r2: float
    mean_albedo: float


def srgb_to_linear(srgb):
    """sRGB-encoded values (any shape, float, 0..1) → linear (IEC 61966-2-1)."""
    s = np.asarray(srgb, dtype=np.float64)
    return np.where(s <= 0.04045, s / 12.92, ((s + 0.055) / 1.055) ** 2.4)


def _as_unit_srgb(plate_rgb):
    a = np.asarray(plate_rgb)
    if a.ndim == 3:
        a = a[None]
    if a.ndim != 4 or a.shape[-1] not in (3, 4) or a.shape[1] < 2 or a.shape[2] < 2:
        raise SolverInputError(
            f"plate_rgb has shape {np.shape(plate_rgb)}: pass (H, W, 3) or (N, H, W, 3) RGB, H and W ≥ 2"
        )
    a = a[..., :3]
    if a.dtype == np.uint8:
        return a.astype(np.float64) / 255.0
    if a.dtype == np.uint16:
        return a.astype(np.float64) / 65535.0
    if not np.issubdtype(a.dtype, np.floating):
        raise SolverInputError(f"plate_rgb dtype {a.dtype}: pass uint8, uint16 or float in 0..1")
    return np.clip(a.astype(np.float64), 0.0, 1.0)


def _block_mean(img, valid, max_side=64):
    """Average (N, H, W) values over blocks so the long side is ≤ max_side; also the valid share."""
    _n, h, w = img.shape
    k = max(1, math.ceil(max(h, w) / max_side))
    hh, ww = (h // k) * k, (w // k) * k
    v = valid[:, :hh, :ww].reshape(-1, hh // k, k, ww // k, k).astype(np.float64)
    x = (img[:, :hh, :ww] * valid[:, :hh, :ww]).reshape(-1, hh // k, k, ww // k, k)
    cnt = v.sum(axis=(0, 2, 4))
    tot = x.sum(axis=(0, 2, 4))
    return np.where(cnt > 0, tot / np.maximum(cnt, 1), 0.0), cnt, k


def estimate_lighting(plate_rgb, *, mean_albedo=0.18, clip_level=0.98, minkowski_p=6.0) -> LightingEstimate:
    """Estimate a plate's global light: colour, ambient level, one sun, black lift.

    What is estimated, and how (all of it a low-order guess from image statistics, no geometry):

    * **Colour** (white balance): shades-of-grey (Finlayson & Trezzi 2004), the per-channel Minkowski
      p-norm (p = 6) of the linear plate over unclipped pixels, scaled to luminance 1. Grey world is p = 1,
      max-RGB is p = ∞.
    * **Ambient and sun**: the plate's linear luminance is fitted with order-1 spherical harmonics,
      ``Y ≈ c0 + c·n``, where the normal proxy ``n = (u, v, 1)/|(u, v, 1)|`` treats pixel (u, v)
      (u right, v up, both in units of half the long side) as a surface facing the camera and tilted by
      its position in the frame — as if the plate were one big diffuse bowl. For a Lambertian world of
      mean albedo ρ lit by a uniform ambient radiance A and a sun of irradiance S from direction l,
      ``max(0, n·l) ≈ 1/4 + (n·l)/2`` gives ``c = ρ S/(2π) l`` and ``c0 = ρ (A + S/(4π))``, so
      ``S = 2π|c|/ρ``, ``A = (c0 − |c|/2)/ρ``, ``l = c/|c|``. The left/right and top/bottom brightness
      gradients set the light's side and height well; its towards-camera component does not (vignetting
      and the sRGB curve's bend read as front or back light), so the light is kept 30°–75° off the view
      axis on the camera's side (``OFF_AXIS_RANGE_DEG``; |c| grows to match when clamped): a light from
      behind the filmed surfaces would leave the character's camera side unlit. ``fit_r2`` says how
      much of the plate this explains — for real footage usually little, since albedo varies far more
      than light.
    * **Black lift**: the per-channel 0.5th percentile, capped at ``MAX_BLACK_LEVEL``.

    Not estimated: shadows' real direction, multiple lights, the sun's angular size, exposure changes
    over time (pass several frames to average them), tone curves.

    Args:
        plate_rgb: (H, W, 3) or (N, H, W, 3) sRGB-encoded plate frame(s), RGB order: uint8, uint16 or
            float 0..1 (an alpha channel is ignored).
        mean_albedo: assumed average reflectance of the filmed scene (0.18 = photographic mid grey).
        clip_level: sRGB level at or above which a pixel counts as clipped and is left out.
        minkowski_p: the shades-of-grey norm.

    Returns:
        The :class:`LightingEstimate`.

    Raises:
        SolverInputError: bad shape, dtype or parameter, or an all-black plate.
    """
    if not 0.0 < mean_albedo <= 1.0:
        raise SolverInputError(f"mean_albedo {mean_albedo}: use a reflectance in (0, 1]")
    if minkowski_p < 1.0:
        raise SolverInputError(f"minkowski_p {minkowski_p}: use 1 (grey world) or more")
    srgb = _as_unit_srgb(plate_rgb)
    lin = srgb_to_linear(srgb)  # (N, H, W, 3)
    valid = srgb.max(axis=-1) < clip_level
    if valid.mean() < 0.01:  # almost everything clipped: use it all rather than nothing
        valid = np.ones_like(valid)
    px = lin[valid]
    norm = np.mean(px**minkowski_p, axis=0) ** (1.0 / minkowski_p)
    if float(norm @ LUMA) <= 1e-6:
        raise SolverInputError("the plate is black: cannot estimate its lighting")
    illum = norm / float(norm @ LUMA)
    black = np.minimum(np.percentile(px, 0.5, axis=0), MAX_BLACK_LEVEL)
    y_full = lin @ LUMA  # (N, H, W)
    mean_y = float(y_full[valid].mean())

    y, cnt, _k = _block_mean(y_full, valid)
    hb, wb = y.shape
    half = max(hb, wb) / 2.0
    u = ((np.arange(wb) + 0.5) - wb / 2.0) / half
    v = (hb / 2.0 - (np.arange(hb) + 0.5)) / half
    uu, vv = np.meshgrid(u, v)
    rn = np.sqrt(uu**2 + vv**2 + 1.0)
    design = np.stack([np.ones_like(uu), uu / rn, vv / rn, 1.0 / rn], axis=-1).reshape(-1, 4)
    wts = np.sqrt(cnt.reshape(-1))
    coef, *_ = np.linalg.lstsq(design * wts[:, None], y.reshape(-1) * wts, rcond=None)
    resid = (design @ coef - y.reshape(-1)) * wts
    var = np.sum(wts**2 * (y.reshape(-1) - np.average(y.reshape(-1), weights=wts**2)) ** 2)
    r2 = 1.0 - float(resid @ resid) / var if var > 1e-12 else 1.0
    c0, c = float(coef[0]), coef[1:]
    in_plane = float(np.hypot(c[0], c[1]))
    if in_plane <= 1e-4 * max(abs(c0), 1e-6):
        direction = np.array(DEFAULT_LIGHT_DIR_CAM)
        mag = 0.0
    else:
        lo, hi = (math.radians(a) for a in OFF_AXIS_RANGE_DEG)
        off_axis = min(max(math.atan2(in_plane, c[2]), lo), hi)
        xy = c[:2] / in_plane
        direction = np.array([xy[0] * math.sin(off_axis), xy[1] * math.sin(off_axis), math.cos(off_axis)])
        mag = max(float(np.linalg.norm(c)), in_plane / math.sin(off_axis))
    sun = 2.0 * math.pi * mag / mean_albedo
    ambient = max((c0 - mag / 2.0) / mean_albedo, 0.05 * mean_y / mean_albedo)
    return LightingEstimate(
        illuminant_rgb=illum,
        mean_luminance=mean_y,
        ambient=float(ambient),
        sun_strength=float(sun),
        sun_direction_cam=direction,
        black_rgb=black,
        fit_r2=float(np.clip(r2, 0.0, 1.0)),
        mean_albedo=float(mean_albedo),
    )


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
