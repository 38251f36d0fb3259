"""Add-on preferences: where optional user-supplied model files live."""

import bpy
from bpy.props import StringProperty

#: The add-on's package name (``bl_ext.user_default.doasido`` installed, ``doasido`` in tests).
PACKAGE = __package__.rpartition(".")[0]


class DOASIDO_AddonPreferences(bpy.types.AddonPreferences):
    """doasido preferences."""

    bl_idname = PACKAGE

    body_assets: StringProperty(
        name="Body Assets",
        description="Converted MakeHuman body file (.npz); empty for the one bundled with the extension",
        subtype="FILE_PATH",
        default="",
    )
    smpl_file: StringProperty(
        name="SMPL File",
        description="Your own SMPL model as a plain .npz (never bundled: it has its own licence)",
        subtype="FILE_PATH",
        default="",
    )

    def draw(self, context):
        """Draw the preferences."""
        col = self.layout.column()
        col.prop(self, "body_assets")
        col.prop(self, "smpl_file")


def get(context=None):
    """Return the preferences, or None when the add-on is not registered through addon_utils."""
    context = context or bpy.context
    addon = context.preferences.addons.get(PACKAGE)
    return addon.preferences if addon is not None else None


CLASSES = (DOASIDO_AddonPreferences,)
register, unregister = bpy.utils.register_classes_factory(CLASSES)
