"""Reset Shape: every macro of the active body back to MakeHuman's default 0.5."""

import bpy

from .. import ids
from ..doasido_addon.scene import body
from ._common import ReportedOperator, poll_active_body


class DOASIDO_OT_reset_body_shape(ReportedOperator, bpy.types.Operator):
    """Reset the active body's shape sliders to MakeHuman's default human"""

    bl_idname = ids.OP_RESET_BODY_SHAPE
    bl_label = "Reset Shape"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        """Needs a body as the active object, in Object or Pose Mode."""
        return poll_active_body(cls, context)

    def run(self, context):
        """Reset and rebuild once."""
        arm = body.body_of(context.active_object)
        rest = body.set_shape(arm, body.get_model(context).shape_default)
        return f"'{arm.name}' reset to the default human, {rest.standing_height:.3f} m"


CLASSES = (DOASIDO_OT_reset_body_shape,)
