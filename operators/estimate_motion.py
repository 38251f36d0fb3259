"""Estimate Motion: track the person in the imported footage, fit eq. 1 + eq. 3, key a Source body."""

import time

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty

from .. import ids
from ..doasido_addon.modal_job import WorkerModal
from ..doasido_addon.props import height_property
from ..doasido_addon.scene import body, motion
from ..solvers.errors import SolverInputError
from ._common import poll_object_mode, select_only

#: The tracker can start from a pick only within its start-up buffer (PoseVideoOptions.max_buffer).
PICK_FRAMES = 48


class DOASIDO_OT_estimate_motion(WorkerModal, bpy.types.Operator):
    """Track the person through the imported footage and key their motion on a Source body (Esc cancels)"""

    bl_idname = ids.OP_ESTIMATE_MOTION
    bl_label = "Estimate Motion"
    _cancel_message = "Estimate Motion cancelled; the scene is unchanged"
    bl_options = {"REGISTER"}

    height: height_property(
        "Standing height of the person in the footage; 0 estimates the body from the footage",
        name="Actor Height",
        highest=2.5,
    )
    model: EnumProperty(
        name="Pose Model",
        items=(
            ("lite", "Lite", "Fastest BlazePose landmark model"),
            ("full", "Full", "BlazePose full (default)"),
            (
                "heavy",
                "Heavy",
                "The largest landmark model, about 2x slower (not more accurate on bench-motion)",
            ),
            (
                "full_flip",
                "Full + Flip",
                "Full, also run on the mirrored image and averaged: better hidden limbs, about 1.5x slower",
            ),
        ),
        default="full",
    )
    use_pick: BoolProperty(
        name="Pick Person",
        description="Follow the person under a point of one frame instead of the most persistent one",
        default=False,
    )
    pick_frame: IntProperty(name="Pick Frame", default=1, min=1, description="Scene frame of the pick (1-48)")
    pick_x: FloatProperty(
        name="Pick X", default=0.5, min=0.0, max=1.0, subtype="FACTOR", description="0 left … 1 right edge"
    )
    pick_y: FloatProperty(
        name="Pick Y", default=0.5, min=0.0, max=1.0, subtype="FACTOR", description="0 bottom … 1 top edge"
    )

    @classmethod
    def poll(cls, context):
        """Needs imported footage and Object Mode."""
        if context.scene is None or context.scene.doasido.source_frames < 2:
            cls.poll_message_set("Import a source video first")
            return False
        return poll_object_mode(cls, context)

    def _job(self, context):
        footage = motion.footage_from_scene(context.scene)
        model = body.get_model(context)
        shape = model.shape_default.copy()
        if self.height > 0:
            shape = model.solve_height(self.height, shape).shape
        pin = None
        if self.use_pick and self.pick_frame > PICK_FRAMES:
            raise SolverInputError(
                f"Pick Frame {self.pick_frame} is too late: "
                f"pick the person within the first {PICK_FRAMES} frames"
            )
        if self.use_pick:
            # Blender-style factors (y up) to image pixels (y down), frame index from 0.
            pin = (self.pick_frame - 1, self.pick_x * footage.width, (1.0 - self.pick_y) * footage.height)
        fit_shape = self.height <= 0
        return motion.source_motion_job(context, footage, shape, self.model, pin=pin, fit_shape=fit_shape)

    def _finish(self, context):
        arm, summary = motion.apply_estimate(context, self.job)
        select_only(context, arm)
        self.report({"INFO"}, f"{summary} ({time.perf_counter() - self.t0:.1f} s)")
        lost = motion.lost_frame_ranges(self.job.result[0].lost)
        if lost:
            self.report({"WARNING"}, f"Person lost in frames {lost}: those frames are interpolated")
        return {"FINISHED"}


CLASSES = (DOASIDO_OT_estimate_motion,)
