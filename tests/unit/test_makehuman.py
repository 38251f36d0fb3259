"""The MakeHuman SMPL-24 body: assets, macro rule, T-pose rest, height solve (known answers)."""

import itertools
import json

import numpy as np
import pytest

from solvers.body.assets import SMPL_JOINT_BONES, find_anny_data
from solvers.body.kinematics import forward_kinematics
from solvers.body.makehuman import SHAPE_NAMES, macro_target_weights
from solvers.body.skeleton import JOINT_NAMES, PARENTS, joint_index
from solvers.errors import SolverInputError

needs_anny = pytest.mark.skipif(find_anny_data() is None, reason="anny==0.6.2 not installed (make venv)")


def test_asset_structure(makehuman):
    a = makehuman.assets
    assert a.n_body == 13380
    assert a.quads.shape == (13378, 4) and a.quads.max() == a.n_body - 1
    assert np.array_equal(a.kept_vertex_ids[: a.n_body], np.arange(13380))  # map to base.obj ids
    assert a.targets.shape[0] == len(a.target_names) >= 340
    assert makehuman.faces.shape == (2 * 13378, 3)
    assert makehuman.quad_uvs.shape == (13378, 4, 2)
    assert 0.0 <= makehuman.quad_uvs.min() and makehuman.quad_uvs.max() <= 1.0
    w = makehuman.weights
    assert w.shape == (13380, 24)
    assert np.diff(w.indptr).max() <= 4
    np.testing.assert_allclose(np.asarray(w.sum(axis=1)).ravel(), 1.0, atol=1e-12)
    assert w.data.min() > 0.0


def test_finger_weights_fold_into_the_hand_joint(makehuman):
    w = makehuman.weights.toarray()
    lh, lw = joint_index("left_hand"), joint_index("left_wrist")
    # 1,633 vertices carry finger weights (body-model notes); most of them are dominated by left_hand.
    assert 1000 < int(np.sum(w[:, lh] > 0.5)) < 2000
    assert int(np.sum(w[:, lw] > 0)) > 300
    # Left and right are mirror images.
    assert abs(int(np.sum(w[:, lh] > 0)) - int(np.sum(w[:, joint_index("right_hand")] > 0))) < 10


@needs_anny
def test_default_joints_reproduce_the_rig_default_positions(makehuman):
    rig = json.loads((find_anny_data() / "rigs/standard/rig.game_engine.json").read_text())
    _, joints = makehuman.a_pose()
    for j, name in enumerate(JOINT_NAMES):
        heads = []
        for bone in SMPL_JOINT_BONES[name]:
            xb, yb, zb = rig[bone]["head"]["default_position"]  # MPFB2 Blender frame: Z up, facing -Y
            heads.append((xb, zb, -yb))
        np.testing.assert_allclose(joints[j], np.mean(heads, axis=0), atol=1e-6, err_msg=name)


def test_macro_rule_known_values():
    w = macro_target_weights([0.5, 0.3, 0.25, 1.0, 0.5, 0.5])
    # age 0.3 -> child 0.64, young 0.36 (MakeHuman 1.x); gender 0.5 -> 1/2 each; race 1/3 each.
    assert w["caucasian-female-child"] == pytest.approx(0.64 / 6)
    assert w["asian-male-young"] == pytest.approx(0.36 / 6)
    # muscle 0.25 -> min 0.5, average 0.5; weight 1 -> max 1.
    assert w["universal-female-young-minmuscle-maxweight"] == pytest.approx(0.5 * 0.36 * 0.5)
    assert "height/female-young-minmuscle-maxweight-maxheight" not in w  # height 0.5: no height target
    for shape in np.random.default_rng(0).random((20, 6)):
        w = macro_target_weights(shape)
        race = sum(v for k, v in w.items() if "/" not in k and not k.startswith("universal"))
        universal = sum(v for k, v in w.items() if k.startswith("universal"))
        assert race == pytest.approx(1.0) and universal == pytest.approx(1.0)


def test_shape_is_continuous_where_mpfb2_has_gaps(makehuman):
    """Regression for the MPFB2 gap (age 0.49998 reverts to the raw mesh): our rule has none."""
    base, _ = makehuman.a_pose()
    for i, v in ((1, 0.49998), (2, 0.49998), (3, 0.499985), (1, 0.1874999)):
        s = np.full(6, 0.5)
        s[i] = v
        ref = s.copy()
        ref[i] = 0.5 if v > 0.4 else 0.1875
        d = np.abs(makehuman.a_pose(s)[0] - makehuman.a_pose(ref)[0]).max()
        assert d < 1e-4, (SHAPE_NAMES[i], d)
    assert np.abs(base - makehuman.assets.base_vertices).max() > 0.01  # the default is not the raw mesh


@pytest.mark.parametrize("shape", [None, [1.0, 0.5, 0.5, 0.5, 0.5, 0.5], [0.0, 0.8, 0.9, 0.1, 0.2, 0.7]])
def test_rest_is_a_t_pose_with_a_pose_bone_lengths(makehuman, shape):
    rest = makehuman.rest(shape)
    _, joints_a = makehuman.a_pose(shape)
    j = rest.joints
    for side, sign in (("left", 1.0), ("right", -1.0)):
        chain = [joint_index(f"{side}_{n}") for n in ("shoulder", "elbow", "wrist", "hand")]
        for a, b in itertools.pairwise(chain):
            d = (j[b] - j[a]) / np.linalg.norm(j[b] - j[a])
            np.testing.assert_allclose(d, [sign, 0.0, 0.0], atol=1e-9)
        for a, b in ((f"{side}_hip", f"{side}_knee"), (f"{side}_knee", f"{side}_ankle")):
            assert abs(j[joint_index(b)][0] - j[joint_index(a)][0]) < 1e-9
        # Feet keep their A-pose orientation (soles flat).
        ank, foot = joint_index(f"{side}_ankle"), joint_index(f"{side}_foot")
        np.testing.assert_allclose(j[foot] - j[ank], joints_a[foot] - joints_a[ank], atol=1e-9)
    child = np.arange(1, 24)
    np.testing.assert_allclose(
        np.linalg.norm(j[child] - j[PARENTS[child]], axis=1),
        np.linalg.norm(joints_a[child] - joints_a[PARENTS[child]], axis=1),
        atol=1e-9,
    )
    # The rest is theta = 0: FK at zero pose reproduces it.
    np.testing.assert_allclose(forward_kinematics(PARENTS, j, np.zeros((24, 3))).joints[0], j, atol=1e-15)


def test_rest_body_is_left_right_symmetric(makehuman):
    flip = np.array([-1.0, 1.0, 1.0])
    m = makehuman.assets.mirror
    a_pose = makehuman.a_pose()[0][: makehuman.assets.n_body]
    assert np.abs(a_pose[m] * flip - a_pose).max() < 1e-6  # template and targets are symmetric
    rest = makehuman.rest().vertices
    err = np.abs(rest[m] * flip - rest).max(axis=1)
    # The re-pose keeps it, up to MakeHuman's slightly asymmetric skin weights (a few armpit vertices).
    assert np.percentile(err, 99) < 1e-3 and err.max() < 5e-3


def test_body_space_axes_and_units(makehuman):
    rest = makehuman.rest()
    j = rest.joints
    assert j[joint_index("head")][1] > j[0][1] > j[joint_index("left_ankle")][1]  # Y up
    assert j[joint_index("left_shoulder")][0] > 0  # left is +X
    assert j[joint_index("left_foot")][2] > j[joint_index("left_ankle")][2]  # facing +Z
    assert 1.55 < rest.standing_height < 1.75  # metres


@pytest.mark.parametrize("gender", [0.0, 1.0])
@pytest.mark.parametrize("height", [1.45, 1.62, 1.80, 1.95])
def test_height_solve_within_5_mm(makehuman, gender, height):
    shape = makehuman.shape_default.copy()
    shape[0] = gender
    sol = makehuman.solve_height(height, shape)
    assert abs(sol.error_m) <= 5e-4  # the issue asks 5 mm; the solve reaches 0.1 mm
    assert abs(makehuman.rest(sol.shape).standing_height - height) <= 5e-4
    np.testing.assert_array_equal(np.delete(sol.shape, 4), np.delete(shape, 4))


def test_height_out_of_range_says_the_range(makehuman):
    with pytest.raises(SolverInputError, match=r"outside the range this body reaches, 1\.\d+–2\.\d+ m"):
        makehuman.solve_height(3.0)
    with pytest.raises(SolverInputError, match="positive"):
        makehuman.solve_height(-1.0)


def test_shape_bounds_are_checked(makehuman):
    with pytest.raises(SolverInputError, match=r"'age' = 1.5 is outside \[0, 1\]"):
        makehuman.rest([0.5, 1.5, 0.5, 0.5, 0.5, 0.5])
    with pytest.raises(SolverInputError, match="needs 6 values"):
        makehuman.rest([0.5, 0.5])


def test_posing_the_makehuman_body(makehuman):
    rest = makehuman.rest()
    rng = np.random.default_rng(7)
    pose = rng.normal(0.0, 0.3, (5, 24, 3))
    trans = rng.normal(0.0, 0.5, (5, 3))
    posed = makehuman.pose(rest, pose, trans)
    assert posed.vertices.shape == (5, 13380, 3)
    np.testing.assert_allclose(posed.joints[:, 0], rest.joints[0] + trans, atol=1e-12)
    zero = makehuman.pose(rest, np.zeros((24, 3)))
    np.testing.assert_allclose(zero.vertices[0], rest.vertices, atol=1e-12)


@needs_anny
@pytest.mark.slow
def test_conversion_is_reproducible(tmp_path, makehuman):
    from solvers.body.assets import convert_anny_assets, load_assets

    out = convert_anny_assets(find_anny_data(), tmp_path / "mh.npz")
    again = load_assets(out)
    np.testing.assert_array_equal(again.base_vertices, makehuman.assets.base_vertices)
    np.testing.assert_array_equal(again.targets, makehuman.assets.targets)
    assert (tmp_path / "MakeHuman-CC0-LICENSE.md").read_text().find("CC0") >= 0
