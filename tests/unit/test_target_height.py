"""The target's height without a given height: one uncalibrated view at any image size (regression for #12).

One camera sees a person and a larger one farther away alike, so the images cannot measure the size; the
fit takes it from BlazePose's metric world landmarks (``TargetSettings.world_height``), which do not
depend on how many pixels the person covers. Synthetic: the same turnaround rendered small and large.
"""

import logging
from dataclasses import replace

import numpy as np
import pytest

from solvers.body.camera import intrinsics
from solvers.body.skeleton import N_JOINTS, joint_index
from solvers.errors import SolverInputError
from solvers.target import data as tdata
from solvers.target import shape as ts
from tests.helpers.targets import render_target_view

log = logging.getLogger(__name__)

#: A tall person (height macro 0.75: 2.04 m), away from MakeHuman's default 1.66 m.
TRUE_SHAPE = np.array([0.6, 0.5, 0.5, 0.6, 0.75, 0.5])
#: The masks' size at every image size (Build Target's masks stay within 480 x 270 whatever the video), so
#: the small and the large view differ only in the keypoints' pixel scale: the same input up to scale.
MASK_SIZE = (150, 200)
FAST = tdata.TargetSettings(
    contour_points=150, keypoint_iterations=8, pose_iterations=4, iterations=10, hold_pose="never"
)
#: Fewer frames and linearisations, for the tests that only look at where the height came from.
QUICK = replace(FAST, yaw_hypotheses=4, keypoint_iterations=2, pose_iterations=1, iterations=2)


def _turnaround(model, width, *, n_frames=8, seed=0, world=True):
    """The same A-pose turnaround 3.2 m from an uncalibrated camera, in a ``width`` x 4/3 width image.

    The field of view is the same at every size (focal length 1.44 width); keypoint noise is 0.6 % of the
    person's image height (BlazePose reads a fixed-size crop of the person), world landmarks get 1 cm.
    """
    rng = np.random.default_rng(seed)
    rest = model.rest(TRUE_SHAPE)
    pose = rng.normal(0.0, 0.04, (n_frames, N_JOINTS, 3))
    pose[:, 0] = 0.0
    pose[:, 0, 1] = 2.0 * np.pi * np.arange(n_frames) / n_frames
    pose[:, joint_index("left_shoulder"), 2] -= np.radians(50.0)
    pose[:, joint_index("right_shoulder"), 2] += np.radians(50.0)
    trans = np.tile([0.0, -rest.joints[0, 1], -3.2], (n_frames, 1))
    size = (width, width * 4 // 3)
    k = intrinsics(size[0], size[1], 1.44 * width)
    person_px = rest.standing_height * k[1, 1] / 3.2
    view = render_target_view(
        model, rest, pose, trans, k, size, MASK_SIZE[0] / size[0],
        rng=rng, noise_px=0.006 * person_px, world_noise_m=0.01 if world else None,
    )  # fmt: skip
    return view, rest


def test_the_height_does_not_depend_on_the_image_size(makehuman):
    """Regression for #12: 150 x 200 (the person 138 px tall) and 1080 x 1440 (991 px), no height given.

    From the images alone (the code before #12) the two fits were 2.020 and 1.981 m for a 2.039 m person
    (seeds 1 and 2: 2.077 / 1.981 and 2.016 / 2.007 m); with the world landmarks 2.029 and 2.023 m.
    """
    fits = {}
    for width in (150, 1080):
        view, rest = _turnaround(makehuman, width)
        fits[width] = ts.fit_target_shape(makehuman, [view], settings=FAST)
    small, large = fits[150].height_m, fits[1080].height_m
    log.info("no height, 1 view: %.3f m at 150 px wide, %.3f m at 1080 px (true %.3f m)", small, large,
             rest.standing_height)  # fmt: skip
    assert abs(small - large) <= 0.02  # the bound
    for fit in fits.values():
        assert fit.height_source == "world_landmarks" and fit.warnings == ()
        assert abs(fit.height_m - rest.standing_height) <= 0.03  # these world landmarks are the truth's
        assert fit.silhouette_iou >= 0.9


def test_where_the_height_came_from(makehuman):
    """Given wins over the world landmarks; without either the height is a guess, and says so."""
    view, _ = _turnaround(makehuman, 180, n_frames=3)
    given = ts.fit_target_shape(makehuman, [view], height_m=1.8, settings=QUICK)
    assert given.height_source == "given" and given.height_m == pytest.approx(1.8, abs=1e-3)
    assert given.warnings == ()
    for blind, why in (
        (replace(view, world=None), "carry no BlazePose world landmarks"),
        (
            replace(view, visibility=np.where(np.arange(33) >= 11, 0.5, 1.0)[None].repeat(3, 0)),
            "measured only 0",
        ),
    ):
        fit = ts.fit_target_shape(makehuman, [blind], settings=QUICK)
        assert fit.height_source == "unmeasured"
        (warning,) = fit.warnings
        assert f"the height {fit.height_m:.2f} m is a guess" in warning and why in warning
        assert "enter the person's height" in warning
    off = ts.fit_target_shape(makehuman, [view], settings=replace(QUICK, world_height=False))
    assert off.height_source == "unmeasured" and "TargetSettings.world_height" in off.warnings[0]


def test_world_landmarks_of_the_wrong_shape_are_named(makehuman):
    view, _ = _turnaround(makehuman, 180, n_frames=3)
    with pytest.raises(
        SolverInputError, match=r"view 0: world has shape \(3, 33, 2\), expected \(3, 33, 3\)"
    ):
        ts.fit_target_shape(makehuman, [replace(view, world=view.world[..., :2])])


def test_a_stop_request_ends_the_fit_at_its_next_linearisation(makehuman):
    """Ctrl-C / Esc during Build Target's fit stops it within one linearisation (issue #12.4)."""
    from solvers.errors import Cancelled

    view, _ = _turnaround(makehuman, 180, n_frames=3)
    asked = []

    def stop_on_third():
        asked.append(True)
        return len(asked) >= 3

    with pytest.raises(Cancelled, match="stopped"):
        ts.fit_target_shape(makehuman, [view], settings=QUICK, should_stop=stop_on_third)
    assert len(asked) == 3  # asked at every linearisation, and nothing after the stop
    fit = ts.fit_target_shape(makehuman, [view], settings=QUICK, should_stop=lambda: False)
    assert np.isfinite(fit.height_m)
