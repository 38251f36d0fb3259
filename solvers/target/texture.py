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

Pipeline (:func:`bake_texture`): a :class:`UVLayout` rasterises the UV map once (texel → triangle,
barycentrics), finds each texel's mirror image and the face region. Per observation the posed mesh is
rasterised into an exact z-buffer (:mod:`solvers.body.raster`); every texel's surface point is projected,
kept when it is in front (depth within a tolerance of the z-buffer), inside the image and in the mask,
and weighted by viewing angle × mask confidence × a fall-off near silhouettes and depth edges. The
best-weighted samples per texel (at most ``max_samples``) are fused by a weighted median per channel.
Then, a few times, the fused texture is rendered back into every frame and the optical flow from that
render to the frame re-reads each frame's colours where the surface really is (the fit is a few pixels
off), and the samples are fused again.
Unseen texels are filled from their mirror texel, then by Telea inpainting in UV space, and the islands
get a gutter of their own colours so bilinear sampling across seams does not bleed background.
:func:`fuse_face` re-fuses the face region with sub-pixel registration and detail enhancement.

Measured (2 shared CPU cores under load, 1920×1080 views, mask at half scale, S = 1024 unless noted):
layout 1.2–2.8 s (6–13 s at 2048²), built once per body; bake of 4 views 1.7–3.7 s, of 30 frames
10–22 s (0.3–0.6 s per frame: its z-buffer, then the texel projection); 4 views at 2048² 14 s.
"""

from __future__ import annotations

import importlib
import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import cv2
import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from ..body.kinematics import FloatArray
from ..body.raster import (
    Float32Array,
    UInt8Array,
    check_k_matrix,
    check_texture,
    check_triangle_uvs,
    rasterize,
    rasterize_2d,
    sample_bilinear,
    uv_to_texel,
)
from ..body.skeleton import joint_index
from ..errors import ModelFileError, SolverInputError

if TYPE_CHECKING:
    from ..body.body_model import RestBody
    from ..body.makehuman import MakeHumanBody

log = logging.getLogger(__name__)

BoolArray = npt.NDArray[np.bool_]
Int64Array = npt.NDArray[np.int64]
Fusion = Literal["median", "trimmed_mean", "mean"]
Motion = Literal["none", "translation", "euclidean", "affine"]
Enhance = Literal["none", "guided", "detail_enhance"]

TEXTURE_SIZES: tuple[int, ...] = (256, 512, 1024, 2048, 4096)
FUSIONS: tuple[str, ...] = ("median", "trimmed_mean", "mean")
MOTIONS: dict[str, int] = {
    "none": -1,
    "translation": cv2.MOTION_TRANSLATION,
    "euclidean": cv2.MOTION_EUCLIDEAN,
    "affine": cv2.MOTION_AFFINE,
}
ENHANCERS: tuple[str, ...] = ("none", "guided", "detail_enhance")


# ---------------------------------------------------------------------------------------------- geometry
def triangle_uvs_from_quads(quad_uvs: npt.ArrayLike) -> FloatArray:
    """Per-triangle corner UVs for quads split along their 0-2 diagonal (as ``MakeHumanBody.faces``).

    Triangle q is quad q's corners (0, 1, 2); triangle Q + q is its corners (0, 2, 3).

    Args:
        quad_uvs: (Q, 4, 2) float, UV of each quad corner (u right, v up).

    Returns:
        (2Q, 3, 2) float64 UVs, row t matching ``faces[t]``.
    """
    q = np.asarray(quad_uvs, dtype=np.float64)
    if q.ndim != 3 or q.shape[1:] != (4, 2):
        raise SolverInputError(f"quad UVs must be (Q, 4, 2), got shape {q.shape}")
    return np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])


def vertex_normals(vertices: npt.ArrayLike, triangles: npt.ArrayLike) -> FloatArray:
    """Area-weighted unit vertex normals (outward for counter-clockwise triangles seen from outside).

    Args:
        vertices: (V, 3) float, any right-handed frame.
        triangles: (T, 3) int.

    Returns:
        (V, 3) float64 unit normals in the same frame (zero for unused vertices).
    """
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64)
    fn = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    n = np.zeros_like(v)
    for c in range(3):
        n[:, c] = np.bincount(t.reshape(-1), weights=np.repeat(fn[:, c], 3), minlength=v.shape[0])
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    out: FloatArray = n / np.maximum(norm, 1e-20)
    return out


def _closest_barycentric(points: FloatArray, tri_vertices: FloatArray) -> FloatArray:
    """Barycentrics of each point's projection onto its triangle's plane, clamped into the triangle.

    Args:
        points: (N, 3) float64.
        tri_vertices: (N, 3, 3) float64, the triangle of each point.

    Returns:
        (N, 3) float64, non-negative, summing to 1.
    """
    a, b, c = tri_vertices[:, 0], tri_vertices[:, 1], tri_vertices[:, 2]
    e1, e2, d = b - a, c - a, points - a
    d11, d12, d22 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
    d1, d2 = (d * e1).sum(1), (d * e2).sum(1)
    den = np.maximum(d11 * d22 - d12 * d12, 1e-30)
    l1 = (d22 * d1 - d12 * d2) / den
    l2 = (d11 * d2 - d12 * d1) / den
    bary = np.clip(np.stack([1.0 - l1 - l2, l1, l2], axis=1), 0.0, None)
    out: FloatArray = bary / np.maximum(bary.sum(1, keepdims=True), 1e-30)
    return out


@dataclass(frozen=True)
class UVLayout:
    """The UV map rasterised once at a texture size, with its mirror map and face region.

    N is the number of covered texels (texel centres inside some UV triangle).

    Attributes:
        size: S, texture width and height, texels.
        triangles: (T, 3) int32 vertex indices of the mesh the textures are baked through.
        triangle_uvs: (T, 3, 2) float64 UV per triangle corner (u right, v up).
        n_vertices: V, vertex count the observations' meshes must have.
        texel: (N,) int64 flat texel index ``row * S + column`` of each covered texel.
        texel_triangle: (N,) int32 triangle owning each covered texel.
        texel_barycentric: (N, 3) float32 barycentrics of the texel centre in that triangle (UV space,
            which are also the weights of the 3D surface point).
        mirror_uv: (N, 2) float32 UV of the surface point mirrored through the body's x = 0 plane (rest
            pose); NaN where no mirror point lies within the tolerance.
        face: (N,) bool, texels of the face region (see :func:`build_uv_layout`).
    """

    size: int
    triangles: npt.NDArray[np.int32]
    triangle_uvs: FloatArray
    n_vertices: int
    texel: Int64Array
    texel_triangle: npt.NDArray[np.int32]
    texel_barycentric: Float32Array
    mirror_uv: Float32Array
    face: BoolArray

    @property
    def covered(self) -> BoolArray:
        """(S, S) bool, texels inside the UV islands (top row first)."""
        out = np.zeros(self.size * self.size, dtype=bool)
        out[self.texel] = True
        return out.reshape(self.size, self.size)

    @property
    def face_mask(self) -> BoolArray:
        """(S, S) bool, the face region (top row first)."""
        out = np.zeros(self.size * self.size, dtype=bool)
        out[self.texel[self.face]] = True
        return out.reshape(self.size, self.size)


def build_uv_layout(
    triangles: npt.ArrayLike,
    triangle_uvs: npt.ArrayLike,
    rest_vertices: npt.ArrayLike,
    *,
    size: int = 1024,
    head_weight: npt.ArrayLike | None = None,
    mirror_tolerance_m: float = 0.01,
    face_min_head_weight: float = 0.5,
    face_min_normal_z: float = 0.3,
) -> UVLayout:
    """Rasterise the UV map and precompute the mirror map and the face region.

    Covered texels are those whose centre lies inside a UV triangle; a triangle too small to contain
    any texel centre claims the texel under its UV centroid when that texel is still free, so every
    triangle is represented.

    Mirror map: each texel's rest-pose surface point p is mirrored to (−x, y, z); among the four texels
    whose surface points are nearest to it (k-d tree), the first within ``mirror_tolerance_m`` whose normal
    agrees with the mirrored normal (cosine > 0.3) gives the triangle; the mirrored point is projected
    onto that triangle (barycentrics clamped into it) and its UV interpolated.

    Face region: texels whose interpolated skinning weight to the SMPL 'head' joint is at least
    ``face_min_head_weight`` and whose rest-pose normal points forward (normal z ≥ ``face_min_normal_z``;
    the rest body faces +Z), keeping the largest UV-connected piece. On MakeHuman this is the face from
    the forehead to the chin, the ears, the front of the neck and the mouth cavity excluded.

    Args:
        triangles: (T, 3) int vertex indices.
        triangle_uvs: (T, 3, 2) float UV per triangle corner (u right, v up, [0, 1]).
        rest_vertices: (V, 3) float, metres, body space (Y up, facing +Z, left +X), the rest pose.
        size: texture size S (one of 256, 512, 1024, 2048, 4096).
        head_weight: (V,) float in [0, 1], each vertex's skinning weight to the head joint; None leaves
            the face region empty.
        mirror_tolerance_m: largest distance from the mirrored point to the surface, metres.
        face_min_head_weight: head weight threshold of the face region.
        face_min_normal_z: forward-facing threshold of the face region (cosine).

    Returns:
        UVLayout.

    Raises:
        SolverInputError: bad size or shapes.
    """
    if int(size) not in TEXTURE_SIZES:
        raise SolverInputError(f"texture size must be one of {TEXTURE_SIZES}, got {size}")
    s = int(size)
    rest = np.asarray(rest_vertices, dtype=np.float64)
    if rest.ndim != 2 or rest.shape[1] != 3:
        raise SolverInputError(f"rest vertices must be (V, 3) metres, got shape {rest.shape}")
    tris = np.asarray(triangles)
    if tris.ndim != 2 or tris.shape[1] != 3 or not np.issubdtype(tris.dtype, np.integer):
        raise SolverInputError(f"triangles must be a (T, 3) integer array, got {tris.dtype} {tris.shape}")
    if tris.size and (tris.min() < 0 or tris.max() >= rest.shape[0]):
        raise SolverInputError(
            f"triangle indices must be in [0, {rest.shape[0] - 1}] (the rest vertex count)"
        )
    tris = tris.astype(np.int32)
    uvs = check_triangle_uvs(triangle_uvs, tris.shape[0])
    n_tri = tris.shape[0]

    corners = uvs.reshape(-1, 2) * [s, -s] + [0.0, s]  # pixel coordinates, v down
    r = rasterize_2d(corners, np.zeros(corners.shape[0]), np.arange(3 * n_tri).reshape(n_tri, 3), (s, s))
    tid = r.triangle_id.reshape(-1).copy()
    bary = r.barycentric.reshape(-1, 3).copy()
    missing = np.setdiff1d(np.arange(n_tri), tid[tid >= 0])
    if missing.size:
        cen = uvs[missing].mean(axis=1) * [s, -s] + [0.0, s]
        col = np.clip(np.floor(cen[:, 0]), 0, s - 1).astype(np.int64)
        row = np.clip(np.floor(cen[:, 1]), 0, s - 1).astype(np.int64)
        flat = row * s + col
        flat, first = np.unique(flat, return_index=True)
        free = tid[flat] < 0
        tid[flat[free]] = missing[first[free]]
        bary[flat[free]] = 1.0 / 3.0
    texel = np.flatnonzero(tid >= 0)
    t_tri = tid[texel].astype(np.int32)
    t_bary = bary[texel].astype(np.float32)

    b64 = t_bary.astype(np.float64)
    points = np.einsum("nk,nkc->nc", b64, rest[tris[t_tri]])
    vn = vertex_normals(rest, tris)
    normals = np.einsum("nk,nkc->nc", b64, vn[tris[t_tri]])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-20)

    flip = np.array([-1.0, 1.0, 1.0])
    tree = cKDTree(points)
    dist, nbr = tree.query(points * flip, k=4, workers=-1)
    agree = (dist <= mirror_tolerance_m) & (np.einsum("nkc,nc->nk", normals[nbr], normals * flip) > 0.3)
    has = agree.any(axis=1)
    pick = nbr[np.arange(nbr.shape[0]), np.argmax(agree, axis=1)]
    mirror_uv = np.full((texel.size, 2), np.nan, dtype=np.float32)
    idx = np.flatnonzero(has)
    mt = t_tri[pick[idx]]
    mb = _closest_barycentric((points * flip)[idx], rest[tris[mt]])
    mirror_uv[idx] = np.einsum("nk,nkc->nc", mb, uvs[mt]).astype(np.float32)

    face = np.zeros(texel.size, dtype=bool)
    if head_weight is not None:
        hw = np.asarray(head_weight, dtype=np.float64).reshape(-1)
        if hw.shape[0] != rest.shape[0]:
            raise SolverInputError(
                f"head weights need one value per vertex ({rest.shape[0]}), got {hw.shape[0]}"
            )
        t_hw = np.einsum("nk,nk->n", b64, hw[tris[t_tri]])
        face = (t_hw >= face_min_head_weight) & (normals[:, 2] >= face_min_normal_z)
        if face.any():
            # Keep the largest UV-connected piece: the face proper, without bits of ears, neck or mouth.
            fm = np.zeros(s * s, dtype=np.uint8)
            fm[texel[face]] = 1
            _, labels, stats, _ = cv2.connectedComponentsWithStats(fm.reshape(s, s), connectivity=8)
            biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
            face &= np.asarray(labels).reshape(-1)[texel] == biggest
    return UVLayout(
        size=s,
        triangles=tris,
        triangle_uvs=uvs,
        n_vertices=int(rest.shape[0]),
        texel=texel.astype(np.int64),
        texel_triangle=t_tri,
        texel_barycentric=t_bary,
        mirror_uv=mirror_uv,
        face=face,
    )


def makehuman_uv_layout(model: MakeHumanBody, rest: RestBody | None = None, *, size: int = 1024) -> UVLayout:
    """The UV layout of the MakeHuman body: its triangles, standard UVs, head weights and rest mesh.

    Args:
        model: the MakeHuman body model.
        rest: rest body for the mirror map; None uses the default shape (the mesh is symmetric either way).
        size: texture size S.

    Returns:
        UVLayout whose triangles are ``model.faces``.
    """
    rest_body = rest if rest is not None else model.rest()
    head = np.asarray(model.weights[:, joint_index("head")].toarray()).reshape(-1)
    return build_uv_layout(
        model.faces, triangle_uvs_from_quads(model.quad_uvs), rest_body.vertices, size=size, head_weight=head
    )


def sampling_density(layout: UVLayout, vertices_cam: npt.ArrayLike, k_matrix: npt.ArrayLike) -> FloatArray:
    """Image pixels per texel (linear) of every triangle seen by one camera: √(image area / UV area).

    Below 1 the footage minifies the texture: detail finer than about 1 / density texels is not in the
    images, so no bake can recover it (a 540×960 turnaround of a standing body on a 1024² texture samples
    its median texel at about 0.4 px). Occlusion is ignored: this is the density where the triangle is seen.

    Args:
        layout: the UV layout (its triangles index ``vertices_cam``).
        vertices_cam: (V, 3) float, metres, camera frame (x right, y down, z forward), the posed mesh.
        k_matrix: (3, 3) float intrinsics, pixels.

    Returns:
        (T,) float64 ≥ 0, one per layout triangle; 0 where the triangle faces away from the camera, has a
        vertex at z ≤ 1 mm or no UV area.

    Raises:
        SolverInputError: bad shapes or K.
    """
    v = np.asarray(vertices_cam, dtype=np.float64)
    if v.shape != (layout.n_vertices, 3):
        raise SolverInputError(
            f"vertices must be ({layout.n_vertices}, 3) metres in the camera frame, got {v.shape}"
        )
    k = check_k_matrix(k_matrix)
    tri = v[layout.triangles]  # (T, 3, 3)
    ok = np.all(tri[..., 2] > 1e-3, axis=1)
    z = np.where(ok[:, None], tri[..., 2], 1.0)
    px = np.stack(
        [
            k[0, 0] * tri[..., 0] / z + k[0, 1] * tri[..., 1] / z + k[0, 2],
            k[1, 1] * tri[..., 1] / z + k[1, 2],
        ],
        axis=-1,
    )

    def area(p: FloatArray) -> FloatArray:
        a, b = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
        out: FloatArray = 0.5 * np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
        return out

    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ok &= np.einsum("tc,tc->t", normal, -tri.mean(axis=1)) > 0
    uv_area = area(layout.triangle_uvs * layout.size)
    ok &= uv_area > 0
    out: FloatArray = np.where(ok, np.sqrt(area(px) / np.where(ok, uv_area, 1.0)), 0.0)
    return out


# ---------------------------------------------------------------------------------------------- observations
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
        fusion: "median" (weighted median per channel), "trimmed_mean" (weighted mean of the central
            1 − 2·trim of the weight) or "mean".
        trim: weight fraction trimmed at each end by "trimmed_mean".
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
    fusion: Fusion = "median"
    trim: float = 0.25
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


# ---------------------------------------------------------------------------------------------- fusion
def fuse_samples(
    colour: npt.ArrayLike, weight: npt.ArrayLike, *, method: Fusion = "median", trim: float = 0.25
) -> Float32Array:
    """Fuse K weighted colour samples per texel, per channel.

    The weighted median is the first sorted sample at which the cumulative weight reaches one half (the
    mean of the two samples on an exact tie, so two equal weights give their mean). The trimmed mean
    keeps the part of each sample's weight interval inside [trim, 1 − trim] of the total.

    Args:
        colour: (K, n, 3) float, RGB 0..255.
        weight: (K, n) float >= 0; texels with zero total weight give 0.
        method: "median", "trimmed_mean" or "mean".
        trim: trimmed weight fraction at each end (trimmed_mean).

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
    out = flat.reshape(c.shape[1], 3)
    return np.asarray(np.where(total[:, None] > 0, out, 0.0), dtype=np.float32)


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


def _check_observations(observations: Sequence[Observation]) -> None:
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
    _check_observations(observations)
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
    fused = fuse_samples(best_c.astype(np.float32), best_w, method=st.fusion, trim=st.trim)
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


# ---------------------------------------------------------------------------------------------- metrics
def _gray(image: npt.NDArray[np.generic]) -> Float32Array:
    a = np.asarray(image, dtype=np.float32)
    if a.ndim == 3:
        a = a @ np.asarray([0.299, 0.587, 0.114], dtype=np.float32)
    return np.asarray(a, dtype=np.float32)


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


# ---------------------------------------------------------------------------------------------- face
@dataclass(frozen=True)
class FaceSettings:
    """Options of :func:`fuse_face`.

    Attributes:
        motion: registration model per observation in UV space: "translation", "euclidean", "affine" or
            "none" (fusion without registration).
        iterations: register-then-fuse rounds; each registers to the previous round's fusion.
        fusion: per-texel fusion of the registered patches ("median", "trimmed_mean", "mean"). Once the
            patches are registered the mean is as sharp as the median and less noisy (measured on jittered,
            blurred close-ups: face SSIM 0.868 both, 0.906 vs 0.895 after enhancement), so it is the default.
        min_coverage: an observation must see this fraction of the face texels to be used.
        enhance: "guided" (guided-filter unsharp masking), "detail_enhance" (``cv2.detailEnhance``) or
            "none".
        enhance_amount: gain on the detail layer (guided): out = I + amount · (I − guidedFilter(I)).
        guided_radius: guided-filter radius, texels.
        guided_eps: guided-filter regularisation, for intensities in [0, 1].
        margin_px: covered texels around the face region that are registered with it and blended over.
        ecc_iterations: ECC iteration limit per observation.
    """

    motion: Motion = "translation"
    iterations: int = 2
    fusion: Fusion = "mean"
    min_coverage: float = 0.3
    enhance: Enhance = "guided"
    enhance_amount: float = 1.0
    guided_radius: int = 2
    guided_eps: float = 1e-3
    margin_px: int = 6
    ecc_iterations: int = 100

    def check(self) -> None:
        """Raise SolverInputError when a setting is out of range."""
        if self.motion not in MOTIONS:
            raise SolverInputError(f"motion must be one of {tuple(MOTIONS)}, got {self.motion!r}")
        if self.fusion not in FUSIONS:
            raise SolverInputError(f"fusion must be one of {FUSIONS}, got {self.fusion!r}")
        if self.enhance not in ENHANCERS:
            raise SolverInputError(f"enhance must be one of {ENHANCERS}, got {self.enhance!r}")
        if self.iterations < 1 or not 0.0 < self.min_coverage <= 1.0 or self.margin_px < 0:
            raise SolverInputError("iterations must be >= 1, min_coverage in (0, 1], margin_px >= 0")


@dataclass(frozen=True)
class FaceResult:
    """The face region re-fused; all images are the full texture with only the face region changed.

    Attributes:
        unregistered: (S, S, 3) uint8 RGB, face texels fused without registration.
        fused: (S, S, 3) uint8 RGB, face texels fused after sub-pixel registration ("fusion only").
        enhanced: (S, S, 3) uint8 RGB, ``fused`` plus edge-preserving detail enhancement.
        restored: (S, S, 3) uint8 RGB, ``enhanced`` passed through the user's ONNX model; None without one.
        region: (S, S) bool, the face region (``layout.face_mask``).
        patch_box: (row0, row1, col0, col1), the texel rectangle the face patch was cut from.
        warps: (O, 2, 3) float64, per observation, the affine warp that maps patch texel coordinates
            (x = column − col0, y = row − row0) of the fused face onto the observation's patch (ECC's
            convention: observation(W x) ≈ fused(x)); identity where unused.
        used: (O,) bool, observations that saw enough of the face.
        correlation: (O,) float64, ECC correlation after registration (NaN where not registered).
        timings: seconds per stage.
    """

    unregistered: UInt8Array
    fused: UInt8Array
    enhanced: UInt8Array
    restored: UInt8Array | None
    region: BoolArray
    patch_box: tuple[int, int, int, int]
    warps: FloatArray
    used: BoolArray
    correlation: FloatArray
    timings: Mapping[str, float] = field(default_factory=dict)


def enhance_detail(patch: npt.ArrayLike, *, settings: FaceSettings | None = None) -> UInt8Array:
    """Edge-preserving detail enhancement of an RGB patch.

    Args:
        patch: (h, w, 3) uint8 RGB.
        settings: the ``enhance`` method and its parameters; None for the defaults.

    Returns:
        (h, w, 3) uint8 RGB.
    """
    st = settings if settings is not None else FaceSettings()
    img = check_texture(patch, "patch")
    if st.enhance == "none":
        return img.copy()
    if st.enhance == "detail_enhance":
        return np.asarray(cv2.detailEnhance(img, sigma_s=10.0, sigma_r=0.15), dtype=np.uint8)
    f = img.astype(np.float32) / 255.0
    base = cv2.ximgproc.guidedFilter(f, f, st.guided_radius, st.guided_eps)
    out = f + st.enhance_amount * (f - np.asarray(base, dtype=np.float32))
    res: UInt8Array = np.clip(np.rint(out * 255.0), 0, 255).astype(np.uint8)
    return res


def restore_face_onnx(patch: npt.ArrayLike, model_path: str | Path) -> UInt8Array:
    """Run a user-supplied ONNX image-restoration model on a face patch.

    None is bundled and none is downloaded: this is a hook for a model the user provides (e.g. a face
    restoration network exported to ONNX).

    Model contract:
        * exactly one input, float32, NCHW (1, 3, H, W), RGB, values in [0, 1];
        * its first output float32 (1, 3, H, W), RGB, values in [0, 1] (clipped), the same H and W;
        * if the input's H and W are fixed numbers the patch is resized to them (area / cubic) and the
          output resized back; symbolic (dynamic) H and W take the patch as it is.

    Args:
        patch: (h, w, 3) uint8 RGB.
        model_path: path of the .onnx file.

    Returns:
        (h, w, 3) uint8 RGB, the restored patch.

    Raises:
        ModelFileError: the file is missing, onnxruntime is not installed, the model cannot be loaded, or
            it breaks the contract.
    """
    img = check_texture(patch, "face patch")
    path = Path(model_path)
    if not path.is_file():
        raise ModelFileError(f"face restoration model '{path}' not found; give the path of an .onnx file")
    try:
        ort = importlib.import_module("onnxruntime")
    except ImportError:
        raise ModelFileError(
            "onnxruntime is not installed; install it to use a face restoration model"
        ) from None
    try:
        sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    except Exception as err:  # onnxruntime raises its own, unexported exception types
        raise ModelFileError(f"cannot load face restoration model '{path}': {err}") from None
    inputs = sess.get_inputs()
    if len(inputs) != 1 or len(inputs[0].shape) != 4:
        raise ModelFileError(
            f"face restoration model '{path}' must take one (1, 3, H, W) input, got {len(inputs)}"
        )
    h, w = img.shape[:2]
    dims = inputs[0].shape
    fixed = isinstance(dims[2], int) and isinstance(dims[3], int)
    src = img
    if fixed:
        mh, mw = int(dims[2]), int(dims[3])
        interp = cv2.INTER_AREA if mh * mw < h * w else cv2.INTER_CUBIC
        src = np.asarray(cv2.resize(img, (mw, mh), interpolation=interp), dtype=np.uint8)
    x = (src.astype(np.float32) / 255.0).transpose(2, 0, 1)[None]
    try:
        y = np.asarray(sess.run(None, {inputs[0].name: x})[0], dtype=np.float32)
    except Exception as err:  # onnxruntime's errors are not exported
        raise ModelFileError(f"face restoration model '{path}' failed on a {w}x{h} patch: {err}") from None
    if y.ndim != 4 or y.shape[:2] != (1, 3) or y.shape[2:] != x.shape[2:]:
        raise ModelFileError(
            f"face restoration model '{path}' must return (1, 3, H, W) like its input {x.shape}, "
            f"got {y.shape}"
        )
    out = np.clip(y[0].transpose(1, 2, 0), 0.0, 1.0) * 255.0
    if fixed:
        out = np.asarray(cv2.resize(out, (w, h), interpolation=cv2.INTER_CUBIC), dtype=np.float32)
    res: UInt8Array = np.clip(np.rint(out), 0, 255).astype(np.uint8)
    return res


def check_face_model(model_path: str | Path) -> None:
    """Load a face restoration model and run it once on a grey patch: its contract, before any work.

    Args:
        model_path: the .onnx file (see :func:`restore_face_onnx` for the contract).

    Raises:
        ModelFileError: one line saying what is wrong (missing, not ONNX, wrong inputs or outputs).
    """
    try:
        restore_face_onnx(np.full((64, 64, 3), 128, np.uint8), model_path)
    except ModelFileError as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else "it does not load"
        raise ModelFileError(f"{first} (see the README's face restoration hook)") from None


def _register(
    template: Float32Array, moving: Float32Array, mask: npt.NDArray[np.uint8], st: FaceSettings
) -> tuple[FloatArray, float]:
    """ECC warp with moving(W(x)) ≈ template(x); identity and NaN when ECC fails."""
    if st.motion == "none":
        return np.eye(2, 3), float("nan")
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, st.ecc_iterations, 1e-5)
    try:
        cc, warp = cv2.findTransformECC(
            template, moving, np.eye(2, 3, dtype=np.float32), MOTIONS[st.motion], crit, mask, 1
        )
    except cv2.error:
        return np.eye(2, 3), float("nan")
    return np.asarray(warp, dtype=np.float64), float(cc)


def fuse_face(
    layout: UVLayout,
    observations: Sequence[Observation],
    base: TextureResult,
    *,
    bake_settings: BakeSettings | None = None,
    settings: FaceSettings | None = None,
    restore_model_path: str | Path | None = None,
) -> FaceResult:
    """Re-fuse the face region of a baked texture with sub-pixel registration and detail enhancement.

    The face texels (``layout.face`` plus ``margin_px`` covered texels around them) are sampled from
    every observation as a UV patch with weights. Round 0 fuses them unregistered; each further round
    registers every observation's patch (grey levels, holes filled from the current estimate, the
    observation's weights as ECC input mask) to the current fused estimate with ``cv2.findTransformECC``
    and fuses the warped patches and weights again. The result is blended into ``base.image`` with a
    ramp over the margin, then enhanced (:func:`enhance_detail`) and, with a model path, restored
    (:func:`restore_face_onnx`).

    Args:
        layout: the UV layout used for ``base`` (its face region must be non-empty).
        observations: the observations ``base`` was baked from (or any subset).
        base: the baked texture.
        bake_settings: visibility and weights for sampling; None for the defaults.
        settings: registration, fusion and enhancement options; None for the defaults.
        restore_model_path: a user-supplied ONNX restoration model; None skips restoration.

    Returns:
        FaceResult.

    Raises:
        SolverInputError: empty face region, bad observations, or no observation sees the face.
        ModelFileError: the restoration model is missing or breaks its contract.
    """
    st = settings if settings is not None else FaceSettings()
    st.check()
    bst = bake_settings if bake_settings is not None else BakeSettings()
    bst.check()
    _check_observations(observations)
    s = layout.size
    if base.image.shape != (s, s, 3):
        raise SolverInputError(f"base texture must be ({s}, {s}, 3) like the layout, got {base.image.shape}")
    region = layout.face_mask
    if not region.any():
        raise SolverInputError(
            "the layout has no face region: build it with head weights (makehuman_uv_layout)"
        )
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    covered = layout.covered
    near = cv2.dilate(region.astype(np.uint8), np.ones((2 * st.margin_px + 1,) * 2, np.uint8)) > 0
    work = near & covered
    rows, cols_ = np.nonzero(near)
    r0, r1 = int(rows.min()), int(rows.max()) + 1
    c0, c1 = int(cols_.min()), int(cols_.max()) + 1
    ph, pw = r1 - r0, c1 - c0
    pos = np.full(s * s, -1, dtype=np.int64)
    pos[layout.texel] = np.arange(layout.texel.size)
    work_flat = np.flatnonzero(work.reshape(-1))
    sel = pos[work_flat]
    wr, wc = work_flat // s - r0, work_flat % s - c0
    region_sel = region.reshape(-1)[work_flat]

    patches: list[Float32Array] = []
    weights: list[Float32Array] = []
    used = np.zeros(len(observations), dtype=bool)
    for i, obs in enumerate(observations):
        smp = project_observation(layout, obs, settings=bst, texels=sel, index=i)
        p = np.zeros((ph, pw, 3), dtype=np.float32)
        w = np.zeros((ph, pw), dtype=np.float32)
        p[wr, wc] = smp.colour
        w[wr, wc] = smp.weight
        patches.append(p)
        weights.append(w)
        used[i] = np.mean(smp.weight[region_sel] > 0) >= st.min_coverage
    timings["sample"] = time.perf_counter() - t0
    if not used.any():
        raise SolverInputError(
            f"no observation sees {st.min_coverage:.0%} of the face region; "
            "add frontal views or lower min_coverage"
        )
    idx = np.flatnonzero(used)
    work_patch = work[r0:r1, c0:c1]

    def fuse(ps: list[Float32Array], ws: list[Float32Array]) -> Float32Array:
        c = np.stack([ps[j].reshape(-1, 3) for j in range(len(ps))])
        w = np.stack([ws[j].reshape(-1) for j in range(len(ws))])
        f = fuse_samples(c, w, method=st.fusion, trim=bst.trim).reshape(ph, pw, 3)
        known = w.sum(axis=0).reshape(ph, pw) > 0
        basep = base.image[r0:r1, c0:c1].astype(np.float32)
        return np.where(known[..., None], f, basep)

    t0 = time.perf_counter()
    sub_p = [patches[j] for j in idx]
    sub_w = [weights[j] for j in idx]
    estimate0 = fuse(sub_p, sub_w)
    estimate = estimate0
    warps = np.tile(np.eye(2, 3), (len(observations), 1, 1))
    corr = np.full(len(observations), np.nan)
    if st.motion != "none":
        for _ in range(st.iterations):
            template = _gray(estimate)
            reg_p, reg_w = [], []
            for j in idx:
                moving = np.where(weights[j][..., None] > 0, patches[j], estimate)
                mask = ((weights[j] > 0) & work_patch).astype(np.uint8)
                warp, cc = _register(template, _gray(moving), mask, st)
                warps[j], corr[j] = warp, cc
                flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
                m32 = warp.astype(np.float32)
                reg_p.append(np.asarray(cv2.warpAffine(moving, m32, (pw, ph), flags=flags), dtype=np.float32))
                wt = np.asarray(cv2.warpAffine(weights[j], m32, (pw, ph), flags=flags), dtype=np.float32)
                reg_w.append(wt * work_patch)
            estimate = fuse(reg_p, reg_w)
    timings["register_and_fuse"] = time.perf_counter() - t0

    # Blend the patch over the base: 1 inside the face region, ramping to 0 across the margin.
    dist = cv2.distanceTransform((~region[r0:r1, c0:c1]).astype(np.uint8), cv2.DIST_L2, 3)
    alpha = np.clip(1.0 - np.asarray(dist, dtype=np.float32) / max(st.margin_px, 1), 0.0, 1.0) * work_patch

    def paste(patch: Float32Array) -> UInt8Array:
        out = base.image.copy()
        cur = out[r0:r1, c0:c1].astype(np.float32)
        mixed = alpha[..., None] * patch + (1.0 - alpha[..., None]) * cur
        out[r0:r1, c0:c1] = np.clip(np.rint(mixed), 0, 255).astype(np.uint8)
        return out

    t0 = time.perf_counter()
    fused_patch = np.clip(np.rint(estimate), 0, 255).astype(np.uint8)
    enhanced_patch = enhance_detail(fused_patch, settings=st).astype(np.float32)
    timings["enhance"] = time.perf_counter() - t0
    restored = None
    if restore_model_path is not None:
        t0 = time.perf_counter()
        restored = paste(
            restore_face_onnx(enhanced_patch.astype(np.uint8), restore_model_path).astype(np.float32)
        )
        timings["restore"] = time.perf_counter() - t0
    return FaceResult(
        unregistered=paste(estimate0),
        fused=paste(estimate),
        enhanced=paste(enhanced_patch),
        restored=restored,
        region=region,
        patch_box=(r0, r1, c0, c1),
        warps=warps,
        used=used,
        correlation=corr,
        timings=timings,
    )
