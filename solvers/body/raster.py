"""A vectorised CPU triangle rasteriser with an exact z-buffer, and a textured-mesh renderer.

No bpy. Camera frame (OpenCV's, as :mod:`solvers.body.camera`): x right, y down, z forward, metres. Image
pixels: origin at the top-left corner of the top-left pixel, u right, v down; pixel (row i, column j)
is sampled at its centre (u, v) = (j + 0.5, i + 0.5).

Texture images are stored top row first (as PNG files and numpy arrays); UV coordinates follow Blender:
u right, v **up**, (0, 0) the bottom-left corner of the image. A texture of Ht rows and Wt columns has
texel (row r, column c) centred at (u, v) = ((c + 0.5) / Wt, 1 − (r + 0.5) / Ht).

How it works: every triangle's pixel bounding box is enumerated in one flat numpy array (triangles are
processed in batches of at most ``max_candidates`` candidate pixels), the barycentric edge functions
keep the pixel centres inside it (edges inclusive), and each pixel keeps the candidate with the
smallest depth (float32), ties going to the lower triangle id. This is an exact z-buffer: the result
does not depend on the triangle order. Barycentrics are perspective-correct, so
``sum_i b_i * vertices[triangles[t, i]]`` is the 3D surface point seen at the pixel centre.
``tests/unit/test_raster.py`` checks it against a brute-force ray-plane reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from ..arrays import Float32Array, FloatArray, Int32Array, UInt8Array
from ..errors import SolverInputError

#: Triangles with a vertex closer than this (camera z, metres) are dropped, not clipped.
NEAR_M = 1e-3


@dataclass(frozen=True)
class RasterResult:
    """Per-pixel visible surface.

    Attributes:
        triangle_id: (H, W) int32, index of the nearest triangle covering the pixel centre, −1 for background.
        barycentric: (H, W, 3) float32, perspective-correct barycentric weights of the triangle's three
            vertices at the pixel centre (sum 1); zeros for background.
        depth: (H, W) float32, metres, camera z of the visible surface at the pixel centre; +inf for
            background. For :func:`rasterize_2d` it is the interpolated per-vertex value instead.
    """

    triangle_id: Int32Array
    barycentric: Float32Array
    depth: Float32Array

    @property
    def mask(self) -> npt.NDArray[np.bool_]:
        """(H, W) bool, pixels covered by some triangle."""
        out: npt.NDArray[np.bool_] = self.triangle_id >= 0
        return out


@dataclass(frozen=True)
class RenderResult:
    """A rendered view of a textured mesh.

    Attributes:
        image: (H, W, 3) uint8 RGB; background pixels hold the background colour.
        mask: (H, W) uint8, 0..255, fraction of the pixel covered by the mesh (0 or 255 without
            supersampling).
    """

    image: UInt8Array
    mask: UInt8Array


def _check_size(size: tuple[int, int]) -> tuple[int, int]:
    try:
        width, height = (int(s) for s in size)
    except (TypeError, ValueError):
        raise SolverInputError(f"image size must be (width, height) in pixels, got {size!r}") from None
    if width <= 0 or height <= 0 or width * height > 1 << 26:
        raise SolverInputError(
            f"image size must be positive and at most 8192x8192 pixels, got {width}x{height}"
        )
    return width, height


def _check_triangles(triangles: npt.ArrayLike, n_vertices: int) -> npt.NDArray[np.int64]:
    tris = np.asarray(triangles)
    if tris.ndim != 2 or tris.shape[1] != 3 or not np.issubdtype(tris.dtype, np.integer):
        raise SolverInputError(f"triangles must be a (T, 3) integer array, got {tris.dtype} {tris.shape}")
    tris = tris.astype(np.int64)
    if tris.size and (tris.min() < 0 or tris.max() >= n_vertices):
        raise SolverInputError(
            f"triangle vertex indices must be in [0, {n_vertices - 1}] (the vertex count), "
            f"got [{tris.min()}, {tris.max()}]"
        )
    return tris


def check_k_matrix(k_matrix: npt.ArrayLike) -> FloatArray:
    """Validate a pinhole intrinsic matrix.

    Args:
        k_matrix: (3, 3) float, pixels, ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``.

    Returns:
        (3, 3) float64 K.

    Raises:
        SolverInputError: wrong shape, non-finite, bottom row not (0, 0, 1), or fx, fy not > 0 (singular
            or mirrored).
    """
    k = np.asarray(k_matrix, dtype=np.float64)
    if k.shape != (3, 3) or not np.all(np.isfinite(k)):
        raise SolverInputError(f"K must be a finite (3, 3) intrinsic matrix, got shape {k.shape}")
    if not np.allclose(k[2], [0.0, 0.0, 1.0]) or abs(k[1, 0]) > 1e-9:
        raise SolverInputError(f"K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got rows {k.tolist()}")
    if not (k[0, 0] > 1e-9 and k[1, 1] > 1e-9):
        raise SolverInputError(
            f"K is not invertible or is mirrored: fx = {k[0, 0]:g}, fy = {k[1, 1]:g} pixels; both must be > 0"
        )
    return k


def _as_result(
    tbuf: Int32Array, bbuf: Float32Array, zbuf: Float32Array, width: int, height: int
) -> RasterResult:
    """The flat (H*W,) buffers as an (H, W) :class:`RasterResult`."""
    return RasterResult(
        tbuf.reshape(height, width), bbuf.reshape(height, width, 3), zbuf.reshape(height, width)
    )


def _keep_nearest(
    pix: npt.NDArray[np.int64],
    d32: Float32Array,
    tri: Int32Array,
    bary: FloatArray,
    zbuf: Float32Array,
    tbuf: Int32Array,
    bbuf: Float32Array,
) -> None:
    """Write one batch of candidates into the z-buffer, in place: the nearest per pixel, lowest id on ties.

    Args:
        pix: (N,) int64 flat pixel index (row * W + column) of each candidate.
        d32: (N,) float32 depth (or value) of each candidate.
        tri: (N,) int32 triangle id of each candidate, non-decreasing.
        bary: (N, 3) float64 barycentrics of each candidate.
        zbuf: (H*W,) float32 depth buffer, updated.
        tbuf: (H*W,) int32 triangle-id buffer, updated.
        bbuf: (H*W, 3) float32 barycentric buffer, updated.
    """
    # Sort by (pixel, depth); candidates come in increasing triangle order, and the stable sort keeps
    # that order among equal depths, so the first per pixel is the nearest, lowest id on ties.
    if np.all(d32 >= 0):
        key = (pix << 31) | d32.view(np.int32).astype(np.int64)
        order = np.argsort(key, kind="stable")
    else:
        order = np.lexsort((d32, pix))
    pix_s = pix[order]
    first = np.ones(order.size, dtype=bool)
    first[1:] = pix_s[1:] != pix_s[:-1]
    win = order[first]
    pw, dw, tw = pix[win], d32[win], tri[win]
    better = (dw < zbuf[pw]) | ((dw == zbuf[pw]) & (tw < tbuf[pw]))
    pw, win = pw[better], win[better]
    zbuf[pw] = d32[win]
    tbuf[pw] = tri[win]
    bbuf[pw] = bary[win]


def rasterize_2d(
    points_px: npt.ArrayLike,
    values: npt.ArrayLike,
    triangles: npt.ArrayLike,
    size: tuple[int, int],
    *,
    perspective: bool = False,
    max_candidates: int = 1 << 21,
) -> RasterResult:
    """Rasterise triangles given in pixel coordinates, keeping the smallest value per pixel.

    Args:
        points_px: (V, 2) float, pixels (u right, v down, origin at the image's top-left corner).
        values: (V,) float, the per-vertex key the z-buffer minimises (camera depth in metres, or a
            constant for a flat layout such as a UV map).
        triangles: (T, 3) int, vertex indices.
        size: (W, H) output size, pixels.
        perspective: True when ``values`` are camera depths: depth and barycentrics are then interpolated
            perspective-correctly (1/z linear in the image); False interpolates linearly in the image.
        max_candidates: candidate pixels evaluated per batch (bounds the memory, about 100 bytes each).

    Returns:
        RasterResult at (H, W); ``depth`` holds the interpolated value.
    """
    width, height = _check_size(size)
    xy = np.asarray(points_px, dtype=np.float64)
    z = np.asarray(values, dtype=np.float64).reshape(-1)
    if xy.ndim != 2 or xy.shape[1] != 2 or z.shape[0] != xy.shape[0]:
        raise SolverInputError(f"points must be (V, 2) with one value each, got {xy.shape} and {z.shape}")
    tris = _check_triangles(triangles, xy.shape[0])
    n_pix = width * height
    zbuf = np.full(n_pix, np.inf, dtype=np.float32)
    tbuf = np.full(n_pix, -1, dtype=np.int32)
    bbuf = np.zeros((n_pix, 3), dtype=np.float32)
    if tris.shape[0] == 0:
        return _as_result(tbuf, bbuf, zbuf, width, height)

    p = xy[tris]  # (T, 3, 2)
    zt = z[tris]  # (T, 3)
    x0, y0 = p[:, 0, 0], p[:, 0, 1]
    d1 = p[:, 1] - p[:, 0]
    d2 = p[:, 2] - p[:, 0]
    area = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    ok = np.all(np.isfinite(p), axis=(1, 2)) & np.all(np.isfinite(zt), axis=1) & (np.abs(area) > 1e-12)
    if perspective:
        ok &= np.all(zt > NEAR_M, axis=1)
    with np.errstate(invalid="ignore"):
        c_lo = np.clip(np.ceil(p[..., 0].min(axis=1) - 0.5), 0, width - 1)
        c_hi = np.clip(np.floor(p[..., 0].max(axis=1) - 0.5), -1, width - 1)
        r_lo = np.clip(np.ceil(p[..., 1].min(axis=1) - 0.5), 0, height - 1)
        r_hi = np.clip(np.floor(p[..., 1].max(axis=1) - 0.5), -1, height - 1)
    ok &= (c_hi >= c_lo) & (r_hi >= r_lo)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return _as_result(tbuf, bbuf, zbuf, width, height)
    nx = (c_hi[idx] - c_lo[idx] + 1).astype(np.int64)
    ny = (r_hi[idx] - r_lo[idx] + 1).astype(np.int64)
    count = nx * ny
    inv = 1.0 / area[idx]
    # Barycentric edge-function coefficients: l1 = a1 dx + b1 dy, l2 = a2 dx + b2 dy (dx, dy from vertex 0).
    a1, b1 = d2[idx, 1] * inv, -d2[idx, 0] * inv
    a2, b2 = -d1[idx, 1] * inv, d1[idx, 0] * inv
    iz = 1.0 / zt[idx] if perspective else zt[idx]
    cl, rl, xs, ys = c_lo[idx].astype(np.int64), r_lo[idx].astype(np.int64), x0[idx], y0[idx]

    ends = np.cumsum(count)
    start = 0
    budget = max(int(max_candidates), 1)
    while start < idx.size:
        base = int(ends[start - 1]) if start else 0
        stop = max(int(np.searchsorted(ends, base + budget, side="right")), start + 1)
        sl = slice(start, stop)
        cnt = count[sl]
        local = np.repeat(np.arange(stop - start), cnt)
        offs = np.arange(int(cnt.sum()), dtype=np.int64) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        w = nx[sl][local]
        px = cl[sl][local] + offs % w
        py = rl[sl][local] + offs // w
        dx = px + 0.5 - xs[sl][local]
        dy = py + 0.5 - ys[sl][local]
        l1 = a1[sl][local] * dx + b1[sl][local] * dy
        l2 = a2[sl][local] * dx + b2[sl][local] * dy
        l0 = 1.0 - l1 - l2
        eps = -1e-9
        inside = (l0 >= eps) & (l1 >= eps) & (l2 >= eps)
        local, px, py, l0, l1, l2 = local[inside], px[inside], py[inside], l0[inside], l1[inside], l2[inside]
        izc = iz[sl][local]
        if perspective:
            q = np.stack([l0 * izc[:, 0], l1 * izc[:, 1], l2 * izc[:, 2]], axis=1)
            s = q.sum(axis=1)
            depth = 1.0 / s
            bary = q / s[:, None]
        else:
            bary = np.stack([l0, l1, l2], axis=1)
            depth = (bary * izc).sum(axis=1)
        _keep_nearest(
            py * width + px, depth.astype(np.float32), idx[sl][local].astype(np.int32), bary, zbuf, tbuf, bbuf
        )
        start = stop
    return _as_result(tbuf, bbuf, zbuf, width, height)


def rasterize(
    vertices_cam: npt.ArrayLike,
    triangles: npt.ArrayLike,
    k_matrix: npt.ArrayLike,
    size: tuple[int, int],
    *,
    max_candidates: int = 1 << 21,
) -> RasterResult:
    """Rasterise a mesh seen by a pinhole camera with an exact z-buffer.

    Args:
        vertices_cam: (V, 3) float, metres, camera frame (x right, y down, z forward).
        triangles: (T, 3) int, vertex indices (either winding; nothing is culled, the z-buffer resolves).
        k_matrix: (3, 3) float intrinsics, pixels.
        size: (W, H) image size, pixels.
        max_candidates: candidate pixels per batch (memory bound).

    Returns:
        RasterResult at (H, W): triangle id, perspective-correct barycentrics, camera depth (metres).
        Triangles with a vertex at z <= :data:`NEAR_M` are dropped.

    Raises:
        SolverInputError: bad shapes, indices out of range, or K not a valid intrinsic matrix.
    """
    k = check_k_matrix(k_matrix)
    v = np.asarray(vertices_cam, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise SolverInputError(f"vertices must be a (V, 3) camera-frame array in metres, got shape {v.shape}")
    z = v[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xn, yn = v[:, 0] / z, v[:, 1] / z
    uv = np.stack([k[0, 0] * xn + k[0, 1] * yn + k[0, 2], k[1, 1] * yn + k[1, 2]], axis=1)
    uv[z <= NEAR_M] = np.nan
    return rasterize_2d(uv, z, triangles, size, perspective=True, max_candidates=max_candidates)


def check_texture(texture: npt.ArrayLike, name: str = "texture") -> UInt8Array:
    """Validate an RGB uint8 image.

    Args:
        texture: (H, W, 3) uint8 RGB.
        name: what to call it in the error message.

    Returns:
        the array, C-contiguous.
    """
    t = np.asarray(texture)
    if t.ndim != 3 or t.shape[2] != 3 or t.dtype != np.uint8 or t.shape[0] < 2 or t.shape[1] < 2:
        raise SolverInputError(f"{name} must be an (H, W, 3) uint8 RGB image, got {t.dtype} {t.shape}")
    return np.ascontiguousarray(t)


def check_triangle_uvs(triangle_uvs: npt.ArrayLike, n_triangles: int) -> FloatArray:
    """Validate per-triangle corner UVs.

    Args:
        triangle_uvs: (T, 3, 2) float, UV of each triangle corner (u right, v up, [0, 1]).
        n_triangles: T.

    Returns:
        (T, 3, 2) float64.
    """
    uv = np.asarray(triangle_uvs, dtype=np.float64)
    if uv.shape != (n_triangles, 3, 2) or not np.all(np.isfinite(uv)):
        raise SolverInputError(
            f"triangle UVs must be finite (T, 3, 2) with T = {n_triangles} triangles, got shape {uv.shape}"
        )
    return uv


def uv_to_texel(uv: npt.ArrayLike, tex_width: int, tex_height: int) -> FloatArray:
    """UV coordinates to continuous texel coordinates (column, row), texel centres at integers.

    Args:
        uv: (..., 2) float, u right, v up, [0, 1].
        tex_width: texture columns.
        tex_height: texture rows (stored top row first).

    Returns:
        (..., 2) float64 (x = column, y = row), as ``cv2.remap`` takes them.
    """
    a = np.asarray(uv, dtype=np.float64)
    return np.stack([a[..., 0] * tex_width - 0.5, (1.0 - a[..., 1]) * tex_height - 0.5], axis=-1)


def sample_bilinear(
    image: npt.NDArray[np.uint8] | npt.NDArray[np.float32], xy: npt.ArrayLike
) -> Float32Array:
    """Bilinearly sample an image at continuous pixel coordinates (pixel centres at integers).

    Args:
        image: (H, W) or (H, W, C) uint8 or float32 image.
        xy: (N, 2) float, (x = column, y = row); outside the image the border is replicated.

    Returns:
        (N,) or (N, C) float32 samples, in the image's units.
    """
    p = np.asarray(xy, dtype=np.float32).reshape(-1, 2)
    n = p.shape[0]
    cols = 1024
    rows = max(1, -(-n // cols))
    mx = np.zeros(rows * cols, dtype=np.float32)
    my = np.zeros(rows * cols, dtype=np.float32)
    mx[:n], my[:n] = p[:, 0], p[:, 1]
    out = cv2.remap(
        image,
        mx.reshape(rows, cols),
        my.reshape(rows, cols),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )
    flat = np.asarray(out, dtype=np.float32).reshape(rows * cols, *image.shape[2:])
    return flat[:n]


def render_texture(
    vertices_cam: npt.ArrayLike,
    triangles: npt.ArrayLike,
    triangle_uvs: npt.ArrayLike,
    texture: npt.ArrayLike,
    k_matrix: npt.ArrayLike,
    size: tuple[int, int],
    *,
    supersample: int = 1,
    background: tuple[int, int, int] = (0, 0, 0),
) -> RenderResult:
    """Render a textured mesh (flat albedo, no lighting) with bilinear texture sampling.

    Made for known-answer views in tests and benchmarks: the colour of a pixel is the texture at the UV
    of the surface point seen at the pixel centre.

    Args:
        vertices_cam: (V, 3) float, metres, camera frame (x right, y down, z forward).
        triangles: (T, 3) int, vertex indices.
        triangle_uvs: (T, 3, 2) float, UV of each triangle corner (u right, v up, [0, 1]).
        texture: (Ht, Wt, 3) uint8 RGB, stored top row first (v = 1 is row 0).
        k_matrix: (3, 3) float intrinsics, pixels, for the output size.
        size: (W, H) output size, pixels.
        supersample: render at this many times the size per axis, then area-average (anti-aliasing);
            the mask becomes the covered fraction.
        background: RGB colour of uncovered pixels.

    Returns:
        RenderResult with image (H, W, 3) uint8 and mask (H, W) uint8 0..255.
    """
    tex = check_texture(texture)
    width, height = _check_size(size)
    ss = int(supersample)
    if ss < 1 or ss > 8:
        raise SolverInputError(f"supersample must be 1..8, got {supersample}")
    tris = _check_triangles(triangles, np.asarray(vertices_cam).reshape(-1, 3).shape[0])
    uvs = check_triangle_uvs(triangle_uvs, tris.shape[0])
    k = check_k_matrix(k_matrix).copy()
    if ss > 1:
        # Pixel (i, j) of the big image covers [j/ss, (j+1)/ss) of the small one: scale K about the corner.
        k[:2] *= ss
    r = rasterize(vertices_cam, tris, k, (width * ss, height * ss))
    tid = r.triangle_id.reshape(-1)
    hit = np.flatnonzero(tid >= 0)
    uv = np.einsum("nk,nkc->nc", r.barycentric.reshape(-1, 3)[hit].astype(np.float64), uvs[tid[hit]])
    colours = sample_bilinear(tex, uv_to_texel(uv, tex.shape[1], tex.shape[0]))
    img = np.empty((tid.size, 3), dtype=np.float32)
    img[:] = np.asarray(background, dtype=np.float32)
    img[hit] = colours
    cover = (tid >= 0).astype(np.float32) * 255.0
    img_big = img.reshape(height * ss, width * ss, 3)
    cov_big = cover.reshape(height * ss, width * ss)
    if ss > 1:
        img_big = np.asarray(cv2.resize(img_big, (width, height), interpolation=cv2.INTER_AREA), np.float32)
        cov_big = np.asarray(cv2.resize(cov_big, (width, height), interpolation=cv2.INTER_AREA), np.float32)
    image = np.clip(np.rint(img_big), 0, 255).astype(np.uint8)
    mask = np.clip(np.rint(cov_big), 0, 255).astype(np.uint8)
    return RenderResult(image=image, mask=mask)
