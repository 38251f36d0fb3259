"""Per-region appearance (issue #15): median CIELAB of torso and legs, blown share, the comparison.

Known answers on synthetic frames: a person mask and keypoints placed by hand, regions painted with
known colours, blown pixels planted by count. CIELAB is checked against a straightforward reference
(sRGB curve, D65, the CIE formulas) written here.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from solvers.errors import SolverInputError
from solvers.quality.appearance import (
    AppearanceComparison,
    AppearanceOptions,
    AppearanceStats,
    RegionAppearance,
    RegionPair,
    RegionStats,
    _Subsample,
    appearance_of_track,
    bgr_to_lab,
    compare_appearance,
    region_masks,
)
from solvers.source.pose_video import PoseTimings, PoseTrack

H, W = 120, 80  # mask-resolution scene
# Mask coordinates (x, y) of the landmarks used; the torso quadrilateral is the box
# x in (30.2, 50.2), y in (20.3, 60.3): pixel columns 30..49, rows 20..59 (800 pixels).
POINTS = {
    11: (50.2, 20.3), 12: (30.2, 20.3), 23: (50.2, 60.3), 24: (30.2, 60.3),
    25: (46.2, 85.3), 26: (34.2, 85.3), 27: (46.2, 110.3), 28: (34.2, 110.3),
}  # fmt: skip
TORSO_LENGTH = 40.0
BGR_TORSO = (40, 90, 200)  # a warm shirt
BGR_LEGS = (120, 60, 30)  # dark blue trousers
BGR_BACK = (90, 200, 90)


def reference_lab(bgr: tuple[int, int, int]) -> np.ndarray:
    """CIELAB (D65) of one sRGB colour given in BGR order, by the textbook formulas."""
    c = np.array(bgr[::-1], dtype=np.float64) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    m = np.array([[0.4124564, 0.3575761, 0.1804375], [0.2126729, 0.7151522, 0.0721750],
                  [0.0193339, 0.1191920, 0.9503041]])  # fmt: skip
    t = m @ lin / np.array([0.95047, 1.0, 1.08883])
    f = np.where(t > (6 / 29) ** 3, np.cbrt(t), t / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.array([116 * f[1] - 16, 500 * (f[0] - f[1]), 200 * (f[1] - f[2])])


def pose(hidden: tuple[int, ...] = (), scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(33, 2) image pixels at ``scale`` mask pixels per image pixel, (33,) visibility."""
    kp = np.full((33, 2), 5.0)
    vis = np.zeros(33)
    for i, xy in POINTS.items():
        kp[i] = np.array(xy) / scale
        vis[i] = 0.0 if i in hidden else 0.9
    return kp, vis


def in_quad(rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    x, y = cols + 0.5, rows + 0.5
    return (x > 30.2) & (x < 50.2) & (y > 20.3) & (y < 60.3)


def seg_dist(px: np.ndarray, py: np.ndarray, a: tuple[float, float], b: tuple[float, float]) -> np.ndarray:
    ax, ay = a
    dx, dy = b[0] - ax, b[1] - ay
    t = np.clip(((px - ax) * dx + (py - ay) * dy) / (dx * dx + dy * dy), 0, 1)
    return np.sqrt((px - ax - t * dx) ** 2 + (py - ay - t * dy) ** 2)


def painted(prob: np.ndarray, torso=BGR_TORSO, legs=BGR_LEGS, back=BGR_BACK) -> np.ndarray:
    """(H, W, 3) uint8 BGR: ``torso`` colour inside the quadrilateral, ``legs`` on the rest of the person."""
    rows, cols = np.mgrid[0:H, 0:W]
    img = np.empty((H, W, 3), np.uint8)
    img[:] = back
    person = prob >= 128
    img[person & ~in_quad(rows, cols)] = legs
    img[person & in_quad(rows, cols)] = torso
    return img


def broad_person() -> np.ndarray:
    """A person mask well beyond every region, so the erosion never reaches them."""
    prob = np.zeros((H, W), np.uint8)
    prob[8:, 15:66] = 255
    return prob


def upscale(img: np.ndarray, k: int) -> np.ndarray:
    return np.repeat(np.repeat(img, k, axis=0), k, axis=1)


# ------------------------------------------------------------------------------------------ colour
def test_lab_of_white_black_and_mid_grey_by_hand():
    lab = bgr_to_lab(np.array([[[255, 255, 255], [0, 0, 0], [119, 119, 119]]], np.uint8))[0]
    assert lab.dtype == np.float32
    np.testing.assert_allclose(lab[0], [100.0, 0.0, 0.0], atol=0.01)
    np.testing.assert_allclose(lab[1], [0.0, 0.0, 0.0], atol=0.01)
    # 119/255 -> linear ((0.46667 + 0.055) / 1.055)^2.4 = 0.184475 -> L* = 116 * 0.184475^(1/3) - 16 = 50.034
    assert lab[2][0] == pytest.approx(50.034, abs=0.001)
    assert abs(lab[2][1]) < 1e-4 and abs(lab[2][2]) < 1e-4
    # sRGB red, the published D65 value (53.24, 80.09, 67.20)
    np.testing.assert_allclose(bgr_to_lab(np.array([0, 0, 255], np.uint8)), [53.24, 80.09, 67.20], atol=0.01)


@pytest.mark.parametrize("bgr", [BGR_TORSO, BGR_LEGS, BGR_BACK, (0, 0, 255), (255, 0, 0), (10, 250, 10)])
def test_lab_matches_the_textbook_formulas(bgr):
    got = bgr_to_lab(np.array([[bgr]], np.uint8))[0, 0]
    np.testing.assert_allclose(got, reference_lab(bgr), atol=1e-3)


# ------------------------------------------------------------------------------------------ regions
def test_torso_is_the_quadrilateral_and_legs_have_the_documented_thickness():
    prob = broad_person()
    masks = region_masks(*pose(), prob, 1.0)
    rows, cols = np.mgrid[0:H, 0:W]
    assert np.array_equal(masks.torso, in_quad(rows, cols))
    assert masks.torso.sum() == 800
    radius = 0.15 * TORSO_LENGTH  # 6 mask pixels
    px, py = cols + 0.5, rows + 0.5
    near = np.zeros((H, W), bool)
    for hip, knee, ankle in ((23, 25, 27), (24, 26, 28)):
        near |= seg_dist(px, py, POINTS[hip], POINTS[knee]) <= radius
        near |= seg_dist(px, py, POINTS[knee], POINTS[ankle]) <= radius
    assert np.array_equal(masks.legs, near & ~in_quad(rows, cols))
    # shank axes at x = 46.2 and 34.2: centres 5.3 / 5.7 px away are in, 6.3 / 6.7 px away are out
    assert masks.legs[100, 51] and not masks.legs[100, 52]
    assert masks.legs[100, 28] and not masks.legs[100, 27]
    assert not (masks.torso & masks.legs).any()


def test_scaled_keypoints_map_onto_the_mask():
    """Keypoints in image pixels at mask_scale 0.5 give the same regions as mask pixels at scale 1."""
    prob = broad_person()
    at_one = region_masks(*pose(), prob, 1.0)
    at_half = region_masks(*pose(scale=0.5), prob, 0.5)
    assert np.array_equal(at_one.torso, at_half.torso) and np.array_equal(at_one.legs, at_half.legs)


def test_hidden_keypoints_empty_their_regions():
    prob = broad_person()
    no_shoulder = region_masks(*pose(hidden=(11,)), prob, 1.0)
    assert not no_shoulder.torso.any()
    # the body scale falls back to the thigh: sqrt(4^2 + 25^2) = 25.32 px -> radius 3.80 px
    assert no_shoulder.legs[100, 49] and not no_shoulder.legs[100, 50]  # 3.3 px in, 4.3 px out
    no_left_knee = region_masks(*pose(hidden=(25,)), prob, 1.0)
    assert not no_left_knee.legs[:, 41:].any() and no_left_knee.legs[100, 34]
    none = region_masks(*pose(hidden=tuple(POINTS)), prob, 1.0)
    assert not none.torso.any() and not none.legs.any()


def test_medians_per_region_at_half_mask_resolution():
    """Frame at twice the mask's size: area-averaging 2x2 blocks of one colour gives it back."""
    prob = broad_person()
    frame = upscale(painted(prob), 2)
    stats = RegionStats()
    for _ in range(3):
        stats.add(frame, *pose(scale=0.5), prob, 0.5)
    res = stats.result()
    np.testing.assert_allclose(res.torso.median_lab, reference_lab(BGR_TORSO), atol=0.05)
    np.testing.assert_allclose(res.legs.median_lab, reference_lab(BGR_LEGS), atol=0.05)
    np.testing.assert_allclose(res.torso.median_lab, bgr_to_lab(np.array([[BGR_TORSO]], np.uint8))[0, 0])
    assert (res.torso.pixel_count, res.torso.frames_used, res.frames) == (3 * 800, 3, 3)
    assert res.blown_share == 0.0


def test_the_erosion_keeps_a_bright_one_pixel_halo_out():
    prob = np.zeros((H, W), np.uint8)
    prob[10:110, 20:60] = 255
    frame = painted(prob)
    ring = np.zeros((H, W), bool)
    ring[10:110, 20:60] = True
    ring[11:109, 21:59] = False
    frame[ring] = 255  # bright background bleeding into the mask's edge
    kp, vis = pose()
    eroded = RegionStats()
    masks = eroded.add(frame, kp, vis, prob, 1.0)
    assert not ((masks.torso | masks.legs) & ring).any()
    res = eroded.result()
    assert (res.blown_pixels, res.person_pixels) == (0, 96 * 36)  # the box less 2 px on each side
    np.testing.assert_allclose(res.legs.median_lab, reference_lab(BGR_LEGS), atol=0.05)
    raw = RegionStats(AppearanceOptions(erode_px=0))
    masks = raw.add(frame, kp, vis, prob, 1.0)
    assert ((masks.torso | masks.legs) & ring).any()
    res = raw.result()
    assert (res.blown_pixels, res.person_pixels) == (2 * 100 + 2 * 38, 100 * 40)


def test_blown_share_counts_planted_pixels_exactly():
    prob = np.zeros((H, W), np.uint8)
    prob[20:100, 10:70] = 255  # eroded: rows 22..97, columns 12..67 = 76 x 56 pixels
    frame = painted(prob)
    frame[30, 20:27] = 255  # 7 blown
    frame[40, 20:23] = (10, 250, 10)  # 3 blown: one channel at 250
    frame[50, 20:24] = 249  # not blown
    frame[5, 0:5] = 255  # outside the person
    frame[20:22, 40] = 255  # in the eroded edge
    stats = RegionStats()
    stats.add(frame, *pose(), prob, 1.0)
    stats.add(painted(prob), *pose(), prob, 1.0)
    res = stats.result()
    assert (res.blown_pixels, res.person_pixels) == (10, 2 * 76 * 56)
    assert res.blown_share == 10 / (2 * 76 * 56)


def test_blown_pixels_are_counted_at_full_resolution():
    """Mask at half the frame's size: the person upsampled (box edges stay at 2x), eroded 2 / 0.5 = 4 px."""
    prob = np.zeros((H // 2, W // 2), np.uint8)
    prob[10:50, 5:35] = 255
    frame = painted(upscale(prob, 2))
    frame[60, 30:35] = 255  # 5 single blown pixels, which INTER_AREA to the mask would dilute
    stats = RegionStats()
    stats.add(frame, *pose(), prob, 0.5)
    res = stats.result()
    assert (res.blown_pixels, res.person_pixels) == (5, (80 - 8) * (60 - 8))


def test_subsample_keeps_every_stride_th_value_in_bounded_memory():
    """The kept values are exactly every stride-th of the per-batch shuffled stream, stride a power of 2."""
    rng = np.random.default_rng(15)
    sub, shuffle = _Subsample(50), _Subsample(1).rng  # a fresh generator with the module's seed
    stream = []
    for size in rng.integers(1, 90, 40):
        n0 = sum(map(len, stream))
        batch = np.arange(n0, n0 + size, dtype=np.float32)[:, None].repeat(3, axis=1)
        sub.add(batch)
        stream.append(batch[shuffle.permutation(len(batch)), 0])
    n = sum(map(len, stream))
    stride = 1
    while math.ceil(n / stride) > 50:
        stride *= 2
    kept = np.concatenate(sub.chunks)[:, 0]
    assert np.array_equal(kept, np.concatenate(stream)[::stride])
    assert (sub.seen, sub.size, sub.frames) == (n, math.ceil(n / stride), 40) and sub.size <= 50


def test_the_subsample_does_not_alias_with_the_raster():
    """A torso 32 px wide and every 128th pixel: in raster order all 10 kept pixels fall in column 0."""
    prob = broad_person()
    kp, vis = pose()
    kp[12], kp[24], kp[11], kp[23] = (20.2, 20.3), (20.2, 60.3), (52.2, 20.3), (52.2, 60.3)
    # torso: columns 20..51, rows 20..59, 1280 pixels
    frame = painted(prob)
    frame[20:60, 20:52] = BGR_TORSO
    frame[20:60, 20:24] = (20, 20, 20)  # 1/8 of the torso is dark, including its first column
    stats = RegionStats(AppearanceOptions(max_samples=10))
    stats.add(frame, kp, vis, prob, 1.0)
    res = stats.result()
    assert (res.torso.pixel_count, res.torso.samples) == (1280, 10)
    np.testing.assert_allclose(res.torso.median_lab, reference_lab(BGR_TORSO), atol=1e-3)


def test_region_stats_median_from_the_subsample():
    """3 frames x 800 torso pixels, cap 50: every 64th pixel, 13 of colour A then 25 of colour B."""
    prob = broad_person()
    stats = RegionStats(AppearanceOptions(max_samples=50))
    stats.add(painted(prob, torso=(20, 20, 20)), *pose(), prob, 1.0)
    for _ in range(2):
        stats.add(painted(prob), *pose(), prob, 1.0)
    res = stats.result()
    assert (res.torso.pixel_count, res.torso.samples) == (2400, 38)
    np.testing.assert_allclose(res.torso.median_lab, reference_lab(BGR_TORSO), atol=0.05)


# ------------------------------------------------------------------------------------------ compare
def clip_stats(torso, legs, *, blown=0) -> AppearanceStats:
    prob = broad_person()
    frame = painted(prob, torso=torso, legs=legs)
    frame[100:101, 20 : 20 + blown] = 255
    stats = RegionStats()
    stats.add(frame, *pose(), prob, 1.0)
    return stats.result()


def lab(bgr) -> np.ndarray:
    return bgr_to_lab(np.array([[bgr]], np.uint8))[0, 0].astype(np.float64)


def test_compare_ratios_chroma_and_report():
    out, src, tgt = (60, 110, 210), (50, 100, 200), (45, 95, 215)
    legs_out, legs_src, legs_tgt = (120, 60, 30), (125, 65, 35), (110, 55, 35)
    cmp = compare_appearance(
        clip_stats(out, legs_out, blown=4), clip_stats(src, legs_src), clip_stats(tgt, legs_tgt, blown=3)
    )
    assert cmp.luminance_ratio_vs_source_actor.torso == pytest.approx(lab(out)[0] / lab(src)[0], rel=1e-12)
    assert cmp.luminance_ratio_vs_source_actor.legs == pytest.approx(lab(legs_out)[0] / lab(legs_src)[0])
    d = lab(out) - lab(tgt)
    assert cmp.chroma_delta_vs_target.torso == pytest.approx(math.hypot(d[1], d[2]), rel=1e-12)
    assert cmp.delta_e_vs_target.torso == pytest.approx(float(np.linalg.norm(d)), rel=1e-12)
    assert cmp.blown_share == pytest.approx(4 / (110 * 47)) and cmp.blown_share_target == pytest.approx(
        3 / 5170
    )
    report = cmp.as_report()
    assert set(report) == {
        "luminance_ratio_vs_source_actor", "chroma_delta_vs_target", "blown_share", "blown_share_target"
    }  # fmt: skip
    assert set(report["luminance_ratio_vs_source_actor"]) == {"torso", "legs"}
    assert report["chroma_delta_vs_target"]["torso"] == round(math.hypot(d[1], d[2]), 2)
    json.dumps(report)
    goals = cmp.goals_met()
    # L* ratios 1.068 (torso) and 0.927 (legs); a*b* distances 10.2 (torso) and 3.2 (legs)
    assert (goals.luminance, goals.chroma, goals.blown, goals.all_met) == (True, False, True, False)


def test_hidden_regions_give_none():
    prob = broad_person()
    stats = RegionStats()
    stats.add(painted(prob), *pose(hidden=tuple(POINTS)), prob, 1.0)
    empty = stats.result()
    assert empty.torso == RegionAppearance(None, 0, 0, 0) and empty.legs.median_lab is None
    cmp = compare_appearance(empty, clip_stats(BGR_TORSO, BGR_LEGS), clip_stats(BGR_TORSO, BGR_LEGS))
    report = cmp.as_report()
    assert report["luminance_ratio_vs_source_actor"] == {"torso": None, "legs": None}
    assert report["chroma_delta_vs_target"] == {"torso": None, "legs": None}
    goals = cmp.goals_met()
    assert (goals.luminance, goals.chroma, goals.blown, goals.all_met) == (None, None, True, True)


def comparison(ratio, chroma, blown, blown_target) -> AppearanceComparison:
    return AppearanceComparison(
        RegionPair(*ratio), RegionPair(*chroma), RegionPair(None, None), blown, blown_target
    )


def test_goals_of_issue_15():
    good = comparison((1.09, 0.91), (4.9, None), 0.02, 0.01)
    assert good.goals_met().all_met is True
    assert comparison((1.11, 1.0), (1.0, 1.0), 0.0, 0.0).goals_met().luminance is False
    assert comparison((1.0, 0.89), (1.0, 1.0), 0.0, 0.0).goals_met().luminance is False
    assert comparison((1.0, 1.0), (1.0, 5.1), 0.0, 0.0).goals_met().chroma is False
    bad_blown = comparison((1.0, 1.0), (1.0, 1.0), 0.021, 0.01).goals_met()
    assert (bad_blown.blown, bad_blown.all_met) == (False, False)
    assert comparison((None, None), (None, None), None, 0.01).goals_met().all_met is None


# ------------------------------------------------------------------------------------------ track
def make_track(n: int, lost: tuple[int, ...] = (), scale: float = 1.0) -> PoseTrack:
    kp, vis = pose(scale=scale)
    prob = broad_person()
    z = np.zeros(n)
    return PoseTrack(
        keypoints_2d=np.repeat(kp[None], n, 0), visibility=np.repeat(vis[None], n, 0), presence=z + 1,
        world=np.zeros((n, 33, 3)), masks=np.repeat(prob[None], n, 0), roi=np.zeros((n, 5)),
        detected=z > 0, tracked=z > 0, interpolated=z > 0, lost=np.isin(np.arange(n), lost),
        fps=30.0, image_size=(int(W / scale), int(H / scale)), mask_scale=scale, cache_key="t",
        timings=PoseTimings(z, z, z, np.zeros(n, np.int64)),
    )  # fmt: skip


def test_appearance_of_track_skips_lost_frames_and_every():
    prob = broad_person()
    frames = [painted(prob, torso=(10 * i, 90, 200)) for i in range(5)]
    res = appearance_of_track(iter(frames), make_track(5, lost=(1,)))
    assert (res.frames, res.torso.frames_used, res.torso.pixel_count) == (4, 4, 3200)
    every = appearance_of_track(iter(frames), make_track(5, lost=(2,)), every=2)
    assert every.frames == 2  # frames 0 and 4
    big = [upscale(f, 2) for f in frames]
    half = appearance_of_track(big, make_track(5, scale=0.5))
    assert half.torso.pixel_count == 5 * 800


def test_errors_name_the_problem():
    prob = broad_person()
    frame = painted(prob)
    kp, vis = pose()
    stats = RegionStats()
    with pytest.raises(SolverInputError, match=r"keypoints must be \(33, 2\)"):
        stats.add(frame, kp[:32], vis, prob, 1.0)
    with pytest.raises(SolverInputError, match=r"visibility must be \(33,\)"):
        region_masks(kp, vis[:32], prob, 1.0)
    with pytest.raises(SolverInputError, match="uint8 probability"):
        region_masks(kp, vis, prob.astype(np.float32), 1.0)
    with pytest.raises(
        SolverInputError, match=r"\(h, w\) = \(50, 40\), expected about \(60, 40\) for a 80x120 frame"
    ):
        stats.add(frame, kp, vis, prob[:50, :40].copy(), 0.5)
    with pytest.raises(SolverInputError, match=r"frames must be \(H, W, 3\) uint8 BGR"):
        stats.add(frame[..., 0], kp, vis, prob, 1.0)
    with pytest.raises(SolverInputError, match="mask_scale must be > 0"):
        region_masks(kp, vis, prob, 0.0)
    with pytest.raises(SolverInputError, match="leg_radius > 0"):
        AppearanceOptions(leg_radius=float("nan"))
    with pytest.raises(SolverInputError, match="every must be >= 1"):
        appearance_of_track([frame], make_track(1), every=0)
    with pytest.raises(SolverInputError, match="the clip has 2 frames, its pose track 3"):
        appearance_of_track([frame, frame], make_track(3))
    with pytest.raises(SolverInputError, match="more frames than its pose track"):
        appearance_of_track([frame, frame], make_track(1))
    assert stats.result().frames == 0


def test_appearance_records_round_trip_and_malformed_ones_are_none():
    from solvers.quality.appearance import (
        AppearanceStats,
        RegionAppearance,
        appearance_from_record,
        appearance_record,
        no_appearance,
    )

    torso, legs = RegionAppearance((51.25, -3.5, 12.0), 900, 800, 7), RegionAppearance(None, 0, 0, 0)
    stats = AppearanceStats(torso, legs, 0.0125, 4000, 50, 7)
    rec = appearance_record(stats)
    assert appearance_from_record(rec) == stats
    assert appearance_from_record(__import__("json").loads(__import__("json").dumps(rec))) == stats
    for bad in (
        None,
        [],
        {"torso": 1},
        {**rec, "frames": "7"},
        {**rec, "torso": {**rec["torso"], "median_lab": [1]}},
    ):
        assert appearance_from_record(bad) is None
    empty = no_appearance()
    assert empty.torso.median_lab is None and empty.blown_share is None
