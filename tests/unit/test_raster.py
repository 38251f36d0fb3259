"""CPU rasteriser: exact z-buffer (known answers and a brute-force reference), barycentrics, rendering."""

import numpy as np
import pytest

from solvers.body.camera import intrinsics
from solvers.body.raster import rasterize, rasterize_2d, render_texture
from solvers.errors import SolverInputError


def _pixel_rays(k, width, height):
    """(H, W, 3) camera-frame ray directions (z = 1) through the pixel centres."""
    jj, ii = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    x = (jj - k[0, 2]) / k[0, 0]
    y = (ii - k[1, 2]) / k[1, 1]
    return np.stack([x, y, np.ones_like(x)], axis=-1)


def _reference(vertices, triangles, k, width, height):
    """Brute force: intersect each pixel ray with each triangle plane; keep the nearest, lowest id on ties."""
    rays = _pixel_rays(k, width, height).reshape(-1, 3)
    best = np.full(rays.shape[0], np.inf)
    ids = np.full(rays.shape[0], -1)
    for t, (a, b, c) in enumerate(vertices[triangles]):
        n = np.cross(b - a, c - a)
        den = rays @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (a @ n) / den  # ray parameter = depth, since ray z = 1
        p = rays * s[:, None]
        # inside test with barycentrics in 3D
        v0, v1, v2 = b - a, c - a, p - a
        d00, d01, d11 = v0 @ v0, v0 @ v1, v1 @ v1
        d20, d21 = v2 @ v0, v2 @ v1
        den2 = d00 * d11 - d01 * d01
        l1 = (d11 * d20 - d01 * d21) / den2
        l2 = (d00 * d21 - d01 * d20) / den2
        inside = (l1 >= -1e-9) & (l2 >= -1e-9) & (l1 + l2 <= 1 + 1e-9) & (s > 0)
        s32 = s.astype(np.float32)
        better = inside & (s32 < best)
        best[better] = s32[better]
        ids[better] = t
    return ids.reshape(height, width), best.reshape(height, width)


def test_two_triangle_overlap_known_answer():
    k = intrinsics(40, 30, 40.0)
    # Far triangle (z = 2) covers the whole view; a near one (z = 1) the part left of the ray line y = 2x + 1.
    far = np.array([[-5.0, -5.0, 2.0], [5.0, -5.0, 2.0], [0.0, 5.0, 2.0]])
    near = np.array([[-1.0, -1.0, 1.0], [0.0, 1.0, 1.0], [-1.0, 1.0, 1.0]])
    v = np.concatenate([far, near])
    for tris, near_id in (([[0, 1, 2], [3, 4, 5]], 1), ([[3, 4, 5], [0, 1, 2]], 0)):
        r = rasterize(v, np.array(tris), k, (40, 30))
        rays = _pixel_rays(k, 40, 30)
        x, y = rays[..., 0], rays[..., 1]
        in_near = (x >= -1) & (y <= 1) & (y >= 2 * x + 1 - 1e-12)  # below the edge (-1,-1)-(0,1)
        strict = in_near & (np.abs(y - (2 * x + 1)) > 1e-6)
        assert np.all(r.triangle_id[strict] == near_id)
        assert np.all(r.triangle_id[~in_near] == 1 - near_id)
        np.testing.assert_array_equal(r.depth[strict], 1.0)
        np.testing.assert_array_equal(r.depth[~in_near], 2.0)
        # Barycentrics rebuild the 3D point on the pixel ray at the stored depth.
        tri = np.array(tris)[r.triangle_id]
        p = np.einsum("hwk,hwkc->hwc", r.barycentric.astype(np.float64), v[tri])
        np.testing.assert_allclose(p, rays * r.depth[..., None], atol=1e-5)


def test_interpenetrating_triangles_split_per_pixel():
    """Two triangles crossing each other: no painter's order is right, the z-buffer is."""
    k = intrinsics(32, 32, 32.0)
    a = np.array([[-2.0, -2.0, 1.0], [2.0, -2.0, 3.0], [0.0, 2.0, 2.0]])  # depth grows with x
    b = np.array([[-2.0, -2.0, 3.0], [2.0, -2.0, 1.0], [0.0, 2.0, 2.0]])  # depth falls with x
    v = np.concatenate([a, b])
    r = rasterize(v, np.array([[0, 1, 2], [3, 4, 5]]), k, (32, 32))
    ids, depth = _reference(v, np.array([[0, 1, 2], [3, 4, 5]]), k, 32, 32)
    assert {0, 1} <= set(np.unique(r.triangle_id))
    np.testing.assert_allclose(r.depth, depth, rtol=1e-5)
    sure = np.abs(_pixel_rays(k, 32, 32)[..., 0]) > 1e-3  # off the line where they cross
    np.testing.assert_array_equal(r.triangle_id[sure], ids[sure])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_brute_force_reference_on_random_soup(seed):
    rng = np.random.default_rng(seed)
    n = 60
    centres = rng.uniform([-1, -1, 2], [1, 1, 4], (n, 1, 3))
    v = (centres + rng.normal(0, 0.4, (n, 3, 3))).reshape(-1, 3)
    tris = np.arange(3 * n).reshape(n, 3)
    k = intrinsics(64, 48, 50.0)
    r = rasterize(v, tris, k, (64, 48), max_candidates=500)  # tiny batches: exercises batch merging
    ids, depth = _reference(v, tris, k, 64, 48)
    both = np.isfinite(depth) & np.isfinite(r.depth)
    # Coverage agrees except possibly on pixel centres lying on an edge.
    assert np.mean(np.isfinite(depth) != np.isfinite(r.depth)) < 0.002
    np.testing.assert_allclose(r.depth[both], depth[both], rtol=1e-5)
    assert np.mean(r.triangle_id[both] != ids[both]) < 0.002
    # And the result does not depend on the triangle order.
    perm = rng.permutation(n)
    r2 = rasterize(v, tris[perm], k, (64, 48))
    np.testing.assert_array_equal(r2.depth, r.depth)
    hit = r.triangle_id >= 0
    assert np.mean(perm[r2.triangle_id[hit]] != r.triangle_id[hit]) < 0.002


def test_flat_layout_and_near_plane():
    # 2D: a unit square of two triangles covers exactly the 4 x 4 pixel centres inside it.
    pts = np.array([[1.0, 1.0], [5.0, 1.0], [5.0, 5.0], [1.0, 5.0]])
    r = rasterize_2d(pts, np.zeros(4), np.array([[0, 1, 2], [0, 2, 3]]), (8, 8))
    assert r.mask.sum() == 16 and r.mask[1:5, 1:5].all()
    np.testing.assert_allclose(r.barycentric.sum(-1)[r.mask], 1.0, atol=1e-6)
    # A triangle with a vertex behind the camera is dropped, not drawn wrapped around.
    k = intrinsics(16, 16, 16.0)
    v = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 1.0, -1.0]])
    assert not rasterize(v, np.array([[0, 1, 2]]), k, (16, 16)).mask.any()


def test_render_texture_known_answer():
    """A plane that exactly fills the view, UV aligned with the image: the render is the texture."""
    size = 24
    k = intrinsics(size, size, float(size))  # at z = 1 the view spans x, y in [-0.5, 0.5]
    v = np.array([[-0.5, -0.5, 1.0], [0.5, -0.5, 1.0], [0.5, 0.5, 1.0], [-0.5, 0.5, 1.0]])
    tris = np.array([[0, 1, 2], [0, 2, 3]])
    # Image top (y = -0.5) is v = 1 of the texture (stored top row first).
    corner_uv = np.array([[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]])
    tex = np.random.default_rng(0).integers(0, 256, (size, size, 3), dtype=np.uint8)
    out = render_texture(v, tris, corner_uv[tris], tex, k, (size, size))
    assert out.mask.min() == 255
    np.testing.assert_array_equal(out.image, tex)
    # Supersampling keeps a flat colour flat and reports partial coverage at the border.
    half = render_texture(
        v * [0.5, 1, 1],
        tris,
        corner_uv[tris],
        np.full((4, 4, 3), 90, np.uint8),
        k,
        (size, size),
        supersample=3,
    )
    assert set(np.unique(half.image[half.mask == 255])) == {90}
    # x in [-0.25, 0.25] is pixel columns 6..17 exactly (u = 24 x + 12): whole pixels, nothing partial.
    want = np.zeros((size, size), np.uint8)
    want[:, 6:18] = 255
    np.testing.assert_array_equal(half.mask, want)
    # x in [-0.225, 0.225] is u in [6.6, 17.4]: of the 3 x 3 samples at 1/6, 1/2, 5/6 of a pixel, one
    # column of three is inside in columns 6 and 17 (coverage 85 = 255 / 3).
    narrow = render_texture(
        v * [0.45, 1, 1], tris, corner_uv[tris], np.full((4, 4, 3), 90, np.uint8), k, (size, size),
        supersample=3,
    )  # fmt: skip
    want[:, [6, 17]] = 85
    np.testing.assert_array_equal(narrow.mask, want)


def test_bad_input_is_reported():
    k = intrinsics(8, 8, 8.0)
    v = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0]])
    t = np.array([[0, 1, 2]])
    with pytest.raises(SolverInputError, match="not invertible"):
        rasterize(v, t, np.diag([0.0, 8.0, 1.0]), (8, 8))
    with pytest.raises(SolverInputError, match="intrinsic"):
        rasterize(v, t, np.eye(4), (8, 8))
    with pytest.raises(SolverInputError, match=r"\(V, 3\)"):
        rasterize(v[:, :2], t, k, (8, 8))
    with pytest.raises(SolverInputError, match="vertex indices"):
        rasterize(v, t + 5, k, (8, 8))
    with pytest.raises(SolverInputError, match="image size"):
        rasterize(v, t, k, (0, 8))
    with pytest.raises(SolverInputError, match="uint8 RGB"):
        render_texture(v, t, np.zeros((1, 3, 2)), np.zeros((4, 4), np.uint8), k, (8, 8))
    with pytest.raises(SolverInputError, match="triangle UVs"):
        render_texture(v, t, np.zeros((2, 3, 2)), np.zeros((4, 4, 3), np.uint8), k, (8, 8))
