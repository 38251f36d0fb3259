"""solvers.target.bake_mask and the colour warnings of solvers.target.checks (#15), on synthetic people.

A stick figure of known colours (maroon shirt, navy shorts, skin-coloured arms and head) is drawn on a
plain background; its true mask is known, and the "BlazePose" mask given to the cleaner is that mask
grown by a halo of background (values >= 128): the cleaned mask must be the true one.
"""

import math

import cv2
import numpy as np
import pytest

from solvers.errors import SolverInputError
from solvers.quality.appearance import bgr_to_lab
from solvers.target.bake_mask import (
    BONES,
    PARTS,
    BakeMaskSettings,
    BakeMaskStats,
    bone_labels,
    clean_bake_mask,
    fit_colour_model,
    person_height_of_frame,
)
from solvers.target.checks import CheckSettings, colour_warnings

W, H = 300, 400  # image pixels
SKY, GRASS = (190, 215, 245), (70, 110, 50)  # RGB backgrounds
SHIRT, SHORTS, SKIN = (128, 30, 45), (35, 35, 60), (200, 150, 120)
WALL = (238, 236, 230)  # RGB, a white wall


def _lightness(rgb) -> float:
    return float(bgr_to_lab(np.array(rgb[::-1], np.uint8))[0])


def _depth_in(truth: np.ndarray) -> np.ndarray:
    """(H, W) float32 distance of each person pixel to the nearest background pixel (0 outside)."""
    return cv2.distanceTransform(truth.astype(np.uint8), cv2.DIST_L2, 5)


def _keypoints() -> np.ndarray:
    """(33, 2) BlazePose keypoints of a figure standing 345 px tall (y 35..380), image pixels."""
    kp = np.zeros((33, 2))
    kp[0] = (150, 40)
    kp[1:7] = [(146, 35), (144, 35), (142, 35), (154, 35), (156, 35), (158, 35)]
    kp[7:11] = [(140, 40), (160, 40), (147, 48), (153, 48)]
    kp[11:17] = [(175, 80), (125, 80), (190, 140), (110, 140), (195, 195), (105, 195)]
    kp[17:23] = [(197, 205), (103, 205), (195, 207), (105, 207), (192, 203), (108, 203)]
    kp[23:29] = [(165, 200), (135, 200), (168, 290), (132, 290), (170, 370), (130, 370)]
    kp[29:33] = [(170, 378), (130, 378), (178, 380), (122, 380)]
    return kp


def _figure(
    background=SKY, colours=(SHIRT, SHORTS, SKIN), kp=None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(image RGB, true person mask bool, keypoints) of the stick figure on ``background``."""
    kp = _keypoints() if kp is None else kp
    shirt, shorts, skin = colours
    img = np.zeros((H, W, 3), np.uint8)
    img[:] = background
    p = {i: tuple(round(float(v)) for v in kp[i]) for i in range(33)}
    for a, b in ((11, 13), (13, 15), (12, 14), (14, 16)):
        cv2.line(img, p[a], p[b], skin, 16)
    for a, b in ((23, 25), (25, 27), (24, 26), (26, 28)):
        cv2.line(img, p[a], p[b], skin, 26)
    cv2.fillConvexPoly(img, np.array([p[12], p[11], (172, 235), (128, 235)]), shorts)  # hips to mid-thigh
    for a in (23, 24):
        cv2.line(img, p[a], (int(kp[a, 0]), 235), shorts, 30)
    cv2.fillConvexPoly(img, np.array([(118, 75), (182, 75), (172, 205), (128, 205)]), shirt)
    cv2.circle(img, (150, 45), 18, skin, -1)
    cv2.rectangle(img, (143, 60), (157, 78), skin, -1)  # neck
    truth = np.any(img != np.array(background, np.uint8), axis=2)
    return img, truth, kp


def _halo_mask(truth: np.ndarray, halo_px: int) -> np.ndarray:
    """uint8 mask: 255 on the person, 160 on a halo of ``halo_px`` around it, 60 on a soft rim beyond."""
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * halo_px + 1,) * 2)
    grown = cv2.dilate(truth.astype(np.uint8), k).astype(bool)
    rim = cv2.dilate(grown.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    out = np.zeros(truth.shape, np.uint8)
    out[rim], out[grown], out[truth] = 60, 160, 255
    return out


def test_a_halo_of_background_in_the_mask_is_removed_and_the_person_kept():
    """Regression for #15: BlazePose's wide mask let the sky around the Sports2D man into the bake."""
    img, truth, kp = _figure()
    mask = _halo_mask(truth, 5)
    res = clean_bake_mask(img, mask, kp, np.ones(33))
    assert res.stats is not None and res.stats.scale == 1.0  # a 345 px person is cleaned at full size
    kept = res.mask >= 128
    assert not (kept & ~truth).any()  # every halo pixel (pure background) is out
    assert (kept == truth).all()  # and every person pixel (5 px inside the mask's edge > erosion) is in
    assert np.all(res.mask[kept] == 255)  # the kept pixels keep their mask values
    halo = int(((mask >= 128) & ~truth).sum())
    assert res.stats.eroded_pixels + res.stats.rejected_pixels == halo
    assert res.stats.person_pixels == int((mask >= 128).sum())


def test_blends_of_person_and_background_at_the_edge_are_removed():
    """A blurred (backlit, soft) edge: the raw mask's rim holds blends; the cleaned one nearly none."""
    img, truth, kp = _figure()
    blurred = cv2.blur(img, (7, 7))
    sky_share = cv2.blur((~truth).astype(np.float32), (7, 7))  # each pixel's share of background, exact
    mask = _halo_mask(truth, 3)
    res = clean_bake_mask(blurred, mask, kp, np.ones(33))
    kept, raw = res.mask >= 128, mask >= 128
    assert float(sky_share[raw].max()) > 0.9  # the raw mask holds blends of mostly background
    # kept: at most 20 % background (skin against the sky is 47 ΔE away, 15 % of it 7 ΔE: under 3
    # spreads; the 20 % are corners where shirt, skin and sky meet, near a blend of shirt and skin)
    assert float(sky_share[kept].max()) <= 0.2
    pure = truth & np.all(blurred == img, axis=2)  # one colour over the whole 7 x 7 neighbourhood
    assert kept[pure].all()  # every unblended person pixel is kept (blends of two garments may go)


def test_a_mask_that_is_nowhere_sure_is_cleaned_as_a_whole():
    img, truth, kp = _figure()
    mask = np.minimum(_halo_mask(truth, 2), 200).astype(np.uint8)  # below core_level everywhere
    res = clean_bake_mask(img, mask, kp, np.ones(33))
    assert res.stats is not None
    assert ((res.mask >= 128) == truth).all()


def test_a_mask_at_a_reduced_scale_is_cleaned_at_a_finer_one():
    img, truth, kp = _figure()
    quarter = cv2.resize(_halo_mask(truth, 6), (W // 4, H // 4), interpolation=cv2.INTER_AREA)
    res = clean_bake_mask(img, quarter, kp, np.ones(33))
    assert res.stats is not None
    assert res.mask.shape == (H, W)  # at the image's scale (the person is under work_px tall)
    kept = res.mask >= 128
    assert not (kept & ~truth).any()
    # the person's pixels the coarse mask covers, away from its edge, are all kept
    raw = cv2.resize(quarter, (W, H), interpolation=cv2.INTER_LINEAR) >= 128
    deep = cv2.erode(raw.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool) & truth
    assert (kept[deep]).all()


def test_a_tall_person_is_cleaned_at_the_working_scale():
    img, truth, kp = _figure()
    big = cv2.resize(img, (2 * W, 2 * H), interpolation=cv2.INTER_NEAREST)
    mask = cv2.resize(_halo_mask(truth, 4), (W // 2, H // 2), interpolation=cv2.INTER_NEAREST)
    st = BakeMaskSettings(work_px=345.0)  # the person is 690 px tall: cleaned at half size
    res = clean_bake_mask(big, mask, 2 * kp, np.ones(33), settings=st)
    assert res.stats is not None and res.stats.height_px == pytest.approx(690.0)
    assert res.stats.scale == 0.5 and res.mask.shape == (H, W)
    assert not ((res.mask >= 128) & ~truth).any()


def test_a_portrait_frame_cleaned_at_a_reduced_scale_keeps_its_aspect_within_half_a_pixel():
    """Regression for #15: cam02.mp4 (1080 x 1920) cleaned at 0.74 gave an 802 x 1427 mask the bake refused.

    A 180 x 400 crop of the figure cleaned at 110 / 345: 57 px wide, so 400 * 57 / 180 = 126.7 rows;
    rounding 400 * 110 / 345 on its own gave 128, 1.3 px off (the bake allows one).
    """
    img, truth, kp = _figure()
    img, truth, kp = img[:, 60:240], truth[:, 60:240], kp - [60.0, 0.0]
    quarter = cv2.resize(_halo_mask(truth, 4), (45, 100), interpolation=cv2.INTER_AREA)
    res = clean_bake_mask(img, quarter, kp, np.ones(33), settings=BakeMaskSettings(work_px=110.0))
    assert res.stats is not None and res.stats.scale == 57 / 180
    assert res.mask.shape == (127, 57)
    again = clean_bake_mask(img, res.mask, kp, np.ones(33))  # the same shape rule as the bake's
    assert again.stats is not None


def test_light_of_a_one_colour_person_is_that_colour():
    """Known answer: one colour each, so every percentile of L* is that colour's."""
    dark = (40, 40, 55)
    img, truth, kp = _figure(SKY, (dark, dark, dark))
    res = clean_bake_mask(img, truth.astype(np.uint8) * 255, kp, np.ones(33))
    l_sky, l_dark = (_lightness(c) for c in (SKY, dark))
    assert res.stats is not None
    for v in (res.stats.person_l, res.stats.person_l_low, res.stats.person_l_high):
        assert v == pytest.approx(l_dark, abs=1e-4)
    assert res.stats.ring_l == res.stats.ring_l_high == pytest.approx(l_sky, abs=1e-4)
    assert res.stats.torso_rim_l == res.stats.torso_core_l == pytest.approx(l_dark, abs=1e-4)
    assert res.stats.rim_l == 0.0 and res.stats.contrast_l == 0.0


def test_the_rim_against_the_core_is_the_rim_colour_minus_the_core_colour():
    """Known answer: a band of a lighter colour 8 px deep along the silhouette, the core's colour inside.

    The rim (kept pixels within 1 % of the 345 px height = 3.45 px of the kept mask's edge, behind the
    2.07 px erosion) lies in the band; the torso's core (13.8 px inside) does not reach it. The band is
    5 L* lighter, 2 spreads of the core's model: kept.
    """
    core, band = (100, 60, 60), (113, 73, 73)
    img, truth, kp = _figure(SKY, (core,) * 3)
    img[truth & (_depth_in(truth) <= 8.0)] = band
    res = clean_bake_mask(img, truth.astype(np.uint8) * 255, kp, np.ones(33))
    assert res.stats is not None and res.stats.rim_l is not None
    assert res.stats.torso_core_l == pytest.approx(_lightness(core), abs=1e-4)
    assert res.stats.torso_rim_l == pytest.approx(_lightness(band), abs=1e-4)
    assert res.stats.rim_l == pytest.approx(_lightness(band) - _lightness(core), abs=1e-4)
    assert 4.0 < res.stats.rim_l < 6.0  # the band's colour: kept by the cleaning


def _backlit(colours, rim_px=12.0, rim_sky=0.45):
    """The figure against the sky, its edge blended towards the sky: 45 % at the silhouette, 0 at 12 px."""
    img, truth, kp = _figure(SKY, colours)
    a = (rim_sky * np.clip(1.0 - _depth_in(truth) / rim_px, 0.0, 1.0) * truth)[..., None]
    return np.round((1.0 - a) * img + a * np.array(SKY, float)).astype(np.uint8), truth, kp


def _front_lit(colours, dark=0.3, edge_px=8.0):
    """The figure before a white wall, darker towards its edge (30 % at the silhouette, 0 at 8 px)."""
    img, truth, kp = _figure(WALL, colours)
    f = (1.0 - dark * np.clip(1.0 - _depth_in(truth) / edge_px, 0.0, 1.0))[..., None]
    return np.where(truth[..., None], np.round(img * f), img).astype(np.uint8), truth, kp


def _hazy(colour, haze=0.5):
    return tuple(round((1 - haze) * c + haze * s) for c, s in zip(colour, SKY, strict=True))


@pytest.mark.parametrize(("scene", "warned"), [
    # backlit: a hazy, flat person (maroon shirt, navy shorts, skin 50 % towards the sky) with a bright rim
    (lambda: _backlit(tuple(_hazy(c) for c in (SHIRT, SHORTS, SKIN))), True),
    # front-lit before a white wall: a shirtless man in dark shorts (Pose2Sim), edges darker
    (lambda: _front_lit((SKIN, (30, 30, 35), SKIN)), False),
    # front-lit in grey from head to foot: flat too, but its edge is darker: one sign is not enough
    (lambda: _front_lit(((120, 120, 125),) * 3), False),
    # a bright rim on a person in contrasting clothes (shirt, shorts, skin): not flat, not warned
    (lambda: _backlit((SHIRT, SHORTS, SKIN)), False),
])  # fmt: skip
def test_a_backlit_person_is_warned_about_and_a_front_lit_one_is_not(scene, warned):
    img, truth, kp = scene()
    res = clean_bake_mask(img, _halo_mask(truth, 2), kp, np.ones(33))
    assert res.stats is not None and res.stats.rim_l is not None
    out = colour_warnings("clip.mp4", [res.stats] * 5, 500.0)
    assert bool(out) is warned
    if warned:
        assert len(out) == 1 and out[0].startswith("clip.mp4: the person looks backlit")
        assert "film with the light behind the camera" in out[0]


def _stats(rim, contrast):
    """BakeMaskStats whose rim_l and contrast_l are the given (rim None: not measured)."""
    return BakeMaskStats(height_px=500.0, scale=1.0, person_pixels=100, eroded_pixels=0, rejected_pixels=0,
                         person_l=50.0, person_l_low=50.0 - contrast, person_l_high=50.0, ring_l=None,
                         ring_l_high=None, torso_rim_l=None if rim is None else 40.0 + rim,
                         torso_core_l=None if rim is None else 40.0)  # fmt: skip


def test_backlight_needs_both_signs_in_the_median_of_the_frames():
    st = CheckSettings()
    assert (st.backlit_rim_l, st.backlit_contrast_l) == (1.0, 28.0)
    frames = [_stats(5.0, 20.0), _stats(0.5, 40.0), _stats(3.0, 25.0)]  # medians: rim 3, contrast 25
    (msg,) = colour_warnings("v.mp4", frames, 500.0)
    assert "edges 3 L* brighter" in msg and "25 L* of contrast" in msg
    assert colour_warnings("v.mp4", [_stats(0.9, 20.0)] * 3, 500.0) == []  # the edge is not brighter
    assert colour_warnings("v.mp4", [_stats(5.0, 28.0)] * 3, 500.0) == []  # not flat
    assert len(colour_warnings("v.mp4", [_stats(5.0, 20.0), _stats(None, 20.0)], 500.0)) == 1
    assert colour_warnings("v.mp4", [_stats(None, 20.0)], 500.0) == []  # no rim measured
    assert colour_warnings("v.mp4", [_stats(float("nan"), 20.0)], 500.0) == []
    with pytest.raises(SolverInputError, match="backlit_rim_l"):
        colour_warnings("v.mp4", frames, 500.0, CheckSettings(backlit_rim_l=float("nan")))


def test_a_small_person_is_warned_about_between_the_sharp_and_the_colour_heights():
    st = CheckSettings()
    assert colour_warnings("v.mp4", [], st.colour_person_px) == []
    assert colour_warnings("v.mp4", [], st.sharp_person_px - 1) == []  # the soft-texture check says it
    (msg,) = colour_warnings("v.mp4", [], 348.0)
    assert "348 px tall" in msg and "film closer (400+ px)" in msg
    both = colour_warnings("v.mp4", [_stats(3.0, 20.0)], 348.0, st)
    assert len(both) == 2 and "backlit" in both[0]


def test_colour_model_recovers_two_clusters():
    rng = np.random.default_rng(3)
    a, b = np.array([30.0, 20.0, 5.0]), np.array([80.0, -5.0, 10.0])
    x = np.concatenate([a + rng.normal(0, 2.0, (300, 3)), b + rng.normal(0, 4.0, (100, 3))])
    model = fit_colour_model(x, 2, min_sigma=0.5)
    order = np.argsort(model.centres[:, 0])
    assert np.allclose(model.centres[order], [a, b], atol=1.0)
    assert np.allclose(model.sigma[order], [2.0, 4.0], rtol=0.2)
    assert model.distance(a[None])[0] < 0.5
    assert model.distance([[55.0, 60.0, 60.0]])[0] > 10.0
    assert fit_colour_model(np.zeros((0, 3)), 3).empty
    assert np.isinf(fit_colour_model(np.zeros((0, 3)), 3).distance([[1.0, 2.0, 3.0]])).all()


def test_bones_label_the_nearest_part():
    kp = _keypoints()
    pts = np.array([[150.0, 140.0], [112.0, 150.0], [168.0, 300.0], [150.0, 42.0], [1e4, 1e4]])
    part = [PARTS[BONES[b][0]] if b >= 0 else None for b in bone_labels(kp, pts)]
    assert part[:4] == ["torso", "arms", "legs", "head"]
    assert part[4] is not None  # far away: still the nearest bone
    hidden = kp.copy()
    hidden[:] = np.nan
    assert (bone_labels(hidden, pts) == -1).all()
    assert bone_labels(kp, pts * 0.5, scale=0.5)[2] == bone_labels(kp, pts)[2]


def test_person_height_and_bad_input():
    img, truth, kp = _figure()
    assert person_height_of_frame(kp, np.ones(33), truth.astype(np.uint8) * 255, 1.0) == 345.0
    rows = np.flatnonzero(truth.any(axis=1))
    unseen = person_height_of_frame(kp, np.zeros(33), truth.astype(np.uint8) * 255, 1.0)
    assert unseen == rows[-1] - rows[0] + 1
    empty = clean_bake_mask(img, np.zeros((H, W), np.uint8), kp, np.ones(33))
    assert empty.stats is None and not empty.mask.any()
    with pytest.raises(SolverInputError, match="reduced scale"):
        clean_bake_mask(img, np.zeros((H, W + 40), np.uint8), kp, np.ones(33))
    with pytest.raises(SolverInputError, match="uint8 RGB"):
        clean_bake_mask(img.astype(np.float32), truth.astype(np.uint8), kp, np.ones(33))
    with pytest.raises(SolverInputError, match="keypoints"):
        clean_bake_mask(img, truth.astype(np.uint8), kp[:17], np.ones(33))
    with pytest.raises(SolverInputError, match="outlier_sigma"):
        clean_bake_mask(img, truth.astype(np.uint8), kp, np.ones(33), settings=BakeMaskSettings(min_sigma=0))
    assert math.isclose(BakeMaskSettings().erode_frac * 345.0, 2.07)
