"""Build Target: the target person's shaped, textured body from one or more videos (paper §3.3)."""

import json
import time
from pathlib import Path

import bpy
from bpy.props import BoolProperty, CollectionProperty, EnumProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from .. import ids
from ..doasido_addon.modal_job import WorkerModal
from ..doasido_addon.props import height_property
from ..doasido_addon.scene import target
from ._common import poll_object_mode, select_only


class DOASIDO_OT_build_target(WorkerModal, bpy.types.Operator, ImportHelper):
    """Fit a body and a texture to videos of the target person (several files = several views; Esc cancels)"""

    bl_idname = ids.OP_BUILD_TARGET
    bl_label = "Build Target"
    _cancel_message = "Build Target cancelled; the scene is unchanged"
    bl_options = {"REGISTER", "UNDO"}

    filter_glob: StringProperty(default="*.mp4;*.mov;*.avi;*.mkv;*.webm;*.m4v", options={"HIDDEN"})
    files: CollectionProperty(type=bpy.types.OperatorFileListElement, options={"HIDDEN", "SKIP_SAVE"})
    directory: StringProperty(subtype="DIR_PATH", options={"HIDDEN", "SKIP_SAVE"})
    height: height_property("Standing height of the target person; 0 estimates it from the videos")
    texture_size: EnumProperty(
        name="Texture",
        items=(("1024", "1024²", "Default"), ("2048", "2048²", "Sharper, slower")),
        default="1024",
    )
    calibration: StringProperty(
        name="Calibration", subtype="FILE_PATH", description="Optional Qualisys .qca of synchronised views"
    )
    face_enhance: BoolProperty(
        name="Enhance Face",
        default=False,
        description="Also sharpen the fused face (off by default: it lowered face fidelity in the benchmark)",
    )
    offsets: BoolProperty(
        name="Fit Clothing",
        default=False,
        description="Also fit free-form offsets along the body's normals to the silhouettes (loose clothing, "
        "hair); off by default: a small gain on real footage (BENCHMARKS.md)",
    )
    face_model: StringProperty(
        name="Face Model",
        subtype="FILE_PATH",
        description="Optional ONNX face-restoration model of your own (see the README); none is bundled",
    )

    @classmethod
    def poll(cls, context):
        """Object Mode only."""
        return poll_object_mode(cls, context)

    def _videos(self):
        if self.files and self.directory:
            return [Path(self.directory) / f.name for f in self.files if f.name]
        return [Path(self.filepath)]

    def _job(self, context):
        return target.build_target_job(
            context,
            self._videos(),
            height_m=self.height if self.height > 0 else None,
            calibration=self.calibration or None,
            texture_size=int(self.texture_size),
            face_model=self.face_model or None,
            face_enhance=self.face_enhance,
            offsets=self.offsets,
        )

    def _finish(self, context):
        arm, summary = target.apply_target(context, self.job)
        select_only(context, arm)
        d = context.scene.doasido
        d.retarget_target = arm
        d.target_videos = json.dumps([str(v) for v in self._videos()])
        d.target_calibration = self.calibration
        d.target_height = self.height
        self.report({"INFO"}, f"{summary} ({time.perf_counter() - self.t0:.1f} s)")
        for w in self.job.result.warnings:
            self.report({"WARNING"}, w)
        return {"FINISHED"}


CLASSES = (DOASIDO_OT_build_target,)
