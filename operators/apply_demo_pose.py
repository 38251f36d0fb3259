"""Apply Demo Motion: key the built-in greeting motion onto the active body."""

import bpy
from bpy.props import IntProperty

from .. import ids
from ..doasido_addon.scene import body
from ._common import ReportedOperator


class DOASIDO_OT_apply_demo_pose(ReportedOperator, bpy.types.Operator):
    """Key the built-in demo motion (arms down, wave, knee bend) onto the active body as a new Action"""

    bl_idname = ids.OP_APPLY_DEMO_POSE
    bl_label = "Apply Demo Motion"
    bl_options = {"REGISTER", "UNDO"}

    frames: IntProperty(name="Frames", default=48, min=2, max=100000)

    @classmethod
    def poll(cls, context):
        """Needs a body as the active object."""
        if body.body_of(context.active_object) is None:
            cls.poll_message_set("Select a doasido body (its armature or mesh)")
            return False
        return True

    def run(self, context):
        """Write the keys and set the scene's frame range."""
        from ..solvers.body.poses import demo_motion

        arm = body.body_of(context.active_object)
        scene = context.scene
        motion = demo_motion(self.frames, fps=scene.render.fps / scene.render.fps_base)
        act = body.apply_motion(arm, motion, frame_start=scene.frame_start)
        scene.frame_end = scene.frame_start + motion.n_frames - 1
        return f"Keyed '{act.name}': {motion.n_frames} frames × 24 bones on '{arm.name}'"


CLASSES = (DOASIDO_OT_apply_demo_pose,)
