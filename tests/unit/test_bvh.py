"""Known-answer tests of the BVH parser and the retargeting onto the SMPL-24 skeleton.

Every BVH here is written by the test from our own skeleton and a random motion, so the answer is known.
The real CMU clips in /work/shared are used only when present.
"""

import json
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from solvers.body.kinematics import forward_kinematics, rotvec_to_matrix
from solvers.body.poses import Motion
from solvers.body.skeleton import JOINT_NAMES, PARENTS
from solvers.errors import SolverInputError
from solvers.io import bvh, bvh_retarget

SHARED_MOCAP = Path(__file__).resolve().parents[3] / "shared" / "data" / "mocap"

#: A MakeHuman-like rest skeleton (T-pose, metres, body space), so the tests need no body assets.
REST = np.array(
    [
        [0.0, 0.056, 0.0132],
        [0.1014, 0.0479, 0.0049],
        [-0.1014, 0.0479, 0.0049],
        [0.0, 0.1357, -0.0255],
        [0.1014, -0.3452, 0.0376],
        [-0.1014, -0.3452, 0.0376],
        [0.0, 0.202, -0.0101],
        [0.1014, -0.7525, 0.023],
        [-0.1014, -0.7525, 0.023],
        [0.0, 0.2771, -0.0084],
        [0.1068, -0.8127, 0.1398],
        [-0.1068, -0.8127, 0.1398],
        [0.0, 0.596, 0.0051],
        [0.0227, 0.5248, 0.0216],
        [-0.0227, 0.5248, 0.0216],
        [0.0, 0.6968, 0.0443],
        [0.17, 0.5021, 0.0193],
        [-0.17, 0.5021, 0.0193],
        [0.4122, 0.5021, 0.0193],
        [-0.4122, 0.5021, 0.0193],
        [0.6508, 0.5021, 0.0193],
        [-0.6508, 0.5021, 0.0193],
        [0.7483, 0.5021, 0.0193],
        [-0.7483, 0.5021, 0.0193],
    ]
)
LEAVES = ("head", "left_foot", "right_foot", "left_hand", "right_hand")
Z_UP_FROM_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # +90° about X


def _motion(seed=0, n=12, scale=0.5):
    rng = np.random.default_rng(seed)
    pose = rng.normal(0.0, scale, (n, 24, 3))
    trans = np.cumsum(rng.normal(0.0, 0.05, (n, 3)), axis=0) + np.array([0.3, 0.9, -0.5])
    return pose, trans


def make_clip(
    names,
    parents,
    rest_pos,
    glob,
    root_pos,
    *,
    order="ZXY",
    r_file_from_body=None,
    units_per_m=1.0,
    fps=30.0,
):
    """A BvhClip from body-space rest joints, per-frame global joint rotations and the root path.

    Args:
        names: J joint names.
        parents: (J,) parent indices, parents before children.
        rest_pos: (J, 3) metres, body space, rest joint positions (all channels zero).
        glob: (F, J, 3, 3) body-from-joint rotations relative to the rest frames.
        root_pos: (F, 3) metres, body space, root joint position.
        order: Euler order of the rotation channels (intrinsic).
        r_file_from_body: (3, 3) rotation from body axes to the file's; None for the same axes.
        units_per_m: file units per metre.
        fps: frames per second.
    """
    m = np.eye(3) if r_file_from_body is None else np.asarray(r_file_from_body, dtype=np.float64)
    par = np.asarray(parents)
    n_frames, n_j = glob.shape[:2]
    local = glob.copy()
    for j in range(n_j):
        if par[j] >= 0:
            local[:, j] = np.swapaxes(glob[:, par[j]], -1, -2) @ glob[:, j]
    local_file = m @ local @ m.T
    euler = Rotation.from_matrix(local_file.reshape(-1, 3, 3)).as_euler(order, degrees=True)
    euler = euler.reshape(n_frames, n_j, 3)
    offsets = np.array([rest_pos[j] - (rest_pos[par[j]] if par[j] >= 0 else 0.0) for j in range(n_j)])
    offsets = units_per_m * offsets @ m.T
    rot_names = tuple(f"{a}rotation" for a in order)
    channels, cols = [], []
    for j in range(n_j):
        if par[j] < 0:
            channels.append(("Xposition", "Yposition", "Zposition", *rot_names))
            cols.append(units_per_m * root_pos @ m.T)
        else:
            channels.append(rot_names)
        cols.append(euler[:, j])
    values = np.concatenate(cols, axis=1)
    has_kids = np.zeros(n_j, bool)
    has_kids[par[par >= 0]] = True
    ends = np.full((n_j, 3), np.nan)
    ends[~has_kids] = units_per_m * (m @ [0.0, 0.05, 0.0])
    return bvh.BvhClip(
        names=tuple(names),
        parents=par.astype(np.int64),
        offsets=offsets,
        channels=tuple(channels),
        channel_start=np.cumsum([0, *[len(c) for c in channels]])[:-1].astype(np.int64),
        values=values,
        frame_time=1.0 / fps,
        end_sites=ends,
    )


def smpl_clip(pose, trans, *, q_rest=None, names=JOINT_NAMES, **kw):
    """A BVH of our skeleton; ``q_rest`` (24, 3) axis-angle poses its rest (A-pose, rotated bones)."""
    q = np.zeros((24, 3)) if q_rest is None else q_rest
    rest_q = forward_kinematics(PARENTS, REST, q)
    fk = forward_kinematics(PARENTS, REST, pose, trans)
    glob = fk.rotations @ np.swapaxes(rest_q.rotations[0], -1, -2)[None]
    return make_clip(names, PARENTS, rest_q.joints[0], glob, fk.joints[:, 0], **kw)


def _roundtrip(clip, **kw):
    """Format, parse, retarget with ground='origin' and no root scaling."""
    kw = {"ground": "origin", "root_scale": 1.0, **kw}
    return bvh_retarget.retarget(bvh.parse_bvh(bvh.format_bvh(clip, precision=10)), REST, **kw)


def _assert_same_motion(result, pose, trans, atol=1e-6):
    got = forward_kinematics(PARENTS, REST, result.motion.pose, result.motion.trans)
    ref = forward_kinematics(PARENTS, REST, pose, trans)
    assert np.abs(got.joints - ref.joints).max() < atol
    np.testing.assert_allclose(rotvec_to_matrix(result.motion.pose), rotvec_to_matrix(pose), atol=atol)


# ------------------------------------------------------------------------------------------ parser
def test_parse_reads_hierarchy_channels_and_frames():
    pose, trans = _motion(n=5)
    clip = smpl_clip(pose, trans, order="YXZ")
    back = bvh.parse_bvh(bvh.format_bvh(clip, precision=10))
    assert (
        sorted(back.names) == sorted(JOINT_NAMES) and back.n_frames == 5 and back.fps == pytest.approx(30.0)
    )
    order = [back.index(n) for n in JOINT_NAMES]  # the file is depth-first: another order than SMPL's
    assert [back.names[p] if p >= 0 else None for p in back.parents[order]] == [
        JOINT_NAMES[p] if p >= 0 else None for p in PARENTS
    ]
    assert back.channels[0] == ("Xposition", "Yposition", "Zposition", "Yrotation", "Xrotation", "Zrotation")
    assert back.channels[1] == ("Yrotation", "Xrotation", "Zrotation")
    cols = np.concatenate(
        [np.arange(s, s + len(c)) for s, c in zip(back.channel_start[order], clip.channels, strict=True)]
    )
    np.testing.assert_allclose(back.values[:, cols], clip.values, atol=1e-9)
    np.testing.assert_allclose(back.offsets[order], clip.offsets, atol=1e-9)
    assert np.isnan(back.end_sites[0, 0]) and not np.isnan(back.end_sites[back.index("head"), 0])
    # Our BVH forward kinematics reproduces the skeleton's.
    fk = bvh.bvh_forward_kinematics(back)
    ref = forward_kinematics(PARENTS, REST, pose, trans).joints
    np.testing.assert_allclose(fk.positions[:, order], ref, atol=1e-8)


def test_six_channel_joints_and_any_channel_order():
    text = """HIERARCHY
ROOT Root
{
  OFFSET 1 2 3
  CHANNELS 6 Zrotation Xposition Yrotation Yposition Zposition Xrotation
  JOINT Arm
  {
    OFFSET 0 0 0
    CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 1 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.5
90 10 0 20 30 0   1 0 0 0 0 0
0 10 0 20 30 0   0 2 0 0 0 90
"""
    clip = bvh.parse_bvh(text)
    assert clip.fps == 2.0 and clip.channel_start.tolist() == [0, 6]
    fk = bvh.bvh_forward_kinematics(clip)
    # Positions replace the OFFSET; root yaw of 90° about Z takes the arm's (1, 0, 0) to (0, 1, 0).
    np.testing.assert_allclose(fk.positions[0], [[10, 20, 30], [10, 21, 30]], atol=1e-9)
    # Frame 1: Arm at (0, 2, 0), rotated 90° about its Y: the end site (0, 1, 0) stays on +Y.
    np.testing.assert_allclose(fk.end_positions[1, 1], [10, 23, 30], atol=1e-9)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda t: t[: t.index("MOTION")], "no MOTION"),
        (lambda t: t[: len(t) - 40], "frame"),
        (lambda t: t[: t.index("JOINT left_knee")], "no MOTION|truncated"),
        (
            lambda t: t.replace("CHANNELS 3 Zrotation Xrotation", "CHANNELS 2 Zrotation Xrotation", 1),
            "says 2",
        ),
        (
            lambda t: t.replace(
                "CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 2 Zrotation Xrotation", 1
            ),
            "add up",
        ),
        (lambda t: t.replace("Frames: 4", "Frames: 6"), "truncated"),
        (lambda t: t.replace("Frame Time:", "Frame Tim:"), "Frame Time"),
        (lambda t: t.replace("Zrotation", "Qrotation", 1), "bad channel"),
        (lambda t: t.replace("HIERARCHY", "HIERARCHIE"), "HIERARCHY"),
        (lambda t: "", "empty"),
    ],
)
def test_bad_files_give_one_line_errors(edit, match):
    pose, trans = _motion(n=4)
    text = edit(bvh.format_bvh(smpl_clip(pose, trans)))
    with pytest.raises(bvh.BvhFormatError, match=match) as err:
        bvh.parse_bvh(text, source="bad.bvh")
    assert "\n" not in str(err.value) and isinstance(err.value, SolverInputError)


def test_missing_file_is_a_solver_error(tmp_path):
    with pytest.raises(SolverInputError, match="cannot read"):
        bvh.read_bvh(tmp_path / "none.bvh")


# --------------------------------------------------------------------------------------- retarget
@pytest.mark.parametrize("order", ["ZXY", "XYZ", "ZYX"])
def test_own_skeleton_round_trips_exactly(order):
    pose, trans = _motion(seed=1)
    res = _roundtrip(smpl_clip(pose, trans, order=order))
    assert res.mapping.table == "smpl" and res.unit == "m" and res.scale == 1.0
    np.testing.assert_allclose(res.R_body_from_bvh, np.eye(3))
    _assert_same_motion(res, pose, trans)
    assert res.motion.fps == pytest.approx(30.0)


def _swing_only_rest(seed=3):
    """Rest rotations: an A-pose, bends of every chain bone about axes ⊥ the bone (no twist).

    The pelvis and chest turn freely: their three children fix their rotation.
    """
    rng = np.random.default_rng(seed)
    q = np.zeros((24, 3))
    kids = {j: [c for c in range(24) if PARENTS[c] == j] for j in range(24)}
    for j in range(24):
        name = JOINT_NAMES[j]
        if name in LEAVES:
            continue
        if len(kids[j]) > 1:
            q[j] = rng.normal(0.0, 0.15, 3)
            continue
        d = REST[kids[j][0]] - REST[j]
        d /= np.linalg.norm(d)
        a = rng.normal(size=3)
        a -= a.dot(d) * d
        q[j] = 0.4 * a / np.linalg.norm(a)
    q[JOINT_NAMES.index("left_shoulder")] = [0.0, 0.0, -0.8]  # arms down 45°: an A-pose
    q[JOINT_NAMES.index("right_shoulder")] = [0.0, 0.0, 0.8]
    return q


@pytest.mark.parametrize(("axes", "units", "unit"), [(np.eye(3), 1.0, "m"), (Z_UP_FROM_Y_UP, 100.0, "cm")])
def test_a_pose_rotated_bones_other_axes_and_units_give_the_same_pose(axes, units, unit):
    pose, trans = _motion(seed=2)
    clip = smpl_clip(pose, trans, q_rest=_swing_only_rest(), r_file_from_body=axes, units_per_m=units)
    res = _roundtrip(clip)
    assert res.unit == unit
    np.testing.assert_allclose(res.R_body_from_bvh, axes.T, atol=1e-12)
    _assert_same_motion(res, pose, trans)


def test_rest_twist_moves_no_joint():
    """A twisted rest (unobservable from the rest geometry) changes twists, never joint positions."""
    pose, trans = _motion(seed=4)
    rng = np.random.default_rng(5)
    res = _roundtrip(smpl_clip(pose, trans, q_rest=rng.normal(0.0, 0.3, (24, 3))))
    got = forward_kinematics(PARENTS, REST, res.motion.pose, res.motion.trans).joints
    ref = forward_kinematics(PARENTS, REST, pose, trans).joints
    # Joints whose parents have one child are exact; the pelvis and chest fit their children's rest.
    assert np.abs(got - ref).max() < 0.02


def _cmu_clip(pose, trans, variant):
    """A 31-joint CMU-topology BVH of our skeleton (LHipJoint, Neck1, finger and thumb joints included)."""
    fk = forward_kinematics(PARENTS, REST, pose, trans)
    j = JOINT_NAMES.index
    if variant == "cmu_motionbuilder":
        n = {
            "hip": "{S}UpLeg", "knee": "{S}Leg", "ankle": "{S}Foot", "foot": "{S}ToeBase",
            "hipjoint": "{c}HipJoint", "spine1": "LowerBack",
            "spine2": "Spine", "spine3": "Spine1", "neck": "Neck", "neck1": "Neck1",
            "collar": "{S}Shoulder", "shoulder": "{S}Arm", "elbow": "{S}ForeArm", "wrist": "{S}Hand",
            "fbase": "{S}FingerBase", "hand": "{S}HandFinger1", "thumb": "{c}Thumb",
        }  # fmt: skip
    else:
        n = {
            "hip": "{S}Hip", "knee": "{S}Knee", "ankle": "{S}Ankle", "foot": "{S}Toe",
            "hipjoint": "{c}HipJoint", "spine1": "lowerback",
            "spine2": "Chest", "spine3": "Chest2", "neck": "lowerneck", "neck1": "Neck",
            "collar": "{S}Collar", "shoulder": "{S}Shoulder", "elbow": "{S}Elbow", "wrist": "{S}Wrist",
            "fbase": "{lc}hand", "hand": "{c}Fingers", "thumb": "{c}Thumb",
        }  # fmt: skip
    # (name, parent name, rest position, SMPL joint whose global rotation it carries)
    spec = [("Hips", None, REST[0], 0)]

    def add(name, parent, pos, k):
        spec.append((name, parent, pos, k))

    for s, side, c in (("left", "Left", "L"), ("right", "Right", "R")):
        f = {k: v.format(S=side, c=c, lc=c.lower()) for k, v in n.items()}
        add(f["hipjoint"], "Hips", REST[0], 0)
        add(f["hip"], f["hipjoint"], REST[j(f"{s}_hip")], j(f"{s}_hip"))
        add(f["knee"], f["hip"], REST[j(f"{s}_knee")], j(f"{s}_knee"))
        add(f["ankle"], f["knee"], REST[j(f"{s}_ankle")], j(f"{s}_ankle"))
        add(f["foot"], f["ankle"], REST[j(f"{s}_foot")], j(f"{s}_foot"))
    add(n["spine1"], "Hips", REST[j("spine1")], j("spine1"))
    add(n["spine2"], n["spine1"], REST[j("spine2")], j("spine2"))
    add(n["spine3"], n["spine2"], REST[j("spine3")], j("spine3"))
    add(n["neck"], n["spine3"], REST[j("neck")], j("neck"))
    add(n["neck1"], n["neck"], 0.5 * (REST[j("neck")] + REST[j("head")]), j("neck"))
    add("Head", n["neck1"], REST[j("head")], j("head"))
    for s, side, c in (("left", "Left", "L"), ("right", "Right", "R")):
        f = {k: v.format(S=side, c=c, lc=c.lower()) for k, v in n.items()}
        add(f["collar"], n["spine3"], REST[j(f"{s}_collar")], j(f"{s}_collar"))
        add(f["shoulder"], f["collar"], REST[j(f"{s}_shoulder")], j(f"{s}_shoulder"))
        add(f["elbow"], f["shoulder"], REST[j(f"{s}_elbow")], j(f"{s}_elbow"))
        add(f["wrist"], f["elbow"], REST[j(f"{s}_wrist")], j(f"{s}_wrist"))
        add(f["fbase"], f["wrist"], REST[j(f"{s}_wrist")], j(f"{s}_wrist"))
        add(f["hand"], f["fbase"], REST[j(f"{s}_hand")], j(f"{s}_hand"))
        add(f["thumb"], f["wrist"], REST[j(f"{s}_wrist")] + [0.0, 0.0, 0.03], j(f"{s}_wrist"))
    names = [s[0] for s in spec]
    parents = [names.index(s[1]) if s[1] else -1 for s in spec]
    glob = np.stack([fk.rotations[:, s[3]] for s in spec], axis=1)
    return make_clip(names, parents, np.array([s[2] for s in spec]), glob, fk.joints[:, 0], order="ZYX")


@pytest.mark.parametrize("variant", ["cmu_motionbuilder", "cmu_3dsmax"])
def test_cmu_names_both_cgspeed_variants(variant):
    pose, trans = _motion(seed=6)
    clip = _cmu_clip(pose, trans, variant)
    assert clip.n_joints == 31
    res = _roundtrip(clip)
    assert res.mapping.table == variant
    assert len(res.mapping.names) == 24
    _assert_same_motion(res, pose, trans)
    # In CMU units (about 18 per metre) the unit is detected and the result is metres.
    clip_cmu = _cmu_clip(pose, trans, variant)
    clip_cmu = bvh.BvhClip(
        **{
            **clip_cmu.__dict__,
            "offsets": clip_cmu.offsets / bvh_retarget.CMU_UNIT_M,
            "end_sites": clip_cmu.end_sites / bvh_retarget.CMU_UNIT_M,
            "values": np.concatenate(
                [clip_cmu.values[:, :3] / bvh_retarget.CMU_UNIT_M, clip_cmu.values[:, 3:]], axis=1
            ),
        }
    )
    res = _roundtrip(clip_cmu)
    assert res.unit == "CMU units" and res.scale == pytest.approx(0.056444, abs=1e-6)
    _assert_same_motion(res, pose, trans)


def test_unmapped_chain_joints_compose_into_the_next_mapped_one():
    """A turning Neck1 (unmapped): the head keeps its orientation and the neck still points at it."""
    pose, trans = _motion(seed=7, n=6)
    clip = _cmu_clip(pose, trans, "cmu_motionbuilder")
    k = clip.names.index("Neck1")
    vals = clip.values.copy()
    vals[:, clip.channel_start[k] : clip.channel_start[k] + 3] = np.random.default_rng(8).normal(
        0, 20, (6, 3)
    )
    clip = bvh.BvhClip(**{**clip.__dict__, "values": vals})
    res = _roundtrip(clip)
    ref = bvh.bvh_forward_kinematics(clip)
    got = forward_kinematics(PARENTS, REST, res.motion.pose, res.motion.trans)
    head, neck = JOINT_NAMES.index("head"), JOINT_NAMES.index("neck")
    np.testing.assert_allclose(got.rotations[:, head], ref.rotations[:, clip.names.index("Head")], atol=1e-6)
    d_ref = ref.positions[:, clip.names.index("Head")] - ref.positions[:, clip.names.index("Neck")]
    d_got = got.joints[:, head] - got.joints[:, neck]
    cos = np.sum(d_ref * d_got, -1) / np.linalg.norm(d_ref, axis=-1) / np.linalg.norm(d_got, axis=-1)
    assert cos.min() > 1.0 - 1e-9


def test_mixamo_prefix_and_centimetres():
    mix = bvh_retarget.NAME_TABLES["mixamo"]
    names = ["mixamorig:" + mix[n] for n in JOINT_NAMES]
    pose, trans = _motion(seed=9)
    res = _roundtrip(smpl_clip(pose, trans, names=names, units_per_m=100.0))
    assert res.mapping.table == "mixamo" and res.unit == "cm"
    assert res.mapping.names["left_collar"] == "mixamorig:LeftShoulder"
    _assert_same_motion(res, pose, trans)


def test_user_joint_map_json(tmp_path):
    names = [f"J{k:02d}" for k in range(24)]
    pose, trans = _motion(seed=10)
    clip = smpl_clip(pose, trans, names=names)
    with pytest.raises(SolverInputError, match=r"unmapped for pelvis, left_hip.*joint map") as err:
        _roundtrip(clip)
    assert "\n" not in str(err.value) and "J00" in str(err.value)
    path = tmp_path / "map.json"
    path.write_text(json.dumps(dict(zip(JOINT_NAMES, names, strict=True))))
    res = _roundtrip(clip, joint_map=bvh_retarget.parse_joint_map(path))
    assert res.mapping.table == "user"
    _assert_same_motion(res, pose, trans)
    # JSON text works too; a null unmaps a joint (it then follows its parent).
    jm = bvh_retarget.parse_joint_map(
        json.dumps({**dict(zip(JOINT_NAMES, names, strict=True)), "left_hand": None})
    )
    res = _roundtrip(clip, joint_map=jm)
    np.testing.assert_allclose(res.motion.pose[:, JOINT_NAMES.index("left_hand")], 0.0, atol=1e-9)


@pytest.mark.parametrize(
    ("jm", "match"),
    [
        ({"left_hipp": "J01"}, "not an SMPL joint"),
        ({"left_hip": "nope"}, "not a joint of the BVH"),
        ({"left_knee": "J02"}, "more than one|not below"),
    ],
)
def test_bad_joint_maps(jm, match):
    pose, trans = _motion(seed=11, n=3)
    clip = smpl_clip(pose, trans, names=[f"J{k:02d}" for k in range(24)])
    full = {**{n: f"J{k:02d}" for k, n in enumerate(JOINT_NAMES)}, **jm}
    with pytest.raises(SolverInputError, match=match) as err:
        _roundtrip(clip, joint_map=full)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("text", ["{bad json", "[1, 2]", '{"pelvis": 3}'])
def test_bad_joint_map_json(text):
    with pytest.raises(SolverInputError, match="joint map"):
        bvh_retarget.parse_joint_map(text)


def test_ground_feet_and_root_scale_defaults():
    pose, trans = _motion(seed=12)
    clip = smpl_clip(pose, trans)
    res = bvh_retarget.retarget(clip, REST)
    assert res.root_scale == pytest.approx(1.0)
    feet = [JOINT_NAMES.index(n) for n in ("left_ankle", "right_ankle", "left_foot", "right_foot")]
    fk = forward_kinematics(PARENTS, REST, res.motion.pose, res.motion.trans)
    assert fk.joints[:, feet, 1].min() == pytest.approx(REST[feet, 1].min(), abs=1e-9)
    np.testing.assert_allclose(res.motion.trans[:, [0, 2]], trans[:, [0, 2]], atol=1e-9)
    # A skeleton with legs twice as long: the root path is halved to fit ours.
    big = bvh_retarget.retarget(clip, REST * 0.5, ground="origin")
    assert big.root_scale == pytest.approx(0.5)
    np.testing.assert_allclose(big.motion.trans + REST[0] * 0.5, 0.5 * (trans + REST[0]), atol=1e-9)


def test_resample_slerps():
    pose, trans = _motion(seed=13, n=9, scale=0.3)
    m = Motion(pose=pose, trans=trans, fps=40.0)
    down = bvh_retarget.resample(m, 10.0)
    assert down.n_frames == 3 and down.fps == 10.0
    np.testing.assert_allclose(rotvec_to_matrix(down.pose), rotvec_to_matrix(pose[::4]), atol=1e-9)
    up = bvh_retarget.resample(m, 80.0)
    assert up.n_frames == 17
    mid = Rotation.from_rotvec(pose[0]) * Rotation.from_rotvec(
        (Rotation.from_rotvec(pose[0]).inv() * Rotation.from_rotvec(pose[1])).as_rotvec() * 0.5
    )
    np.testing.assert_allclose(rotvec_to_matrix(up.pose[1]), mid.as_matrix(), atol=1e-9)
    np.testing.assert_allclose(up.trans[1], 0.5 * (trans[0] + trans[1]), atol=1e-12)
    res = _roundtrip(smpl_clip(pose, trans), fps=15.0)
    assert res.motion.fps == 15.0 and res.motion.n_frames == 5


def test_swing_handles_antiparallel():
    a = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    b = -a
    r = bvh_retarget.swing(a, b)
    np.testing.assert_allclose(np.einsum("kab,kb->ka", r, a), b, atol=1e-12)


# ------------------------------------------------------------------------------------- real data
def _real(name):
    path = SHARED_MOCAP / name
    if not path.exists():
        pytest.skip(f"{path} not present (real CMU data is optional)")
    return path


@pytest.mark.parametrize("name", ["cmu_131_01.bvh", "cmu_131_03.bvh"])
def test_real_cmu_clip_stands_and_moves(name):
    t0 = time.perf_counter()
    clip = bvh.read_bvh(_real(name))
    res = bvh_retarget.retarget(clip, REST)
    assert time.perf_counter() - t0 < 10.0
    assert clip.n_joints == 31 and clip.fps == pytest.approx(120.0, rel=1e-4)
    assert res.mapping.table == "cmu_3dsmax" and res.unit == "CMU units" and len(res.mapping.names) == 24
    np.testing.assert_allclose(res.R_body_from_bvh, np.eye(3))  # CMU: Y up, facing +Z
    # The performer, first frame, in metres (joint centres and End Sites: no sole or scalp).
    p0 = bvh.bvh_forward_kinematics(clip, [0])
    pts = np.concatenate([p0.positions[0], p0.end_positions[0][~np.isnan(p0.end_positions[0, :, 0])]])
    assert 1.3 < np.ptp(pts[:, 1]) * res.scale < 1.9
    fk = forward_kinematics(PARENTS, REST, res.motion.pose, res.motion.trans).joints
    first = fk[0]
    assert JOINT_NAMES[int(np.argmax(first[:, 1]))] == "head"
    assert JOINT_NAMES[int(np.argmin(first[:, 1]))] in (
        "left_foot",
        "right_foot",
        "left_ankle",
        "right_ankle",
    )
    rest_extent = np.ptp(REST[:, 1])
    assert np.ptp(first[:, 1]) > 0.93 * rest_extent  # standing up straight
    # Smooth: the pelvis moves under 3 cm a frame at 120 fps; the hands flick (the clip's 3.5 cm finger
    # bone turns up to 80° in a frame, which moves our 10 cm hand bone by 9.5 cm), nothing jumps further.
    step = np.linalg.norm(np.diff(fk, axis=0), axis=-1)
    assert step[:, 0].max() < 0.03 and step.max() < 0.12
    if name == "cmu_131_01.bvh":  # start, walk, stop
        pelvis = fk[:, 0, [0, 2]]
        assert np.linalg.norm(pelvis[-1] - pelvis[0]) > 1.5
        for side in ("left", "right"):
            ankle = fk[:, JOINT_NAMES.index(f"{side}_ankle")]
            assert np.linalg.norm(ankle[-1, [0, 2]] - ankle[0, [0, 2]]) > 1.5
            lift = ankle[:, 1] - ankle[:, 1].min()
            assert 0.05 < lift.max() < 0.6  # steps lift the foot, not the whole leg
            assert np.mean(lift < 0.05) > 0.3  # and it is on the ground much of the time
    else:  # hops
        assert np.ptp(fk[:, 0, 1]) > 0.1
