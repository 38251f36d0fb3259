"""A plate's global light from image statistics: colour, ambient level, one sun, black lift (issue #6 §2).

No bpy; numpy only. :func:`estimate_lighting` reads the light of one or more plate frames as a
:class:`LightingEstimate` of Blender light settings; the glue (``doasido_addon/render/lighting.py``)
puts it in the scene as a world and a sun over a shadow catcher.

Conventions: camera frame = Blender's: x right, y up, +z towards the viewer (the camera looks along
−z). Colours: ``*_rgb`` arrays of plates are sRGB-encoded (what a PNG/JPEG holds); lighting quantities
are linear Rec.709 (Blender's scene-linear space), luminance ``Y = 0.2126 R + 0.7152 G + 0.0722 B``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, FloatArray
from ..errors import SolverInputError

#: Rec.709 / sRGB-primaries luminance weights for linear RGB, (3,) float64.
LUMA = np.array([0.2126, 0.7152, 0.0722])
#: Camera-frame direction of the light when the plate shows no brightness gradient: above and in front.
DEFAULT_LIGHT_DIR_CAM = (0.0, 0.707106781, 0.707106781)
#: Angles between the view axis (towards the camera) and the estimated light that estimate_lighting allows.
OFF_AXIS_RANGE_DEG = (30.0, 75.0)
#: The darkest black lift estimate_lighting reports, linear (sRGB ≈ 0.13).
MAX_BLACK_LEVEL = 0.02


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

    illuminant_rgb: FloatArray
    mean_luminance: float
    ambient: float
    sun_strength: float
    sun_direction_cam: FloatArray
    black_rgb: FloatArray
    fit_r2: float
    mean_albedo: float


def srgb_to_linear(srgb: npt.ArrayLike) -> FloatArray:
    """sRGB-encoded values (any shape, float, 0..1) → linear, float64, same shape (IEC 61966-2-1)."""
    s = np.asarray(srgb, dtype=np.float64)
    out: FloatArray = np.where(s <= 0.04045, s / 12.92, ((s + 0.055) / 1.055) ** 2.4)
    return out


def linear_to_srgb(linear: npt.ArrayLike) -> FloatArray:
    """Linear values (any shape, float) → sRGB-encoded, clipped to 0..1, float64 (IEC 61966-2-1)."""
    x = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    out: FloatArray = np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
    return out


def _as_unit_srgb(plate_rgb: Any) -> FloatArray:
    """Plate frame(s) as (N, H, W, 3) float64 sRGB in 0..1.

    Args:
        plate_rgb: (H, W, 3|4) or (N, H, W, 3|4), RGB(A) order: uint8, uint16 or float 0..1 (clipped);
            an alpha channel is dropped.

    Raises:
        SolverInputError: bad shape (H or W under 2) or dtype.
    """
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


def _block_mean(img: FloatArray, valid: BoolArray, max_side: int = 64) -> tuple[FloatArray, FloatArray, int]:
    """Average (N, H, W) values over the frames and k x k pixel blocks so the long side is ≤ ``max_side``.

    Args:
        img: (N, H, W) float64 values.
        valid: (N, H, W) bool, the pixels that count.
        max_side: the most blocks along the long side.

    Returns:
        ((H // k, W // k) float64 mean of the valid pixels, 0 where a block has none; (H // k, W // k)
        float64 count of valid pixels per block; the block side k in pixels). Rows and columns past the
        last whole block are left out.
    """
    _n, h, w = img.shape
    k = max(1, math.ceil(max(h, w) / max_side))
    hh, ww = (h // k) * k, (w // k) * k
    v = valid[:, :hh, :ww].reshape(-1, hh // k, k, ww // k, k).astype(np.float64)
    x = (img[:, :hh, :ww] * valid[:, :hh, :ww]).reshape(-1, hh // k, k, ww // k, k)
    cnt = v.sum(axis=(0, 2, 4))
    tot = x.sum(axis=(0, 2, 4))
    return np.where(cnt > 0, tot / np.maximum(cnt, 1), 0.0), cnt, k


def estimate_lighting(
    plate_rgb: Any, *, mean_albedo: float = 0.18, clip_level: float = 0.98, minkowski_p: float = 6.0
) -> LightingEstimate:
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
