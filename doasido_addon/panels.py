"""The "Do As I Do" tab in the 3D viewport sidebar."""

import bpy

from .. import ids
from .props import STAGE_ICONS
from .scene import body
from .scene.body import SHAPE_SLIDERS


class _Sidebar:
    """Where every doasido panel lives: the 3D Viewport's sidebar, doasido tab."""

    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = ids.PANEL_CATEGORY


class _SubPanel(_Sidebar):
    """A section under the main doasido panel."""

    bl_parent_id = ids.PT_MAIN


def _props(layout, data, *names, row=False):
    """One aligned column (or, with ``row``, row) of ``data``'s properties ``names``; returns it."""
    sub = layout.row(align=True) if row else layout.column(align=True)
    for name in names:
        sub.prop(data, name)
    return sub


def _body_status(layout, name):
    """The status line of the doasido body object called ``name`` (Source, Target), if it has one."""
    ob = bpy.data.objects.get(name)
    if ob is not None and ob.doasido.role == "BODY" and ob.doasido.status:
        layout.label(text=ob.doasido.status, icon="INFO")


class DOASIDO_PT_main(_Sidebar, bpy.types.Panel):
    """Top-level doasido panel."""

    bl_idname = ids.PT_MAIN
    bl_label = "Do As I Do"

    def draw(self, context):
        """Show what is selected."""
        arm = body.body_of(context.active_object)
        self.layout.label(text=f"Body: {arm.name}" if arm else "No body selected", icon="ARMATURE_DATA")


class DOASIDO_PT_body(_SubPanel, bpy.types.Panel):
    """Add a body, edit its shape, pose it."""

    bl_idname = ids.PT_BODY
    bl_label = "Body"

    def draw(self, context):
        """New-body settings, then the active body's sliders and actions."""
        layout = self.layout
        col = _props(layout, context.scene.doasido, "new_gender", "new_height")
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


class DOASIDO_PT_source(_SubPanel, bpy.types.Panel):
    """Import the source video; show its numbers."""

    bl_idname = ids.PT_SOURCE
    bl_label = "Source"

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
        _body_status(layout, "Source")


class DOASIDO_PT_target(_SubPanel, bpy.types.Panel):
    """Build the target character from videos of the person."""

    bl_idname = ids.PT_TARGET
    bl_label = "Target"

    def draw(self, context):
        """The Build Target button and the last build's numbers."""
        layout = self.layout
        layout.operator(ids.OP_BUILD_TARGET, icon="OUTLINER_OB_ARMATURE")
        _body_status(layout, "Target")


class DOASIDO_UL_contacts(bpy.types.UIList):
    """The scene's contact empties with their residual after the last Retarget."""

    bl_idname = ids.UL_CONTACTS

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        """Joint, frames, kind, residual."""
        c = item.doasido.contact
        row = layout.row(align=True)
        row.label(text=f"{c.joint} {c.frame_start}-{c.frame_end}", icon="EMPTY_AXIS")
        row.label(text=c.kind.title())
        row.label(text=f"{c.residual_mm:.1f} mm" if c.residual_mm >= 0 else "–")

    def filter_items(self, context, data, propname):
        """Only contact empties, sorted by name (the order Retarget and the index use)."""
        from .scene.retarget import contacts_of

        objects = getattr(data, propname)
        order = {ob.name: i for i, ob in enumerate(contacts_of(context.scene))}
        flags = [self.bitflag_filter_item if ob.name in order else 0 for ob in objects]
        neworder = [order.get(ob.name, len(order) + i) for i, ob in enumerate(objects)]
        ranks = sorted(range(len(neworder)), key=neworder.__getitem__)
        pos = [0] * len(ranks)
        for r, i in enumerate(ranks):
            pos[i] = r
        return flags, pos


class DOASIDO_PT_retarget(_SubPanel, bpy.types.Panel):
    """Contacts and the space-time retargeting."""

    bl_idname = ids.PT_RETARGET
    bl_label = "Retarget"

    def draw(self, context):
        """Bodies, contact list, settings, buttons, the last numbers."""
        layout = self.layout
        d = context.scene.doasido
        _props(layout, d, "retarget_source", "retarget_target")
        row = layout.row(align=True)
        row.prop(d, "foot_lock", text="")
        row.operator(ids.OP_DETECT_CONTACTS, icon="SNAP_ON")
        layout.operator(ids.OP_ADD_CONTACT, icon="EMPTY_AXIS")
        layout.template_list(ids.UL_CONTACTS, "", bpy.data, "objects", d, "contact_index", rows=4)
        active = context.active_object
        if active is not None and active.doasido.role == "CONTACT":
            box = layout.box()
            c = active.doasido.contact
            box.prop(c, "joint")
            box.prop(c, "kind")
            _props(box, c, "frame_start", "frame_end", row=True)
            box.prop(c, "weight")
        _props(layout, d, "alpha_displacement", "alpha_constraint", "alpha_regularisation", "window_seconds")
        layout.operator(ids.OP_RETARGET, icon="ARMATURE_DATA")
        if d.retarget_status:
            layout.label(text=d.retarget_status, icon="INFO")


def _measured(value, fmt):
    return fmt.format(value) if value >= 0 else "–"


class DOASIDO_PT_transfer(_SubPanel, bpy.types.Panel):
    """The whole transfer: every step's status and numbers, the output settings, Run All."""

    bl_idname = ids.PT_TRANSFER
    bl_label = "Transfer"

    def draw(self, context):
        """Stage rows (state icon, seconds, summary), settings, Run All, the report buttons, the numbers."""
        from ..solvers.pipeline.report import LPIPS_UNAVAILABLE
        from .transfer.job import STAGE_LABELS, STAGES

        layout = self.layout
        d = context.scene.doasido
        rows = {r.name: r for r in d.transfer_stages}
        col = layout.column(align=True)
        for name in STAGES:
            r = rows.get(name)
            state = r.state if r is not None else "pending"
            row = col.row(align=True)
            row.label(text=STAGE_LABELS[name], icon=STAGE_ICONS[state])
            row.label(
                text=f"{r.seconds:.1f} s" if r is not None and state not in ("pending", "skipped") else ""
            )
            if r is not None and r.summary:
                sub = col.row()
                sub.enabled = False
                sub.label(text=r.summary)
        box = layout.box()
        box.prop(d, "transfer_output")
        _props(box, d, "transfer_height", "transfer_samples", row=True)
        row = box.row(align=True)
        row.prop(d, "transfer_frames")
        row.prop(d, "transfer_blend", text="")
        _props(box, d, "transfer_denoise", "transfer_quality", row=True)
        layout.operator(ids.OP_RUN_ALL, icon="RENDER_ANIMATION")
        row = layout.row(align=True)  # always drawn: greyed out (with the reason) until a report exists
        row.operator(ids.OP_OPEN_REPORT, icon="URL")
        row.operator(ids.OP_LOAD_OVERLAY, icon="FILE_MOVIE")
        res = d.transfer_result
        if not res.summary:
            return
        box = layout.box()
        box.label(
            text=f"{res.frames} frames, render {_measured(res.s_per_frame, '{:.2f} s/frame')}", icon="INFO"
        )
        col = box.column(align=True)
        ssim = f"{_measured(res.ssim_mean, '{:.3f}')} (min {_measured(res.ssim_min, '{:.3f}')})"
        col.label(text=f"SSIM consecutive: {ssim}")
        col.label(text=f"Missed detections: {_measured(100 * res.missed_rate, '{:.1f}%')}")
        limbs = (
            f"{_measured(res.limb_visible_deg, '{:.1f}°')} visible, "
            f"{_measured(res.limb_occluded_deg, '{:.1f}°')} occluded"
        )
        col.label(text=f"Limb angle off: {limbs}")
        over = _measured(100 * res.limb_over_45_rate, "{:.1f}%")
        col.label(text=f"Frames with a limb > 45° off: {over} of {_measured(res.limb_frames, '{}')}")
        lum_t, lum_l = (_measured(v, "{:.2f}") for v in (res.luminance_torso, res.luminance_legs))
        col.label(text=f"Luminance / source actor: torso {lum_t}, legs {lum_l}")
        chroma_t, chroma_l = (_measured(v, "{:.1f}") for v in (res.chroma_torso, res.chroma_legs))
        col.label(text=f"Colour off the target (ΔE a*b*): torso {chroma_t}, legs {chroma_l}")
        blown = (
            f"{_measured(100 * res.blown_share, '{:.2f}%')} "
            f"(target footage {_measured(100 * res.blown_share_target, '{:.2f}%')})"
        )
        col.label(text=f"Blown highlights: {blown}")
        col.label(text=f"Foot skate: {_measured(res.foot_skate_mm, '{:.2f} mm/frame')}")
        col.label(text=f"Contact residual: {_measured(res.contact_residual_mm, '{:.1f} mm')}")
        col.label(text=f"LPIPS: {LPIPS_UNAVAILABLE.split(':')[0]}")
        if res.mp4:
            box.label(text=bpy.path.basename(res.mp4), icon="FILE_MOVIE")
        if d.transfer_report:
            box.label(text=bpy.path.basename(d.transfer_report), icon="TEXT")


CLASSES = (
    DOASIDO_PT_main,
    DOASIDO_PT_source,
    DOASIDO_PT_body,
    DOASIDO_PT_target,
    DOASIDO_UL_contacts,
    DOASIDO_PT_retarget,
    DOASIDO_PT_transfer,
)
register, unregister = bpy.utils.register_classes_factory(CLASSES)
