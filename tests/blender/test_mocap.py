"""Mocap in and out: Import BVH onto a body, Export BVH / FBX with Blender's exporters, the batch command."""

import json

import numpy as np
import pytest

from tests.helpers.batch import run_batch
from tests.helpers.bvh import write_smpl_bvh

bpy = pytest.importorskip("bpy")
N_FRAMES = 20


def _walk(seed=0, n=N_FRAMES):
    """A random-ish motion with a root path that walks 1 m along +X."""
    rng = np.random.default_rng(seed)
    pose = rng.normal(0.0, 0.3, (n, 24, 3))
    trans = np.zeros((n, 3))
    trans[:, 0] = np.linspace(0.0, 1.0, n)
    trans[:, 1] = 0.02 * np.sin(np.linspace(0.0, 6.0, n))
    return pose, trans


def _import(path, **kw):
    assert bpy.ops.doasido.import_bvh(filepath=str(path), **kw) == {"FINISHED"}
    arm = bpy.context.view_layer.objects.active
    assert arm.doasido.role == "BODY"
    return arm


def _bvh_joints(path):
    """Joint positions of a BVH file by our parser, SMPL order, (F, 24, 3) in the file's units."""
    from doasido.solvers.body.skeleton import JOINT_NAMES
    from doasido.solvers.io import bvh

    clip = bvh.read_bvh(path)
    return bvh.bvh_forward_kinematics(clip).positions[:, [clip.index(n) for n in JOINT_NAMES]], clip


def test_import_bvh_adds_a_body_and_keys_rotations_and_root_motion(doasido, model, tmp_path):
    from doasido.doasido_addon.scene import bridge
    from doasido.solvers.body.skeleton import JOINT_NAMES

    pose, trans = _walk()
    ref = write_smpl_bvh(tmp_path / "walk.bvh", model.rest().joints, pose, trans)
    arm = _import(tmp_path / "walk.bvh")
    scene = bpy.context.scene
    assert (scene.render.fps, scene.render.fps_base) == (30, 1.0)
    assert (scene.frame_start, scene.frame_end) == (1, N_FRAMES)
    assert len([o for o in bpy.data.objects if o.doasido.role == "BODY"]) == 1
    got = bridge.read_joints(arm, JOINT_NAMES, range(1, N_FRAMES + 1))
    # The same motion, lifted so the feet meet the floor: a constant vertical offset, nothing else.
    diff = got - ref
    assert np.abs(diff - diff.mean(axis=(0, 1))).max() < 1e-5
    assert np.abs(diff[..., [0, 2]]).max() < 1e-5
    assert np.ptp(got[:, 0, 0]) == pytest.approx(1.0, abs=1e-5)  # root motion: 1 m along X


def test_import_reuses_the_selected_body_and_its_skeleton(doasido, model, tmp_path):
    from doasido.doasido_addon.scene import body, bridge
    from doasido.solvers.body.kinematics import forward_kinematics
    from doasido.solvers.body.skeleton import JOINT_NAMES, PARENTS

    assert bpy.ops.doasido.add_body(height=1.85, gender=1.0) == {"FINISHED"}
    tall = bpy.context.view_layer.objects.active
    pose, trans = _walk(seed=1)
    write_smpl_bvh(tmp_path / "walk.bvh", model.rest().joints, pose, trans)
    n_objects = len(bpy.data.objects)
    arm = _import(tmp_path / "walk.bvh", fps=60.0)
    assert arm == tall and len(bpy.data.objects) == n_objects
    assert bpy.context.scene.render.fps == 60 and bpy.context.scene.frame_end == 2 * N_FRAMES - 1
    assert np.abs(bridge.read_rest_joints(arm, JOINT_NAMES) - model.rest().joints).max() > 0.02
    got = bridge.read_joints(arm, JOINT_NAMES, [1, 21, 39])
    # The taller skeleton follows the BVH skeleton's bone directions: exactly along single-child chains;
    # the pelvis and chest fit their three children's directions best (other proportions).
    ref = forward_kinematics(PARENTS, model.rest().joints, pose[[0, 10, 19]]).joints
    for k in range(1, 24):
        a = got[:, k] - got[:, PARENTS[k]]
        b = ref[:, k] - ref[:, PARENTS[k]]
        cos = np.sum(a * b, -1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(b, axis=-1)
        chain = np.sum(PARENTS == PARENTS[k]) == 1
        assert cos.min() > (1 - 1e-6 if chain else np.cos(np.radians(3.0))), JOINT_NAMES[k]
    assert "walk.bvh" in body.body_of(arm).doasido.status


def test_import_errors_are_one_line_and_leave_nothing(doasido, model, tmp_path):
    from doasido.solvers.body.skeleton import JOINT_NAMES

    pose, trans = _walk(n=4)
    write_smpl_bvh(tmp_path / "ok.bvh", model.rest().joints, pose, trans)
    text = (tmp_path / "ok.bvh").read_text()
    (tmp_path / "cut.bvh").write_text(text[: len(text) // 2])
    names = [f"J{k:02d}" for k in range(24)]
    write_smpl_bvh(tmp_path / "odd.bvh", model.rest().joints, pose, trans, names=names)
    for bad, match in (("cut.bvh", "truncated"), ("odd.bvh", "joint map"), ("none.bvh", "does not exist")):
        with pytest.raises(RuntimeError, match=match) as err:
            bpy.ops.doasido.import_bvh(filepath=str(tmp_path / bad))
        assert str(err.value).strip().count("\n") == 0
        assert len(bpy.data.objects) == 0 and len(bpy.data.meshes) == 0 and len(bpy.data.actions) == 0
    jm = tmp_path / "map.json"
    jm.write_text(json.dumps(dict(zip(JOINT_NAMES, names, strict=True))))
    _import(tmp_path / "odd.bvh", joint_map=str(jm))


def test_export_bvh_round_trip_keeps_rotations_and_root_motion(doasido, model, tmp_path):
    from doasido.doasido_addon.scene import bridge
    from doasido.solvers.body.kinematics import rotvec_to_matrix
    from doasido.solvers.body.skeleton import JOINT_NAMES
    from doasido.solvers.io import bvh_retarget

    pose, trans = _walk(seed=2)
    write_smpl_bvh(tmp_path / "walk.bvh", model.rest().joints, pose, trans)
    arm = _import(tmp_path / "walk.bvh")
    blender = bridge.read_joints(arm, JOINT_NAMES, range(1, N_FRAMES + 1))
    out = tmp_path / "out" / "export.bvh"
    assert bpy.ops.doasido.export_bvh(filepath=str(out)) == {"FINISHED"}
    joints, clip = _bvh_joints(out)
    assert clip.n_frames == N_FRAMES and clip.fps == pytest.approx(30.0)
    err = np.abs(joints - blender).max()
    assert err < 1e-4, f"round trip {err:.2e} m"
    # Retargeting the export gives back the keyed rotations.
    back = bvh_retarget.retarget(
        clip, bridge.read_rest_joints(arm, JOINT_NAMES), ground="origin", root_scale=1.0
    )
    np.testing.assert_allclose(rotvec_to_matrix(back.motion.pose), rotvec_to_matrix(pose), atol=1e-4)
    # Never overwrite without being told.
    stamp = out.stat().st_mtime_ns
    with pytest.raises(RuntimeError, match="exists: choose another name, or overwrite it"):
        bpy.ops.doasido.export_bvh(filepath=str(out))
    assert out.stat().st_mtime_ns == stamp
    assert bpy.ops.doasido.export_bvh(filepath=str(out), overwrite=True) == {"FINISHED"}
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]


def test_export_fbx_and_reimport(doasido, model, tmp_path):
    from doasido.doasido_addon.scene import bridge
    from doasido.solvers.body.skeleton import JOINT_NAMES

    pose, trans = _walk(seed=3)
    write_smpl_bvh(tmp_path / "walk.bvh", model.rest().joints, pose, trans)
    arm = _import(tmp_path / "walk.bvh")
    frames = [1, 7, 14, N_FRAMES]
    mw = np.array(arm.matrix_world)
    ref = bridge.read_joints(arm, JOINT_NAMES, frames) @ mw[:3, :3].T + mw[:3, 3]
    out = tmp_path / "walk.fbx"
    assert bpy.ops.doasido.export_fbx(filepath=str(out)) == {"FINISHED"}
    assert out.stat().st_size > 100_000  # armature, skinned mesh and 20 baked frames
    with pytest.raises(RuntimeError, match="exists"):
        bpy.ops.doasido.export_fbx(filepath=str(out))
    before = set(bpy.data.objects)
    try:
        # anim_offset=0: the importer's default shifts every key one frame later.
        result = bpy.ops.import_scene.fbx(filepath=str(out), anim_offset=0.0)
    except (RuntimeError, AttributeError) as err:
        pytest.skip(f"Blender's FBX importer does not run headless here: {err}")
    assert result == {"FINISHED"}
    new = [o for o in bpy.data.objects if o not in before and o.type == "ARMATURE"]
    assert len(new) == 1
    fbx_arm = new[0]
    got = np.empty_like(ref)
    scene = bpy.context.scene
    for k, f in enumerate(frames):
        scene.frame_set(f)
        ev = fbx_arm.evaluated_get(bpy.context.evaluated_depsgraph_get())
        m = np.array(ev.matrix_world)
        for j, n in enumerate(JOINT_NAMES):
            got[k, j] = m[:3, :3] @ np.array(ev.pose.bones[n].head) + m[:3, 3]
    err = np.abs(got - ref).max()
    assert err < 1e-3, f"FBX round trip {err:.2e} m"


def test_export_needs_a_body_with_motion(doasido):
    with pytest.raises(RuntimeError, match="Select a doasido body"):
        bpy.ops.doasido.export_bvh(filepath="/tmp/x.bvh")
    assert bpy.ops.doasido.add_body() == {"FINISHED"}
    with pytest.raises(RuntimeError, match="no motion"):
        bpy.ops.doasido.export_fbx(filepath="/tmp/x.fbx")


@pytest.mark.slow
def test_batch_bvh_command(doasido, model, tmp_path):
    pose, trans = _walk(seed=4)
    write_smpl_bvh(tmp_path / "walk.bvh", model.rest().joints, pose, trans)
    out, xb, xf = tmp_path / "scene.blend", tmp_path / "x.bvh", tmp_path / "x.fbx"
    args = ["bvh", "--motion", str(tmp_path / "walk.bvh"), "--out", str(out), "--height", "1.7"]
    r = run_batch(*args, "--export-bvh", str(xb), "--export-fbx", str(xf))
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout[r.stdout.index("{") :])
    assert report["frames"] == N_FRAMES and report["fps"] == 30.0
    assert report["duration_s"] == pytest.approx(N_FRAMES / 30.0, abs=1e-4)
    assert report["root_travel_m"] == pytest.approx(1.0, abs=0.05)  # scaled to the 1.7 m body's legs
    assert report["unit"] == "cm" and report["name_table"] == "smpl"
    assert abs(report["body_height_m"] - 1.7) < 0.005
    assert out.stat().st_size > 100_000 and xb.stat().st_size > 1000 and xf.stat().st_size > 100_000
    joints, _clip = _bvh_joints(xb)
    assert joints.shape == (N_FRAMES, 24, 3)
    stamp = out.stat().st_mtime_ns
    again = run_batch(*args)
    assert again.returncode == 2 and again.stderr.strip().count("\n") == 0 and "--overwrite" in again.stderr
    assert out.stat().st_mtime_ns == stamp
    bad = run_batch("bvh", "--motion", str(tmp_path / "none.bvh"), "--out", str(tmp_path / "b.blend"))
    assert bad.returncode == 2 and "does not exist" in bad.stderr and not (tmp_path / "b.blend").exists()
