"""solvers.plate.lighting: a plate's global light from image statistics (known answers, synthetic plates)."""

import dataclasses
import math

import numpy as np
import pytest

from solvers.errors import SolverInputError
from solvers.plate.lighting import DEFAULT_LIGHT_DIR_CAM, LUMA, estimate_lighting, srgb_to_linear

GREY = 128


def _encode_srgb(lin):
    lin = np.clip(lin, 0.0, 1.0)
    return np.where(lin <= 0.0031308, lin * 12.92, 1.055 * lin ** (1 / 2.4) - 0.055)


def test_uniform_grey_plate_is_neutral_ambient_light():
    plate = np.full((48, 64, 3), GREY, np.uint8)
    est = estimate_lighting(plate)
    np.testing.assert_allclose(est.illuminant_rgb, 1.0, atol=1e-9)
    assert est.sun_strength == pytest.approx(0.0, abs=1e-9)
    y = float(srgb_to_linear(GREY / 255))
    assert est.mean_luminance == pytest.approx(y)
    assert est.ambient == pytest.approx(y / 0.18)
    assert est.fit_r2 == pytest.approx(1.0)
    # No gradient: the default key, above and in front of the camera.
    np.testing.assert_allclose(est.sun_direction_cam, DEFAULT_LIGHT_DIR_CAM)


@pytest.mark.parametrize(
    ("axis", "bright_first", "expect"),
    [(1, True, (-1, 0)), (1, False, (1, 0)), (0, True, (0, 1)), (0, False, (0, -1))],
    ids=["left", "right", "top", "bottom"],
)
def test_brightness_gradient_gives_the_light_side(axis, bright_first, expect):
    ramp = np.linspace(200, 60, (48, 64)[axis])
    if not bright_first:
        ramp = ramp[::-1]
    img = np.broadcast_to(ramp[:, None] if axis == 0 else ramp[None, :], (48, 64))
    plate = np.repeat(img[..., None], 3, axis=2).astype(np.uint8)
    est = estimate_lighting(plate)
    d = est.sun_direction_cam
    assert d[0] * expect[0] + d[1] * expect[1] > 0.9, d
    assert est.sun_strength > 0.1
    np.testing.assert_allclose(est.illuminant_rgb, 1.0, atol=1e-9)


def test_known_answer_from_the_shading_model():
    """A float plate made by the order-1 model itself gives its ambient, sun and direction back."""
    h, w, albedo, ambient, sun = 48, 64, 0.3, 0.4, 1.5
    light = np.array([-0.5, 0.6, 0.62])
    light /= np.linalg.norm(light)
    half = w / 2
    u = ((np.arange(w) + 0.5) - w / 2) / half
    v = (h / 2 - (np.arange(h) + 0.5)) / half
    uu, vv = np.meshgrid(u, v)
    n = np.stack([uu, vv, np.ones_like(uu)], -1) / np.sqrt(uu**2 + vv**2 + 1)[..., None]
    y = albedo * (ambient + sun / math.pi * (0.25 + 0.5 * n @ light))
    warm = np.array([1.2, 1.0, 0.7]) / (np.array([1.2, 1.0, 0.7]) @ LUMA)
    plate = _encode_srgb(y[..., None] * warm)
    est = estimate_lighting(plate, mean_albedo=albedo, minkowski_p=1.0)
    assert est.ambient == pytest.approx(ambient, rel=1e-6)
    assert est.sun_strength == pytest.approx(sun, rel=1e-6)
    np.testing.assert_allclose(est.sun_direction_cam, light, atol=1e-6)
    assert est.fit_r2 == pytest.approx(1.0)
    np.testing.assert_allclose(est.illuminant_rgb, warm, rtol=1e-6)  # grey world on a grey world


def test_several_frames_and_an_alpha_channel_average_the_light():
    """(N, H, W, 4) plates: the alpha is dropped, the frames pooled (uint16 reads as uint8 x 257)."""
    rng = np.random.default_rng(3)
    frames = rng.integers(20, 230, (2, 24, 32, 3)).astype(np.uint8)
    alpha = np.full((2, 24, 32, 1), 255, np.uint8)
    both = estimate_lighting(np.concatenate([frames, alpha], axis=-1))
    rgb = estimate_lighting(frames)
    for field in dataclasses.fields(rgb):
        np.testing.assert_array_equal(getattr(both, field.name), getattr(rgb, field.name))
    wide = estimate_lighting(frames.astype(np.uint16) * 257)
    np.testing.assert_allclose(wide.illuminant_rgb, both.illuminant_rgb, rtol=1e-12)
    assert wide.mean_luminance == pytest.approx(both.mean_luminance, rel=1e-12)


def test_estimate_lighting_rejects_bad_plates():
    with pytest.raises(SolverInputError, match=r"\(H, W, 3\)"):
        estimate_lighting(np.zeros((10, 10)))
    with pytest.raises(SolverInputError, match="black"):
        estimate_lighting(np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(SolverInputError, match="dtype"):
        estimate_lighting(np.zeros((10, 10, 3), np.int32))
    with pytest.raises(SolverInputError, match="mean_albedo"):
        estimate_lighting(np.full((10, 10, 3), 100, np.uint8), mean_albedo=0.0)
    with pytest.raises(SolverInputError, match="minkowski_p"):
        estimate_lighting(np.full((10, 10, 3), 100, np.uint8), minkowski_p=0.5)
