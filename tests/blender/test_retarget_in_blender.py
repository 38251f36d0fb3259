"""Retarget in Blender: contact empties in, a keyed target out, residuals shown on the empties."""

import numpy as np
import pytest

from tests.helpers.scenes import source_and_target_bodies

bpy = pytest.importorskip("bpy")


def test_retarget_needs_two_bodies(doasido):
    assert not bpy.ops.doasido.retarget.poll()
    with pytest.raises(RuntimeError, match="Needs a Source body with motion"):
        bpy.ops.doasido.retarget()


def test_contacts_then_retarget_holds_the_hand_and_replaces_the_action(doasido):
    from doasido.doasido_addon.scene import bridge, retarget

    src, tgt = source_and_target_bodies()
    assert bpy.ops.doasido.detect_contacts() == {"FINISHED"}
    feet = [o for o in retarget.contacts_of(bpy.context.scene) if o.doasido.contact.kind == "FLOOR"]
    assert feet, "the demo motion stands on both feet: foot contacts expected"
    # A hand on a box: the target's left hand held 5 cm in front of where the source's is at frame 20.
    scene = bpy.context.scene
    scene.frame_set(20)
    hand = bridge.read_joints(src, ["left_hand"], [20], scene)[0, 0]
    mw = np.array(src.matrix_world)
    spot = mw[:3, :3] @ hand + mw[:3, 3] + np.array([0.0, -0.05, 0.0])
    box = retarget.add_contact(scene, tgt, "left_hand", 20, 26, spot, kind="FIXED")
    assert bpy.ops.doasido.retarget() == {"FINISHED"}
    first = tgt.animation_data.action.name
    assert "Retargeted 36 frames" in scene.doasido.retarget_status
    got = bridge.read_joints(tgt, ["left_hand"], range(20, 27), scene)[:, 0]
    tw = np.array(tgt.matrix_world)
    world = got @ tw[:3, :3].T + tw[:3, 3]
    err = np.linalg.norm(world - spot, axis=1)
    assert err.max() < 0.01
    assert 0 <= box.doasido.contact.residual_mm < 10.0
    # Move the empty and run again: a new Action replaces the old one (which is freed).
    box.location.x += 0.03
    assert bpy.ops.doasido.retarget() == {"FINISHED"}
    assert tgt.animation_data.action.name != first
    assert first not in bpy.data.actions
    got = bridge.read_joints(tgt, ["left_hand"], [23], scene)[0, 0]
    assert np.linalg.norm(tw[:3, :3] @ got + tw[:3, 3] - np.array(box.location)) < 0.01


def test_add_contact_at_the_current_frame(doasido):
    from doasido.doasido_addon.scene import bridge

    _src, tgt = source_and_target_bodies()
    scene = bpy.context.scene
    scene.frame_set(10)
    assert bpy.ops.doasido.add_contact(joint="right_foot", kind="FLOOR", frames=5) == {"FINISHED"}
    ob = next(o for o in scene.objects if o.doasido.role == "CONTACT")
    c = ob.doasido.contact
    assert (c.joint, c.kind, c.frame_start, c.frame_end, c.body) == ("right_foot", "FLOOR", 10, 14, tgt)
    foot = bridge.read_joints(tgt, ["right_foot"], [10], scene)[0, 0]
    tw = np.array(tgt.matrix_world)
    np.testing.assert_allclose(np.array(ob.location), tw[:3, :3] @ foot + tw[:3, 3], atol=1e-5)
    # Picking it in the list selects it and jumps to its first frame.
    scene.frame_set(1)
    scene.doasido.contact_index = 0
    assert scene.frame_current == 10 and bpy.context.view_layer.objects.active == ob


def _state(tgt):
    """What Retarget may change: the target's Action and transform, and the contact residuals."""
    from doasido.doasido_addon.scene import retarget

    bpy.context.view_layer.update()
    ad = tgt.animation_data
    contacts = retarget.contacts_of(bpy.context.scene)
    return (
        ad.action.name if ad and ad.action else None,
        tuple(round(v, 9) for row in tgt.matrix_world for v in row),
        tuple((o.name, o.doasido.contact.residual_mm) for o in contacts),
    )


@pytest.mark.parametrize(
    ("setup", "message"),
    [
        ("frames_outside", "frames 30-50 are outside the motion's frames 1-36; move them inside"),
        ("end_before_start", "end frame 3 is before start frame 8"),
        ("contradictory", "hold left_hand at frame 12 30 cm apart: remove one or change its frames"),
        ("no_shape", "not a doasido body (it has no shape)"),
        ("one_frame", "has a motion of one frame"),
    ],
)
def test_bad_contacts_and_bodies_name_the_problem_and_change_nothing(doasido, setup, message):
    from doasido.doasido_addon.scene import retarget

    src, tgt = source_and_target_bodies()
    scene = bpy.context.scene
    if setup == "frames_outside":
        retarget.add_contact(scene, tgt, "left_hand", 30, 50, (0.3, 0.0, 1.0))
    elif setup == "end_before_start":
        ob = retarget.add_contact(scene, tgt, "left_hand", 8, 9, (0.3, 0.0, 1.0))
        ob.doasido.contact.frame_end = 3
    elif setup == "contradictory":
        retarget.add_contact(scene, tgt, "left_hand", 10, 14, (0.3, 0.0, 1.0))
        retarget.add_contact(scene, tgt, "left_hand", 12, 20, (0.6, 0.0, 1.0))
    elif setup == "no_shape":
        plain = bpy.data.objects.new("Plain Rig", bpy.data.armatures.new("Plain Rig"))
        scene.collection.objects.link(plain)
        scene.doasido.retarget_target = None
        for o in bpy.context.view_layer.objects.selected:
            o.select_set(False)
        bpy.context.view_layer.objects.active = plain
        with pytest.raises(RuntimeError, match="Pick a Target body"):  # the button says why
            bpy.ops.doasido.retarget()
        before = _state(tgt)
        from doasido.solvers.errors import SceneError

        with pytest.raises(SceneError, match=r"'Plain Rig', not a doasido body \(it has no shape\)"):
            retarget.retarget(bpy.context, src, plain)
        assert _state(tgt) == before
        return
    elif setup == "one_frame":
        from bpy_extras import anim_utils
        from doasido.doasido_addon.scene import body
        from doasido.solvers.body.poses import demo_motion

        body.apply_motion(src, demo_motion(2), frame_start=1)  # then drop frame 2: a one-frame motion
        ad = src.animation_data
        for fc in anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot).fcurves:
            fc.keyframe_points.remove(fc.keyframe_points[1])
    before = _state(tgt)
    with pytest.raises(RuntimeError, match=message.replace("(", r"\(").replace(")", r"\)")):
        bpy.ops.doasido.retarget()
    assert _state(tgt) == before


def test_contacts_per_support_level_plant_the_feet_on_the_box_and_the_ground(doasido):
    """The demo motion played on a 1 m box for its first half, on the ground after: feet found on both."""
    from doasido.doasido_addon.scene import body, retarget
    from doasido.solvers.body.kinematics import forward_kinematics
    from doasido.solvers.body.poses import Motion, demo_motion
    from doasido.solvers.body.skeleton import PARENTS, joint_index
    from doasido.solvers.retarget.contacts import FOOT_JOINTS
    from doasido.solvers.retarget.support import support_levels

    ctx = bpy.context
    model = body.get_model(ctx)
    m = demo_motion(36, fps=24.0)
    pose = np.concatenate([m.pose, m.pose])
    up, ahead = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 0.5])  # body space: Y up
    trans = np.concatenate([m.trans + up, m.trans + ahead])
    src = body.add_body(ctx, model.shape_default, name="Source").armature
    body.apply_motion(src, Motion(pose, trans, 24.0), frame_start=1)
    tgt = body.add_body(ctx, model.shape_default, name="Target").armature
    rest = model.rest(model.shape_default)
    feet = [joint_index(n) for n in FOOT_JOINTS]
    mw = np.array(src.matrix_world)
    world = forward_kinematics(PARENTS, rest.joints, pose, trans).joints[:, feet] @ mw[:3, :3].T + mw[:3, 3]
    levels = support_levels(world, 24.0, up="z", sole_offsets=rest.joints[feet, 1] - rest.floor_offset)
    np.testing.assert_allclose([lv.height for lv in levels], [0.0, 1.0], atol=0.03)
    one_floor = retarget.detect_contacts(ctx, src, tgt, mode="auto")
    assert all(o.doasido.contact.frame_start > 36 for o in one_floor if o.doasido.contact.kind == "FLOOR")
    made = retarget.detect_contacts(ctx, src, tgt, mode="auto", levels=levels)
    floor = [o.doasido.contact for o in made if o.doasido.contact.kind == "FLOOR"]
    on_box = [c for c in floor if c.frame_end <= 36]
    on_ground = [c for c in floor if c.frame_start > 36]
    assert on_box and on_ground and len(on_box) + len(on_ground) == len(floor)
