"""Reset Shape: every macro of the active body back to MakeHuman's default 0.5."""

import bpy

from .. import ids
from ..doasido_addon import body
from ..solvers.errors import DoAsIDoError
from ._common import poll_active_body


class DOASIDO_OT_reset_body_shape(bpy.types.Operator):
    """Reset the active body's shape sliders to MakeHuman's default human"""

    bl_idname = ids.OP_RESET_BODY_SHAPE
    bl_label = "Reset Shape"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        """Needs a body as the active object, in Object or Pose Mode."""
        return poll_active_body(cls, context)

    def execute(self, context):
        """Reset and rebuild once."""
        arm = body.body_of(context.active_object)
        try:
            rest = body.set_shape(arm, body.get_model(context).shape_default)
        except DoAsIDoError as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        self.report({"INFO"}, f"'{arm.name}' reset to the default human, {rest.standing_height:.3f} m")
        return {"FINISHED"}


CLASSES = (DOASIDO_OT_reset_body_shape,)
register, unregister = bpy.utils.register_classes_factory(CLASSES)
