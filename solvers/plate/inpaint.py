"""Spatial inpainting of the background pixels no frame ever saw, and scores of a fill.

No bpy; numpy and OpenCV (``cv2.xphoto`` from opencv-contrib for the FSR and shift-map inpainters).
Images are (H, W, 3) uint8 **BGR**. The plate fills its never-seen pixels once (:func:`inpaint`), so
every per-frame plate shares the same fill. The default is our Criminisi-style exemplar inpainter; see
:class:`InpaintMethod` for the choice. :func:`hole_psnr` and :func:`hole_ssim` score a fill against a
known answer (``bench/bench_plate.py``).
"""

from __future__ import annotations

import logging
import math
from enum import StrEnum

import cv2
import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, FloatArray, UInt8Array
from ..errors import FootageError, SolverInputError

log = logging.getLogger(__name__)


class InpaintMethod(StrEnum):
    """Spatial inpainting of never-seen pixels.

    Compared by ``bench/bench_plate.py`` on person-shaped holes with known answers (PSNR / SSIM in the
    hole, the gradient-energy ratio result / truth, time; figures in BENCHMARKS.md). The per-pixel
    scores favour fills near the local mean (FSR_FAST, TELEA, NS): on grass, foliage or bark they leave
    a blurred, person-shaped ghost in the place the actor stood, the artefact a clean plate must avoid.
    The exemplar fill keeps the texture (gradient ratio about 1), continues regular structure, and is
    faster than FSR_FAST on large holes, so it is the default; pick FSR_FAST for the highest PSNR / SSIM.
    """

    EXEMPLAR = "EXEMPLAR"  #: ours: Criminisi-style exemplar (patch) inpainting, keeps texture
    TELEA = "TELEA"  #: cv2.inpaint, fast marching (smooth, blurs texture)
    NS = "NS"  #: cv2.inpaint, Navier-Stokes (smooth, blurs texture)
    FSR_FAST = "FSR_FAST"  #: cv2.xphoto frequency-selective reconstruction, fast preset
    FSR_BEST = "FSR_BEST"  #: cv2.xphoto frequency-selective reconstruction, best preset (very slow)
    SHIFTMAP = "SHIFTMAP"  #: cv2.xphoto shift-map (He & Sun 2012), in CIELab


DEFAULT_INPAINT = InpaintMethod.EXEMPLAR


def inpaint(
    image: npt.ArrayLike,
    hole: npt.ArrayLike,
    method: InpaintMethod | str = DEFAULT_INPAINT,
    *,
    patch_size: int = 9,
    search_radius: int | None = None,
    context_px: int | None = None,
) -> UInt8Array:
    """Fill the ``hole`` pixels of an image from the rest of it.

    Each connected hole is filled inside a crop: its bounding box grown by ``context_px`` (all methods
    only see that context; it keeps FSR and shift-map fast on large frames).

    Args:
        image: (H, W, 3) uint8 BGR; values under the hole are ignored.
        hole: (H, W) bool, True where to fill.
        method: an :class:`InpaintMethod` or its name.
        patch_size: exemplar patch side, pixels (odd, >= 3); also the TELEA/NS radius is patch_size // 2.
        search_radius: exemplar search window half-size around each target, pixels; None for
            ``max(5 * patch_size, 2.5 % of the image's long side)`` (45 px up to 1800 px wide images).
        context_px: context around each hole's bounding box, pixels; None for
            ``search_radius + patch_size``.

    Returns:
        (H, W, 3) uint8 BGR, a copy with the hole filled (the other pixels unchanged).

    Raises:
        SolverInputError: bad shapes or options; FootageError: nothing outside the hole to fill from.
    """
    img = np.asarray(image)
    mask = np.asarray(hole)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise SolverInputError(f"image must be (H, W, 3) uint8 BGR, got {img.dtype} {img.shape}")
    if mask.shape != img.shape[:2]:
        raise SolverInputError(f"hole mask is {mask.shape}, expected (H, W) = {img.shape[:2]}")
    try:
        meth = InpaintMethod(method)
    except ValueError:
        raise SolverInputError(
            f"unknown inpainting method {method!r}; available: {', '.join(m.value for m in InpaintMethod)}"
        ) from None
    if patch_size < 3 or patch_size % 2 == 0:
        raise SolverInputError(f"patch_size must be odd and >= 3 pixels, got {patch_size}")
    mask = mask.astype(bool)
    out: UInt8Array = np.array(img, dtype=np.uint8, copy=True)
    if not mask.any():
        return out
    if mask.all():
        raise FootageError("nothing to inpaint from: the hole covers the whole image")
    h, w = mask.shape
    radius = search_radius if search_radius is not None else max(5 * patch_size, round(0.025 * max(h, w)))
    if radius < 1:
        raise SolverInputError(f"search_radius must be >= 1 pixel, got {radius}")
    context = context_px if context_px is not None else radius + patch_size
    _, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    for i in np.argsort(-stats[1:, cv2.CC_STAT_AREA]) + 1:
        x, y, bw, bh = (int(v) for v in stats[i, :4])
        y0, y1 = max(0, y - context), min(h, y + bh + context)
        x0, x1 = max(0, x - context), min(w, x + bw + context)
        comp = labels[y0:y1, x0:x1] == i
        # Pixels of the other, still unfilled holes in this crop are neither source nor target.
        usable = ~(mask[y0:y1, x0:x1] & ~comp)
        crop = out[y0:y1, x0:x1]
        out[y0:y1, x0:x1] = _inpaint_crop(crop, comp, usable, meth, patch_size, radius)
        mask[y0:y1, x0:x1] &= ~comp
    return out


def _inpaint_crop(
    crop: UInt8Array, hole: BoolArray, usable: BoolArray, meth: InpaintMethod, patch: int, radius: int
) -> UInt8Array:
    """Fill ``hole`` in one crop; ``usable`` False marks pixels that are neither source nor target."""
    if not (usable & ~hole).any():
        raise FootageError("nothing to inpaint from: no known pixels around the hole")
    if meth is InpaintMethod.EXEMPLAR:
        work = crop.astype(np.float32)
        _criminisi(work, hole, usable, patch, radius)
        res = np.clip(np.rint(work), 0, 255).astype(np.uint8)
    elif meth in (InpaintMethod.TELEA, InpaintMethod.NS):
        flag = cv2.INPAINT_TELEA if meth is InpaintMethod.TELEA else cv2.INPAINT_NS
        res = np.asarray(cv2.inpaint(crop, hole.astype(np.uint8) * 255, patch // 2, flag), dtype=np.uint8)
    else:
        valid = (~hole).astype(np.uint8) * 255
        src = crop.copy()
        src[hole] = 0
        dst = np.zeros_like(src)
        if meth is InpaintMethod.SHIFTMAP:
            lab = cv2.cvtColor(src, cv2.COLOR_BGR2Lab)
            cv2.xphoto.inpaint(lab, valid, dst, cv2.xphoto.INPAINT_SHIFTMAP)
            dst = np.asarray(cv2.cvtColor(dst, cv2.COLOR_Lab2BGR), dtype=np.uint8)
        else:
            flag = (
                cv2.xphoto.INPAINT_FSR_FAST if meth is InpaintMethod.FSR_FAST else cv2.xphoto.INPAINT_FSR_BEST
            )
            cv2.xphoto.inpaint(src, valid, dst, flag)
        res = dst
    out = crop.copy()
    out[hole] = res[hole]
    return out


_GRAY_BGR = np.array([0.114, 0.587, 0.299], dtype=np.float32)


def _criminisi(
    img: npt.NDArray[np.float32], hole: BoolArray, usable: BoolArray, patch: int, radius: int
) -> None:
    """Exemplar-based inpainting (Criminisi, Pérez & Toyama 2004), in place.

    Args:
        img: (h, w, 3) float32 BGR in [0, 255]; the hole pixels are overwritten.
        hole: (h, w) bool, pixels to fill.
        usable: (h, w) bool, pixels that exist (False: neither source nor target).
        patch: patch side, pixels (odd).
        radius: the best source patch is searched within this many pixels of the target, widened
            (doubling) when no complete source patch lies inside.

    The fill order follows priority = confidence x data term: the mean confidence of the target patch
    times the strength of the isophote (image gradient turned 90°) flowing into the fill front along
    its normal, so linear structures are continued first. The isophote at a front pixel comes from the
    known pixels by normalised Gaussian smoothing. The source patch minimises the SSD over the target's
    known pixels (``cv2.matchTemplate`` with a mask), among patches wholly inside the known region,
    ties broken towards the target. Priorities are updated only around each filled patch.
    """
    half = patch // 2
    pad = ((half, half), (half, half))
    padded = np.pad(img, (*pad, (0, 0)))
    hole_p = np.pad(hole & usable, pad)
    known = np.pad(usable & ~hole, pad)
    conf = known.astype(np.float32)
    kernel = np.ones((patch, patch), np.uint8)
    src_ok = cv2.erode(known.astype(np.uint8), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=(0.0,)) > 0
    hp, wp = known.shape
    pri = np.full((hp, wp), -1.0, np.float32)
    conf_mean = np.zeros((hp, wp), np.float32)
    _update_priority(padded, known, conf, hole_p, pri, conf_mean, (0, hp, 0, wp), patch)
    reach = half + 8  # a fill changes priorities this far outside its patch (box filter, blur, Sobel)
    while True:
        k = int(np.argmax(pri))
        py, px = divmod(k, wp)
        if pri[py, px] < 0:
            break  # no front left: done (or the rest is unreachable from any known pixel)
        ty, tx = slice(py - half, py + half + 1), slice(px - half, px + half + 1)
        templ = np.ascontiguousarray(padded[ty, tx])
        tmask = known[ty, tx].astype(np.uint8)
        src = _best_source(padded, templ, tmask, src_ok, py, px, half, radius, hp, wp)
        if src is None:
            # No complete source patch anywhere: fall back to a smooth fill of what is left.
            rest = hole_p[half : hp - half, half : wp - half]
            crop = np.clip(np.rint(padded[half : hp - half, half : wp - half]), 0, 255).astype(np.uint8)
            filled = cv2.inpaint(crop, rest.astype(np.uint8) * 255, half, cv2.INPAINT_TELEA)
            img[:] = padded[half : hp - half, half : wp - half]
            img[rest] = np.asarray(filled, dtype=np.float32)[rest]
            log.warning("exemplar inpainting found no complete source patch: smooth fill (TELEA) used")
            return
        sy, sx = src
        fill = hole_p[ty, tx].copy()
        spatch = padded[sy - half : sy + half + 1, sx - half : sx + half + 1]
        padded[ty, tx][fill] = spatch[fill]
        conf[ty, tx][fill] = conf_mean[py, px]
        known[ty, tx] |= fill
        hole_p[ty, tx] &= ~fill
        region = (max(0, py - reach), min(hp, py + reach + 1), max(0, px - reach), min(wp, px + reach + 1))
        _update_priority(padded, known, conf, hole_p, pri, conf_mean, region, patch)
    img[:] = padded[half : hp - half, half : wp - half]


def _update_priority(
    padded: npt.NDArray[np.float32],
    known: BoolArray,
    conf: npt.NDArray[np.float32],
    hole_p: BoolArray,
    pri: npt.NDArray[np.float32],
    conf_mean: npt.NDArray[np.float32],
    region: tuple[int, int, int, int],
    patch: int,
) -> None:
    """Recompute ``pri`` (-1 off the fill front) and ``conf_mean`` inside ``region`` (y0, y1, x0, x1)."""
    y0, y1, x0, x1 = region
    hp, wp = known.shape
    m = patch // 2 + 8  # filter support: box filter, Gaussian (radius 5) and Sobel (radius 1)
    ey0, ey1, ex0, ex1 = max(0, y0 - m), min(hp, y1 + m), max(0, x0 - m), min(wp, x1 + m)
    kn = known[ey0:ey1, ex0:ex1]
    kf = kn.astype(np.float32)
    cm = cv2.boxFilter(
        conf[ey0:ey1, ex0:ex1], -1, (patch, patch), normalize=True, borderType=cv2.BORDER_CONSTANT
    )
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    front = hole_p[ey0:ey1, ex0:ex1] & (cv2.dilate(kn.astype(np.uint8), cross) > 0)
    wk = cv2.GaussianBlur(kf, (0, 0), 1.5)
    gray = (padded[ey0:ey1, ex0:ex1] @ _GRAY_BGR) * kf
    gs = cv2.GaussianBlur(gray, (0, 0), 1.5) / np.maximum(wk, 1e-6)
    gx = cv2.Sobel(gs, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(gs, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    nx = cv2.Sobel(wk, cv2.CV_32F, 1, 0, ksize=3)
    ny = cv2.Sobel(wk, cv2.CV_32F, 0, 1, ksize=3)
    data = np.abs(-gy * nx + gx * ny) / (np.hypot(nx, ny) + 1e-6) / 255.0
    p = np.where(front, cm * (data + 1e-3), np.float32(-1.0))
    iy, ix = slice(y0 - ey0, y1 - ey0), slice(x0 - ex0, x1 - ex0)
    pri[y0:y1, x0:x1] = p[iy, ix]
    conf_mean[y0:y1, x0:x1] = cm[iy, ix]


def _best_source(
    padded: npt.NDArray[np.float32],
    templ: npt.NDArray[np.float32],
    tmask: UInt8Array,
    src_ok: BoolArray,
    py: int,
    px: int,
    half: int,
    radius: int,
    hp: int,
    wp: int,
) -> tuple[int, int] | None:
    """Centre (row, col) of the best complete source patch near (py, px), or None if there is none."""
    r = radius
    while True:
        y0, y1 = max(0, py - r - half), min(hp, py + r + half + 1)
        x0, x1 = max(0, px - r - half), min(wp, px + r + half + 1)
        ok = src_ok[y0 + half : y1 - half, x0 + half : x1 - half]
        if ok.any():
            res = cv2.matchTemplate(padded[y0:y1, x0:x1], templ, cv2.TM_SQDIFF, mask=tmask)
            cy = np.arange(y0 + half, y1 - half, dtype=np.float32)[:, None] - py
            cx = np.arange(x0 + half, x1 - half, dtype=np.float32)[None, :] - px
            res = np.where(ok, res + 1e-3 * (cy * cy + cx * cx), np.inf)
            i, j = np.unravel_index(int(np.argmin(res)), res.shape)
            return int(y0 + half + i), int(x0 + half + j)
        if y0 == 0 and x0 == 0 and y1 == hp and x1 == wp:
            return None
        r *= 2


# ------------------------------------------------------------------------------------------ metrics
def hole_psnr(result: npt.ArrayLike, truth: npt.ArrayLike, hole: npt.ArrayLike) -> float:
    """PSNR over the hole pixels (all channels), dB; inf for an exact fill.

    Args:
        result: (H, W, C) uint8, the inpainted image.
        truth: (H, W, C) uint8, the ground truth.
        hole: (H, W) bool, the pixels that were filled.
    """
    r, g, m = _metric_inputs(result, truth, hole)
    mse = float(np.mean((r[m] - g[m]) ** 2))
    return math.inf if mse == 0.0 else 10.0 * math.log10(255.0**2 / mse)


def hole_ssim(result: npt.ArrayLike, truth: npt.ArrayLike, hole: npt.ArrayLike) -> float:
    """Mean SSIM (Wang et al. 2004: luma, Gaussian window σ = 1.5 px) over the hole pixels, in [-1, 1].

    Not :func:`solvers.quality.ssim.ssim`: there the mask restricts what the windows see (normalised
    convolution, zero borders), so a window at the hole's rim would see only filled pixels; here the
    windows see the whole image (reflected borders) and only the SSIM map is averaged over the hole, so
    the score includes how the fill joins the untouched pixels around it. The inpainting benchmark's
    numbers are of this definition.

    Args:
        result: (H, W, 3) uint8 BGR, the inpainted image.
        truth: (H, W, 3) uint8 BGR, the ground truth.
        hole: (H, W) bool, the pixels that were filled.
    """
    r, g, m = _metric_inputs(result, truth, hole)
    a = r @ _GRAY_BGR.astype(np.float64) if r.ndim == 3 else r
    b = g @ _GRAY_BGR.astype(np.float64) if g.ndim == 3 else g
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2

    def blur(x: FloatArray) -> FloatArray:
        return np.asarray(cv2.GaussianBlur(x, (11, 11), 1.5, borderType=cv2.BORDER_REFLECT))

    mu_a, mu_b = blur(a), blur(b)
    va, vb, cov = blur(a * a) - mu_a**2, blur(b * b) - mu_b**2, blur(a * b) - mu_a * mu_b
    ssim = ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / ((mu_a**2 + mu_b**2 + c1) * (va + vb + c2))
    return float(np.mean(ssim[m]))


def _metric_inputs(
    result: npt.ArrayLike, truth: npt.ArrayLike, hole: npt.ArrayLike
) -> tuple[FloatArray, FloatArray, BoolArray]:
    r = np.asarray(result, dtype=np.float64)
    g = np.asarray(truth, dtype=np.float64)
    m = np.asarray(hole, dtype=bool)
    if r.shape != g.shape or m.shape != r.shape[:2]:
        raise SolverInputError(f"result {r.shape}, truth {g.shape} and hole {m.shape} must match")
    if not m.any():
        raise SolverInputError("the hole is empty: nothing to score")
    return r, g, m
