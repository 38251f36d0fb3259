"""Image similarity: the mean structural similarity (SSIM) and the PSNR of two images, optionally masked.

No bpy. Images are (H, W) or (H, W, C) arrays, 0..255 (uint8 or float); masks are (H, W) bool or weights
in [0, 1]. The one SSIM of the project: texture quality (:mod:`solvers.target.texture`) and the
frame-to-frame measures of :mod:`solvers.quality` both use :func:`ssim`.
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray
from ..errors import SolverInputError


def _check_pair(
    a: npt.ArrayLike, b: npt.ArrayLike, mask: npt.ArrayLike | None
) -> tuple[FloatArray, FloatArray, FloatArray]:
    x = np.asarray(a, dtype=np.float64)
    y = np.asarray(b, dtype=np.float64)
    if x.shape != y.shape or x.ndim not in (2, 3):
        raise SolverInputError(
            f"images must have the same (H, W) or (H, W, C) shape, got {x.shape} and {y.shape}"
        )
    if x.ndim == 2:
        x, y = x[..., None], y[..., None]
    m = np.ones(x.shape[:2]) if mask is None else np.asarray(mask, dtype=np.float64)
    if m.shape != x.shape[:2]:
        raise SolverInputError(f"mask must be (H, W) = {x.shape[:2]}, got {m.shape}")
    if m.sum() <= 0:
        raise SolverInputError("the comparison mask is empty")
    return x, y, m


def ssim(
    a: npt.ArrayLike, b: npt.ArrayLike, mask: npt.ArrayLike | None = None, *, sigma: float = 1.5
) -> float:
    """Mean structural similarity (Wang et al. 2004) with a Gaussian window, optionally masked.

    Local means, variances and covariance are mask-weighted (normalised convolution), so pixels outside
    the mask never enter a window; the SSIM map is averaged over the mask and over channels.
    Constants: K1 = 0.01, K2 = 0.03, data range 255.

    Args:
        a: (H, W) or (H, W, C) image, 0..255 (uint8 or float).
        b: same shape as a.
        mask: (H, W) bool or weights in [0, 1]; None for the whole image.
        sigma: Gaussian window standard deviation, pixels (window 11×11 at 1.5).

    Returns:
        SSIM in [−1, 1], 1 for identical images.
    """
    x, y, m = _check_pair(a, b, mask)
    ksize = int(2 * round(3.5 * sigma) + 1)

    def blur(img: FloatArray) -> FloatArray:
        return np.asarray(
            cv2.GaussianBlur(img, (ksize, ksize), sigma, borderType=cv2.BORDER_CONSTANT), dtype=np.float64
        )

    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2
    gm = np.maximum(blur(m), 1e-12)
    vals = []
    for ch in range(x.shape[2]):
        xa, ya = x[..., ch] * m, y[..., ch] * m
        mx, my = blur(xa) / gm, blur(ya) / gm
        sxx = blur(xa * x[..., ch]) / gm - mx * mx
        syy = blur(ya * y[..., ch]) / gm - my * my
        sxy = blur(xa * y[..., ch]) / gm - mx * my
        smap = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
        vals.append(float((smap * m).sum() / m.sum()))
    return float(np.mean(vals))


def psnr(a: npt.ArrayLike, b: npt.ArrayLike, mask: npt.ArrayLike | None = None) -> float:
    """Peak signal-to-noise ratio, dB, data range 255, over the masked pixels and all channels.

    Args:
        a: (H, W) or (H, W, C) image, 0..255.
        b: same shape as a.
        mask: (H, W) bool or weights; None for the whole image.

    Returns:
        PSNR in dB (inf for identical images).
    """
    x, y, m = _check_pair(a, b, mask)
    mse = float((((x - y) ** 2) * m[..., None]).sum() / (m.sum() * x.shape[2]))
    return float("inf") if mse == 0 else float(10.0 * np.log10(255.0**2 / mse))
