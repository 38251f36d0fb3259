"""Add Contact: an empty at a target joint's position at the current frame."""

import bpy
import numpy as np
from bpy.props import EnumProperty, IntProperty

from .. import ids
from ..doasido_addon.props import CONTACT_KINDS
from ..doasido_addon.scene import bridge, retarget
from ..solvers.body.skeleton import JOINT_NAMES
from ._common import ReportedOperator
from ._retarget_common import target_body


def _joints(self, context):
    return [(n, n.replace("_", " ").title(), "") for n in JOINT_NAMES]


class DOASIDO_OT_add_contact(ReportedOperator, bpy.types.Operator):
    """Constrain a target joint to where it is now (the active bone in Pose Mode, or the chosen joint)"""

    bl_idname = ids.OP_ADD_CONTACT
    bl_label = "Add Contact"
    bl_options = {"REGISTER", "UNDO"}

    joint: EnumProperty(name="Joint", items=_joints)
    kind: EnumProperty(name="Kind", items=CONTACT_KINDS, default="FIXED")
    frames: IntProperty(name="Frames", default=15, min=1, description="How many frames from the current one")

    @classmethod
    def poll(cls, context):
        """Needs a target body."""
        if target_body(context) is None:
            cls.poll_message_set("Select or pick a Target body")
            return False
        return True

    def invoke(self, context, event):
        """Take the joint from the active pose bone when there is one."""
        bone = context.active_pose_bone
        if bone is not None and bone.name in JOINT_NAMES:
            self.joint = bone.name
        return self.execute(context)

    def run(self, context):
        """Create the empty at the joint's world position at this frame."""
        arm = target_body(context)
        scene = context.scene
        f = scene.frame_current
        local = bridge.read_joints(arm, [self.joint], [f], scene)[0, 0]
        mw = np.array(arm.matrix_world)
        world = mw[:3, :3] @ local + mw[:3, 3]
        ob = retarget.add_contact(scene, arm, self.joint, f, f + self.frames - 1, world, kind=self.kind)
        return f"Added '{ob.name}' at ({world[0]:.3f}, {world[1]:.3f}, {world[2]:.3f}) m"


CLASSES = (DOASIDO_OT_add_contact,)
