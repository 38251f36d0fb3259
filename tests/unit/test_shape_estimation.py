"""One shape per clip from the tracked landmarks: known-answer recovery and the unmeasurable case."""

import numpy as np
import pytest

from solvers.body.kinematic_jacobian import attached_positions
from solvers.body.kinematics import forward_kinematics
from solvers.body.landmarks import makehuman_correspondence
from solvers.body.makehuman import SHAPE_NAMES
from solvers.body.poses import demo_motion
from solvers.body.skeleton import PARENTS
from solvers.errors import TrackingError
from solvers.source.shape_estimation import SEGMENTS, estimate_shape, measure_segments


def _landmarks(makehuman, shape, n_frames=40, noise_m=0.01, seed=0):
    """BlazePose-like world landmarks of a posed body: joint centres plus 1 cm noise, hip-centred."""
    rng = np.random.default_rng(seed)
    rest = makehuman.rest(shape)
    corr = makehuman_correspondence(makehuman, rest)
    motion = demo_motion(n_frames)
    fk = forward_kinematics(PARENTS, rest.joints, motion.pose, motion.trans)
    pts = attached_positions(fk, corr.points)
    pts = pts - 0.5 * (pts[:, 23:24] + pts[:, 24:25])
    return pts + rng.normal(0, noise_m, pts.shape), rest


def test_measured_lengths_are_the_bodys_own(makehuman):
    shape = makehuman.shape_default.copy()
    world, rest = _landmarks(makehuman, shape, noise_m=0.0)
    got, frames = measure_segments(world, np.ones(world.shape[:2]))
    assert frames == world.shape[0] and set(got) == {s[0] for s in SEGMENTS}
    thigh = np.linalg.norm(rest.joints[4] - rest.joints[1])
    assert got["thigh"] == pytest.approx(thigh, abs=1e-9)


@pytest.mark.parametrize("height, gender", [(0.85, 0.8), (0.2, 0.2)])
def test_a_tall_man_and_a_short_woman_are_recovered(makehuman, height, gender):
    true = makehuman.shape_default.copy()
    true[SHAPE_NAMES.index("height")] = height
    true[SHAPE_NAMES.index("gender")] = gender
    world, rest = _landmarks(makehuman, true)
    est = estimate_shape(makehuman, world, np.full(world.shape[:2], 0.9))
    # From the default start (1.66 m) to within 1.5 cm of a body 15-20 cm taller or shorter.
    assert abs(rest.standing_height - makehuman.rest().standing_height) > 0.1
    assert est.height_m == pytest.approx(rest.standing_height, abs=0.015)
    for name, length in est.measured_m.items():
        assert est.model_m[name] == pytest.approx(length, rel=0.03)
    kept = [SHAPE_NAMES.index(n) for n in ("age", "muscle", "weight")]
    np.testing.assert_array_equal(est.shape[kept], makehuman.shape_default[kept])


def test_too_little_seen_is_a_clear_error(makehuman):
    world, _ = _landmarks(makehuman, makehuman.shape_default, n_frames=10)
    vis = np.full(world.shape[:2], 0.2)  # nothing confidently seen
    with pytest.raises(TrackingError, match="enter the actor's height"):
        estimate_shape(makehuman, world, vis)
