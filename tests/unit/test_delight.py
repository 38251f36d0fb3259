"""De-lighting a baked texture (#15): a known vertical shading is divided out, an unlit texture kept."""

import numpy as np
import pytest

from solvers.errors import SolverInputError
from solvers.target.delight import PARTS, DelightSettings, delight_texture, texel_parts_and_normals
from solvers.target.uv_layout import makehuman_uv_layout


@pytest.fixture(scope="module")
def body(makehuman):
    rest = makehuman.rest()
    layout = makehuman_uv_layout(makehuman, rest, size=256)
    part, normal = texel_parts_and_normals(layout, rest, makehuman.weights)
    return makehuman, rest, layout, part, normal


def _texture(layout, part, lum):
    """A texture whose covered texels have per-part grey albedos times ``lum`` (N,) (linear), sRGB uint8."""
    rng = np.random.default_rng(0)
    albedo = rng.uniform(0.08, 0.5, len(PARTS))[part]
    lin = np.clip(albedo * lum, 0.0, 1.0)
    srgb = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)
    img = np.zeros((layout.size * layout.size, 3), np.uint8)
    img[layout.texel] = np.clip(np.rint(srgb * 255), 0, 255).astype(np.uint8)[:, None]
    return img.reshape(layout.size, layout.size, 3), albedo


def _linear(img, layout):
    s = img.reshape(-1, 3)[layout.texel, 0].astype(np.float64) / 255.0
    return np.where(s <= 0.04045, s / 12.92, ((s + 0.055) / 1.055) ** 2.4)


def test_a_light_from_above_is_divided_out(body):
    model, rest, layout, part, normal = body
    assert set(np.unique(part)) >= {PARTS.index(p) for p in ("torso", "head", "thighs")}
    assert normal[:, 1].max() > 0.9 and normal[:, 1].min() < -0.9  # tops of the shoulders, soles
    shading = np.exp(0.35 * normal[:, 1])  # 42 % brighter facing up than sideways
    img, albedo = _texture(layout, part, shading)
    res = delight_texture(img, layout.covered, layout, rest, model.weights)
    assert res.applied and res.explained > 0.8
    assert res.coefficients[0] == pytest.approx(0.35, abs=0.03) and abs(res.coefficients[1]) < 0.05
    # Within each part the de-lit luminance is flat again: the spread left is the 8-bit rounding.
    before, after = _linear(img, layout), _linear(res.image, layout)
    for p in np.unique(part):
        sel = (part == p) & (albedo > 0.1)
        if sel.sum() > 200:
            assert np.std(np.log(after[sel])) < 0.25 * np.std(np.log(before[sel])) + 0.01, PARTS[p]
    # Normalised to the median: the texture's overall level is kept.
    assert np.median(after / before) == pytest.approx(1.0, abs=0.03)


def test_an_unlit_texture_is_left_as_it_is(body):
    model, rest, layout, part, _ = body
    img, _ = _texture(layout, part, np.ones(part.shape[0]))
    res = delight_texture(img, layout.covered, layout, rest, model.weights)
    assert not res.applied
    np.testing.assert_array_equal(res.image, img)
    assert np.all(res.shading == 1.0)


def test_the_correction_is_bounded_and_bad_shapes_are_refused(body):
    model, rest, layout, part, normal = body
    img, _ = _texture(layout, part, np.exp(1.5 * normal[:, 1]))
    res = delight_texture(img, layout.covered, layout, rest, model.weights, DelightSettings(max_gain=1.3))
    assert res.applied and 1 / 1.3 - 1e-6 <= res.gain_range[0] and res.gain_range[1] <= 1.3 + 1e-6
    with pytest.raises(SolverInputError, match="uint8 texture"):
        delight_texture(img[:10], layout.covered, layout, rest, model.weights)
