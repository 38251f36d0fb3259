"""doasido's state on Blender data: ``Object.doasido`` and ``Scene.doasido``.

A body is an armature object (role ``BODY``) that holds the shape sliders and points at its skinned
mesh (role ``BODY_MESH``, which points back). Moving a slider rebuilds mesh and skeleton in place.
"""

import logging

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from .scene.body import SHAPE_SLIDERS

log = logging.getLogger(__name__)

ROLE_ITEMS = (
    ("NONE", "None", "Not a doasido object"),
    ("BODY", "Body", "Armature of a doasido body; holds its shape"),
    ("BODY_MESH", "Body Mesh", "Skinned mesh of a doasido body"),
    ("CONTACT", "Contact", "Empty that holds a joint of a target body during Retarget"),
)
CONTACT_KINDS = (
    ("FIXED", "Fixed Point", "The joint stays at the empty (a hand on a box)"),
    ("MOVING", "Moving Point", "The joint follows the empty's animation"),
    ("FLOOR", "Floor Contact", "A planted foot: the joint stays at the empty, on the floor"),
)
FOOT_LOCK_MODES = (
    ("auto", "Auto", "Plant feet where they are low and slow"),
    ("always", "Always", "Plant feet whenever they are low, even if the tracking slides"),
    ("never", "Never", "No foot contacts"),
    ("grounding", "Grounding", "No planting; feet only kept out of the floor (no empties)"),
)
#: State of one transfer stage (doasido_addon/transfer/job.py StageStatus.state), with the panel's icon.
STAGE_STATES = (
    ("pending", "Pending", "Not run yet (or cancelled)", "RADIOBUT_OFF", 0),
    ("running", "Running", "Running now", "SORTTIME", 1),
    ("done", "Done", "Computed in the last run", "CHECKMARK", 2),
    ("cached", "Cached", "Reused: its inputs did not change", "FILE_CACHE", 3),
    ("skipped", "Skipped", "Not needed in the last run", "FORWARD", 4),
    ("failed", "Failed", "Stopped with an error", "ERROR", 5),
)
#: EnumProperty identifier → icon, for the panel.
STAGE_ICONS = {item[0]: item[3] for item in STAGE_STATES}
TRANSFER_BLEND_MODES = (
    ("over", "Alpha Over", "Alpha over the clean plate, with the shadow pass"),
    ("poisson", "Poisson", "The paper's Poisson blending post-pass (slower)"),
)
MODEL_ITEMS = (("MAKEHUMAN", "MakeHuman", "MakeHuman hm08 (CC0) with macro shape parameters"),)


def _on_shape_change(self, context):
    from ..solvers.errors import DoAsIDoError
    from .scene import body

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


def height_property(description, *, name="Height", default=0.0, lowest=0.0, highest=2.6):
    """A standing height setting, metres (a LENGTH float); ``lowest`` is its "not given" value (0 or -1)."""
    return FloatProperty(
        name=name, description=description, default=default, min=lowest, max=highest, unit="LENGTH"
    )


def _measurement(name, precision, description):
    """A number the last Run All measured; -1 until it is (the panel shows "–")."""
    return FloatProperty(name=name, default=-1.0, precision=precision, description=description)


def _joint_items(self, context):
    from ..solvers.body.skeleton import JOINT_NAMES

    return [(n, n.replace("_", " ").title(), f"SMPL joint {i}") for i, n in enumerate(JOINT_NAMES)]


def _is_body(self, ob):
    return ob.type == "ARMATURE" and ob.doasido.role == "BODY"


def _on_contact_index(self, context):
    from .scene.retarget import contacts_of

    items = contacts_of(self.id_data)
    if not 0 <= self.contact_index < len(items):
        return
    ob = items[self.contact_index]
    view_layer = context.view_layer
    if ob.name in view_layer.objects:
        for other in view_layer.objects.selected:
            other.select_set(False)
        ob.select_set(True)
        view_layer.objects.active = ob
    self.id_data.frame_set(ob.doasido.contact.frame_start)


class DOASIDO_ContactProps(bpy.types.PropertyGroup):
    """A contact empty's constraint: which target joint, when, how strongly, of which kind."""

    joint: EnumProperty(name="Joint", items=_joint_items, description="The constrained joint of the target")
    kind: EnumProperty(name="Kind", items=CONTACT_KINDS, default="FIXED")
    frame_start: IntProperty(name="Start", default=1, description="First constrained scene frame")
    frame_end: IntProperty(name="End", default=1, description="Last constrained scene frame (inclusive)")
    weight: FloatProperty(
        name="Weight", default=100.0, min=0.001, soft_max=1000.0, description="w_c of eq. 5"
    )
    body: PointerProperty(name="Target", type=bpy.types.Object, poll=_is_body, description="The target body")
    residual_mm: FloatProperty(
        name="Residual", default=-1.0, precision=1, description="Mean distance after the last Retarget, mm"
    )


def _on_source_focal_change(self, context):
    from .scene import footage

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
    contact: PointerProperty(type=DOASIDO_ContactProps)


class DOASIDO_TransferStage(bpy.types.PropertyGroup):
    """One row of the Transfer panel: a stage of the last Run All (``name`` is the stage id)."""

    label: StringProperty(name="Stage", default="")
    state: EnumProperty(name="State", items=STAGE_STATES, default="pending")
    seconds: FloatProperty(name="Seconds", default=0.0, min=0.0, precision=2, unit="TIME_ABSOLUTE")
    summary: StringProperty(name="Summary", default="", description="The stage's one-line result")


class DOASIDO_TransferResult(bpy.types.PropertyGroup):
    """The numbers of the last finished Run All (-1: not measured)."""

    frames: IntProperty(name="Frames", default=0, min=0, description="Frames rendered into the video")
    s_per_frame: _measurement("Render s/frame", 2, "Cycles seconds per rendered frame")
    ssim_mean: _measurement("SSIM Consecutive", 4, "Mean SSIM of consecutive frames")
    ssim_min: _measurement("SSIM Min", 4, "Lowest consecutive SSIM")
    missed_rate: _measurement(
        "Missed Detections", 4, "Share of the pose model's keypoints not found in the output frames"
    )
    limb_visible_deg: _measurement(
        "Limb Angle (Visible)",
        2,
        "Median image-direction difference of the 8 limbs, output person against the source "
        "person, where the source's pose model saw the limb, degrees",
    )
    limb_occluded_deg: _measurement(
        "Limb Angle (Occluded)",
        2,
        "The same where the source's pose model did not see the limb (visibility < 0.5), degrees",
    )
    limb_over_45_rate: _measurement(
        "Frames With A Limb Over 45°",
        4,
        "Share of the compared frames in which a limb points more than 45° from the source's",
    )
    limb_frames: IntProperty(
        name="Limb Frames Compared",
        default=-1,
        min=-1,
        description="Frames in which both the source person and the output person were found",
    )
    luminance_torso: _measurement(
        "Luminance Torso", 3, "Median L* of the character's torso in the output / the source actor's"
    )
    luminance_legs: _measurement(
        "Luminance Legs", 3, "Median L* of the character's legs in the output / the source actor's"
    )
    chroma_torso: _measurement(
        "Chroma Torso", 2, "a*b* distance of the character's torso from the target person's torso"
    )
    chroma_legs: _measurement(
        "Chroma Legs", 2, "a*b* distance of the character's legs from the target person's legs"
    )
    blown_share: _measurement("Blown", 5, "Share of the character's pixels with a channel at 250+")
    blown_share_target: _measurement(
        "Blown In Target", 5, "Share of the target person's pixels with a channel at 250+"
    )
    foot_skate_mm: _measurement("Foot Skate", 3, "Planted-foot drift, mm per frame")
    contact_residual_mm: _measurement("Contact Residual", 2, "Mean contact residual after Retarget, mm")
    mp4: StringProperty(name="Video", subtype="FILE_PATH", default="", description="The video written")
    summary: StringProperty(name="Summary", default="", description="The last Run All's one-line result")


class DOASIDO_SceneProps(bpy.types.PropertyGroup):
    """Per-scene doasido settings (defaults for new bodies)."""

    new_gender: FloatProperty(name="Gender", default=0.5, min=0.0, max=1.0, subtype="FACTOR")
    new_height: height_property(
        "Standing height of new bodies and of Set Height; 0 keeps the height macro at 0.5", default=1.75
    )
    # Source footage (set by Import Source Video, see doasido_addon/scene/footage.py).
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
    # Retargeting (doasido_addon/scene/retarget.py).
    retarget_source: PointerProperty(
        name="Source Body",
        type=bpy.types.Object,
        poll=_is_body,
        description="Body whose motion is retargeted",
    )
    retarget_target: PointerProperty(
        name="Target Body", type=bpy.types.Object, poll=_is_body, description="Body that receives the motion"
    )
    alpha_displacement: FloatProperty(name="α1 Displacement", default=10.0, min=0.0, description="Eq. 6 α1")
    alpha_constraint: FloatProperty(name="α2 Contacts", default=5.0, min=0.0, description="Eq. 6 α2")
    alpha_regularisation: FloatProperty(name="α3 Closeness", default=1.0, min=0.0, description="Eq. 6 α3")
    window_seconds: FloatProperty(name="Window", default=2.0, min=0.1, max=30.0, unit="TIME_ABSOLUTE")
    foot_lock: EnumProperty(name="Foot Lock", items=FOOT_LOCK_MODES, default="auto")
    contact_index: IntProperty(name="Contact", default=-1, update=_on_contact_index)
    retarget_status: StringProperty(name="Retarget Status", default="")
    # What Build Target was last given (Run All builds the Target from these when the scene has none).
    target_videos: StringProperty(name="Target Videos", default="", description="JSON list of video paths")
    target_calibration: StringProperty(name="Target Calibration", subtype="FILE_PATH", default="")
    target_height: FloatProperty(name="Target Height", default=0.0, min=0.0, max=2.6, unit="LENGTH")
    # The end-to-end transfer, Run All (doasido_addon/transfer/job.py, operators/run_all.py).
    transfer_output: StringProperty(
        name="Output",
        subtype="FILE_PATH",
        default="//doasido/result.mp4",
        description="The H.264 video Run All writes (replaced on each run); its report .json goes beside it",
    )
    transfer_blend: EnumProperty(name="Blend", items=TRANSFER_BLEND_MODES, default="over")
    transfer_samples: IntProperty(
        name="Samples", default=8, min=1, soft_max=256, description="Cycles samples per pixel"
    )
    transfer_height: IntProperty(
        name="Render Height",
        default=720,
        min=64,
        max=4320,
        subtype="PIXEL",
        description="Output height in pixels; the width follows the source video's aspect",
    )
    transfer_frames: IntProperty(
        name="Frames", default=0, min=0, description="Render only the first N frames (0: the whole clip)"
    )
    transfer_denoise: BoolProperty(name="Denoise", default=True, description="OpenImageDenoise")
    transfer_quality: BoolProperty(
        name="Quality Report",
        default=True,
        description="Measure the output (SSIM of consecutive frames, missed detections; runs the pose model)",
    )
    transfer_stages: CollectionProperty(type=DOASIDO_TransferStage)
    transfer_result: PointerProperty(type=DOASIDO_TransferResult)
    transfer_report: StringProperty(
        name="Report", subtype="FILE_PATH", default="", description="report.json of the last Run All"
    )


CLASSES = (
    DOASIDO_ContactProps,
    DOASIDO_ObjectProps,
    DOASIDO_TransferStage,
    DOASIDO_TransferResult,
    DOASIDO_SceneProps,
)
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
