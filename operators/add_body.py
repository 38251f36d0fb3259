"""Add Body: a skinned MakeHuman body with a 24-bone SMPL armature at the 3D cursor."""

import time

import bpy
from bpy.props import FloatProperty, StringProperty

from .. import ids
from ..doasido_addon.props import height_property
from ..doasido_addon.scene import body
from ._common import ReportedOperator, poll_object_mode, select_only


class DOASIDO_OT_add_body(ReportedOperator, bpy.types.Operator):
    """Add a MakeHuman body (mesh with UVs, 24-bone SMPL armature) at the 3D cursor"""

    bl_idname = ids.OP_ADD_BODY
    bl_label = "Add Body"
    bl_options = {"REGISTER", "UNDO"}

    gender: FloatProperty(
        name="Gender", default=-1.0, min=-1.0, max=1.0, description="-1: the scene's setting"
    )
    height: height_property(
        "Standing height, metres; 0 keeps the height macro at 0.5; -1: the scene's setting",
        default=-1.0,
        lowest=-1.0,
    )
    name: StringProperty(name="Name", default="Body")

    @classmethod
    def poll(cls, context):
        """Needs Object Mode and a scene."""
        return poll_object_mode(cls, context, "Switch to Object Mode to add a body")

    def run(self, context):
        """Build the body, solve its height; the numbers."""
        settings = context.scene.doasido
        gender = settings.new_gender if self.gender < 0 else self.gender
        height = settings.new_height if self.height < 0 else self.height
        t0 = time.perf_counter()
        model = body.get_model(context)
        shape = model.shape_default.copy()
        shape[0] = gender
        if height > 0:
            shape = model.solve_height(height, shape).shape
        objs = body.add_body(context, shape, name=self.name, location=context.scene.cursor.location)
        select_only(context, objs.armature)
        return (
            f"Added '{objs.armature.name}': {objs.armature.doasido.standing_height:.3f} m, "
            f"{len(objs.mesh.data.vertices)} vertices, {len(objs.armature.data.bones)} bones "
            f"in {time.perf_counter() - t0:.2f} s"
        )


CLASSES = (DOASIDO_OT_add_body,)
