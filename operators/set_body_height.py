"""Set Height: solve the active body's height macro for a standing height in metres."""

import bpy

from .. import ids
from ..doasido_addon.props import height_property
from ..doasido_addon.scene import body
from ._common import ReportedOperator, poll_active_body


class DOASIDO_OT_set_body_height(ReportedOperator, bpy.types.Operator):
    """Solve the height macro so the active body stands this tall (top of head to sole)"""

    bl_idname = ids.OP_SET_BODY_HEIGHT
    bl_label = "Set Height"
    bl_options = {"REGISTER", "UNDO"}

    height: height_property("-1: the scene's setting", default=-1.0, lowest=-1.0)

    @classmethod
    def poll(cls, context):
        """Needs a body as the active object, in Object or Pose Mode."""
        return poll_active_body(cls, context)

    def run(self, context):
        """Solve, rebuild; the reached height (also the body's status line)."""
        arm = body.body_of(context.active_object)
        height = context.scene.doasido.new_height if self.height < 0 else self.height
        sol = body.set_height(arm, height, context)
        msg = (
            f"'{arm.name}' stands {sol.height_m:.4f} m (error {sol.error_m * 1000:.2f} mm, "
            f"height macro {sol.shape[4]:.4f}, {sol.evaluations} evaluations)"
        )
        arm.doasido.status = msg
        return msg


CLASSES = (DOASIDO_OT_set_body_height,)
