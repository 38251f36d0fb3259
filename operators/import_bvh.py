"""Import BVH: retarget a motion-capture file onto the selected body (or a new one) and key it."""

import bpy
from bpy.props import BoolProperty, FloatProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from .. import ids
from ..doasido_addon.scene import body, mocap
from ._common import ReportedOperator, poll_object_mode, select_only


class DOASIDO_OT_import_bvh(ReportedOperator, bpy.types.Operator, ImportHelper):
    """Retarget a BVH (CMU, Mixamo, common names) onto the selected body or a new one, root motion included"""

    bl_idname = ids.OP_IMPORT_BVH
    bl_label = "Import BVH"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".bvh"
    filter_glob: StringProperty(default="*.bvh", options={"HIDDEN"})
    joint_map: StringProperty(
        name="Joint Map",
        description='Optional JSON file (or JSON text) {"smpl_joint": "bvh_joint"} for names the built-in '
        "tables (CMU, Mixamo, common, SMPL) miss",
        default="",
        subtype="FILE_PATH",
    )
    fps: FloatProperty(
        name="Frame Rate",
        description="Resample the motion to this rate (slerp); 0 keeps the file's rate",
        default=0.0,
        min=0.0,
        max=1000.0,
    )
    new_body: BoolProperty(
        name="New Body",
        description="Always add a new body, even when a body is selected",
        default=False,
    )

    @classmethod
    def poll(cls, context):
        """Needs Object Mode."""
        return poll_object_mode(cls, context, "Switch to Object Mode to import a motion")

    def run(self, context):
        """Read, retarget, key; the numbers"""
        arm = None if self.new_body else body.body_of(context.active_object)
        joint_map = (
            bpy.path.abspath(self.joint_map)
            if self.joint_map and not self.joint_map.lstrip().startswith("{")
            else self.joint_map
        )
        out = mocap.import_bvh(
            context, self.filepath, arm=arm, joint_map=joint_map or None, fps=self.fps or None
        )
        select_only(context, out.armature)
        res = out.retarget
        return (
            f"Imported {out.frames} frames at {out.fps:.4g} fps ({out.frames / out.fps:.2f} s) onto "
            f"'{out.armature.name}': {res.mapping.table} names, {len(res.mapping.names)}/24 joints, "
            f"{res.unit} ×{res.scale:.5g}, root travel {out.root_travel_m:.2f} m, in {out.seconds:.2f} s"
        )


CLASSES = (DOASIDO_OT_import_bvh,)
