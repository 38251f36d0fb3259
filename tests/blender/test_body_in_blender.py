"""Add Body, shape sliders, the foreach_set bridge, and Blender-vs-numpy deformation."""

import numpy as np
import pytest

from tests.helpers.ui import fake_panel

bpy = pytest.importorskip("bpy")


def _add(**kw):
    assert bpy.ops.doasido.add_body(**kw) == {"FINISHED"}
    arm = bpy.context.view_layer.objects.active
    assert arm.doasido.role == "BODY"
    return arm, arm.doasido.mesh


def _world_min_z(mesh):
    dg = bpy.context.evaluated_depsgraph_get()
    ev = mesh.evaluated_get(dg)
    co = np.empty(len(ev.data.vertices) * 3, dtype=np.float32)
    ev.data.vertices.foreach_get("co", co)
    mw = np.array(mesh.matrix_world)
    return float((co.reshape(-1, 3) @ mw[:3, :3].T + mw[:3, 3])[:, 2].min())


def test_add_body_builds_skinned_mesh_and_smpl_armature(doasido, model):
    from doasido.doasido_addon.scene import bridge
    from doasido.solvers.body.skeleton import JOINT_NAMES, PARENTS

    arm, mesh = _add(height=1.8, gender=1.0)
    rest = model.rest(doasido.doasido_addon.scene.body.shape_of(arm))
    assert abs(rest.standing_height - 1.8) < 5e-4
    assert arm.doasido.standing_height == pytest.approx(1.8, abs=5e-4)
    bones = arm.data.bones
    assert sorted(b.name for b in bones) == sorted(JOINT_NAMES)
    for j, name in enumerate(JOINT_NAMES):
        b = bones[name]
        assert (b.parent.name if b.parent else None) == (JOINT_NAMES[PARENTS[j]] if j else None)
        # +Y bones with roll 0: identity rest rotation, so SMPL axis-angle maps straight in.
        np.testing.assert_allclose(np.array(b.matrix_local.to_3x3()), np.eye(3), atol=1e-6)
        assert arm.pose.bones[name].rotation_mode == "QUATERNION"
    np.testing.assert_allclose(bridge.read_rest_joints(arm, JOINT_NAMES), rest.joints, atol=1e-6)
    me = mesh.data
    assert (len(me.vertices), len(me.polygons)) == (13380, 13378)
    uv = np.empty(len(me.loops) * 2, dtype=np.float32)
    me.uv_layers["UVMap"].uv.foreach_get("vector", uv)
    np.testing.assert_allclose(uv.reshape(-1, 4, 2), model.quad_uvs, atol=1e-7)
    w = bridge.read_vertex_weights(mesh, JOINT_NAMES)
    np.testing.assert_allclose(w, model.weights.toarray(), atol=1e-6)
    assert mesh.parent == arm and mesh.modifiers["Armature"].object == arm
    assert abs(_world_min_z(mesh)) < 1e-5  # soles on the floor


def test_blender_deformation_matches_numpy_fk_and_lbs(doasido, model):
    """The issue's acceptance test: Blender-evaluated joints and vertices vs our numpy FK/LBS, 1e-5 m."""
    from doasido.doasido_addon.scene import body, bridge
    from doasido.solvers.body.poses import Motion
    from doasido.solvers.body.skeleton import JOINT_NAMES

    arm, mesh = _add(height=1.7, gender=0.3)
    rng = np.random.default_rng(2024)
    n = 12
    motion = Motion(pose=rng.normal(0.0, 0.6, (n, 24, 3)), trans=rng.normal(0.0, 0.4, (n, 3)), fps=24.0)
    body.apply_motion(arm, motion, frame_start=1)
    ref = model.pose(model.rest(body.shape_of(arm)), motion.pose, motion.trans)
    frames = range(1, n + 1)
    joints = bridge.read_joints(arm, JOINT_NAMES, frames)
    verts = bridge.read_deformed_vertices(mesh, frames)
    assert np.abs(joints - ref.joints).max() < 1e-5
    assert np.abs(verts - ref.vertices).max() < 1e-5
    # Evaluated bone orientations equal the FK rotations too.
    rot = bridge.read_pose_matrices(arm, JOINT_NAMES, frames)[:, :, :3, :3]
    assert np.abs(rot - ref.rotations).max() < 1e-5


def test_shape_sliders_rebuild_mesh_and_skeleton_in_place(doasido, model):
    from doasido.doasido_addon.scene import body, bridge
    from doasido.solvers.body.poses import demo_motion
    from doasido.solvers.body.skeleton import JOINT_NAMES

    arm, mesh = _add(height=0.0)
    me_name, n_objects = mesh.data.name, len(bpy.data.objects)
    h0 = arm.doasido.standing_height
    arm.doasido.gender = 1.0  # each slider change rebuilds
    arm.doasido.height = 0.9
    assert arm.doasido.standing_height > h0 + 0.2
    assert len(bpy.data.objects) == n_objects and mesh.data.name == me_name
    rest = model.rest(body.shape_of(arm))
    co = np.empty(len(mesh.data.vertices) * 3, dtype=np.float32)
    mesh.data.vertices.foreach_get("co", co)
    np.testing.assert_allclose(co.reshape(-1, 3), rest.vertices, atol=1e-6)
    np.testing.assert_allclose(bridge.read_rest_joints(arm, JOINT_NAMES), rest.joints, atol=1e-6)
    assert abs(_world_min_z(mesh)) < 1e-5  # still standing on the floor
    # The reshaped body still deforms exactly.
    motion = demo_motion(6)
    body.apply_motion(arm, motion)
    ref = model.pose(rest, motion.pose, motion.trans)
    assert np.abs(bridge.read_deformed_vertices(mesh, range(1, 7)) - ref.vertices).max() < 1e-5


def test_set_height_operator_and_its_errors(doasido):
    arm, _mesh = _add(height=0.0, gender=0.0)
    assert bpy.ops.doasido.set_body_height(height=1.62) == {"FINISHED"}
    assert arm.doasido.standing_height == pytest.approx(1.62, abs=5e-4)
    before = (arm.doasido.height, arm.doasido.standing_height)
    with pytest.raises(RuntimeError, match=r"outside the range this body reaches, 1\.\d+–2\.\d+ m"):
        bpy.ops.doasido.set_body_height(height=2.55)  # beyond a female body's range: CANCELLED
    assert (arm.doasido.height, arm.doasido.standing_height) == before
    assert bpy.ops.doasido.reset_body_shape() == {"FINISHED"}
    assert arm.doasido.height == 0.5 and arm.doasido.gender == 0.5


def test_greyed_out_buttons_say_why(doasido):
    assert not bpy.ops.doasido.set_body_height.poll()
    with pytest.raises(RuntimeError, match="Select a doasido body"):
        bpy.ops.doasido.set_body_height()
    with pytest.raises(RuntimeError, match="Select a doasido body"):
        bpy.ops.doasido.apply_demo_pose()


def test_failed_add_leaves_nothing_behind(doasido, monkeypatch):
    from doasido.doasido_addon.scene import bridge
    from doasido.solvers.errors import SceneError

    def boom(*args, **kwargs):
        raise SceneError("synthetic failure")

    monkeypatch.setattr(bridge, "set_vertex_groups", boom)

    def counts():
        return [len(c) for c in (bpy.data.objects, bpy.data.meshes, bpy.data.armatures, bpy.data.materials)]

    before = counts()
    with pytest.raises(RuntimeError, match="synthetic failure"):
        bpy.ops.doasido.add_body()  # reports the error and returns CANCELLED
    assert counts() == before


def test_demo_motion_is_written_as_a_layered_action(doasido):
    arm, _mesh = _add()
    assert bpy.ops.doasido.apply_demo_pose(frames=30) == {"FINISHED"}
    act = arm.animation_data.action
    assert arm.animation_data.action_slot is not None
    bag = act.layers[0].strips[0].channelbag(arm.animation_data.action_slot)
    assert len(bag.fcurves) == 24 * 4 + 3
    assert {len(fc.keyframe_points) for fc in bag.fcurves} == {30}
    assert bpy.context.scene.frame_end == bpy.context.scene.frame_start + 29


def test_write_motion_rejects_bad_arrays(doasido):
    from doasido.doasido_addon.scene import bridge
    from doasido.solvers.body.skeleton import JOINT_NAMES
    from doasido.solvers.errors import SolverInputError

    arm, _mesh = _add()
    n_actions = len(bpy.data.actions)
    with pytest.raises(SolverInputError, match=r"\(F, 24, 4\)"):
        bridge.write_motion(arm, JOINT_NAMES, np.zeros((5, 23, 4)), np.zeros((5, 3)))
    with pytest.raises(SolverInputError, match="root translation"):
        bridge.write_motion(arm, JOINT_NAMES, np.zeros((5, 24, 4)), np.zeros((4, 3)))
    assert len(bpy.data.actions) == n_actions


def test_panels_draw_existing_properties_and_operators(doasido):
    from doasido.doasido_addon import panels

    log = []
    for cls in panels.CLASSES:
        if issubclass(cls, bpy.types.Panel):
            cls.draw(fake_panel(log), bpy.context)
    assert ("operator", "doasido.add_body") in log
    assert ("list", "DOASIDO_UL_contacts") in log and ("operator", "doasido.retarget") in log
    _add()
    log.clear()
    panels.DOASIDO_PT_body.draw(fake_panel(log), bpy.context)
    assert ("prop", "proportions") in log and ("operator", "doasido.set_body_height") in log


def test_registration_is_reversible(doasido):
    doasido.unregister()
    try:
        assert not hasattr(bpy.types.Object, "doasido")
        assert not hasattr(bpy.types, "DOASIDO_OT_add_body")
    finally:
        doasido.register()
    assert hasattr(bpy.types.Object, "doasido") and bpy.ops.doasido.add_body.poll()


def test_slider_names_follow_the_solver_shape_order(doasido):
    from doasido.doasido_addon.scene import body
    from doasido.solvers.body.makehuman import SHAPE_NAMES

    assert body.SHAPE_NAMES == SHAPE_NAMES
