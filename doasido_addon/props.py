"""doasido's state on Blender data: ``Object.doasido`` and ``Scene.doasido``.

A body is an armature object (role ``BODY``) that holds the shape sliders and points at its skinned
mesh (role ``BODY_MESH``, which points back). Moving a slider rebuilds mesh and skeleton in place.
"""

import logging

import bpy
from bpy.props import EnumProperty, FloatProperty, IntProperty, PointerProperty, StringProperty

log = logging.getLogger(__name__)

ROLE_ITEMS = (
    ("NONE", "None", "Not a doasido object"),
    ("BODY", "Body", "Armature of a doasido body; holds its shape"),
    ("BODY_MESH", "Body Mesh", "Skinned mesh of a doasido body"),
)
MODEL_ITEMS = (("MAKEHUMAN", "MakeHuman", "MakeHuman hm08 (CC0) with macro shape parameters"),)

#: (name, label, description) of each shape slider; order = solvers.makehuman.SHAPE_NAMES.
SHAPE_SLIDERS = (
    ("gender", "Gender", "0 female … 1 male"),
    ("age", "Age", "0 = 1 year, 0.1875 = 10, 0.5 = 25, 1 = 90 years"),
    ("muscle", "Muscle", "0 minimum … 0.5 average … 1 maximum muscle tone"),
    ("weight", "Weight", "0 minimum … 0.5 average … 1 maximum body mass"),
    ("height", "Height", "MakeHuman's height macro: 0 shortest … 1 tallest (see Standing Height)"),
    ("proportions", "Proportions", "0 uncommon … 0.5 regular … 1 ideal proportions"),
)


def _on_shape_change(self, context):
    from ..solvers.errors import DoAsIDoError
    from . import body

    arm = self.id_data
    if self.role != "BODY" or body.updates_suspended():
        return
    try:
        body.rebuild_body(arm)
    except DoAsIDoError as err:  # an update callback has no caller to report to: keep it on the data
        log.error("doasido: cannot rebuild body '%s': %s", arm.name, err)
        self.status = f"Error: {err}"


def _shape_prop(name, label, description):
    return FloatProperty(
        name=label,
        description=description,
        default=0.5,
        min=0.0,
        max=1.0,
        precision=3,
        subtype="FACTOR",
        update=_on_shape_change,
    )


def _on_source_focal_change(self, context):
    from . import footage

    footage.apply_focal_length(self.id_data)


class DOASIDO_ObjectProps(bpy.types.PropertyGroup):
    """Per-object doasido state."""

    role: EnumProperty(name="Role", items=ROLE_ITEMS, default="NONE")
    model: EnumProperty(name="Body Model", items=MODEL_ITEMS, default="MAKEHUMAN")
    gender: _shape_prop(*SHAPE_SLIDERS[0])
    age: _shape_prop(*SHAPE_SLIDERS[1])
    muscle: _shape_prop(*SHAPE_SLIDERS[2])
    weight: _shape_prop(*SHAPE_SLIDERS[3])
    height: _shape_prop(*SHAPE_SLIDERS[4])
    proportions: _shape_prop(*SHAPE_SLIDERS[5])
    standing_height: FloatProperty(
        name="Standing Height",
        description="Top of head to sole at the rest pose, measured after the last rebuild",
        unit="LENGTH",
        default=0.0,
    )
    mesh: PointerProperty(name="Body Mesh", type=bpy.types.Object, description="The skinned body mesh")
    armature: PointerProperty(name="Body Armature", type=bpy.types.Object, description="The body's armature")
    status: StringProperty(name="Status", default="", description="Result of the last doasido action")


class DOASIDO_SceneProps(bpy.types.PropertyGroup):
    """Per-scene doasido settings (defaults for new bodies)."""

    new_gender: FloatProperty(name="Gender", default=0.5, min=0.0, max=1.0, subtype="FACTOR")
    new_height: FloatProperty(
        name="Height",
        description="Standing height of new bodies and of Set Height; 0 keeps the height macro at 0.5",
        default=1.75,
        min=0.0,
        max=2.6,
        unit="LENGTH",
    )
    # Source footage (set by Import Source Video, see doasido_addon/footage.py).
    source_path: StringProperty(
        name="Source Video", subtype="FILE_PATH", description="The imported video file"
    )
    source_hash: StringProperty(
        name="Cache Key", description="SHA-256 of the video's bytes (its cache folder)"
    )
    source_frames_dir: StringProperty(
        name="Frames", subtype="DIR_PATH", description="Cache folder of the decoded frames"
    )
    source_fps: FloatProperty(
        name="Video FPS", default=0.0, min=0.0, precision=3, description="Frame rate used"
    )
    source_frames: IntProperty(name="Video Frames", default=0, min=0, description="Decoded frame count")
    source_width: IntProperty(name="Video Width", default=0, min=0, subtype="PIXEL")
    source_height: IntProperty(name="Video Height", default=0, min=0, subtype="PIXEL")
    source_focal_mm: FloatProperty(
        name="Focal Length",
        description="35 mm-equivalent focal length of the source camera (on the image's long side); "
        "changes the Source Camera's lens",
        default=28.0,
        min=1.0,
        max=500.0,
        unit="CAMERA",
        update=_on_source_focal_change,
    )
    source_camera: PointerProperty(name="Source Camera", type=bpy.types.Object)
    source_status: StringProperty(name="Source Status", default="", description="Warnings of the last import")


CLASSES = (DOASIDO_ObjectProps, DOASIDO_SceneProps)
_register, _unregister = bpy.utils.register_classes_factory(CLASSES)


def register():
    """Register the groups and hang them on Object and Scene."""
    _register()
    bpy.types.Object.doasido = PointerProperty(type=DOASIDO_ObjectProps)
    bpy.types.Scene.doasido = PointerProperty(type=DOASIDO_SceneProps)


def unregister():
    """Remove the pointers, then the groups."""
    del bpy.types.Scene.doasido
    del bpy.types.Object.doasido
    _unregister()
