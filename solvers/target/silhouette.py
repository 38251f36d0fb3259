"""Silhouettes of the target body: rasterised mesh masks, their IoU, signed distance fields, contours.

No bpy. Image pixels with the origin at the top-left corner of the top-left pixel (u right, v down); mask
pixels are image pixels times the mask's scale; index coordinates (col, row) put pixel centres at
integers. Camera points are OpenCV's camera frame, metres.
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, FloatArray, UInt8Array
from ..body.camera import MIN_DEPTH_M, project
from ..errors import SolverInputError

#: Observed mask pixels >= this are the person.
MASK_THRESHOLD = 128
#: A (frame, view) silhouette with fewer person pixels than this is not used.
MIN_MASK_PIXELS = 20


def render_silhouette(
    vertices_cam: npt.ArrayLike,
    faces: npt.ArrayLike,
    k_matrix: npt.ArrayLike,
    size: tuple[int, int],
    *,
    closed: bool = False,
) -> UInt8Array:
    """Binary silhouette of a triangle mesh: the union of its projected triangles.

    A pixel is set when its centre lies inside (or on an edge of) a projected triangle; triangles with a
    vertex behind ``MIN_DEPTH_M`` are skipped. Vectorised edge-function rasterisation (cv2.fillPoly with
    many polygons fills by parity, so overlapping triangles would cancel).

    Args:
        vertices_cam: (V, 3) float, metres, OpenCV camera frame.
        faces: (T, 3) int triangle vertex indices (counter-clockwise seen from outside when ``closed``).
        k_matrix: (3, 3) intrinsics of the output image, pixels (for a mask at scale s of an image with
            intrinsics K use ``diag(s, s, 1) @ K``).
        size: (width, height) of the output, pixels.
        closed: the mesh is closed (watertight, like the MakeHuman body): only the triangles facing the
            camera are drawn, which gives the same silhouette in half the time.

    Returns:
        (height, width) uint8, 255 inside, 0 outside.

    Raises:
        SolverInputError: bad shapes or size.
    """
    v = np.asarray(vertices_cam, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    w, h = int(size[0]), int(size[1])
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or w < 1 or h < 1:
        raise SolverInputError(
            f"render_silhouette needs vertices (V, 3), faces (T, 3) and a positive size, "
            f"got {v.shape}, {f.shape}, {size}"
        )
    if f.size and (f.min() < 0 or f.max() >= v.shape[0]):
        raise SolverInputError(f"faces index vertices 0..{v.shape[0] - 1}, got {f.min()}..{f.max()}")
    out = np.zeros((h, w), dtype=np.uint8)
    z = v[:, 2] > MIN_DEPTH_M
    f = f[z[f[:, 0]] & z[f[:, 1]] & z[f[:, 2]]]
    if closed:
        f = f[front_facing(v, f)]
    if f.size == 0:
        return out
    uv = project(k_matrix, v) - 0.5  # pixel-index coordinates: pixel centres at integers
    x0, x1, x2 = uv[f[:, 0], 0], uv[f[:, 1], 0], uv[f[:, 2], 0]
    y0, y1, y2 = uv[f[:, 0], 1], uv[f[:, 1], 1], uv[f[:, 2], 1]
    lx = np.maximum(np.ceil(np.minimum(np.minimum(x0, x1), x2) - 1e-9), 0).astype(np.int64)
    ly = np.maximum(np.ceil(np.minimum(np.minimum(y0, y1), y2) - 1e-9), 0).astype(np.int64)
    hx = np.minimum(np.floor(np.maximum(np.maximum(x0, x1), x2) + 1e-9), w - 1).astype(np.int64)
    hy = np.minimum(np.floor(np.maximum(np.maximum(y0, y1), y2) + 1e-9), h - 1).astype(np.int64)
    area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
    keep = np.flatnonzero((hx >= lx) & (hy >= ly) & (np.abs(area) > 1e-12))
    flip = area[keep] < 0  # make every triangle counter-clockwise in (x right, y down) coordinates
    tri = np.stack([x0[keep], y0[keep], x1[keep], y1[keep], x2[keep], y2[keep]], axis=1)
    tri[flip, 2:4], tri[flip, 4:6] = tri[flip, 4:6], tri[flip, 2:4].copy()
    lx, ly, ex, ey = lx[keep], ly[keep], hx[keep] - lx[keep] + 1, hy[keep] - ly[keep] + 1
    side = np.maximum(ex, ey)
    for lo_side, hi_side in ((1, 1), (2, 2), (3, 4), (5, 8), (9, 16), (17, 64), (65, 1 << 30)):
        sel = np.flatnonzero((side >= lo_side) & (side <= hi_side))
        if sel.size == 0:
            continue
        m = int(side[sel].max())
        oy, ox = np.divmod(np.arange(m * m), m)
        step = max(1, 2_000_000 // (m * m))
        for s0 in range(0, sel.size, step):
            idx = sel[s0 : s0 + step]
            px = lx[idx, None] + ox[None]
            py = ly[idx, None] + oy[None]
            ok = (ox[None] < ex[idx, None]) & (oy[None] < ey[idx, None])
            t = tri[idx]
            for a, b in ((0, 2), (2, 4), (4, 0)):
                ax, ay, bx, by = t[:, a, None], t[:, a + 1, None], t[:, b, None], t[:, b + 1, None]
                ok &= (bx - ax) * (py - ay) - (by - ay) * (px - ax) >= -1e-9
            out[py[ok], px[ok]] = 255
    return out


def front_facing(v_cam: FloatArray, faces: npt.NDArray[np.int64]) -> BoolArray:
    """(T,) bool, the triangle's outward normal points towards the camera (counter-clockwise faces)."""
    a, b, c = v_cam[faces[:, 0]], v_cam[faces[:, 1]], v_cam[faces[:, 2]]
    # (b - a) × (c - a) · (-a) = -a · (b × c)
    det = (
        a[:, 0] * (b[:, 1] * c[:, 2] - b[:, 2] * c[:, 1])
        + a[:, 1] * (b[:, 2] * c[:, 0] - b[:, 0] * c[:, 2])
        + a[:, 2] * (b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0])
    )
    return np.asarray(det < 0)


def silhouette_iou(model_mask: npt.ArrayLike, observed_mask: npt.ArrayLike) -> float:
    """Intersection over union of two masks of the same size.

    Args:
        model_mask: (h, w) bool, or uint8 0..255 (>= 128 is inside).
        observed_mask: (h, w) the same.

    Returns:
        IoU in [0, 1]; 1.0 when both are empty.

    Raises:
        SolverInputError: the masks differ in shape.
    """
    a, b = _binary(model_mask), _binary(observed_mask)
    if a.shape != b.shape:
        raise SolverInputError(f"masks differ in shape: {a.shape} and {b.shape}; render at the mask's size")
    union = int(np.count_nonzero(a | b))
    return 1.0 if union == 0 else float(np.count_nonzero(a & b)) / union


def _binary(mask: npt.ArrayLike) -> BoolArray:
    m = np.asarray(mask)
    if m.dtype == np.bool_:
        return m
    return np.asarray(m >= MASK_THRESHOLD)


def signed_distance(mask: npt.ArrayLike) -> FloatArray:
    """Signed distance to a binary mask's boundary, pixels: + outside, − inside, 0 half-way between.

    Args:
        mask: (h, w) bool, or uint8 (>= 128 is inside).

    Returns:
        (h, w) float64, at the pixel centres.
    """
    m = _binary(mask)
    if not m.any():
        return np.full(m.shape, float(np.hypot(m.shape[0], m.shape[1])))
    if m.all():
        return np.full(m.shape, -float(np.hypot(m.shape[0], m.shape[1])))
    m8 = m.astype(np.uint8)
    outside = cv2.distanceTransform(1 - m8, cv2.DIST_L2, cv2.DIST_MASK_PRECISE).astype(np.float64)
    inside = cv2.distanceTransform(m8, cv2.DIST_L2, cv2.DIST_MASK_PRECISE).astype(np.float64)
    out: FloatArray = np.where(m, 0.5 - inside, outside - 0.5)
    return out


def bilinear(grid: FloatArray, xy: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Bilinear value (N,) and exact gradient (N, 2) of ``grid`` at index coordinates xy (N, 2) = (col, row).

    Outside the grid the value is clamped and the gradient across that border is zero.
    """
    h, w = grid.shape
    x = np.clip(xy[:, 0], 0.0, w - 1.0)
    y = np.clip(xy[:, 1], 0.0, h - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), max(w - 2, 0))
    y0 = np.minimum(np.floor(y).astype(np.int64), max(h - 2, 0))
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = x - x0, y - y0
    g00, g01, g10, g11 = grid[y0, x0], grid[y0, x1], grid[y1, x0], grid[y1, x1]
    val = (1 - fy) * ((1 - fx) * g00 + fx * g01) + fy * ((1 - fx) * g10 + fx * g11)
    gx = (1 - fy) * (g01 - g00) + fy * (g11 - g10)
    gy = (1 - fx) * (g10 - g00) + fx * (g11 - g01)
    inside_x = (xy[:, 0] >= 0.0) & (xy[:, 0] <= w - 1.0)
    inside_y = (xy[:, 1] >= 0.0) & (xy[:, 1] <= h - 1.0)
    return val, np.stack([gx * inside_x, gy * inside_y], axis=1)


def observed_contour(sdf: FloatArray, n_max: int) -> tuple[FloatArray, FloatArray]:
    """Boundary points (N, 2) of an observed mask and their outward normals (N, 2), mask index coords.

    Inside pixels with an outside 4-neighbour, moved half a pixel outwards; pixels on the image border
    are left out (the person is cut there, not outlined). At most ``n_max``, evenly strided.
    """
    inside = sdf < 0
    edge = np.zeros_like(inside)
    edge[1:-1, 1:-1] = inside[1:-1, 1:-1] & ~(
        inside[:-2, 1:-1] & inside[2:, 1:-1] & inside[1:-1, :-2] & inside[1:-1, 2:]
    )
    rows, cols = np.nonzero(edge)
    if rows.size == 0:
        return np.zeros((0, 2)), np.zeros((0, 2))
    stride = max(1, int(np.ceil(rows.size / n_max)))
    pts = np.stack([cols, rows], axis=1).astype(np.float64)[::stride]
    val, grad = bilinear(sdf, pts)
    norm = np.linalg.norm(grad, axis=1, keepdims=True)
    n = grad / np.maximum(norm, 1e-9)
    return pts - val[:, None] * n, n


def mesh_edges(faces: npt.NDArray[np.int64]) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Unique edges of a triangle mesh and their faces.

    Args:
        faces: (T, 3) int64 vertex indices.

    Returns:
        (E, 2) int64 edge vertices (sorted per edge), and (E, 2) int64 their one or two faces (−1 where
        the edge has one).
    """
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    face_of = np.tile(np.arange(faces.shape[0]), 3)
    key = np.sort(e, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, face_of = key[order], face_of[order]
    first = np.ones(key.shape[0], dtype=bool)
    first[1:] = np.any(key[1:] != key[:-1], axis=1)
    starts = np.flatnonzero(first)
    counts = np.diff(np.append(starts, key.shape[0]))
    second = np.where(counts >= 2, face_of[np.minimum(starts + 1, key.shape[0] - 1)], -1)
    return key[starts], np.stack([face_of[starts], second], axis=1)
