"""Set Height: solve the active body's height macro for a standing height in metres."""

import bpy
from bpy.props import FloatProperty

from .. import ids
from ..doasido_addon import body
from ..solvers.errors import DoAsIDoError
from ._common import poll_active_body


class DOASIDO_OT_set_body_height(bpy.types.Operator):
    """Solve the height macro so the active body stands this tall (top of head to sole)"""

    bl_idname = ids.OP_SET_BODY_HEIGHT
    bl_label = "Set Height"
    bl_options = {"REGISTER", "UNDO"}

    height: FloatProperty(
        name="Height", default=-1.0, min=-1.0, max=2.6, unit="LENGTH", description="-1: the scene's setting"
    )

    @classmethod
    def poll(cls, context):
        """Needs a body as the active object, in Object or Pose Mode."""
        return poll_active_body(cls, context)

    def execute(self, context):
        """Solve, rebuild, report the reached height."""
        arm = body.body_of(context.active_object)
        height = context.scene.doasido.new_height if self.height < 0 else self.height
        try:
            sol = body.set_height(arm, height, context)
        except DoAsIDoError as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        msg = (
            f"'{arm.name}' stands {sol.height_m:.4f} m (error {sol.error_m * 1000:.2f} mm, "
            f"height macro {sol.shape[4]:.4f}, {sol.evaluations} evaluations)"
        )
        arm.doasido.status = msg
        self.report({"INFO"}, msg)
        return {"FINISHED"}


CLASSES = (DOASIDO_OT_set_body_height,)
register, unregister = bpy.utils.register_classes_factory(CLASSES)
