"""Export BVH / Export FBX: write the selected body's motion with Blender's own exporters."""

import bpy
from bpy.props import BoolProperty, StringProperty
from bpy_extras.io_utils import ExportHelper

from .. import ids
from ..doasido_addon.scene import body, mocap
from ._common import ReportedOperator, poll_object_mode


def _poll(cls, context):
    arm = body.body_of(context.active_object)
    if arm is None:
        cls.poll_message_set("Select a doasido body (its armature or mesh)")
        return False
    if arm.animation_data is None or arm.animation_data.action is None:
        cls.poll_message_set("The body has no motion: import a BVH or apply a motion first")
        return False
    return poll_object_mode(cls, context, "Switch to Object Mode to export")


class _ExportBase(ReportedOperator, ExportHelper):
    overwrite: BoolProperty(
        name="Overwrite",
        description="Replace an existing file (the file browser asks first)",
        default=False,
        options={"SKIP_SAVE"},
    )

    @classmethod
    def poll(cls, context):
        """Needs a body with a motion."""
        return _poll(cls, context)

    def invoke(self, context, event):
        """Open the file browser; it confirms replacing an existing file itself"""
        self.overwrite = True
        return ExportHelper.invoke(self, context, event)

    def run(self, context):
        """Export through Blender's exporter (``_export``); the frames written."""
        arm = body.body_of(context.active_object)
        path, n_frames = self._export(context, arm)
        return f"Exported {n_frames} frames of '{arm.name}' to {path}"


class DOASIDO_OT_export_bvh(_ExportBase, bpy.types.Operator):
    """Write the selected body's motion as BVH (Y up, facing +Z, metres, root motion included)"""

    bl_idname = ids.OP_EXPORT_BVH
    bl_label = "Export BVH"
    bl_options = {"REGISTER"}

    filename_ext = ".bvh"
    filter_glob: StringProperty(default="*.bvh", options={"HIDDEN"})

    def _export(self, context, arm):
        return mocap.export_bvh(context, arm, self.filepath, overwrite=self.overwrite)


class DOASIDO_OT_export_fbx(_ExportBase, bpy.types.Operator):
    """Write the selected body (armature, baked motion with root motion, skinned mesh) as FBX"""

    bl_idname = ids.OP_EXPORT_FBX
    bl_label = "Export FBX"
    bl_options = {"REGISTER"}

    filename_ext = ".fbx"
    filter_glob: StringProperty(default="*.fbx", options={"HIDDEN"})
    include_mesh: BoolProperty(
        name="Include Mesh", description="Also write the skinned body mesh", default=True
    )

    def _export(self, context, arm):
        return mocap.export_fbx(
            context, arm, self.filepath, overwrite=self.overwrite, include_mesh=self.include_mesh
        )


CLASSES = (DOASIDO_OT_export_bvh, DOASIDO_OT_export_fbx)
