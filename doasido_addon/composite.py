"""Render bodies over the source footage and composite them in Blender's compositor (issue #6 §2).

The pieces, in the order a pipeline calls them::

    setup_render(scene, resolution=(1280, 720))           # Cycles CPU, film transparent, Standard view
    est = estimate_lighting(plate_rgb)                     # numpy only: colour, ambient, sun, black level
    add_shadow_catcher(scene)                              # floor at z = 0 covering the camera's view
    apply_lighting(scene, est)                             # world colour/strength + a sun
    build_compositor(scene, first_png, n_frames, lighting=est)
    fit_render_border(scene, [body_mesh])                  # trace only around body + shadow, per frame
    render_video(scene, "out.mp4", png_dir="out_png")      # H.264 MP4 (+ PNG frames), atomically
    poisson_blend(plate_bgr, render_rgba)                  # optional post-pass, numpy/cv2 only

Conventions: world Z up, metres. Camera frame = Blender's: x right, y up, +z towards the viewer (the
camera looks along −z). Colours: ``*_rgb`` arrays of plates are sRGB-encoded (what a PNG/JPEG holds);
lighting quantities are linear Rec.709 (Blender's scene-linear space), luminance
``Y = 0.2126 R + 0.7152 G + 0.0722 B``.

Verified on bpy 5.0.1:

* ``Object.is_shadow_catcher`` is the Cycles shadow-catcher flag. With ``film_transparent`` and the view
  layer's ``cycles.use_pass_shadow_catcher`` **off**, the catcher's shadow is in the Combined pass as
  black with partial alpha (monochrome, "approximate"). With the pass **on**, Render Layers gets a
  "Shadow Catcher" output, a multiplicative ratio (1 = unshadowed, 0.37 in a sun shadow, > 1 where
  light bounces off the body onto the floor), and the shadow leaves the Combined alpha. ``shadow="pass"``
  (default) multiplies the plate by that pass clamped to ≤ 1; ``shadow="alpha"`` uses the Combined alpha.
* Compositor: ``CompositorNodeImage`` (``frame_start``/``frame_duration``/``frame_offset``/``use_cyclic``),
  ``CompositorNodeRLayers``, ``ShaderNodeMix`` (``blend_type`` MULTIPLY/DARKEN; there is no
  ``CompositorNodeMixRGB``), ``CompositorNodePremulKey`` (Type 'To Straight'), ``CompositorNodeColorBalance``
  (Type 'Offset/Power/Slope (ASC-CDL)'; inputs "Base Offset", "Color Offset", ... by identifier),
  ``CompositorNodeExposure``, ``CompositorNodeAlphaOver`` (Background, Foreground, Fac, Type, Straight Alpha),
  ``CompositorNodeScale`` (Type 'Render Size', Frame Type 'Stretch'), a ``NodeGroupOutput`` "Image" socket.
* Render border (``render.use_border``, ``use_crop_to_border = False``): Render Layers' Image is full
  size and transparent outside the border, but the Shadow Catcher pass is (0, 0, 0, 1) there, so the
  plate multiply is masked by a ``CompositorNodeBoxMask`` whose "Size" is relative to the image
  *width* on both axes.
* OpenImageDenoise runs on the CPU (``_cycles.with_openimagedenoise``); ``cycles.denoiser``
  'OPENIMAGEDENOISE', ``denoising_quality`` HIGH/BALANCED/FAST, ``denoising_prefilter`` NONE/FAST/ACCURATE.
* FFmpeg: ``image_settings.media_type = 'VIDEO'`` before ``file_format = 'FFMPEG'``; ``ffmpeg.format``
  'MPEG4', ``codec`` 'H264', ``constant_rate_factor`` 'HIGH', ``ffmpeg_preset`` 'GOOD',
  ``audio_codec`` 'NONE'.

The numerical helpers (``srgb_to_linear``, :func:`estimate_lighting`, :func:`poisson_blend`) use no bpy;
they should move to ``solvers/compositing.py`` (cv2 imported lazily, as in ``solvers/io/video.py``) once
this module settles.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import re
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np
from mathutils import Matrix, Vector

from ..solvers.errors import FootageError, OutputError, SceneError, SolverInputError
from .render import check_output

log = logging.getLogger(__name__)

#: ID-property key marking the datablocks this module owns (value = their role).
OWNER_KEY = "doasido_composite"
TREE_NAME = "doasido composite"
#: The Box Mask node that limits the shadow multiply to the rendered region.
REGION_NODE = "Rendered region"
FLOOR_NAME = "doasido shadow catcher"
SUN_NAME = "doasido plate sun"
WORLD_NAME = "doasido plate world"

#: Rec.709 / sRGB-primaries luminance weights for linear RGB.
LUMA = np.array([0.2126, 0.7152, 0.0722])
VIEW_TRANSFORMS = ("Standard", "AgX")
SHADOW_MODES = ("pass", "alpha")
DENOISE_QUALITIES = ("FAST", "BALANCED", "HIGH")
DENOISE_PREFILTERS = ("NONE", "FAST", "ACCURATE")
#: Sun elevations apply_lighting allows, degrees above the floor (a catcher needs a light above it).
SUN_ELEVATION_RANGE = (15.0, 75.0)
#: Camera-frame direction of the light when the plate shows no brightness gradient: above and in front.
DEFAULT_LIGHT_DIR_CAM = (0.0, 0.707106781, 0.707106781)
#: Angles between the view axis (towards the camera) and the estimated light that estimate_lighting allows.
OFF_AXIS_RANGE_DEG = (30.0, 75.0)
#: The darkest black lift estimate_lighting reports, linear (sRGB ≈ 0.13).
MAX_BLACK_LEVEL = 0.02


# ---------------------------------------------------------------------------------------------
# Render settings


def setup_render(
    scene,
    *,
    resolution=(1280, 720),
    samples=8,
    denoise=True,
    denoise_quality="FAST",
    adaptive_threshold=0.05,
    view_transform="Standard",
    max_bounces=4,
    persistent_data=True,
    seed=0,
    denoise_prefilter="FAST",
    threads=0,
):
    """Cycles CPU settings sized for speed, with a transparent film and plate-preserving colour.

    Light paths: ``max_bounces`` total, 2 diffuse, 1 glossy, 2 transmission, 0 volume, 4 transparent,
    no caustics, indirect clamp 10, glossy blur 1. Adaptive sampling stops pixels whose noise is under
    ``adaptive_threshold``. ``persistent_data`` keeps the BVH and shaders between the frames of an
    animation render (re-built only for what changed). Fixed ``seed``: the noise pattern does not crawl.

    The defaults (8 samples, OIDN FAST with the FAST prefilter, 4 bounces) are the fastest that keep the
    character clean, and are meant to be used with :func:`fit_render_border`'s per-frame borders (its
    default) and :func:`render_video`. Measured with ``bench/bench_render.py`` (1280x720, a textured
    body walking across a Sports2D plate, 8 frames; Cycles CPU on the shared 2-core VM; seconds per
    frame for render + composite + H.264 + PNG, first frame included; PSNR of the body-and-shadow region
    against 128 samples + OIDN HIGH):

    =====================================================  ============  ===========  ============  =========
    configuration (body 50 % / 30 % of the frame high)     wall s/frame  CPU s/frame  PSNR dB       load
    =====================================================  ============  ===========  ============  =========
    8 spp + OIDN FAST, per-frame border (19 % / 7 %)       1.74 / 0.82   3.2 / 1.4    38.3 / 36.7   1.5–1.7
    the same                                               2.73 / 0.81   2.7 / 1.4    38.3 / 36.7   2.9–3.3
    the same, whole frame (the old way)                    7.96 / 7.03   9.4 / 7.0    38.3 / 36.7   1.7–5.6
    the same, one border for the clip (66 % / 32 %)        4.88 / 1.51   6.8 / 2.8    38.3 / 36.7   2.6–3.7
    6 spp + OIDN FAST, per-frame border                    2.52 / 0.67   2.5 / 1.1    36.4 / 35.0   2.7–3.8
    12 spp + OIDN FAST, per-frame border                   4.21 / 0.95   4.2 / 1.2    39.9 / 38.2   4.0–4.4
    8 spp + OIDN BALANCED, per-frame border                3.65 / 2.21   3.6 / 1.6    38.9 / 37.1   4.2–4.7
    8 spp, no denoiser, per-frame border                   2.34 / 1.37   2.1 / 0.9    33.6 / 34.0   4.7–5.5
    8 spp + OIDN FAST, per-frame, compositor off (timing)  2.36 / 0.47   2.3 / 0.8    –             2.9–3.5
    =====================================================  ============  ===========  ============  =========

    "load" is the 1-minute load average during the run (other jobs shared the 2 cores), so wall times
    vary about ±50 % and CPU seconds about ±15 % between runs. A standing body (no walk, 50 %): 3.4 CPU-s,
    38.9 dB. Of the ≈ 3 CPU-s at 50 %: path tracing ≈ 2 (the shadow-catcher floor more than half of it),
    OIDN ≈ 0.7, the compositor + PNG ≈ 0.3–0.4 (a whole 720p frame whatever the border), the H.264 pass
    ≈ 0.1–0.2 s.
    No gain above the noise (±15 % at load 7) from fewer bounces (even 0), the light tree off, adaptive
    sampling off, no world importance map, a 1.0 px filter, or the prefilter NONE (38.2 dB); ``threads``
    stays "Auto" (2 here), a fixed count is for sharing the machine.

    Colour management: ``view_transform="Standard"`` (default) is the plain sRGB curve, so an sRGB plate
    read by the compositor (sRGB → linear) comes back out with its exact pixel values; the render is
    graded by the lighting estimate instead of a film curve. ``"AgX"`` gives a filmic roll-off of the
    character's highlights, but the view transform applies to the whole composite, so the plate's
    colours change too (measured: sRGB 250 → 195, (220, 128, 40) → (194, 124, 54)): use it only for a
    stylised look. Look None,
    exposure 0, gamma 1, display sRGB, dithering off (plate pixels pass through bit-exactly).

    Args:
        scene: the ``bpy.types.Scene``.
        resolution: (width, height) pixels, rendered at 100 %.
        samples: Cycles samples per pixel (the adaptive maximum).
        denoise: use OpenImageDenoise (CPU, albedo + normal guides, fast prefilter) if this build has it.
        denoise_quality: OIDN quality, "FAST", "BALANCED" or "HIGH".
        adaptive_threshold: Cycles adaptive-sampling noise threshold (0.01 = Blender's default, 0.1 = coarse).
        view_transform: "Standard" or "AgX".
        max_bounces: total light bounces.
        persistent_data: keep render data between frames.
        seed: Cycles sampling seed.
        denoise_prefilter: OIDN prefilter of the albedo/normal guides, "NONE", "FAST" or "ACCURATE".
        threads: render threads; 0 = one per core (Blender's "Auto-Detect").

    Returns:
        True if the denoiser is on.

    Raises:
        SolverInputError: an argument is out of range.
    """
    if view_transform not in VIEW_TRANSFORMS:
        raise SolverInputError(f"view_transform {view_transform!r}: use one of {', '.join(VIEW_TRANSFORMS)}")
    w, h = (int(v) for v in resolution)
    if w < 4 or h < 4:
        raise SolverInputError(f"resolution {w}x{h}: use at least 4x4 pixels")
    if int(samples) < 1:
        raise SolverInputError(f"samples {samples}: use 1 or more")
    if denoise_prefilter not in DENOISE_PREFILTERS:
        raise SolverInputError(
            f"denoise_prefilter {denoise_prefilter!r}: use one of {', '.join(DENOISE_PREFILTERS)}"
        )
    if int(threads) < 0:
        raise SolverInputError(f"threads {threads}: use 0 (all cores) or more")
    if denoise_quality not in DENOISE_QUALITIES:
        raise SolverInputError(
            f"denoise_quality {denoise_quality!r}: use one of {', '.join(DENOISE_QUALITIES)}"
        )
    r = scene.render
    r.engine = "CYCLES"
    r.resolution_x, r.resolution_y = w, h
    r.resolution_percentage = 100
    r.film_transparent = True
    r.use_persistent_data = bool(persistent_data)
    r.dither_intensity = 0.0
    r.threads_mode = "FIXED" if int(threads) > 0 else "AUTO"
    if int(threads) > 0:
        r.threads = int(threads)
    c = scene.cycles
    c.device = "CPU"
    c.samples = int(samples)
    c.use_adaptive_sampling = True
    c.adaptive_threshold = float(adaptive_threshold)
    c.adaptive_min_samples = 0
    c.seed = int(seed)
    c.use_animated_seed = False
    c.max_bounces = int(max_bounces)
    c.diffuse_bounces = min(2, int(max_bounces))
    c.glossy_bounces = min(1, int(max_bounces))
    c.transmission_bounces = min(2, int(max_bounces))
    c.volume_bounces = 0
    c.transparent_max_bounces = 4
    c.caustics_reflective = False
    c.caustics_refractive = False
    c.sample_clamp_indirect = 10.0
    c.blur_glossy = 1.0
    use_denoise = bool(denoise) and _has_oidn()
    c.use_denoising = use_denoise
    if use_denoise:
        c.denoiser = "OPENIMAGEDENOISE"
        c.denoising_input_passes = "RGB_ALBEDO_NORMAL"
        c.denoising_prefilter = denoise_prefilter
        c.denoising_quality = denoise_quality
    vs = scene.view_settings
    scene.display_settings.display_device = "sRGB"
    vs.view_transform = view_transform
    vs.look = "None"
    vs.exposure = 0.0
    vs.gamma = 1.0
    vs.use_curve_mapping = False
    return use_denoise


def _has_oidn():
    try:
        import _cycles
    except ImportError:
        return False
    return bool(getattr(_cycles, "with_openimagedenoise", False))


# ---------------------------------------------------------------------------------------------
# Lighting estimate (numpy only)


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


# ---------------------------------------------------------------------------------------------
# Scene: shadow catcher, lights


def _owned(collection, role):
    for idb in collection:
        if idb.get(OWNER_KEY) == role:
            return idb
    return None


def _camera(scene, camera):
    cam = camera or scene.camera
    if cam is None or cam.type != "CAMERA":
        raise SceneError("the scene has no camera: import footage (Source Camera) or set scene.camera")
    return cam


def camera_floor_rect(scene, camera=None, *, max_distance=50.0):
    """XY rectangle of the floor z = 0 that the camera sees: ((2,) min, (2,) max), metres, world.

    Frame-corner rays that miss the floor (at or above the horizon) count up to ``max_distance``.
    """
    cam = _camera(scene, camera)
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
    mat = _owned(bpy.data.materials, "floor") or bpy.data.materials.new(FLOOR_NAME)
    mat[OWNER_KEY] = "floor"
    bsdf = mat.node_tree.nodes.get("Principled BSDF") if mat.node_tree else None
    if bsdf is not None:
        bsdf.inputs["Base Color"].default_value = (albedo, albedo, albedo, 1.0)
        bsdf.inputs["Roughness"].default_value = 1.0
    me.materials.append(mat)
    ob = _owned(bpy.data.objects, "floor")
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
    cam = _camera(scene, camera)
    illum = np.asarray(est.illuminant_rgb, dtype=np.float64)
    scale = float(illum.max())
    col = tuple(float(x) for x in illum / scale)
    world = _owned(bpy.data.worlds, "world") or bpy.data.worlds.new(WORLD_NAME)
    world[OWNER_KEY] = "world"
    world.color = col
    bg = world.node_tree.nodes.get("Background") if world.node_tree else None
    if bg is None:
        raise SceneError(f"world '{world.name}' has no Background node: delete it and run again")
    bg.inputs["Color"].default_value = (*col, 1.0)
    bg.inputs["Strength"].default_value = float(est.ambient) * scale
    scene.world = world

    sun = _owned(bpy.data.objects, "sun")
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


# ---------------------------------------------------------------------------------------------
# Compositor


def _first_frame_number(path: Path):
    m = re.search(r"(\d+)$", path.stem)
    return int(m.group(1)) if m else None


def build_compositor(
    scene,
    plate_first_frame_path,
    n_frames,
    *,
    lighting: LightingEstimate | None = None,
    shadow="pass",
    exposure_ev=0.0,
):
    """Build (or rebuild) doasido's compositor tree: render over the plate sequence, graded to match it.

    Graph::

        plate Image (sequence) → Scale (render size) → × min(Shadow Catcher, 1) ──→ AlphaOver.Background
                       (multiplied only inside the "Rendered region" Box Mask)
        Render Layers.Image → To Straight → Colour Balance (CDL) → Exposure ──────→ AlphaOver.Foreground
        AlphaOver (straight alpha) → Group Output "Image"

    The colour balance lifts the character's blacks to the plate's (``lighting.black_rgb``: offset b,
    slope 1 − b, so white stays white); the light's colour and level are in the lights themselves
    (:func:`apply_lighting`). ``exposure_ev`` is a manual trim on the character only.

    Scene frame ``scene.frame_start + i`` shows the plate's ``i``-th file (the number in the first file's
    name is honoured); after ``n_frames`` the last one holds. The tree is the datablock marked as
    doasido's (``TREE_NAME``): re-running clears and refills it; other compositor trees are untouched,
    but the scene's ``compositing_node_group`` is set to this one.

    Args:
        scene: the ``bpy.types.Scene`` (Cycles; ``setup_render`` first).
        plate_first_frame_path: the first file of the plate image sequence (PNG/JPEG).
        n_frames: number of plate frames.
        lighting: the plate's estimate, for the black lift; None for no grade.
        shadow: "pass" (multiply the plate by the Shadow Catcher pass) or "alpha" (Combined alpha).
        exposure_ev: exposure trim of the character, stops.

    Returns:
        The ``CompositorNodeTree``.

    Raises:
        FootageError: the plate file is missing or unreadable.
        SolverInputError: bad ``n_frames`` or ``shadow``.
    """
    path = Path(plate_first_frame_path)
    if not path.is_file():
        raise FootageError(f"plate frame {path} not found: pass the first file of the image sequence")
    if int(n_frames) < 1:
        raise SolverInputError(f"n_frames {n_frames}: the plate needs at least 1 frame")
    if shadow not in SHADOW_MODES:
        raise SolverInputError(f"shadow {shadow!r}: use one of {', '.join(SHADOW_MODES)}")
    try:
        image = bpy.data.images.load(str(path), check_existing=True)
    except RuntimeError as err:
        raise FootageError(f"cannot load plate frame {path}: {err}") from None
    image.source = "SEQUENCE"
    image.colorspace_settings.name = "sRGB"
    first = _first_frame_number(path)

    tree = _owned(bpy.data.node_groups, "tree")
    if tree is None:
        tree = bpy.data.node_groups.new(TREE_NAME, "CompositorNodeTree")
        tree[OWNER_KEY] = "tree"
    tree.nodes.clear()
    tree.interface.clear()
    tree.interface.new_socket(name="Image", in_out="OUTPUT", socket_type="NodeSocketColor")
    nodes, links = tree.nodes, tree.links

    def node(kind, name, x, y):
        n = nodes.new(kind)
        n.name = n.label = name
        n.location = (x, y)
        return n

    plate = node("CompositorNodeImage", "Plate", -900, 300)
    plate.image = image
    plate.frame_start = scene.frame_start
    plate.frame_duration = int(n_frames)
    plate.frame_offset = (first - 1) if first is not None else 0
    plate.use_cyclic = False
    plate.use_auto_refresh = True
    scale = node("CompositorNodeScale", "Plate to render size", -650, 300)
    scale.inputs["Type"].default_value = "Render Size"
    scale.inputs["Frame Type"].default_value = "Stretch"
    links.new(plate.outputs["Image"], scale.inputs["Image"])
    background = scale.outputs["Image"]

    rl = node("CompositorNodeRLayers", "Render", -900, -100)
    rl.scene = scene
    scene.view_layers[0].cycles.use_pass_shadow_catcher = shadow == "pass"
    rl.layer = scene.view_layers[0].name
    if shadow == "pass":
        clamp = node("ShaderNodeMix", "Shadow ≤ 1", -650, 50)
        clamp.data_type = "RGBA"
        clamp.blend_type = "DARKEN"
        _set_input(clamp, "Factor_Float", 1.0)
        links.new(rl.outputs["Shadow Catcher"], _input(clamp, "A_Color"))
        _set_input(clamp, "B_Color", (1.0, 1.0, 1.0, 1.0))
        mul = node("ShaderNodeMix", "Plate × shadow", -400, 250)
        mul.data_type = "RGBA"
        mul.blend_type = "MULTIPLY"
        # Outside a render border the Shadow Catcher pass is 0: only multiply inside the rendered region.
        region = node("CompositorNodeBoxMask", REGION_NODE, -650, 500)
        links.new(region.outputs["Mask"], _input(mul, "Factor_Float"))
        links.new(background, _input(mul, "A_Color"))
        links.new(_output(clamp, "Result_Color"), _input(mul, "B_Color"))
        background = _output(mul, "Result_Color")

    straight = node("CompositorNodePremulKey", "To straight", -650, -150)
    straight.inputs["Type"].default_value = "To Straight"
    links.new(rl.outputs["Image"], straight.inputs["Image"])
    grade = node("CompositorNodeColorBalance", "Match plate blacks", -400, -150)
    grade.inputs["Type"].default_value = "Offset/Power/Slope (ASC-CDL)"
    b = np.zeros(3) if lighting is None else np.asarray(lighting.black_rgb, dtype=np.float64)
    _set_input(grade, "Base Offset", 0.0)
    _set_input(grade, "Color Offset", (*(float(x) for x in b), 1.0))
    _set_input(grade, "Base Slope", 1.0)
    _set_input(grade, "Color Slope", (*(float(1.0 - x) for x in b), 1.0))
    _set_input(grade, "Base Power", 1.0)
    _set_input(grade, "Color Power", (1.0, 1.0, 1.0, 1.0))
    links.new(straight.outputs["Image"], grade.inputs["Image"])
    expo = node("CompositorNodeExposure", "Exposure trim", -150, -150)
    expo.inputs["Exposure"].default_value = float(exposure_ev)
    links.new(grade.outputs["Image"], expo.inputs["Image"])

    over = node("CompositorNodeAlphaOver", "Render over plate", 100, 100)
    over.inputs["Straight Alpha"].default_value = True
    links.new(background, over.inputs["Background"])
    links.new(expo.outputs["Image"], over.inputs["Foreground"])
    out = node("NodeGroupOutput", "Output", 350, 100)
    links.new(over.outputs["Image"], out.inputs["Image"])
    scene.compositing_node_group = tree
    sync_region_mask(scene, tree)
    return tree


def _evaluated_points_world(ob, depsgraph):
    """(n, 3) float64 world positions (metres) of an evaluated mesh's vertices, else its bound-box corners."""
    ev = ob.evaluated_get(depsgraph)
    mw = np.array(ev.matrix_world, dtype=np.float64)
    if ev.type == "MESH" and len(ev.data.vertices):
        co = np.empty(len(ev.data.vertices) * 3, dtype=np.float32)
        ev.data.vertices.foreach_get("co", co)
        local = co.reshape(-1, 3).astype(np.float64)
    else:
        local = np.array([list(c) for c in ev.bound_box], dtype=np.float64)
    return local @ mw[:3, :3].T + mw[:3, 3]


def _project_relative(scene, cam, depsgraph, pts_world):
    """Project (n, 3) world points to relative frame coordinates ((n, 2), (0, 0) = bottom left).

    Also returns False if a point is behind the camera. Uses the camera's own projection matrix
    (``Object.calc_matrix_camera``: lens, sensor fit, shift and pixel aspect included).
    """
    r = scene.render
    pct = r.resolution_percentage / 100.0
    clip_from_cam = np.array(
        cam.calc_matrix_camera(
            depsgraph,
            x=int(r.resolution_x * pct),
            y=int(r.resolution_y * pct),
            scale_x=r.pixel_aspect_x,
            scale_y=r.pixel_aspect_y,
        )
    )
    cam_from_world = np.array(cam.matrix_world.inverted())
    hom = np.c_[pts_world, np.ones(len(pts_world))] @ (clip_from_cam @ cam_from_world).T  # (n, 4)
    if np.any(hom[:, 3] <= 1e-9):
        return None, False
    return (hom[:, :2] / hom[:, 3:4] + 1.0) / 2.0, True


def sync_region_mask(scene, tree=None):
    """Fit the compositor's "Rendered region" mask to the scene's render border (all of it if none).

    :func:`render_video` and :func:`fit_render_border` call this; call it after changing the border
    by hand before rendering some other way. The mask is one pixel inside the border on each side.
    Box Mask sizes are relative to the image *width* in both directions (checked on 5.0.1).
    """
    tree = tree or _owned(bpy.data.node_groups, "tree")
    region = tree.nodes.get(REGION_NODE) if tree is not None else None
    if region is None:
        return
    r = scene.render
    pct = r.resolution_percentage / 100.0
    w, h = max(r.resolution_x * pct, 1.0), max(r.resolution_y * pct, 1.0)
    if r.use_border:
        x0, x1 = r.border_min_x + 1.0 / w, r.border_max_x - 1.0 / w
        y0, y1 = r.border_min_y + 1.0 / h, r.border_max_y - 1.0 / h
        region.inputs["Position"].default_value = ((x0 + x1) / 2.0, (y0 + y1) / 2.0)
        region.inputs["Size"].default_value = (max(x1 - x0, 0.0), max(y1 - y0, 0.0) * h / w)
    else:
        region.inputs["Position"].default_value = (0.5, 0.5)
        region.inputs["Size"].default_value = (4.0, 4.0)


@dataclass(frozen=True)
class RenderBorder:
    """The render region :func:`fit_render_border` set: relative coordinates, (0, 0) = bottom left.

    Attributes:
        min_x, min_y, max_x, max_y: the region; for a per-frame fit, the union of the frames' regions.
        per_frame: for a per-frame fit, ``(frame, border)`` for every scene frame covered, ``border``
            None where that frame is rendered whole; empty otherwise.
    """

    min_x: float
    min_y: float
    max_x: float
    max_y: float
    per_frame: tuple[tuple[int, RenderBorder | None], ...] = ()

    @property
    def fraction(self):
        """Share of the frame's pixels inside the border."""
        return (self.max_x - self.min_x) * (self.max_y - self.min_y)

    @property
    def mean_fraction(self):
        """Mean share of the frame rendered per frame (per-frame fit; else :attr:`fraction`)."""
        if not self.per_frame:
            return self.fraction
        return float(np.mean([1.0 if b is None else b.fraction for _f, b in self.per_frame]))


#: Scene ID property holding the per-frame borders of :func:`fit_render_border`: a flat float array,
#: 5 values a frame (frame, min_x, min_y, max_x, max_y; min_x < 0 = the whole frame).
BORDERS_KEY = "doasido_render_borders"


def clear_render_border(scene):
    """Render the whole frame again: the scene's border off and any per-frame borders forgotten."""
    scene.render.use_border = False
    if BORDERS_KEY in scene:
        del scene[BORDERS_KEY]
    sync_region_mask(scene)


def stored_frame_borders(scene):
    """The per-frame borders :func:`fit_render_border` stored: {frame: RenderBorder or None}, or {}."""
    flat = scene.get(BORDERS_KEY)
    if flat is None:
        return {}
    a = np.asarray(list(flat), dtype=np.float64).reshape(-1, 5)
    return {int(f): None if x0 < 0 else RenderBorder(x0, y0, x1, y1) for f, x0, y0, x1, y1 in a}


def fit_render_border(
    scene, objects, *, frames=None, margin_px=16, max_fraction=0.8, contact_m=0.3, per_frame=True, floor_z=0.0
):
    """Render only the part of the frame the bodies and their shadows can touch (a render border).

    Cycles then traces and denoises only that region; the compositor shows the plate elsewhere. A
    frame's region is the box around the projected evaluated (deformed) vertices of ``objects``,
    their shadows on the floor along doasido's plate sun (:func:`apply_lighting`), and the floor under
    the feet (vertices below 15 cm) grown by ``contact_m`` (contact shadows and ambient occlusion),
    plus ``margin_px``. A region of more than ``max_fraction`` of the frame, or with a point behind
    the camera, means the whole frame.

    With ``per_frame`` (default) every frame gets its own region: they are stored on the scene
    (``BORDERS_KEY``) and :func:`render_video` renders frame by frame, each with its border (an
    animation render keeps the border of its first frame: checked on 5.0.1, the border is not
    animatable and a ``frame_change_pre`` or ``render_pre`` handler that changes it has no effect).
    For a body walking across the frame this is a fraction of the union: measured at 720p
    (``bench/bench_render.py``, the body walking across half the frame), 19 % of the frame per frame
    against 66 % for the union when the body is 50 % of the frame high, 7 % against 32 % at 30 %; render +
    composite + encode went from 7.4 to 3.2 CPU-s a frame (see :func:`setup_render`).
    The scene's own (static) border is set to the union, as without ``per_frame``, so other ways of
    rendering stay correct. The borders are saved with the scene: fit them again after changing the
    animation or the camera (:func:`clear_render_border` forgets them).

    Args:
        scene: the scene (camera set).
        objects: the objects to keep in the region (the body meshes).
        frames: scene frames to cover; None for the scene's range.
        margin_px: padding, pixels.
        max_fraction: above this share of the frame a border is not worth it.
        contact_m: floor padding around the objects' footprint, metres.
        per_frame: also fit and store one border per frame.
        floor_z: height of the surface the shadows fall on in these frames, metres (a box top the person
            stands on, whose catcher is the only one rendered then); 0 for the ground.

    Returns:
        The :class:`RenderBorder` (the union; with ``per_frame``, the frames' borders in
        ``per_frame``), or None when every frame is rendered whole.

    Raises:
        SceneError: no camera, or no objects.
    """
    cam = _camera(scene, None)
    objects = list(objects)
    if not objects:
        raise SceneError("fit_render_border needs the objects to render (the body meshes)")
    sun = _owned(bpy.data.objects, "sun")
    if sun is not None and scene.objects.get(sun.name) is None:
        sun = None
    frames = range(scene.frame_start, scene.frame_end + 1) if frames is None else list(frames)
    r = scene.render
    keep = scene.frame_current
    pct = r.resolution_percentage / 100.0
    pad = np.array([margin_px / (r.resolution_x * pct), margin_px / (r.resolution_y * pct)])
    boxes: list[tuple[int, RenderBorder | None]] = []
    try:
        for f in frames:
            scene.frame_set(f)
            dg = bpy.context.evaluated_depsgraph_get()
            to_light = None
            if sun is not None:  # the evaluated sun: matrix_world is stale until the depsgraph runs
                d = np.array(sun.evaluated_get(dg).matrix_world.to_3x3().col[2].normalized())
                to_light = d if d[2] > 0.05 else None
            pts = []
            for ob in objects:
                v = _evaluated_points_world(ob, dg)  # (n, 3) metres, world
                pts.append(v)
                z0 = float(floor_z)
                if to_light is not None:  # the shadow of every vertex on the floor z = floor_z
                    pts.append(v - np.maximum(v[:, 2:3] - z0, 0.0) / to_light[2] * to_light)
                near = v[:, 2] < z0 + 0.15
                low = v[near] if np.any(near) else v
                (x0, y0), (x1, y1) = low[:, :2].min(axis=0) - contact_m, low[:, :2].max(axis=0) + contact_m
                pts.append(np.array([[x0, y0, z0], [x1, y0, z0], [x0, y1, z0], [x1, y1, z0]]))
            rel, ok = _project_relative(scene, cam, dg, np.concatenate(pts))
            box = None
            if ok:
                lo = np.clip(rel.min(axis=0) - pad, 0.0, 1.0)
                hi = np.clip(rel.max(axis=0) + pad, 0.0, 1.0)
                if np.all(hi > lo):
                    box = RenderBorder(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
                    if box.fraction > max_fraction:
                        box = None
            boxes.append((f, box))
    finally:
        scene.frame_set(keep)
    if BORDERS_KEY in scene:
        del scene[BORDERS_KEY]
    whole = any(b is None for _f, b in boxes)
    kept = [b for _f, b in boxes if b is not None]
    if not kept:
        r.use_border = False
        sync_region_mask(scene)
        return None
    union = RenderBorder(
        min(b.min_x for b in kept),
        min(b.min_y for b in kept),
        max(b.max_x for b in kept),
        max(b.max_y for b in kept),
    )
    if per_frame:
        flat = []
        for f, b in boxes:
            flat += (
                [float(f), -1.0, -1.0, -1.0, -1.0]
                if b is None
                else [float(f), b.min_x, b.min_y, b.max_x, b.max_y]
            )
        scene[BORDERS_KEY] = flat
        union = dataclasses.replace(union, per_frame=tuple(boxes))
    elif whole or union.fraction > max_fraction:
        r.use_border = False
        sync_region_mask(scene)
        return None
    if whole or union.fraction > max_fraction:
        r.use_border = False
    else:
        _set_border(scene, union)
    sync_region_mask(scene)
    return union


def _set_border(scene, border):
    r = scene.render
    if border is None:
        r.use_border = False
        return
    r.use_border = True
    r.use_crop_to_border = False
    r.border_min_x, r.border_min_y = border.min_x, border.min_y
    r.border_max_x, r.border_max_y = border.max_x, border.max_y


def _socket(sockets, node, identifier):
    for s in sockets:
        if s.identifier == identifier:
            return s
    raise SceneError(
        f"node '{node.bl_idname}' has no socket '{identifier}' (Blender {bpy.app.version_string})"
    )


def _input(node, identifier):
    """An input socket by identifier (names repeat: ShaderNodeMix has three "A" inputs)."""
    return _socket(node.inputs, node, identifier)


def _output(node, identifier):
    return _socket(node.outputs, node, identifier)


def _set_input(node, identifier, value):
    _input(node, identifier).default_value = value


def _final_socket(tree):
    out = next((n for n in tree.nodes if n.bl_idname == "NodeGroupOutput"), None)
    if out is None or not out.inputs[0].is_linked:
        raise SceneError(f"compositor '{tree.name}' has no output image: run build_compositor again")
    return out.inputs[0].links[0].from_socket


# ---------------------------------------------------------------------------------------------
# Output


@dataclass(frozen=True)
class VideoResult:
    """What :func:`render_video` wrote and how long it took."""

    mp4: Path
    png_paths: tuple[Path, ...]
    n_frames: int
    seconds: float
    seconds_per_frame: float
    #: Seconds of the final H.264 pass from the PNG frames (frame by frame only; else 0: in the render).
    encode_seconds: float = 0.0
    #: True if the frames were rendered one by one with per-frame borders.
    frame_by_frame: bool = False


def _png_name(frame):
    return f"frame_{frame:04d}.png"


def render_video(
    scene,
    out_mp4,
    *,
    png_dir=None,
    overwrite=False,
    crf="HIGH",
    preset="GOOD",
    frame_borders=None,
    png_compression=15,
) -> VideoResult:
    """Render the scene's frame range through the compositor to an H.264 MP4 (and PNG frames).

    Two ways, chosen by ``frame_borders``:

    * **One animation render** (no per-frame borders): the MP4 comes from Blender's FFmpeg; the PNGs
      from a temporary File Output node on the same composite. The scene's static border (if any)
      holds for every frame.
    * **Frame by frame** (per-frame borders, by default those :func:`fit_render_border` stored): each
      frame is one ``render(write_still=True)`` with its own border, written as a PNG of the
      composite; then one sequencer pass encodes those PNGs to the MP4 (a temporary scene with an
      image strip; about 0.1 s a frame at 720p). Persistent data carries over between the renders.

    Both give H.264 (MPEG-4 container, ``crf``, no audio) and 8-bit RGB PNGs named
    ``frame_0001.png``... by scene frame. Everything is written into hidden temporary folders beside
    ``out_mp4`` and ``png_dir`` and moved into place only when the whole range rendered; on failure
    nothing is left. With ``overwrite`` an existing MP4 and same-named PNGs are replaced (other files in
    ``png_dir`` stay).

    Args:
        scene: the scene, set up by :func:`setup_render` and :func:`build_compositor`.
        out_mp4: the .mp4 path.
        png_dir: folder for the PNG sequence, or None.
        overwrite: replace existing outputs.
        crf: ``ffmpeg.constant_rate_factor`` (LOSSLESS, PERC_LOSSLESS, HIGH, MEDIUM, LOW, ...).
        preset: ``ffmpeg.ffmpeg_preset`` (BEST, GOOD, REALTIME).
        frame_borders: {scene frame: :class:`RenderBorder` or None (whole frame)} to render frame by
            frame; None (default) for the borders :func:`fit_render_border` stored, used when they
            cover the whole range; ``{}`` forces one animation render.
        png_compression: PNG zlib level in percent (Blender's ``image_settings.compression``, 0..100).

    Returns:
        :class:`VideoResult`.

    Raises:
        OutputError: an output exists (without ``overwrite``), is unwritable, or the render wrote nothing.
        SceneError: no camera, no compositor tree, odd resolution (H.264 needs even sizes).
    """
    mp4 = check_output(out_mp4, overwrite=overwrite, suffixes=(".mp4",))
    frames = range(scene.frame_start, scene.frame_end + 1)
    pngs: tuple[Path, ...] = ()
    if png_dir is not None:
        pdir = Path(png_dir)
        if pdir.exists() and not pdir.is_dir():
            raise OutputError(f"{pdir} is not a folder: pass a folder for the PNG frames")
        pngs = tuple(pdir / _png_name(f) for f in frames)
        clash = [p for p in pngs if p.exists()]
        if clash and not overwrite:
            raise OutputError(f"{clash[0]} exists ({len(clash)} frames): pass --overwrite to replace them")
    _camera(scene, None)
    tree = scene.compositing_node_group
    if tree is None:
        raise SceneError("the scene has no compositor: run build_compositor first")
    r = scene.render
    pct = r.resolution_percentage / 100.0
    w, h = int(r.resolution_x * pct), int(r.resolution_y * pct)
    if w % 2 or h % 2:
        raise SceneError(
            f"H.264 needs an even width and height, the render is {w}x{h}: change the resolution"
        )
    if r.use_border and r.use_crop_to_border:
        raise SceneError("the render border crops the frame: turn off 'Crop to Render Region'")
    if not 0 <= int(png_compression) <= 100:
        raise SolverInputError(f"png_compression {png_compression}: use 0..100 (percent)")
    if frame_borders is None:
        frame_borders = stored_frame_borders(scene)
    by_frame = bool(frame_borders) and all(f in frame_borders for f in frames)
    if frame_borders and not by_frame:
        log.warning(
            "the per-frame render borders cover frames %d-%d, not %d-%d: one animation render with the "
            "scene's border (run fit_render_border again)",
            min(frame_borders),
            max(frame_borders),
            frames.start,
            frames.stop - 1,
        )
    final = _final_socket(tree)
    sync_region_mask(scene, tree)

    mp4.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{mp4.stem}.", suffix=".part", dir=mp4.parent))
    tmp_png = None
    if pngs:  # beside png_dir, so the final moves stay on one file system
        pngs[0].parent.parent.mkdir(parents=True, exist_ok=True)
        tmp_png = Path(
            tempfile.mkdtemp(prefix=f".{pngs[0].parent.name}.", suffix=".part", dir=pngs[0].parent.parent)
        )
    saved = _save_output_settings(scene)
    fo = None
    t0 = time.perf_counter()
    encode_seconds = 0.0
    try:
        if by_frame:
            frame_dir = tmp_png if tmp_png is not None else tmp
            _render_frame_by_frame(scene, frames, frame_borders, frame_dir, int(png_compression))
            got = [frame_dir / _png_name(f) for f in frames]
            t_enc = time.perf_counter()
            _encode_pngs(scene, got, tmp / "video_", crf, preset)
            encode_seconds = time.perf_counter() - t_enc
        else:
            if pngs:
                fo = tree.nodes.new("CompositorNodeOutputFile")
                fo.name = fo.label = "doasido PNG frames"
                fo.directory = str(tmp_png) + os.sep
                fo.file_name = "frame_"
                fo.format.media_type = "IMAGE"
                fo.format.file_format = "PNG"
                fo.format.color_mode = "RGB"
                fo.format.color_depth = "8"
                fo.format.compression = int(png_compression)
                fo.file_output_items.new("RGBA", "")
                tree.links.new(final, fo.inputs[0])
            _ffmpeg_settings(scene, crf, preset)
            r.filepath = str(tmp / "video_")
            result = bpy.ops.render.render(animation=True, scene=scene.name)
            if "FINISHED" not in result:
                raise OutputError(f"Blender wrote no video for {mp4}")
            got = [tmp_png / _png_name(f) for f in frames] if pngs else []
        seconds = time.perf_counter() - t0
        made = sorted(tmp.glob("*.mp4"))
        if len(made) != 1:
            raise OutputError(f"Blender wrote no video for {mp4}")
        if pngs:
            missing = [p for p in got if not p.is_file()]
            if missing:
                raise OutputError(f"Blender wrote no PNG {missing[0].name} for {png_dir}")
            pngs[0].parent.mkdir(parents=True, exist_ok=True)
            for src, dst in zip(got, pngs, strict=True):
                os.replace(src, dst)
        os.replace(made[0], mp4)
    finally:
        if fo is not None:
            tree.nodes.remove(fo)
        _restore_output_settings(scene, saved)
        shutil.rmtree(tmp, ignore_errors=True)
        if tmp_png is not None:
            shutil.rmtree(tmp_png, ignore_errors=True)
    n = len(frames)
    log.info("rendered %d frames to %s in %.1f s (%.2f s/frame)", n, mp4, seconds, seconds / max(n, 1))
    return VideoResult(
        mp4=mp4,
        png_paths=pngs,
        n_frames=n,
        seconds=seconds,
        seconds_per_frame=seconds / max(n, 1),
        encode_seconds=encode_seconds,
        frame_by_frame=by_frame,
    )


def _ffmpeg_settings(scene, crf, preset):
    r = scene.render
    s = r.image_settings
    s.media_type = "VIDEO"
    s.file_format = "FFMPEG"
    s.color_mode = "RGB"
    ff = r.ffmpeg
    ff.format = "MPEG4"
    ff.codec = "H264"
    ff.constant_rate_factor = crf
    ff.ffmpeg_preset = preset
    ff.audio_codec = "NONE"
    r.use_file_extension = True


def _render_frame_by_frame(scene, frames, frame_borders, folder, png_compression):
    """Render each frame with its own border to ``folder/frame_NNNN.png`` (the composite, 8-bit RGB)."""
    r = scene.render
    keep_frame = scene.frame_current
    keep_border = (r.use_border, r.border_min_x, r.border_min_y, r.border_max_x, r.border_max_y)
    s = r.image_settings
    s.media_type = "IMAGE"
    s.file_format = "PNG"
    s.color_mode = "RGB"
    s.color_depth = "8"
    s.compression = png_compression
    r.use_file_extension = True
    try:
        for f in frames:
            scene.frame_set(f)
            _set_border(scene, frame_borders.get(f))
            sync_region_mask(scene)
            r.filepath = str(folder / _png_name(f))
            result = bpy.ops.render.render(write_still=True, scene=scene.name)
            if "FINISHED" not in result or not (folder / _png_name(f)).is_file():
                raise OutputError(f"Blender wrote no frame {f}")
    finally:
        r.use_border, r.border_min_x, r.border_min_y, r.border_max_x, r.border_max_y = keep_border
        sync_region_mask(scene)
        scene.frame_set(keep_frame)


def _encode_pngs(scene, pngs, filepath, crf, preset):
    r = scene.render
    pct = r.resolution_percentage / 100.0
    encode_png_sequence(
        pngs, filepath, size=(int(r.resolution_x * pct), int(r.resolution_y * pct)), fps=(r.fps, r.fps_base),
        crf=crf, preset=preset, display_device=scene.display_settings.display_device,
    )  # fmt: skip


def encode_png_sequence(pngs, filepath, *, size, fps, crf="HIGH", preset="GOOD", display_device="sRGB"):
    """Encode PNG frames of one folder to H.264 with the sequencer of a temporary scene.

    Args:
        pngs: the frame files in order, all in one folder, all ``size``.
        filepath: Blender's output path prefix (``.../video_``; FFmpeg appends the frame range + .mp4).
        size: (width, height) pixels, even.
        fps: (render.fps, render.fps_base).
        crf: ``ffmpeg.constant_rate_factor``.
        preset: ``ffmpeg.ffmpeg_preset``.
        display_device: the display the frames were written for ("sRGB": pixel values pass unchanged).

    Raises:
        OutputError: the sequencer encoded nothing.
    """
    pngs = [Path(p) for p in pngs]
    enc = bpy.data.scenes.new("doasido encode")
    try:
        r = enc.render
        r.resolution_x, r.resolution_y, r.resolution_percentage = int(size[0]), int(size[1]), 100
        r.fps, r.fps_base = int(fps[0]), float(fps[1])
        r.use_sequencer, r.use_compositing = True, False
        r.dither_intensity = 0.0
        enc.display_settings.display_device = display_device
        enc.view_settings.view_transform = "Standard"
        enc.view_settings.look = "None"
        enc.view_settings.exposure, enc.view_settings.gamma = 0.0, 1.0
        enc.sequencer_colorspace_settings.name = "sRGB"
        ed = enc.sequence_editor_create()
        strip = ed.strips.new_image("frames", str(pngs[0]), 1, 1)
        for p in pngs[1:]:
            strip.elements.append(p.name)
        strip.colorspace_settings.name = "sRGB"
        enc.frame_start, enc.frame_end = 1, len(pngs)
        _ffmpeg_settings(enc, crf, preset)
        r.filepath = str(filepath)
        result = bpy.ops.render.render(animation=True, scene=enc.name)
        if "FINISHED" not in result:
            raise OutputError("Blender's sequencer encoded no video")
    finally:
        bpy.data.scenes.remove(enc)


def _save_output_settings(scene):
    r = scene.render
    s = r.image_settings
    return (r.filepath, r.use_file_extension, s.media_type, s.file_format, s.color_mode)


def _restore_output_settings(scene, saved):
    r = scene.render
    s = r.image_settings
    r.filepath, r.use_file_extension = saved[0], saved[1]
    s.media_type = saved[2]
    s.file_format = saved[3]
    try:
        s.color_mode = saved[4]
    except TypeError:  # e.g. RGBA not offered by the restored format
        pass


# ---------------------------------------------------------------------------------------------
# Poisson blending post-pass (numpy/cv2 only)


def poisson_blend(plate_bgr, render_rgba, *, mode="normal", alpha_threshold=0.5, dilate_px=2):
    """Poisson-blend the rendered character into the plate (the paper's optional post-pass).

    The character (``render_rgba`` composited over the plate) is cloned into the plate with
    ``cv2.seamlessClone`` on the mask ``alpha > alpha_threshold`` (dilated by ``dilate_px``): inside the
    mask the result keeps the composite's gradients (``"normal"``, ``cv2.NORMAL_CLONE``) or the stronger
    of the composite's and plate's gradients (``"mixed"``, ``cv2.MIXED_CLONE``), with the plate's colour
    at the mask boundary. Outside the mask the plate is unchanged. The images are padded so masks that
    touch the frame edge work. To compare with plain alpha-over, the caller can score both sequences,
    e.g. SSIM of consecutive frames (temporal stability) or SSIM against the plate outside the mask.

    Args:
        plate_bgr: (H, W, 3) uint8, BGR (cv2 order), the plate frame.
        render_rgba: (H, W, 4) uint8, **RGBA** order, straight alpha (cv2 reads BGRA: convert with
            ``cv2.cvtColor(img, cv2.COLOR_BGRA2RGBA)``).
        mode: "normal" or "mixed".
        alpha_threshold: alpha (0..1) above which a pixel belongs to the character.
        dilate_px: grow the mask by this many pixels to take in the anti-aliased rim.

    Returns:
        (H, W, 3) uint8 BGR; a copy of the plate if the mask is empty.

    Raises:
        SolverInputError: shapes or dtypes do not match, unknown mode.
    """
    import cv2

    flags = {"normal": cv2.NORMAL_CLONE, "mixed": cv2.MIXED_CLONE}
    if mode not in flags:
        raise SolverInputError(f"mode {mode!r}: use one of {', '.join(flags)}")
    plate = np.asarray(plate_bgr)
    rgba = np.asarray(render_rgba)
    if plate.dtype != np.uint8 or plate.ndim != 3 or plate.shape[2] != 3:
        raise SolverInputError(f"plate_bgr is {plate.dtype} {plate.shape}: pass (H, W, 3) uint8 BGR")
    if rgba.dtype != np.uint8 or rgba.shape != (*plate.shape[:2], 4):
        raise SolverInputError(
            f"render_rgba is {rgba.dtype} {rgba.shape}: "
            f"pass ({plate.shape[0]}, {plate.shape[1]}, 4) uint8 RGBA"
        )
    a = rgba[..., 3:4].astype(np.float32) / 255.0
    fg_bgr = rgba[..., 2::-1].astype(np.float32)
    comp = np.clip(fg_bgr * a + plate.astype(np.float32) * (1.0 - a) + 0.5, 0, 255).astype(np.uint8)
    mask = (a[..., 0] > alpha_threshold).astype(np.uint8) * 255
    if dilate_px > 0:
        mask = cv2.dilate(mask, np.ones((2 * dilate_px + 1, 2 * dilate_px + 1), np.uint8))
    if not mask.any():
        return plate.copy()
    pad = dilate_px + 3
    src = cv2.copyMakeBorder(comp, pad, pad, pad, pad, cv2.BORDER_REFLECT)
    dst = cv2.copyMakeBorder(plate, pad, pad, pad, pad, cv2.BORDER_REFLECT)
    m = cv2.copyMakeBorder(mask, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
    x, y, w, h = cv2.boundingRect(m)
    # seamlessClone centres the mask's bounding box at `centre`; this centre puts it back in place.
    centre = (x + w // 2, y + h // 2)
    out = cv2.seamlessClone(src, dst, m, centre, flags[mode])
    out = out[pad:-pad, pad:-pad]
    keep = mask == 0
    out[keep] = plate[keep]  # exactly the plate outside the mask
    return out
