"""Pinhole camera: intrinsics, projection and its derivative.

No bpy. Camera frame (OpenCV's): x right, y down, z forward (into the scene), metres; image pixels
with the origin at the top-left corner of the top-left pixel, u right, v down.

``R_cam_from_body`` maps doasido body space (Y up, facing +Z) into the camera frame for a body that
stands upright and faces the camera: a half turn about X.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray
from ..errors import SolverInputError

#: Points closer than this (or behind the camera) project as if at this depth, so residuals stay finite.
MIN_DEPTH_M = 1e-3

#: Body space (Y up, facing +Z) to camera frame (y down, z forward): a half turn about X.
R_CAM_FROM_BODY: FloatArray = np.diag([1.0, -1.0, -1.0])


def intrinsics(width: int, height: int, focal_px: float) -> FloatArray:
    """Intrinsic matrix K with square pixels and the principal point at the image centre.

    Args:
        width: image width, pixels.
        height: image height, pixels.
        focal_px: focal length, pixels.

    Returns:
        (3, 3) float64 K.
    """
    if width <= 0 or height <= 0 or not np.isfinite(focal_px) or focal_px <= 0:
        raise SolverInputError(
            f"camera needs a positive size and focal length, got {width}x{height}, f={focal_px}"
        )
    return np.array([[focal_px, 0.0, width / 2.0], [0.0, focal_px, height / 2.0], [0.0, 0.0, 1.0]])


def project(k_matrix: npt.ArrayLike, points_cam: npt.ArrayLike) -> FloatArray:
    """Project camera-frame points to pixels.

    Args:
        k_matrix: (3, 3) intrinsics.
        points_cam: (..., 3) float, metres, camera frame, z > 0.

    Returns:
        (..., 2) float64 pixels (u, v).
    """
    k = np.asarray(k_matrix, dtype=np.float64)
    p = np.asarray(points_cam, dtype=np.float64)
    z = np.maximum(p[..., 2:3], MIN_DEPTH_M)
    uv = p[..., :2] / z
    return np.stack(
        [k[0, 0] * uv[..., 0] + k[0, 1] * uv[..., 1] + k[0, 2], k[1, 1] * uv[..., 1] + k[1, 2]], axis=-1
    )


def project_jacobian(k_matrix: npt.ArrayLike, points_cam: npt.ArrayLike) -> FloatArray:
    """Derivative of :func:`project` with respect to the camera-frame point.

    Args:
        k_matrix: (3, 3) intrinsics.
        points_cam: (..., 3) float, metres, camera frame, z > 0.

    Returns:
        (..., 2, 3) float64, pixels per metre.
    """
    k = np.asarray(k_matrix, dtype=np.float64)
    p = np.asarray(points_cam, dtype=np.float64)
    x, y, z = p[..., 0], p[..., 1], np.maximum(p[..., 2], MIN_DEPTH_M)
    iz = 1.0 / z
    out = np.zeros((*p.shape[:-1], 2, 3))
    out[..., 0, 0] = k[0, 0] * iz
    out[..., 0, 1] = k[0, 1] * iz
    out[..., 0, 2] = -(k[0, 0] * x + k[0, 1] * y) * iz * iz
    out[..., 1, 1] = k[1, 1] * iz
    out[..., 1, 2] = -k[1, 1] * y * iz * iz
    return out
