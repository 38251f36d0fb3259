"""Texture baking on MakeHuman's UV layout (issue #5 §2): known-answer turnarounds of a rendered body.

Each known answer renders a posed MakeHuman body with a known texture from known cameras
(``solvers.body.raster.render_texture``), bakes it back with the exact meshes and masks, and compares with the
texture. Numbers measured when this was written (2 shared cores): turnaround of 8 views, 512² images, 512²
texture: SSIM 0.936, PSNR 29.0 dB on observed texels (median fusion).
"""

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from solvers.body.camera import R_CAM_FROM_BODY, intrinsics
from solvers.body.raster import render_texture, uv_to_texel
from solvers.body.skeleton import joint_index
from solvers.errors import ModelFileError, SolverInputError
from solvers.quality.ssim import psnr, ssim
from solvers.target.face import FaceSettings, fuse_face, restore_face_onnx
from solvers.target.texture import BakeSettings, Observation, bake_texture, fuse_samples, observation_flow
from solvers.target.uv_layout import (
    build_uv_layout,
    makehuman_uv_layout,
    sampling_density,
    triangle_uvs_from_quads,
)
from tests.helpers.images import reference_ssim

TEX = 512  # texture size of the tests (1024 is the default; 512 keeps the tests fast)
IMG = 512  # view size, pixels


def checker_texture(size, seed=0):
    """A 16 × 16 colour checker, each cell with two letters in the inverse colour, slightly blurred."""
    rng = np.random.default_rng(seed)
    n = 16
    cell = size // n
    colours = (rng.random((n, n, 3)) * 200 + 30).astype(np.uint8)
    img = np.kron(colours, np.ones((cell, cell, 1), np.uint8))
    letters = list("ABCDEFGHKMNPRSTUVWXYZ0123456789")
    for i in range(n):
        for j in range(n):
            text = "".join(rng.choice(letters, 2))
            ink = tuple(int(x) for x in 255 - colours[i, j])
            org = (j * cell + cell // 8, i * cell + cell * 3 // 4)
            cv2.putText(
                img, text, org, cv2.FONT_HERSHEY_SIMPLEX, cell / 60, ink, max(1, cell // 16), cv2.LINE_AA
            )
    return np.ascontiguousarray(cv2.GaussianBlur(img, (0, 0), 1.0))


def view(vertices_body, yaw, size=IMG, *, distance=3.0, look_at=None, frame_height=None):
    """Camera-frame vertices and K of a camera ``distance`` m away, turned ``yaw`` rad about body Y."""
    centre = vertices_body.mean(axis=0) if look_at is None else look_at
    height = np.ptp(vertices_body[:, 1]) if frame_height is None else frame_height
    r_turn = Rotation.from_rotvec([0.0, yaw, 0.0]).as_matrix()
    v_cam = (vertices_body - centre) @ r_turn.T @ R_CAM_FROM_BODY.T + [0.0, 0.0, distance]
    return v_cam, intrinsics(size, size, 0.9 * size * distance / height)


@pytest.fixture(scope="module")
def rest(makehuman):
    return makehuman.rest()


@pytest.fixture(scope="module")
def layout(makehuman, rest):
    return makehuman_uv_layout(makehuman, rest, size=TEX)


@pytest.fixture(scope="module")
def posed(makehuman, rest):
    """Arms lowered (they occlude the torso's sides), one leg forward with a bent knee."""
    pose = np.zeros((24, 3))
    pose[joint_index("left_shoulder")] = [0.0, 0.0, -0.9]
    pose[joint_index("right_shoulder")] = [0.0, 0.0, 0.9]
    pose[joint_index("left_hip")] = [-0.2, 0.0, 0.05]
    pose[joint_index("left_knee")] = [0.3, 0.0, 0.0]
    return makehuman.pose(rest, pose).vertices[0]


@pytest.fixture(scope="module")
def texture():
    return checker_texture(TEX)


def render_views(layout, vertices_body, tex, yaws, **kw):
    out = []
    for yaw in yaws:
        v_cam, k = view(vertices_body, yaw, **kw)
        size = round(2 * k[0, 2])
        r = render_texture(v_cam, layout.triangles, layout.triangle_uvs, tex, k, (size, size), supersample=2)
        out.append(Observation(v_cam, k, r.image, r.mask))
    return out


@pytest.fixture(scope="module")
def turnaround(layout, posed, texture):
    return render_views(layout, posed, texture, 2 * np.pi * np.arange(8) / 8)


# ---------------------------------------------------------------------------------------------- layout
def test_triangles_are_quads_split_on_the_0_2_diagonal(makehuman):
    q, quv = makehuman.quads, makehuman.quad_uvs
    np.testing.assert_array_equal(makehuman.faces, np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]]))
    tuv = triangle_uvs_from_quads(quv)
    assert tuv.shape == (makehuman.faces.shape[0], 3, 2)
    n = q.shape[0]
    np.testing.assert_array_equal(tuv[:n], quv[:, [0, 1, 2]])
    np.testing.assert_array_equal(tuv[n:], quv[:, [0, 2, 3]])
    # UV winding is counter-clockwise (v up) for every triangle, like the 3D winding seen from outside.
    d1, d2 = tuv[:, 1] - tuv[:, 0], tuv[:, 2] - tuv[:, 0]
    assert np.all(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0] > 0)


def test_uv_rasteriser_covers_every_triangle(layout):
    s = layout.size
    cover = layout.covered
    assert 0.6 < cover.mean() < 0.65  # MakeHuman's layout fills 62 % of the square
    # Every triangle owns a texel, or its UV centroid falls on a texel a neighbour owns: no holes.
    owns = np.zeros(layout.triangles.shape[0], bool)
    owns[layout.texel_triangle] = True
    cen = uv_to_texel(layout.triangle_uvs.mean(axis=1), s, s)
    col, row = np.rint(cen[:, 0]).astype(int), np.rint(cen[:, 1]).astype(int)
    assert np.all(owns | cover[row, col])
    assert owns.mean() > 0.7  # measured 0.73 at 512², 0.92 at 1024²
    # Texel barycentrics rebuild the texel centre's UV (within a texel for tiny triangles' centroid texels).
    uv = np.einsum(
        "nk,nkc->nc", layout.texel_barycentric.astype(float), layout.triangle_uvs[layout.texel_triangle]
    )
    xy = uv_to_texel(uv, s, s)
    err = np.hypot(xy[:, 0] - layout.texel % s, xy[:, 1] - layout.texel // s)
    assert np.mean(err < 1e-3) > 0.97 and err.max() < 0.75  # centroid texels: within the texel


def test_mirror_map_maps_left_onto_right(layout, rest):
    s = layout.size
    ok = np.isfinite(layout.mirror_uv[:, 0])
    assert ok.mean() > 0.99
    pos = np.full(s * s, -1)
    pos[layout.texel] = np.arange(layout.texel.size)
    xy = np.rint(uv_to_texel(layout.mirror_uv[ok], s, s)).astype(int)
    j = pos[np.clip(xy[:, 1], 0, s - 1) * s + np.clip(xy[:, 0], 0, s - 1)]
    assert np.mean(j >= 0) > 0.99
    b = layout.texel_barycentric.astype(float)
    pts = np.einsum("nk,nkc->nc", b, rest.vertices[layout.triangles[layout.texel_triangle]])
    src, dst = pts[ok][j >= 0], pts[j[j >= 0]]
    # The mirror texel's surface point is the mirrored point, to within about a texel (a few mm).
    err = np.linalg.norm(dst - src * [-1.0, 1.0, 1.0], axis=1)
    assert np.median(err) < 0.003 and np.quantile(err, 0.99) < 0.01


def test_face_region_is_the_front_of_the_head(layout, rest, makehuman):
    face = layout.face_mask
    n = int(face.sum())
    assert 0.02 * layout.texel.size < n < 0.1 * layout.texel.size
    assert cv2.connectedComponents(face.astype(np.uint8), connectivity=8)[0] == 2  # background + one piece
    b = layout.texel_barycentric[layout.face].astype(float)
    pts = np.einsum("nk,nkc->nc", b, rest.vertices[layout.triangles[layout.texel_triangle[layout.face]]])
    head = rest.joints[joint_index("head")]
    assert np.all(pts[:, 1] > rest.joints[joint_index("neck")][1])  # above the neck joint
    assert np.median(pts[:, 2]) > head[2] + 0.05  # in front of the head joint
    assert np.ptp(pts[:, 0]) < 0.2  # about face wide, not ear to ear


# ---------------------------------------------------------------------------------------------- bake
def test_turnaround_bake_recovers_the_texture(layout, turnaround, texture):
    res = bake_texture(layout, turnaround)
    obs = res.observed
    s_obs, p_obs = ssim(res.image, texture, obs), psnr(res.image, texture, obs)
    assert s_obs >= 0.9, s_obs  # measured 0.936
    assert p_obs >= 27.0, p_obs  # measured 29.0 dB
    assert 1.0 - res.unseen_fraction > 0.85  # soles, armpits, the crown and the mouth cavity stay unseen
    assert obs.sum() == (res.observation_count > 0).sum()
    assert res.observation_count.max() <= 8 and np.all(res.confidence[obs] > 0)
    assert np.all(res.confidence[~obs] == 0)
    # Every covered texel ends up seen, mirrored or inpainted, exactly one of them.
    parts = obs.astype(int) + res.mirrored + res.inpainted
    np.testing.assert_array_equal(parts[res.covered], 1)
    assert not parts[~res.covered].any()
    assert {"raster_and_sample", "fuse", "mirror", "inpaint", "gutter", "total"} <= set(res.timings)


def test_bake_is_nearly_exact_when_the_views_oversample_the_texture(makehuman, rest, posed):
    """At more than a pixel per texel the bake returns the texture almost exactly (issue #5).

    So a low bench-target SSIM with exact meshes is the footage's resolution, not the bake.
    256² texture, 8 views of 512² (median 1.6 px per texel; the ``turnaround`` fixture, 512² texture, has
    about 0.8, the 540×960 bench clip about 0.4). Measured: SSIM 0.968, PSNR 33.2 dB on observed texels;
    0.980 / 35.6 dB where the confidence exceeds 0.9.
    """
    lay = makehuman_uv_layout(makehuman, rest, size=256)
    tex = checker_texture(256)
    views = render_views(lay, posed, tex, 2 * np.pi * np.arange(8) / 8)
    density = np.max([sampling_density(lay, o.vertices_cam, o.k_matrix) for o in views], axis=0)
    res = bake_texture(lay, views)
    seen = res.observed.reshape(-1)[lay.texel]
    assert np.median(density[lay.texel_triangle[seen]]) > 1.4
    assert ssim(res.image, tex, res.observed) > 0.95
    assert psnr(res.image, tex, res.observed) > 31.0
    sure = res.observed & (res.confidence > 0.9)
    assert sure.sum() > 0.6 * res.observed.sum()
    assert ssim(res.image, tex, sure) > 0.97
    assert psnr(res.image, tex, sure) > 33.0


def test_sampling_density_of_a_square_facing_the_camera():
    """A 0.5 m square 2 m in front of a 1000 px focal length: 250 px across 256 texels, 0.977 px per texel."""
    verts = np.array([[-0.25, 0.25, 2.0], [0.25, 0.25, 2.0], [0.25, -0.25, 2.0], [-0.25, -0.25, 2.0]])
    tris = np.array([[0, 1, 2], [0, 2, 3]])  # counter-clockwise seen from the camera (y down)
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    lay = build_uv_layout(tris, uv[tris], verts, size=256)
    k = np.array([[1000.0, 0.0, 320.0], [0.0, 1000.0, 240.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(sampling_density(lay, verts, k), 250.0 / 256.0, rtol=1e-12)
    np.testing.assert_allclose(sampling_density(lay, verts * [1.0, 1.0, 2.0], k), 125.0 / 256.0, rtol=1e-12)
    back = verts * [-1.0, 1.0, 1.0]  # mirrored: the same square seen from behind
    np.testing.assert_array_equal(sampling_density(lay, back, k), 0.0)
    with pytest.raises(SolverInputError, match="camera frame"):
        sampling_density(lay, verts[:3], k)


def test_gutter_holds_island_colours(layout, turnaround):
    res = bake_texture(layout, turnaround, settings=BakeSettings(gutter_px=4, align_iterations=0))
    cov = layout.covered
    dist = cv2.distanceTransform((~cov).astype(np.uint8), cv2.DIST_L2, 5)
    band = (~cov) & (dist <= 4)
    far = (~cov) & (dist > 5)
    assert np.all(res.image[band].max(axis=1) > 0)  # the colours of the island (the pattern is never black)
    assert not res.image[far].any()
    # Bilinear sampling anywhere on an island's boundary texel mixes only island colours: compare
    # the texel with a lookup half a texel outward, which without a gutter would blend in black.
    edge = cov & (cv2.erode(cov.astype(np.uint8), np.ones((3, 3), np.uint8)) == 0)
    r, c = np.nonzero(edge)
    img = res.image.astype(float)
    lum = img.sum(-1)
    lum_out = cv2.remap(
        lum.astype(np.float32),
        (c + 0.5).astype(np.float32)[None],
        r.astype(np.float32)[None],
        cv2.INTER_LINEAR,
    )[0]
    assert np.median(np.abs(lum_out - lum[r, c])) < 0.1 * np.median(lum[r, c])


def test_front_view_leaves_much_unseen_and_the_mirror_fills_it(layout, rest, posed):
    """Front and 3/4 views of a texture symmetric on the body (a function of |x|, y, z).

    The mirror fill from one 3/4 view reproduces the other side.
    """
    s = layout.size
    b = layout.texel_barycentric.astype(float)
    p = np.einsum("nk,nkc->nc", b, rest.vertices[layout.triangles[layout.texel_triangle]])
    ax = np.abs(p[:, 0])
    col = np.stack(
        [
            128 + 100 * np.sin(2 * np.pi * p[:, 1] / 0.12),
            128 + 100 * np.sin(2 * np.pi * ax / 0.09),
            128 + 100 * np.sin(2 * np.pi * p[:, 2] / 0.07 + 1),
        ],
        axis=1,
    )
    tex = np.zeros((s * s, 3))
    tex[layout.texel] = col
    tex = tex.reshape(s, s, 3)
    # Grow a gutter so renders of island edges do not sample black.
    grown = cv2.inpaint(
        np.clip(tex, 0, 255).astype(np.uint8), (~layout.covered).astype(np.uint8), 3, cv2.INPAINT_TELEA
    )
    tex = np.where(layout.covered[..., None], np.clip(tex, 0, 255), grown).astype(np.uint8)

    front = render_views(layout, posed, tex, [0.0])
    # Without the flow alignment, which reads the masks through flows that depend on the filled texture.
    res = bake_texture(layout, front, settings=BakeSettings(align_iterations=0))
    plain = bake_texture(layout, front, settings=BakeSettings(mirror_fill=False, align_iterations=0))
    assert res.unseen_fraction > 0.55  # measured 0.62: the back and the sides
    assert plain.unseen_fraction == res.unseen_fraction and not plain.mirrored.any()
    assert (
        res.unfilled_after_mirror_fraction < res.unseen_fraction
    )  # small at 0°: front and back are not mirrors
    assert ssim(res.image, tex, res.observed) > 0.95

    three_quarter = render_views(layout, posed, tex, [np.deg2rad(35.0)])
    res = bake_texture(layout, three_quarter, settings=BakeSettings(align_iterations=0))
    assert res.unfilled_after_mirror_fraction < res.unseen_fraction - 0.12  # measured 0.62 -> 0.45
    assert ssim(res.image, tex, res.mirrored) > 0.9  # measured 0.96
    assert psnr(res.image, tex, res.mirrored) > 27.0  # measured 30.2 dB


def misaligned(views, seed=0, rotation_rad=0.02, shift_m=0.012):
    """The views with each mesh moved off its image by a small random rigid motion (10-15 px here)."""
    rng = np.random.default_rng(seed)
    out = []
    for o in views:
        v = np.asarray(o.vertices_cam)
        c = v.mean(axis=0)
        r = Rotation.from_rotvec(rng.normal(0.0, rotation_rad, 3)).as_matrix()
        shift = rng.normal(0.0, shift_m, 3) * [1.0, 1.0, 0.0]
        out.append(Observation((v - c) @ r.T + c + shift, o.k_matrix, o.image, o.mask))
    return out


def test_flow_alignment_recovers_a_texture_through_misaligned_meshes(layout, turnaround, texture):
    """Meshes 10-15 px off their images: the optical-flow alignment brings back much of the texture (#5).

    Measured when written: SSIM 0.328 without alignment, 0.56 after two rounds, 0.59 after three; with
    the exact meshes 0.936 either way.
    """
    bad = misaligned(turnaround)
    plain = bake_texture(layout, bad, settings=BakeSettings(align_iterations=0))
    aligned = bake_texture(layout, bad, settings=BakeSettings(align_iterations=2))
    s0 = ssim(plain.image, texture, plain.observed)
    s1 = ssim(aligned.image, texture, aligned.observed)
    assert s1 > s0 + 0.15, (s0, s1)
    assert aligned.timings["align"] > 0 and plain.timings["align"] == 0
    exact = bake_texture(layout, turnaround[:4], settings=BakeSettings(align_iterations=1))
    exact0 = bake_texture(layout, turnaround[:4], settings=BakeSettings(align_iterations=0))
    both = exact.observed & exact0.observed
    assert ssim(exact.image, texture, both) > ssim(exact0.image, texture, both) - 0.005


def test_observation_flow_finds_a_known_image_shift(layout, turnaround, texture):
    """The frame shifted by (+3, −2) px against its mesh: the flow on the body says so, within 0.75 px."""
    o = turnaround[0]
    img = np.asarray(o.image)
    shifted = np.ascontiguousarray(np.roll(np.roll(img, 3, axis=1), -2, axis=0))
    mask = np.roll(np.roll(np.asarray(o.mask), 3, axis=1), -2, axis=0)
    flow = observation_flow(layout, Observation(o.vertices_cam, o.k_matrix, shifted, mask), texture)
    body = np.asarray(o.mask) >= 250
    body = cv2.erode(body.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    med = np.median(flow[body], axis=0)
    np.testing.assert_allclose(med, [3.0, -2.0], atol=0.75)  # measured (2.46, -1.96)
    assert flow.shape == (*img.shape[:2], 2)
    rows, cols = np.nonzero(np.asarray(o.mask) >= 128)  # beyond the body's box + 16 px margin: no flow
    assert not flow[: max(rows.min() - 20, 0)].any() and not flow[:, cols.max() + 20 :].any()


def test_median_fusion_resists_occluders(layout, posed, texture, turnaround):
    """Two of eight views carry unmodelled occluders (inside the mask): median, then Huber, beat the means."""
    rng = np.random.default_rng(0)
    views = list(turnaround)
    for i in (0, 4):
        img = views[i].image.copy()
        for _ in range(25):
            x, y = rng.integers(150, 360, 2)
            w, h = rng.integers(15, 45, 2)
            colour = tuple(int(c) for c in rng.integers(0, 255, 3))
            cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)), colour, -1)
        views[i] = Observation(views[i].vertices_cam, views[i].k_matrix, img, views[i].mask)
    scores = {}
    for method in ("median", "huber", "trimmed_mean", "mean"):
        res = bake_texture(layout, views, settings=BakeSettings(fusion=method, align_iterations=0))
        scores[method] = psnr(res.image, texture, res.observed)
    # measured: median 26.7 dB, Huber 26.3, trimmed mean 24.9, mean 24.2 (clean views: 29.0, 29.05, 29.2,
    # 29.05 dB). Huber (the default since #15) keeps most of the median's resistance.
    assert scores["median"] > scores["huber"] > scores["trimmed_mean"] > scores["mean"], scores
    assert scores["huber"] > scores["median"] - 0.6, scores


def test_reduced_scale_mask_gives_the_same_texture(layout, turnaround, texture):
    half = [
        Observation(
            o.vertices_cam,
            o.k_matrix,
            o.image,
            cv2.resize(np.asarray(o.mask), (IMG // 4, IMG // 4), interpolation=cv2.INTER_AREA),
        )
        for o in turnaround[:4]
    ]
    no_flow = BakeSettings(align_iterations=0)
    full = bake_texture(layout, turnaround[:4], settings=no_flow)
    low = bake_texture(layout, half, settings=no_flow)
    both = full.observed & low.observed
    assert both.sum() > 0.95 * full.observed.sum()
    assert abs(ssim(low.image, texture, both) - ssim(full.image, texture, both)) < 0.01


def test_fuse_samples_known_answers():
    c = np.array([10.0, 20.0, 30.0])[:, None, None] * np.ones((3, 1, 3))
    w1 = np.ones((3, 1))
    assert fuse_samples(c, w1)[0, 0] == pytest.approx(20.0)
    assert fuse_samples(c, np.array([[1.0], [1.0], [10.0]]))[0, 0] == pytest.approx(30.0)
    assert fuse_samples(c[:2], w1[:2])[0, 0] == pytest.approx(15.0)  # two equal weights: their mean
    assert fuse_samples(c, np.array([[1.0], [0.0], [1.0]]))[0, 0] == pytest.approx(
        20.0
    )  # zero weight ignored
    out = np.array([10.0, 11.0, 12.0, 13.0, 200.0])[:, None, None] * np.ones((5, 1, 3))
    assert fuse_samples(out, np.ones((5, 1)), method="trimmed_mean", trim=0.2)[0, 0] == pytest.approx(12.0)
    assert fuse_samples(out, np.ones((5, 1)), method="mean")[0, 0] == pytest.approx(49.2)
    assert fuse_samples(out, np.zeros((5, 1)))[0, 0] == 0.0
    # Huber, by hand: from the median 12, two reweighted means; a sample d RGB levels away (d = √3 · the
    # grey difference here) keeps min(1, 40 / d) of its weight, so the outlier 200 counts about 1/8.
    est = 12.0
    for _ in range(2):
        f = np.minimum(1.0, 40.0 / np.maximum(np.sqrt(3.0) * np.abs(out[:, 0, 0] - est), 1e-6))
        est = float((out[:, 0, 0] * f).sum() / f.sum())
    assert est == pytest.approx(17.27, abs=0.01)
    assert fuse_samples(out, np.ones((5, 1)), method="huber")[0, 0] == pytest.approx(est, abs=1e-4)
    assert fuse_samples(c, w1, method="huber")[0, 0] == pytest.approx(20.0)  # symmetric: the mean
    with pytest.raises(SolverInputError, match="huber_scale"):
        fuse_samples(out, np.ones((5, 1)), method="huber", huber_scale=0.0)


def test_ssim_and_psnr_known_values():
    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, (64, 64, 3)).astype(np.uint8)
    assert ssim(a, a) == pytest.approx(1.0)
    assert psnr(a.astype(float), a.astype(float) + 1.0) == pytest.approx(20 * np.log10(255.0))
    b = a.copy()
    b[:32] = 255 - b[:32]
    top = np.zeros((64, 64), bool)
    top[:32] = True
    assert ssim(a, b, ~top) == pytest.approx(1.0)  # the changed half is outside the mask, and never enters it
    assert ssim(a, b, top) < 0.0
    noisy = np.clip(a + rng.normal(0, 10, a.shape), 0, 255)

    def reference(x, y):  # the per-channel mean of the reference SSIM
        return np.mean([reference_ssim(x[..., c], y[..., c]) for c in range(3)])

    # Known answers: the reference's value; half the noise is closer to the truth; a uniform brightening
    # (contrast and structure kept, only the luminance term left) is below 1 by what the reference says.
    assert ssim(a, noisy) == pytest.approx(reference(a, noisy), abs=1e-6)
    assert ssim(a, noisy) < ssim(a, (a + noisy) / 2) < 1.0
    assert ssim(a, a + 20.0) == pytest.approx(reference(a, a + 20.0), abs=1e-6) and ssim(a, a + 20.0) < 1.0
    assert ssim(a, noisy) == pytest.approx(ssim(noisy, a))


# ---------------------------------------------------------------------------------------------- face
@pytest.fixture(scope="module")
def face_views(makehuman, rest, layout):
    """Nine close-ups of the head (yaw −30°…30°), each shifted by up to 1.5 px and blurred.

    The shifts play a fitted mesh that is slightly off.
    """
    tex = np.ascontiguousarray(cv2.GaussianBlur(checker_texture(TEX, seed=1), (0, 0), 0.5))
    posed = makehuman.pose(rest, np.zeros((24, 3)))
    v, head = posed.vertices[0], posed.joints[0, joint_index("head")]
    rng = np.random.default_rng(0)
    out = []
    for yaw in np.deg2rad([-30, -20, -10, 0, 10, 20, 30, -5, 5]):
        v_cam, k = view(v, yaw, 256, distance=1.0, look_at=head, frame_height=0.33)
        r = render_texture(v_cam, layout.triangles, layout.triangle_uvs, tex, k, (256, 256), supersample=2)
        shift = np.float32([[1, 0, rng.uniform(-1.5, 1.5)], [0, 1, rng.uniform(-1.5, 1.5)]])
        img = cv2.warpAffine(
            r.image, shift, (256, 256), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        img = cv2.GaussianBlur(img, (0, 0), 1.0)
        mask = cv2.warpAffine(r.mask, shift, (256, 256), flags=cv2.INTER_LINEAR)
        out.append(Observation(v_cam, k, img, mask))
    return out, tex


def test_face_registration_sharpens_the_fused_face(layout, face_views):
    views, tex = face_views
    base = bake_texture(layout, views, settings=BakeSettings(align_iterations=0))
    region = layout.face_mask & base.observed
    res = fuse_face(layout, views, base, settings=FaceSettings(motion="translation"))
    assert res.used.all() and res.restored is None
    assert res.region.sum() == layout.face.sum()
    s_unreg, s_reg, s_enh = (ssim(x, tex, region) for x in (res.unregistered, res.fused, res.enhanced))
    # measured: bake 0.880 (the median fusion's 0.877), unregistered 0.879, registered 0.904, registered +
    # guided enhancement 0.926
    assert s_reg > s_unreg + 0.01, (s_unreg, s_reg)
    assert s_enh > s_reg, (s_reg, s_enh)
    # The warps are sub-pixel to few-texel translations, and nothing outside the face margin changes.
    assert np.abs(res.warps[:, :, 2]).max() < 5.0
    np.testing.assert_allclose(res.warps[:, :, :2], np.tile(np.eye(2), (len(views), 1, 1)))
    far = ~cv2.dilate(layout.face_mask.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool)
    np.testing.assert_array_equal(res.fused[far], base.image[far])
    # cv2.detailEnhance (a stylisation filter) lowers SSIM here: measured 0.667. It stays an option only.
    dres = fuse_face(layout, views, base, settings=FaceSettings(enhance="detail_enhance"))
    assert ssim(dres.enhanced, tex, region) < s_reg


def _identity_onnx(path, out_channels=3, size=("h", "w")):
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper

    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, *size])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, out_channels, *size])
    if out_channels == 3:
        node = helper.make_node("Identity", ["x"], ["y"])
    else:
        starts = helper.make_tensor("s", TensorProto.INT64, [1], [0])
        ends = helper.make_tensor("e", TensorProto.INT64, [1], [out_channels])
        axes = helper.make_tensor("a", TensorProto.INT64, [1], [1])
        node = helper.make_node("Slice", ["x", "s", "e", "a"], ["y"])
    graph = helper.make_graph(
        [node], "g", [x], [y], initializer=[] if out_channels == 3 else [starts, ends, axes]
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


def test_restore_face_onnx_hook(tmp_path, layout, face_views):
    patch = np.random.default_rng(0).integers(0, 256, (40, 30, 3)).astype(np.uint8)
    ident = _identity_onnx(tmp_path / "identity.onnx")
    np.testing.assert_array_equal(restore_face_onnx(patch, ident), patch)
    # A model with a fixed input size gets the patch resized to it and back.
    smooth = cv2.GaussianBlur(patch, (0, 0), 3.0)
    fixed = restore_face_onnx(smooth, _identity_onnx(tmp_path / "fixed.onnx", size=(64, 64)))
    assert fixed.shape == smooth.shape and np.abs(fixed.astype(int) - smooth).mean() < 2.0
    with pytest.raises(ModelFileError, match="not found"):
        restore_face_onnx(patch, tmp_path / "missing.onnx")
    with pytest.raises(ModelFileError, match=r"must return \(1, 3, H, W\)"):
        restore_face_onnx(patch, _identity_onnx(tmp_path / "one_channel.onnx", out_channels=1))
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(ModelFileError, match="cannot load"):
        restore_face_onnx(patch, tmp_path / "junk.onnx")
    views, _ = face_views
    base = bake_texture(layout, views[:3], settings=BakeSettings(align_iterations=0))
    res = fuse_face(layout, views[:3], base, restore_model_path=ident)
    np.testing.assert_array_equal(res.restored, res.enhanced)


# ---------------------------------------------------------------------------------------------- errors
def test_bad_input_is_reported(layout, turnaround):
    o = turnaround[0]
    v, k, img, mask = o.vertices_cam, o.k_matrix, o.image, o.mask
    cases = [
        (Observation(v[:-1], k, img, mask), r"vertices must be finite \(13380, 3\)"),
        (Observation(v * [1, 1, -1], k, img, mask), "behind the camera"),
        (Observation(v, np.diag([0.0, 1.0, 1.0]), img, mask), "not invertible"),
        (Observation(v, np.full((3, 3), np.nan), img, mask), "finite"),
        (Observation(v, k, img.astype(np.float32), mask), "uint8 RGB"),
        (Observation(v, k, img, np.zeros_like(mask)), "mask is empty"),
        (Observation(v, k, img, mask[:, :100]), "same or a reduced scale"),
        (Observation(v, k, img, mask.astype(bool)), "uint8 0..255"),
    ]
    for obs, msg in cases:
        with pytest.raises(SolverInputError, match=msg):
            bake_texture(layout, [turnaround[1], obs])
    with pytest.raises(SolverInputError, match="no texel was seen"):
        bake_texture(
            layout, [Observation(v + np.array([50.0, 0.0, 0.0]), k, img, mask)]
        )  # the body is out of view
    with pytest.raises(SolverInputError, match="at least one observation"):
        bake_texture(layout, [])
    with pytest.raises(SolverInputError, match="fusion must be one of"):
        bake_texture(layout, turnaround[:1], settings=BakeSettings(fusion="mode"))  # type: ignore[arg-type]
    with pytest.raises(SolverInputError, match="texture size must be one of"):
        build_uv_layout(layout.triangles, layout.triangle_uvs, np.zeros((layout.n_vertices, 3)), size=1000)
    with pytest.raises(SolverInputError, match="same"):
        ssim(np.zeros((4, 4)), np.zeros((4, 5)))
