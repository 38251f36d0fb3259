"""MakeHuman's UV map rasterised once per texture size: covered texels, mirror map, face region.

No bpy. Conventions as in :mod:`solvers.target.texture`: UV is Blender's (u right, v up, (0, 0) the
bottom-left corner); texture images are stored top row first, texel (row r, column c) centred at
(u, v) = ((c + 0.5) / S, 1 − (r + 0.5) / S); body space (rest mesh) metres, Y up, facing +Z, left +X.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from ..arrays import BoolArray, Float32Array, FloatArray, Int64Array
from ..body.raster import check_k_matrix, check_triangle_uvs, rasterize_2d
from ..body.skeleton import joint_index
from ..errors import SolverInputError

if TYPE_CHECKING:
    from ..body.body_model import RestBody
    from ..body.makehuman import MakeHumanBody


TEXTURE_SIZES: tuple[int, ...] = (256, 512, 1024, 2048, 4096)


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

    mirror_uv = _mirror_uv(points, normals, t_tri, rest, tris, uvs, mirror_tolerance_m)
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
            face = _largest_piece(face, texel, s)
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


def _mirror_uv(
    points: FloatArray,
    normals: FloatArray,
    t_tri: npt.NDArray[np.int32],
    rest: FloatArray,
    tris: npt.NDArray[np.int32],
    uvs: FloatArray,
    tolerance_m: float,
) -> Float32Array:
    """(N, 2) float32 UV of each texel's surface point mirrored through x = 0 (NaN: no mirror point).

    ``points`` and unit ``normals`` (N, 3) are the texels' rest surface points and normals (metres, body
    space), ``t_tri`` (N,) their triangles; see :func:`build_uv_layout` for the rule.
    """
    flip = np.array([-1.0, 1.0, 1.0])
    tree = cKDTree(points)
    dist, nbr = tree.query(points * flip, k=4, workers=-1)
    agree = (dist <= tolerance_m) & (np.einsum("nkc,nc->nk", normals[nbr], normals * flip) > 0.3)
    has = agree.any(axis=1)
    pick = nbr[np.arange(nbr.shape[0]), np.argmax(agree, axis=1)]
    mirror_uv = np.full((points.shape[0], 2), np.nan, dtype=np.float32)
    idx = np.flatnonzero(has)
    mt = t_tri[pick[idx]]
    mb = _closest_barycentric((points * flip)[idx], rest[tris[mt]])
    mirror_uv[idx] = np.einsum("nk,nkc->nc", mb, uvs[mt]).astype(np.float32)
    return mirror_uv


def _largest_piece(face: BoolArray, texel: Int64Array, s: int) -> BoolArray:
    """The largest UV-connected piece of the (N,) bool face texels (``texel`` (N,) flat, S × S).

    The face proper, without bits of ears, neck or mouth.
    """
    fm = np.zeros(s * s, dtype=np.uint8)
    fm[texel[face]] = 1
    _, labels, stats, _ = cv2.connectedComponentsWithStats(fm.reshape(s, s), connectivity=8)
    biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    out: BoolArray = face & (np.asarray(labels).reshape(-1)[texel] == biggest)
    return out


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
