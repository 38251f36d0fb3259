"""Target fit σ follow the person's image size (regression for #5: 1080×1920 fitted worse than 540×960)."""

import numpy as np
import pytest

from solvers.errors import SolverInputError
from solvers.target import checks as tc
from solvers.target import data as tdata
from solvers.target import prepare as tprep


def _view(height_px, n=5, lost=()):
    """A view whose 33 keypoints span ``height_px`` vertically (visibility 1, frames ``lost`` untracked)."""
    kp = np.zeros((n, 33, 2))
    kp[:, :, 0] = 300.0
    kp[:, :, 1] = 100.0 + np.linspace(0.0, height_px, 33)[None, :]
    valid = np.ones(n, dtype=bool)
    valid[list(lost)] = False
    return tdata.TargetView(
        k_matrix=np.eye(3),
        T_cam_from_world=None,
        keypoints=kp,
        visibility=np.ones((n, 33)),
        masks=np.zeros((n, 8, 8), np.uint8),
        mask_scale=0.01,
        image_size=(800, 800),
        valid=valid,
    )


def test_person_height_is_the_median_keypoint_extent_of_tracked_frames():
    v = _view(500.0, lost=(0,))
    assert tc.person_height_px(v.keypoints, v.visibility, v.valid) == pytest.approx(500.0)
    hidden = tdata.TargetView(**{**v.__dict__, "visibility": np.zeros((5, 33))})
    assert tc.person_height_px(hidden.keypoints, hidden.visibility, hidden.valid) == 0.0


def test_sigmas_scale_up_with_a_tall_person_and_never_down():
    st = tdata.TargetSettings(sigma_keypoint_px=4.0, sigma_silhouette_px=2.0, sigma_reference_px=420.0)
    big = tprep.scaled_sigmas((_view(840.0),), st)
    assert (big.sigma_keypoint_px, big.sigma_silhouette_px) == pytest.approx((8.0, 4.0))
    # the median over views: 210, 630 and 840 px -> 630 / 420 = 1.5
    mixed = tprep.scaled_sigmas((_view(210.0), _view(630.0), _view(840.0)), st)
    assert mixed.sigma_keypoint_px == pytest.approx(6.0)
    small = tprep.scaled_sigmas((_view(200.0),), st)
    assert (small.sigma_keypoint_px, small.sigma_silhouette_px) == (4.0, 2.0)
    absolute = tprep.scaled_sigmas((_view(840.0),), tdata.TargetSettings(sigma_reference_px=None))
    assert absolute.sigma_keypoint_px == tdata.TargetSettings().sigma_keypoint_px
    with pytest.raises(SolverInputError, match="sigma_reference_px must be > 0"):
        tprep.scaled_sigmas((_view(840.0),), tdata.TargetSettings(sigma_reference_px=0.0))
