"""Texture of the target person on MakeHuman's UV layout, baked from video frames (issue #5 §2).

No bpy. Conventions:

* Camera frame (OpenCV's, as :mod:`solvers.body.camera`): x right, y down, z forward, metres; pixels with the
  origin at the top-left corner of the top-left pixel, u right, v down.
* Body space (rest mesh): metres, Y up, facing +Z, the character's left is +X.
* UV: Blender's, u right, v **up**, (0, 0) the bottom-left corner. Texture images (S, S, 3) uint8 RGB are
  stored **top row first** (numpy / PNG order): texel (row r, column c) is centred at
  (u, v) = ((c + 0.5) / S, 1 − (r + 0.5) / S). Saved as PNG (RGB, convert to BGR for ``cv2.imwrite``),
  Blender maps it onto the MakeHuman UVs without any flip. Writing ``Image.pixels`` directly needs
  ``image[::-1]`` first: Blender's pixel buffer starts at the bottom row.
* Images of the footage are RGB uint8; masks are uint8 0..255 (≥ 128 is the person). A mask may be at a
  reduced scale (e.g. the segmentation network's): any (h, w) with the image's aspect ratio, within one
  pixel of rounding, is resized bilinearly to the image size.

Pipeline (:func:`bake_texture`): a :class:`solvers.target.uv_layout.UVLayout` rasterises the UV map once
(texel → triangle, barycentrics), finds each texel's mirror image and the face region. Per observation the
posed mesh is rasterised into an exact z-buffer (:mod:`solvers.body.raster`); every texel's surface point
is projected, kept when it is in front (depth within a tolerance of the z-buffer), inside the image and in
the mask, and weighted by viewing angle × mask confidence × a fall-off near silhouettes and depth edges.
The best-weighted samples per texel (at most ``max_samples``) are fused by a robust weighted mean (Huber
reweighting from the weighted median, ``BakeSettings.fusion``).
Then, a few times, the fused texture is rendered back into every frame and the optical flow from that
render to the frame re-reads each frame's colours where the surface really is (the fit is a few pixels
off), and the samples are fused again.
Unseen texels are filled from their mirror texel, then by Telea inpainting in UV space, and the islands
get a gutter of their own colours so bilinear sampling across seams does not bleed background.
:func:`solvers.target.face.fuse_face` re-fuses the face region with sub-pixel registration and detail
enhancement.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import cv2
import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, Float32Array, FloatArray, UInt8Array
from ..body.raster import check_k_matrix, check_texture, rasterize, sample_bilinear, uv_to_texel
from ..errors import SolverInputError
from .uv_layout import UVLayout, vertex_normals

log = logging.getLogger(__name__)


Fusion = Literal["median", "trimmed_mean", "mean", "huber"]

FUSIONS: tuple[str, ...] = ("median", "trimmed_mean", "mean", "huber")


@dataclass(frozen=True)
class Observation:
    """One frame of one view: the fitted, posed mesh in that camera, the image and the person mask.

    Attributes:
        vertices_cam: (V, 3) float, metres, camera frame (x right, y down, z forward), the posed mesh.
        k_matrix: (3, 3) float intrinsics, pixels, for the image size.
        image: (H, W, 3) uint8 RGB.
        mask: (h, w) uint8 0..255 person mask (≥ 128 is the person), at the image size or a reduced
            scale with the same aspect ratio.
        flow: (H, W, 2) float32 image pixels (dx, dy), or None: where the mesh projects a surface point
            to pixel p, its colour is read at p + flow(p) (the residual misalignment of the fitted mesh,
            :func:`observation_flow`); visibility and the angle and border weights stay geometric.
    """

    vertices_cam: npt.ArrayLike
    k_matrix: npt.ArrayLike
    image: npt.ArrayLike
    mask: npt.ArrayLike
    flow: npt.ArrayLike | None = None


@dataclass(frozen=True)
class BakeSettings:
    """Weights, thresholds and fill options of :func:`bake_texture`.

    Attributes:
        min_cos: views more grazing than this cosine (surface normal · ray to the camera) get weight 0;
            above it the weight ramps linearly to 1 at a head-on view.
        depth_tolerance_m: a texel is visible when its camera depth is at most the z-buffer's (minimum over
            the 2×2 pixels it samples) plus this, metres.
        border_px: weight fall-off distance from silhouettes, mask edges and depth edges, image pixels.
        fusion: "huber" (a weighted mean that starts from the median and down-weights samples far from
            it, see :func:`fuse_samples`), "median" (weighted median per channel), "trimmed_mean" (weighted
            mean of the central 1 − 2·trim of the weight) or "mean". Huber is the default since issue #15:
            on bench-target (fitted meshes a few to 14 px off, noisy renders) it raises the texture SSIM
            over the median's on the four shapes measured, and it keeps most of the median's resistance to
            occluders the mask misses (BENCHMARKS.md; ``tests/unit/test_texture.py``).
        trim: weight fraction trimmed at each end by "trimmed_mean".
        huber_scale: "huber"'s scale, RGB levels (Euclidean distance over the three channels): a sample
            this far or nearer from the estimate keeps its weight, a farther one gets weight × scale /
            distance.
        max_samples: at most this many best-weighted observations are kept per texel (bounds memory to
            max_samples × N × 7 bytes: uint8 RGB and a float32 weight; 55 MB at 1024², 12 samples).
        mirror_fill: fill unseen texels from their mirror texel first.
        inpaint_radius: Telea inpainting radius, texels.
        gutter_px: texels of island colour grown outward into the background (0 for none); the rest of
            the background is black.
        align_iterations: rounds of flow alignment after the first fusion (0: off). Each
            renders the current texture into every observation, measures the optical flow from that
            render to the frame and re-fuses with the colours read through the flow ("floating
            textures", Eisemann et al. 2008): a fitted mesh a few pixels off no longer blurs and ghosts
            the texture.
        max_flow_px: flow vectors are clipped to this length, image pixels (a larger misalignment is
            the fit's problem, not the texture's).
    """

    min_cos: float = 0.15
    depth_tolerance_m: float = 0.015
    border_px: float = 3.0
    fusion: Fusion = "huber"
    trim: float = 0.25
    huber_scale: float = 40.0
    max_samples: int = 12
    mirror_fill: bool = True
    inpaint_radius: int = 3
    gutter_px: int = 4
    align_iterations: int = 0
    max_flow_px: float = 12.0

    def check(self) -> None:
        """Raise SolverInputError when a setting is out of range."""
        if self.fusion not in FUSIONS:
            raise SolverInputError(f"fusion must be one of {FUSIONS}, got {self.fusion!r}")
        if not 0.0 <= self.min_cos < 1.0:
            raise SolverInputError(f"min_cos must be in [0, 1), got {self.min_cos}")
        if not 0.0 <= self.trim < 0.5:
            raise SolverInputError(f"trim must be in [0, 0.5), got {self.trim}")
        if self.depth_tolerance_m <= 0 or self.border_px < 0:
            raise SolverInputError("depth_tolerance_m must be > 0 and border_px >= 0")
        if not self.huber_scale > 0:
            raise SolverInputError(f"huber_scale must be > 0 (RGB levels), got {self.huber_scale}")
        if self.max_samples < 1 or self.inpaint_radius < 1 or self.gutter_px < 0:
            raise SolverInputError("max_samples and inpaint_radius must be >= 1, gutter_px >= 0")
        if self.align_iterations < 0 or self.max_flow_px <= 0:
            raise SolverInputError("align_iterations must be >= 0 and max_flow_px > 0")


@dataclass(frozen=True)
class ObservationSamples:
    """Colours and weights one observation gives to a set of texels.

    Attributes:
        colour: (n, 3) float32 RGB 0..255, bilinear samples of the image (zero where weight is 0).
        weight: (n,) float32 in [0, 1], angle × mask × border weight; 0 where not visible.
    """

    colour: Float32Array
    weight: Float32Array


def _check_observation(
    obs: Observation, layout: UVLayout, i: int
) -> tuple[FloatArray, FloatArray, UInt8Array, Float32Array]:
    """Validate one observation; return vertices, K, image and the mask resized to the image (0..1)."""
    where = f"observation {i}"
    v = np.asarray(obs.vertices_cam, dtype=np.float64)
    if v.shape != (layout.n_vertices, 3) or not np.all(np.isfinite(v)):
        raise SolverInputError(
            f"{where}: vertices must be finite ({layout.n_vertices}, 3) metres in the camera frame, "
            f"got {v.shape}"
        )
    if not np.any(v[:, 2] > 1e-3):
        raise SolverInputError(
            f"{where}: the mesh is behind the camera (all z <= 0); pass camera-frame vertices"
        )
    try:
        k = check_k_matrix(obs.k_matrix)
    except SolverInputError as err:
        raise SolverInputError(f"{where}: {err}") from None
    img = check_texture(obs.image, f"{where}: image")
    h_img, w_img = img.shape[:2]
    m = np.asarray(obs.mask)
    if m.ndim != 2 or m.dtype != np.uint8:
        raise SolverInputError(f"{where}: mask must be an (h, w) uint8 0..255 image, got {m.dtype} {m.shape}")
    h, w = m.shape
    scale = w / w_img
    if scale <= 0 or abs(h - h_img * scale) > 1.0 + 1e-9 or scale > 1.0 + 1e-9:
        raise SolverInputError(
            f"{where}: mask {w}x{h} is not the image {w_img}x{h_img} at the same or a reduced scale "
            "(same aspect ratio, within a pixel)"
        )
    if int(m.max()) < 128:
        raise SolverInputError(
            f"{where}: the person mask is empty (no value >= 128); drop this frame or fix the mask"
        )
    mf = m.astype(np.float32) / 255.0
    if (h, w) != (h_img, w_img):
        mf = np.asarray(cv2.resize(mf, (w_img, h_img), interpolation=cv2.INTER_LINEAR), dtype=np.float32)
    if obs.flow is not None:
        fl = np.asarray(obs.flow)
        if fl.shape != (h_img, w_img, 2) or not np.all(np.isfinite(fl)):
            raise SolverInputError(
                f"{where}: flow must be finite ({h_img}, {w_img}, 2) pixels (the image's size), "
                f"got {fl.shape}"
            )
    return v, k, img, mf


def project_observation(
    layout: UVLayout,
    observation: Observation,
    *,
    settings: BakeSettings | None = None,
    texels: npt.ArrayLike | None = None,
    index: int = 0,
) -> ObservationSamples:
    """Sample one observation's colours and visibility weights for texels of the layout.

    A texel's surface point (its barycentrics on the posed triangle) is projected with K; it is visible
    when it lies in the image, faces the camera (cosine above ``min_cos``) and its depth is at most the
    z-buffer's minimum over the 2×2 pixels it samples plus ``depth_tolerance_m``. Its weight is the angle
    ramp × the mask value there (bilinear, 0..1, zero below 0.5) × the border fall-off; its colour is
    the bilinear sample of the image.

    Args:
        layout: the UV layout (its triangles are the observation's mesh).
        observation: posed mesh in the camera frame, K, image and mask.
        settings: thresholds and weights; None for the defaults.
        texels: (n,) int indices into the layout's covered texels (``layout.texel``); None for all N.
        index: the observation's number, for error messages.

    Returns:
        ObservationSamples for the n texels.

    Raises:
        SolverInputError: bad shapes, an empty mask, K not invertible, or texel indices out of range.
    """
    st = settings if settings is not None else BakeSettings()
    v, k, img, mask = _check_observation(observation, layout, index)
    h_img, w_img = img.shape[:2]
    sel = np.arange(layout.texel.size) if texels is None else np.asarray(texels, dtype=np.int64).reshape(-1)
    if sel.size and (sel.min() < 0 or sel.max() >= layout.texel.size):
        raise SolverInputError(f"texel indices must be in [0, {layout.texel.size - 1}] (the covered texels)")
    ras = rasterize(v, layout.triangles, k, (w_img, h_img))
    zbuf = ras.depth

    # Edges: depth discontinuities (including silhouettes) and the person-mask boundary.
    zf = np.where(np.isfinite(zbuf), zbuf, np.float32(1e6))
    edge = np.zeros(zbuf.shape, dtype=bool)
    jump_x = np.abs(np.diff(zf, axis=1)) > st.depth_tolerance_m
    jump_y = np.abs(np.diff(zf, axis=0)) > st.depth_tolerance_m
    edge[:, 1:] |= jump_x
    edge[:, :-1] |= jump_x
    edge[1:] |= jump_y
    edge[:-1] |= jump_y
    inside = (mask >= 0.5).astype(np.uint8)
    edge |= inside != cv2.erode(inside, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_REPLICATE)
    if st.border_px > 0:
        dist = cv2.distanceTransform((~edge).astype(np.uint8), cv2.DIST_L2, 3)
        border = np.clip(np.asarray(dist, dtype=np.float32) / np.float32(st.border_px), 0.0, 1.0)
    else:
        border = np.ones(zbuf.shape, dtype=np.float32)

    # Cull whole triangles first: behind the camera, outside the image, or facing away at all three
    # vertices (the interpolated normal cannot then face the camera; 0.01 allows for the ray's change).
    vn = vertex_normals(v, layout.triangles)
    vz = np.where(v[:, 2] > 1e-3, v[:, 2], np.nan)
    vu = k[0, 0] * v[:, 0] / vz + k[0, 1] * v[:, 1] / vz + k[0, 2]
    vv_ = k[1, 1] * v[:, 1] / vz + k[1, 2]
    vcos = -np.einsum("vc,vc->v", vn, v) / np.maximum(np.linalg.norm(v, axis=1), 1e-12)
    tris = layout.triangles
    with np.errstate(invalid="ignore"):
        tri_ok = (
            (np.nanmax(vcos[tris], axis=1) > -0.01)
            & (np.fmax.reduce(vu[tris], axis=1) >= 0)
            & (np.fmin.reduce(vu[tris], axis=1) < w_img)
            & (np.fmax.reduce(vv_[tris], axis=1) >= 0)
            & (np.fmin.reduce(vv_[tris], axis=1) < h_img)
        )
    keep = np.flatnonzero(tri_ok[layout.texel_triangle[sel]])
    n_out = sel.size
    sel = sel[keep]

    tri = tris[layout.texel_triangle[sel]]
    b = layout.texel_barycentric[sel].astype(np.float64)
    points = np.einsum("nk,nkc->nc", b, v[tri])
    normals = np.einsum("nk,nkc->nc", b, vn[tri])
    ray = -points / np.maximum(np.linalg.norm(points, axis=1, keepdims=True), 1e-12)
    cos = np.einsum("nc,nc->n", normals, ray) / np.maximum(np.linalg.norm(normals, axis=1), 1e-12)
    z = points[:, 2]
    front = z > 1e-3
    zs = np.where(front, z, 1.0)
    u = k[0, 0] * points[:, 0] / zs + k[0, 1] * points[:, 1] / zs + k[0, 2]
    vv = k[1, 1] * points[:, 1] / zs + k[1, 2]
    ok = front & (u >= 0) & (u < w_img) & (vv >= 0) & (vv < h_img) & (cos > st.min_cos)
    x, y = u - 0.5, vv - 0.5
    c0 = np.clip(np.floor(x), 0, w_img - 1).astype(np.int64)
    r0 = np.clip(np.floor(y), 0, h_img - 1).astype(np.int64)
    c1, r1 = np.minimum(c0 + 1, w_img - 1), np.minimum(r0 + 1, h_img - 1)
    zmin = np.minimum(np.minimum(zbuf[r0, c0], zbuf[r0, c1]), np.minimum(zbuf[r1, c0], zbuf[r1, c1]))
    ok &= z <= zmin.astype(np.float64) + st.depth_tolerance_m
    xy = np.stack([x, y], axis=1)
    idx = np.flatnonzero(ok)
    bw = sample_bilinear(border, xy[idx])
    xy_img = xy[idx]
    if observation.flow is not None:  # read the colour (and the mask) where the surface point really is
        xy_img = xy_img + sample_bilinear(np.asarray(observation.flow, dtype=np.float32), xy_img)
        xy_img = np.clip(xy_img, 0.0, [w_img - 1.0, h_img - 1.0])
    conf = sample_bilinear(mask, xy_img)
    w_angle = np.clip((cos[idx] - st.min_cos) / (1.0 - st.min_cos), 0.0, 1.0)
    w = (w_angle * conf * bw * (conf >= 0.5)).astype(np.float32)
    good = w > 0
    out_idx = keep[idx[good]]
    weight = np.zeros(n_out, dtype=np.float32)
    weight[out_idx] = w[good]
    colour = np.zeros((n_out, 3), dtype=np.float32)
    colour[out_idx] = sample_bilinear(img, xy_img[good])
    return ObservationSamples(colour=colour, weight=weight)


def observation_flow(
    layout: UVLayout,
    observation: Observation,
    texture: npt.ArrayLike,
    *,
    max_flow_px: float = 12.0,
    margin_px: int = 16,
    work_px: int = 640,
) -> Float32Array:
    """Optical flow from the texture rendered through an observation's mesh to its frame.

    The texture is rendered (:func:`solvers.body.raster.render_texture`) through the posed mesh and pasted
    over the frame (so the background matches itself and pulls the flow to zero there); DIS optical
    flow (OpenCV's FAST preset, grey levels) then gives, per pixel p, the offset at which the frame
    shows what the render shows at p. Computed in the bounding box of the projected body plus
    ``margin_px``, scaled down so that box's longer side is at most ``work_px`` (the flow is then
    resized back and scaled up); zero elsewhere.

    Args:
        layout: the UV layout (its triangles and corner UVs are the mesh's).
        observation: posed mesh in the camera frame, K, image (H, W, 3) uint8 RGB and mask.
        texture: (S, S, 3) uint8 RGB texture on the layout, top row first.
        max_flow_px: vectors are clipped to this length, image pixels.
        margin_px: pixels of frame round the body's box given to the flow.
        work_px: longer side of the box the flow is computed at, pixels.

    Returns:
        (H, W, 2) float32 flow (dx, dy), image pixels.
    """
    from ..body.raster import render_texture

    v, k, img, _mask = _check_observation(replace(observation, flow=None), layout, 0)
    h_img, w_img = img.shape[:2]
    flow = np.zeros((h_img, w_img, 2), dtype=np.float32)
    front = v[:, 2] > 1e-3
    if not front.any():
        return flow
    q = v[front] @ k.T
    uv = q[:, :2] / q[:, 2:3]
    c0 = int(np.clip(np.floor(uv[:, 0].min()) - margin_px, 0, w_img))
    c1 = int(np.clip(np.ceil(uv[:, 0].max()) + margin_px + 1, 0, w_img))
    r0 = int(np.clip(np.floor(uv[:, 1].min()) - margin_px, 0, h_img))
    r1 = int(np.clip(np.ceil(uv[:, 1].max()) + margin_px + 1, 0, h_img))
    cw, ch = c1 - c0, r1 - r0
    if cw < 16 or ch < 16:
        return flow
    scale = min(1.0, work_px / max(cw, ch))
    size = (max(8, round(cw * scale)), max(8, round(ch * scale)))
    sx, sy = size[0] / cw, size[1] / ch
    k_work = k.copy()
    k_work[0, 2] -= c0
    k_work[1, 2] -= r0
    k_work[0] *= sx
    k_work[1] *= sy
    r = render_texture(v, layout.triangles, layout.triangle_uvs, texture, k_work, size)
    body = r.mask >= 128
    if body.sum() < 64:
        return flow
    crop = np.ascontiguousarray(img[r0:r1, c0:c1])
    frame = crop if size == (cw, ch) else cv2.resize(crop, size, interpolation=cv2.INTER_AREA)
    render = np.where(body[..., None], r.image, frame)
    grey_r = cv2.cvtColor(np.ascontiguousarray(render), cv2.COLOR_RGB2GRAY)
    grey_f = cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2GRAY)
    dis = cv2.DISOpticalFlow.create(cv2.DISOPTICAL_FLOW_PRESET_FAST)
    f = np.asarray(dis.calc(grey_r, grey_f, np.zeros((*grey_r.shape, 2), np.float32)), dtype=np.float32)
    if size != (cw, ch):
        f = np.asarray(cv2.resize(f, (cw, ch), interpolation=cv2.INTER_LINEAR), dtype=np.float32)
        f[..., 0] /= sx
        f[..., 1] /= sy
    length = np.linalg.norm(f, axis=2, keepdims=True)
    f *= np.minimum(1.0, np.float32(max_flow_px) / np.maximum(length, 1e-6))
    flow[r0:r1, c0:c1] = f
    return flow


def fuse_samples(
    colour: npt.ArrayLike,
    weight: npt.ArrayLike,
    *,
    method: Fusion = "median",
    trim: float = 0.25,
    huber_scale: float = 40.0,
) -> Float32Array:
    """Fuse K weighted colour samples per texel, per channel.

    The weighted median is the first sorted sample at which the cumulative weight reaches one half (the
    mean of the two samples on an exact tie, so two equal weights give their mean). The trimmed mean
    keeps the part of each sample's weight interval inside [trim, 1 − trim] of the total. "huber" starts
    from the weighted median and takes two reweighted means (iteratively reweighted least squares with
    Huber's loss on the RGB distance d of each sample from the current estimate): weight × min(1,
    huber_scale / d). Near the median's robustness to a minority of wrong samples (occluders), near the
    mean's lower noise and smoother blend of slightly misregistered samples.

    Args:
        colour: (K, n, 3) float, RGB 0..255.
        weight: (K, n) float >= 0; texels with zero total weight give 0.
        method: "median", "trimmed_mean", "mean" or "huber".
        trim: trimmed weight fraction at each end (trimmed_mean).
        huber_scale: Huber's scale, RGB levels (huber).

    Returns:
        (n, 3) float32 RGB 0..255.
    """
    c = np.asarray(colour, dtype=np.float32)
    w = np.asarray(weight, dtype=np.float32)
    if c.ndim != 3 or c.shape[2] != 3 or w.shape != c.shape[:2]:
        raise SolverInputError(
            f"fusion needs colours (K, n, 3) and weights (K, n), got {c.shape} and {w.shape}"
        )
    if method not in FUSIONS:
        raise SolverInputError(f"fusion must be one of {FUSIONS}, got {method!r}")
    if method == "huber" and not huber_scale > 0:
        raise SolverInputError(f"huber_scale must be > 0 (RGB levels), got {huber_scale}")
    total = w.sum(axis=0)
    safe = np.maximum(total, 1e-12)
    if method == "mean" or c.shape[0] == 1:
        return np.asarray((c * w[..., None]).sum(axis=0) / safe[:, None], dtype=np.float32)
    k_n = c.shape[0]
    # (n·3, K) rows, one per texel channel, so sorting runs along contiguous memory.
    vals = np.ascontiguousarray(c.transpose(1, 2, 0)).reshape(-1, k_n)
    wk = np.ascontiguousarray(np.broadcast_to((w / safe)[..., None], c.shape).transpose(1, 2, 0)).reshape(
        -1, k_n
    )
    vals[wk <= 0] = np.inf
    order = np.argsort(vals, axis=1)
    rows = np.arange(vals.shape[0])[:, None]
    vs = vals[rows, order]
    ws = wk[rows, order]
    cum = np.cumsum(ws, axis=1)
    if method == "trimmed_mean":
        lo, hi = trim, 1.0 - trim
        keep = np.clip(np.minimum(cum, hi) - np.maximum(cum - ws, lo), 0.0, None)
        vz = np.where(np.isfinite(vs), vs, 0.0)
        flat = (vz * keep).sum(axis=1) / np.maximum(keep.sum(axis=1), 1e-12)
    else:
        # First sample whose cumulative weight reaches one half; on an exact tie, the mean with the next.
        j = np.minimum((cum < 0.5 - 1e-6).sum(axis=1), k_n - 1)
        r = rows[:, 0]
        v0 = vs[r, j]
        nxt = np.minimum(j + 1, k_n - 1)
        v1 = vs[r, nxt]
        tie = (np.abs(cum[r, j] - 0.5) <= 1e-6) & (nxt > j) & np.isfinite(v1)
        flat = np.where(tie, 0.5 * (v0 + np.where(tie, v1, 0.0)), v0)
        flat = np.where(np.isfinite(flat), flat, 0.0)
    out = np.asarray(np.where(total[:, None] > 0, flat.reshape(c.shape[1], 3), 0.0), dtype=np.float32)
    if method == "huber":
        for _ in range(2):
            dist = np.sqrt(((c - out[None]) ** 2).sum(axis=2))  # (K, n) RGB levels
            wh = w * np.minimum(np.float32(1.0), np.float32(huber_scale) / np.maximum(dist, 1e-6))
            th = wh.sum(axis=0)
            mean = (c * wh[..., None]).sum(axis=0) / np.maximum(th, 1e-12)[:, None]
            out = np.asarray(np.where(th[:, None] > 0, mean, out), dtype=np.float32)
    return out


@dataclass(frozen=True)
class TextureResult:
    """A baked texture on the UV layout; all (S, S) maps are stored top row first (row 0 is v = 1).

    Attributes:
        image: (S, S, 3) uint8 RGB, filled, with gutters; background beyond the gutter is black.
        confidence: (S, S) float32 in [0, 1], 1 − Π(1 − w_o) over all observations' weights w_o.
        observation_count: (S, S) int32, observations that saw the texel (weight > 0).
        observed: (S, S) bool, covered texels with an observation.
        mirrored: (S, S) bool, unseen texels filled from their mirror texel.
        inpainted: (S, S) bool, covered texels filled by inpainting.
        covered: (S, S) bool, texels inside the UV islands.
        unseen_fraction: fraction of covered texels no observation saw (before filling).
        unfilled_after_mirror_fraction: fraction of covered texels neither seen nor mirror-filled.
        timings: seconds per stage ("raster_and_sample", "fuse", "mirror", "inpaint", "gutter", "total").
    """

    image: UInt8Array
    confidence: Float32Array
    observation_count: npt.NDArray[np.int32]
    observed: BoolArray
    mirrored: BoolArray
    inpainted: BoolArray
    covered: BoolArray
    unseen_fraction: float
    unfilled_after_mirror_fraction: float
    timings: Mapping[str, float] = field(default_factory=dict)


def _nearest_fill(image: Float32Array, known: BoolArray) -> Float32Array:
    """Copy into every unknown texel the colour of the nearest known one (Euclidean, in texels)."""
    if known.all():
        return image.copy()
    _, labels = cv2.distanceTransformWithLabels(
        (~known).astype(np.uint8), cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL
    )
    lab = np.asarray(labels).reshape(-1)
    flat_known = np.flatnonzero(known.reshape(-1))
    lut = np.zeros(int(lab.max()) + 1, dtype=np.int64)
    lut[lab[flat_known]] = flat_known
    flat = image.reshape(-1, image.shape[-1])
    return np.asarray(flat[lut[lab]].reshape(image.shape), dtype=np.float32)


def fill_texture(
    layout: UVLayout,
    colour: npt.ArrayLike,
    observed: npt.ArrayLike,
    *,
    settings: BakeSettings | None = None,
) -> tuple[UInt8Array, BoolArray, BoolArray, dict[str, float]]:
    """Fill unseen texels (mirror, then Telea inpainting) and grow the gutter.

    Args:
        layout: the UV layout.
        colour: (S, S, 3) float RGB 0..255, valid where observed.
        observed: (S, S) bool.
        settings: fill options; None for the defaults.

    Returns:
        image (S, S, 3) uint8, mirrored (S, S) bool, inpainted (S, S) bool, and timings (seconds).
    """
    st = settings if settings is not None else BakeSettings()
    s = layout.size
    img = np.asarray(colour, dtype=np.float32).reshape(s, s, 3).copy()
    obs = np.asarray(observed, dtype=bool).reshape(s, s)
    covered = layout.covered
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    mirrored = np.zeros((s, s), dtype=bool)
    if st.mirror_fill and obs.any():
        flat_obs = obs.reshape(-1)[layout.texel]
        want = np.flatnonzero(~flat_obs & np.isfinite(layout.mirror_uv[:, 0]))
        if want.size:
            xy = uv_to_texel(layout.mirror_uv[want], s, s)
            known_f = obs.astype(np.float32)
            wsum = sample_bilinear(known_f, xy)
            csum = sample_bilinear(img * known_f[..., None], xy)
            good = wsum >= 0.5
            flat = layout.texel[want[good]]
            img.reshape(-1, 3)[flat] = csum[good] / wsum[good, None]
            mirrored.reshape(-1)[flat] = True
    timings["mirror"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    known = obs | mirrored
    inpainted = covered & ~known
    if not known.any():
        raise SolverInputError(
            "no texel was seen in any observation: check the camera-frame vertices, K and masks"
        )
    if inpainted.any():
        base = _nearest_fill(img, known)
        u8 = np.clip(np.rint(base), 0, 255).astype(np.uint8)
        filled = cv2.inpaint(u8, inpainted.astype(np.uint8), st.inpaint_radius, cv2.INPAINT_TELEA)
        img[inpainted] = np.asarray(filled, dtype=np.float32)[inpainted]
    timings["inpaint"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    out = np.zeros((s, s, 3), dtype=np.float32)
    out[covered] = img[covered]
    if st.gutter_px > 0:
        dist = cv2.distanceTransform((~covered).astype(np.uint8), cv2.DIST_L2, 5)
        band = (~covered) & (np.asarray(dist) <= st.gutter_px)
        grown = _nearest_fill(out, covered)
        out[band] = grown[band]
    timings["gutter"] = time.perf_counter() - t0
    return np.clip(np.rint(out), 0, 255).astype(np.uint8), mirrored, inpainted, timings


def check_observations(observations: Sequence[Observation]) -> None:
    """Check that there is at least one observation and that each is an :class:`Observation`.

    Raises:
        SolverInputError: no observation, or one of another type.
    """
    if len(observations) == 0:
        raise SolverInputError("bake_texture needs at least one observation (a frame of a view)")
    for i, o in enumerate(observations):
        if not isinstance(o, Observation):
            raise SolverInputError(f"observation {i} must be an Observation, got {type(o).__name__}")


def bake_texture(
    layout: UVLayout,
    observations: Sequence[Observation],
    *,
    settings: BakeSettings | None = None,
) -> TextureResult:
    """Bake a texture on the UV layout from frames of one or more views through the fitted mesh.

    Args:
        layout: UV layout of the mesh (``makehuman_uv_layout``); its size S is the texture size.
        observations: one per frame of a view: posed vertices (V, 3) metres in that camera's frame,
            K (3, 3), image (H, W, 3) uint8 RGB and person mask (h, w) uint8 (same or reduced scale).
        settings: weights, fusion method, alignment and fill options; None for the defaults.

    After the first fusion, ``settings.align_iterations`` rounds render the current texture into each
    observation, take the optical flow from that render to the frame (:func:`observation_flow`) and
    fuse again with the colours read through the flow: the residual misalignment of a fitted mesh
    (a few pixels) is taken out per frame. Measured on the bench-target turnaround and in
    ``tests/unit/test_texture.py`` (BENCHMARKS.md).

    Returns:
        TextureResult.

    Raises:
        SolverInputError: bad shapes, an empty mask, K not invertible, or nothing visible at all.
    """
    st = settings if settings is not None else BakeSettings()
    st.check()
    check_observations(observations)
    t_all = time.perf_counter()
    result = _bake_once(layout, observations, st)
    t_align = 0.0
    for _ in range(st.align_iterations):
        result = _bake_once(layout, observations, st, align_to=result.image)
        t_align += result.timings["align"]
    timings = {**result.timings, "align": t_align, "total": time.perf_counter() - t_all}
    return replace(result, timings=timings)


def _bake_once(
    layout: UVLayout,
    observations: Sequence[Observation],
    st: BakeSettings,
    align_to: UInt8Array | None = None,
) -> TextureResult:
    """One sampling and fusion pass of :func:`bake_texture`.

    ``align_to``: (S, S, 3) uint8 texture; each observation's flow towards it is computed on the fly
    (:func:`observation_flow`, one frame's flow in memory at a time) and replaces its own.
    """
    t_all = time.perf_counter()
    t_align = 0.0
    n = layout.texel.size
    k_keep = min(st.max_samples, len(observations))
    best_w = np.zeros((k_keep, n), dtype=np.float32)
    best_c = np.zeros((k_keep, n, 3), dtype=np.uint8)
    count = np.zeros(n, dtype=np.int32)
    miss = np.ones(n, dtype=np.float32)
    cols = np.arange(n)
    t0 = time.perf_counter()
    for i, obs in enumerate(observations):
        if align_to is not None:
            t1 = time.perf_counter()
            obs = replace(obs, flow=observation_flow(layout, obs, align_to, max_flow_px=st.max_flow_px))
            t_align += time.perf_counter() - t1
        smp = project_observation(layout, obs, settings=st, index=i)
        seen = smp.weight > 0
        count += seen
        miss *= 1.0 - smp.weight
        slot = np.argmin(best_w, axis=0)
        rep = np.flatnonzero(smp.weight > best_w[slot, cols])
        best_w[slot[rep], rep] = smp.weight[rep]
        best_c[slot[rep], rep] = np.clip(np.rint(smp.colour[rep]), 0, 255).astype(np.uint8)
    t_sample = time.perf_counter() - t0
    t0 = time.perf_counter()
    fused = fuse_samples(best_c.astype(np.float32), best_w, method=st.fusion, trim=st.trim,
                         huber_scale=st.huber_scale)  # fmt: skip
    s = layout.size
    colour = np.zeros((s * s, 3), dtype=np.float32)
    colour[layout.texel] = fused
    observed = np.zeros(s * s, dtype=bool)
    observed[layout.texel] = count > 0
    t_fuse = time.perf_counter() - t0
    image, mirrored, inpainted, fill_t = fill_texture(
        layout, colour.reshape(s, s, 3), observed.reshape(s, s), settings=st
    )
    confidence = np.zeros(s * s, dtype=np.float32)
    confidence[layout.texel] = 1.0 - miss
    counts = np.zeros(s * s, dtype=np.int32)
    counts[layout.texel] = count
    covered = layout.covered
    unseen = float(np.mean(count == 0))
    unfilled = float((covered & ~observed.reshape(s, s) & ~mirrored).sum() / max(n, 1))
    timings = {
        "raster_and_sample": t_sample - t_align,
        "align": t_align,
        "fuse": t_fuse,
        **fill_t,
        "total": time.perf_counter() - t_all,
    }
    log.debug("baked %d observations into %dx%d: unseen %.3f, %s", len(observations), s, s, unseen, timings)
    return TextureResult(
        image=image,
        confidence=confidence.reshape(s, s),
        observation_count=counts.reshape(s, s),
        observed=observed.reshape(s, s),
        mirrored=mirrored,
        inpainted=inpainted,
        covered=covered,
        unseen_fraction=unseen,
        unfilled_after_mirror_fraction=unfilled,
        timings=timings,
    )
