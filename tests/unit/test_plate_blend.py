"""solvers.plate.blend: the Poisson post-pass keeps the plate outside the character and clones it in place."""

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from solvers.errors import SolverInputError  # noqa: E402
from solvers.plate.blend import poisson_blend  # noqa: E402


def _textured(h, w, seed):
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.integers(0, 255, (h, w, 3)).astype(np.uint8), (0, 0), 2)


@pytest.mark.parametrize("mode", ["normal", "mixed"])
def test_poisson_blend_keeps_the_plate_outside_the_mask(mode):
    plate = _textured(60, 80, 1)
    rgba = np.zeros((60, 80, 4), np.uint8)
    yy, xx = np.mgrid[:60, :80]
    disc = (yy - 30) ** 2 + (xx - 70) ** 2 < 15**2  # runs off the right edge
    stripes = np.where((xx // 3) % 2 == 0, 230, 30).astype(np.uint8)  # the "character": strong gradients
    rgba[..., 0] = rgba[..., 1] = rgba[..., 2] = stripes
    rgba[disc, 3] = 255
    out = poisson_blend(plate, rgba, mode=mode, dilate_px=2)
    assert out.shape == plate.shape and out.dtype == np.uint8
    grown = cv2.dilate(disc.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    np.testing.assert_array_equal(out[~grown], plate[~grown])
    # Inside, the character's gradients are there (Poisson keeps gradients, not colours).
    inner = cv2.erode(disc.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    corr = np.corrcoef(out[inner].mean(axis=1), stripes[inner])[0, 1]
    assert corr > 0.8, corr


def test_poisson_blend_of_the_plate_itself_is_the_plate():
    """A render equal to the plate clones back in place, unshifted (seamlessClone's centring)."""
    plate = _textured(61, 79, 2)  # odd sizes: the bounding-box centre rounds
    rgba = np.zeros((61, 79, 4), np.uint8)
    rgba[..., :3] = plate[..., ::-1]
    rgba[8:40, 10:33, 3] = 255
    out = poisson_blend(plate, rgba)
    assert np.abs(out.astype(int) - plate).max() <= 3
    empty = poisson_blend(plate, np.zeros_like(rgba))
    np.testing.assert_array_equal(empty, plate)
    assert empty is not plate


def test_poisson_blend_rejects_bad_inputs():
    plate = _textured(20, 30, 3)
    rgba = np.zeros((20, 30, 4), np.uint8)
    with pytest.raises(SolverInputError, match="mode 'soft': use one of normal, mixed"):
        poisson_blend(plate, rgba, mode="soft")
    with pytest.raises(SolverInputError, match=r"plate_bgr is .*: pass \(H, W, 3\) uint8 BGR"):
        poisson_blend(plate.astype(np.float32), rgba)
    with pytest.raises(SolverInputError, match=r"pass \(20, 30, 4\) uint8 RGBA"):
        poisson_blend(plate, rgba[..., :3])
