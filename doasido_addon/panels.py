"""The "Do As I Do" tab in the 3D viewport sidebar."""

import bpy

from .. import ids
from . import body
from .props import SHAPE_SLIDERS


class DOASIDO_PT_main(bpy.types.Panel):
    """Top-level doasido panel."""

    bl_idname = ids.PT_MAIN
    bl_label = "Do As I Do"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = ids.PANEL_CATEGORY

    def draw(self, context):
        """Show what is selected."""
        arm = body.body_of(context.active_object)
        self.layout.label(text=f"Body: {arm.name}" if arm else "No body selected", icon="ARMATURE_DATA")


class DOASIDO_PT_body(bpy.types.Panel):
    """Add a body, edit its shape, pose it."""

    bl_idname = ids.PT_BODY
    bl_label = "Body"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = ids.PANEL_CATEGORY
    bl_parent_id = ids.PT_MAIN

    def draw(self, context):
        """New-body settings, then the active body's sliders and actions."""
        layout = self.layout
        settings = context.scene.doasido
        col = layout.column(align=True)
        col.prop(settings, "new_gender")
        col.prop(settings, "new_height")
        col.operator(ids.OP_ADD_BODY, icon="OUTLINER_OB_ARMATURE")
        col.operator(ids.OP_IMPORT_BVH, icon="IMPORT")
        arm = body.body_of(context.active_object)
        if arm is None:
            return
        box = layout.box()
        box.label(text=f"Shape of '{arm.name}'")
        col = box.column(align=True)
        for name, _label, _desc in SHAPE_SLIDERS:
            col.prop(arm.doasido, name, slider=True)
        box.label(text=f"Standing height: {arm.doasido.standing_height:.3f} m")
        row = box.row(align=True)
        row.operator(ids.OP_SET_BODY_HEIGHT)
        row.operator(ids.OP_RESET_BODY_SHAPE)
        box.operator(ids.OP_APPLY_DEMO_POSE, icon="ACTION")
        row = box.row(align=True)
        row.operator(ids.OP_EXPORT_BVH, icon="EXPORT")
        row.operator(ids.OP_EXPORT_FBX, icon="EXPORT")
        if arm.doasido.status:
            box.label(text=arm.doasido.status, icon="INFO")


class DOASIDO_PT_source(bpy.types.Panel):
    """Import the source video; show its numbers."""

    bl_idname = ids.PT_SOURCE
    bl_label = "Source"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = ids.PANEL_CATEGORY
    bl_parent_id = ids.PT_MAIN

    def draw(self, context):
        """The Import button, then the imported footage's size, frames, rate and focal length."""
        layout = self.layout
        layout.operator(ids.OP_IMPORT_SOURCE_VIDEO, icon="FILE_MOVIE")
        d = context.scene.doasido
        if not d.source_path:
            return
        box = layout.box()
        box.label(text=bpy.path.basename(d.source_path), icon="SEQUENCE")
        box.label(text=f"{d.source_width}×{d.source_height}, {d.source_frames} frames")
        seconds = d.source_frames / d.source_fps if d.source_fps > 0 else 0.0
        box.label(text=f"{d.source_fps:.4g} fps, {seconds:.2f} s")
        box.prop(d, "source_focal_mm")
        if d.source_status:
            box.label(text=d.source_status, icon="ERROR")
        layout.operator(ids.OP_ESTIMATE_MOTION, icon="ARMATURE_DATA")
        src = bpy.data.objects.get("Source")
        if src is not None and src.doasido.role == "BODY" and src.doasido.status:
            layout.label(text=src.doasido.status, icon="INFO")


CLASSES = (DOASIDO_PT_main, DOASIDO_PT_source, DOASIDO_PT_body)
register, unregister = bpy.utils.register_classes_factory(CLASSES)
