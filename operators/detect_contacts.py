"""Detect Contacts: foot and hand contacts of the source motion, as empties to review."""

import bpy

from .. import ids
from ..doasido_addon.scene import retarget
from ._common import ReportedOperator
from ._retarget_common import poll_bodies, source_body, target_body


class DOASIDO_OT_detect_contacts(ReportedOperator, bpy.types.Operator):
    """Find where the source's feet and hands hold still and place contact empties for the target"""

    bl_idname = ids.OP_DETECT_CONTACTS
    bl_label = "Detect Contacts"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        """Needs a source with motion and another body as target."""
        return poll_bodies(cls, context)

    def run(self, context):
        """Replace the target's contacts with the detected ones."""
        mode = context.scene.doasido.foot_lock
        made = retarget.detect_contacts(context, source_body(context), target_body(context), mode=mode)
        feet = sum(ob.doasido.contact.kind == "FLOOR" for ob in made)
        return f"{len(made)} contacts ({feet} foot, {len(made) - feet} hand), foot lock '{mode}'"


CLASSES = (DOASIDO_OT_detect_contacts,)
