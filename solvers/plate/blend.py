"""Poisson blending of the rendered character into the plate: the paper's optional post-pass (issue #6 §2).

No bpy; numpy and OpenCV (``cv2.seamlessClone``). Images are (H, W, C) uint8 arrays: the plate in
BGR order (cv2's), the render in RGBA order with straight alpha.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from ..arrays import UInt8Array
from ..errors import SolverInputError

#: The blend modes and their cv2.seamlessClone flags.
BLEND_FLAGS = {"normal": cv2.NORMAL_CLONE, "mixed": cv2.MIXED_CLONE}


def poisson_blend(
    plate_bgr: Any,
    render_rgba: Any,
    *,
    mode: str = "normal",
    alpha_threshold: float = 0.5,
    dilate_px: int = 2,
) -> UInt8Array:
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
    if mode not in BLEND_FLAGS:
        raise SolverInputError(f"mode {mode!r}: use one of {', '.join(BLEND_FLAGS)}")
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
    mask: npt.NDArray[Any] = (a[..., 0] > alpha_threshold).astype(np.uint8) * 255
    if dilate_px > 0:
        mask = cv2.dilate(mask, np.ones((2 * dilate_px + 1, 2 * dilate_px + 1), np.uint8))
    if not mask.any():
        copy: UInt8Array = plate.copy()
        return copy
    pad = dilate_px + 3
    src = cv2.copyMakeBorder(comp, pad, pad, pad, pad, cv2.BORDER_REFLECT)
    dst = cv2.copyMakeBorder(plate, pad, pad, pad, pad, cv2.BORDER_REFLECT)
    m = cv2.copyMakeBorder(mask, pad, pad, pad, pad, cv2.BORDER_CONSTANT)  # zeros outside
    x, y, w, h = cv2.boundingRect(m)
    # seamlessClone centres the mask's bounding box at `centre`; this centre puts it back in place.
    centre = (x + w // 2, y + h // 2)
    cloned = cv2.seamlessClone(src, dst, m, centre, BLEND_FLAGS[mode])
    out: UInt8Array = np.asarray(cloned[pad:-pad, pad:-pad], dtype=np.uint8)
    keep = mask == 0
    out[keep] = plate[keep]  # exactly the plate outside the mask
    return out
