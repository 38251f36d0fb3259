"""Estimate Motion in Blender: real footage in, a keyed Source body standing on z = 0 out."""

from pathlib import Path

import numpy as np
import pytest

from tests.helpers.clips import write_first_frames, write_grey_clip

bpy = pytest.importorskip("bpy")
CLIP = (
    Path(__file__).resolve().parents[3] / "shared" / "data" / "video" / "pose2sim_single_person" / "cam01.mp4"
)


def test_estimate_needs_footage(doasido):
    assert not bpy.ops.doasido.estimate_motion.poll()
    with pytest.raises(RuntimeError, match="Import a source video first"):
        bpy.ops.doasido.estimate_motion()


@pytest.mark.slow
def test_estimate_motion_on_real_footage(doasido, pose_models, tmp_path):
    if not CLIP.is_file():
        pytest.skip(f"real footage not available ({CLIP}); it lives in ../shared/data")
    from doasido.doasido_addon.scene import bridge
    from doasido.solvers.body.skeleton import JOINT_NAMES

    short = write_first_frames(CLIP, tmp_path / "cam01 first 12.avi", 12)  # a short clip keeps it fast
    assert bpy.ops.doasido.import_source_video(filepath=str(short)) == {"FINISHED"}
    assert bpy.ops.doasido.estimate_motion(height=1.75) == {"FINISHED"}
    arm = bpy.data.objects["Source"]
    mesh = arm.doasido.mesh
    assert arm.animation_data.action is not None
    # World joints: through the armature's matrix_world (T_world_from_fit); feet near the floor z = 0.
    joints = bridge.read_joints(arm, JOINT_NAMES, range(1, 13))
    mw = np.array(arm.matrix_world)
    world = joints @ mw[:3, :3].T + mw[:3, 3]
    ankles = world[:, [JOINT_NAMES.index("left_ankle"), JOINT_NAMES.index("right_ankle")], 2]
    assert np.all(ankles.min(axis=1) > -0.05) and np.all(ankles.min(axis=1) < 0.25)
    head = world[:, JOINT_NAMES.index("head"), 2]
    assert np.all((head > 1.3) & (head < 1.9))
    # Seen through the Source Camera, the pelvis projects near the detected hips.
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    scene = bpy.context.scene
    cam = scene.camera
    scene.frame_set(1)
    uv = world_to_camera_view(scene, cam, Vector(world[0, 0]))
    assert 0.2 < uv.x < 0.8 and 0.2 < uv.y < 0.8 and uv.z > 0
    assert mesh is not None and "Source motion" in arm.doasido.status
    # No height entered: one shape for the clip is estimated from the track (cached now) and reported.
    assert "(estimated)" not in arm.doasido.status
    assert bpy.ops.doasido.estimate_motion() == {"FINISHED"}
    status = bpy.data.objects["Source"].doasido.status
    height = float(status.split("height ")[1].split(" m")[0])
    assert "(estimated)" in status and 1.4 < height < 2.0


def test_a_late_pick_is_a_one_line_error(doasido, tmp_path):
    clip = write_grey_clip(tmp_path / "grey.avi")
    assert bpy.ops.doasido.import_source_video(filepath=str(clip)) == {"FINISHED"}
    n_objects = len(bpy.data.objects)
    with pytest.raises(RuntimeError, match="pick the person within the first 48 frames"):
        bpy.ops.doasido.estimate_motion(use_pick=True, pick_frame=60)
    assert len(bpy.data.objects) == n_objects


def test_no_person_in_any_frame_is_a_one_line_error(doasido, pose_models, empty_room_clip):
    clip = empty_room_clip
    assert bpy.ops.doasido.import_source_video(filepath=str(clip)) == {"FINISHED"}
    n_objects = len(bpy.data.objects)
    with pytest.raises(RuntimeError, match="no person found"):
        bpy.ops.doasido.estimate_motion()
    assert len(bpy.data.objects) == n_objects


def test_lost_frames_are_listed_as_ranges(doasido):
    from doasido.doasido_addon.scene.motion import lost_frame_ranges

    assert lost_frame_ranges([False, True, True, False, True, False, True, True, True]) == "2-3, 5, 7-9"
    assert lost_frame_ranges([False, False]) == ""
