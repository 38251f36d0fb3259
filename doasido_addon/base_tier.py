"""Base tier: registered instead of the full add-on when a dependency fails to import."""

import bpy

from .. import ids
from . import prefs

#: The import failure, set by the root ``register()``.
MISSING = ""


class DOASIDO_PT_setup(bpy.types.Panel):
    """Explains why doasido cannot run."""

    bl_idname = ids.PT_SETUP
    bl_label = "Do As I Do: setup needed"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = ids.PANEL_CATEGORY

    def draw(self, context):
        """Say what is missing and how to fix it."""
        col = self.layout.column()
        col.label(text="A bundled library failed to load:", icon="ERROR")
        col.label(text=MISSING or "unknown")
        col.label(text="Reinstall the doasido extension zip for this platform.")


CLASSES = (DOASIDO_PT_setup,)
_register, _unregister = bpy.utils.register_classes_factory(CLASSES)


def register():
    """Register the preferences and the setup panel."""
    prefs.register()
    _register()


def unregister():
    """Unregister in reverse."""
    _unregister()
    prefs.unregister()
