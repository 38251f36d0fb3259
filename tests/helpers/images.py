"""Reference image measures, written out plainly to check the project's fast ones against."""

import numpy as np


def reference_ssim(x, y):
    """SSIM of Wang et al. 2004 of two (H, W) single-channel images, written out with scipy.ndimage.

    11-tap Gaussian (sigma 1.5, radius 5), window truncated at the border and renormalised, K1 = 0.01,
    K2 = 0.03, L = 255, the map averaged over the image.

    Args:
        x: (H, W) image, 0..255.
        y: (H, W) image, 0..255.

    Returns:
        The mean SSIM.
    """
    from scipy import ndimage

    def g(img):
        return ndimage.gaussian_filter(img, 1.5, truncate=5.0 / 1.5, mode="constant", cval=0.0)

    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    norm = g(np.ones_like(x))
    mx, my = g(x) / norm, g(y) / norm
    sxx = g(x * x) / norm - mx * mx
    syy = g(y * y) / norm - my * my
    sxy = g(x * y) / norm - mx * my
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2
    smap = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
    return float(smap.mean())


def luma(img):
    """(H, W) float64 luma (BT.601: 0.114 B + 0.587 G + 0.299 R) of an (H, W, 3) BGR image; 2-D as is."""
    f = np.asarray(img, dtype=np.float64)
    return f if f.ndim == 2 else 0.114 * f[..., 0] + 0.587 * f[..., 1] + 0.299 * f[..., 2]


def reference_luma_ssim(a_bgr, b_bgr):
    """:func:`reference_ssim` of the two BGR images' luma (what the frame-to-frame measure compares)."""
    return reference_ssim(luma(a_bgr), luma(b_bgr))
