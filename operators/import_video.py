"""Import Source Video: decode a video into the footage cache and set up the scene and Source Camera."""

import time
from pathlib import Path

import bpy
from bpy.props import FloatProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from .. import ids
from ..doasido_addon import modal_job
from ..doasido_addon.scene import footage
from ..solvers.errors import DoAsIDoError, FootageError
from ..solvers.io import video

#: Work done per timer tick in the UI (seconds), so the interface stays responsive.
_TICK_BUDGET_S = 0.05


class DOASIDO_OT_import_source_video(bpy.types.Operator, ImportHelper):
    """Decode a video into cached frames; set the scene's frame rate, range, resolution and Source Camera"""

    bl_idname = ids.OP_IMPORT_SOURCE_VIDEO
    bl_label = "Import Source Video"
    bl_options = {"REGISTER", "UNDO"}

    filter_glob: StringProperty(default=";".join(f"*{e}" for e in video.VIDEO_EXTENSIONS), options={"HIDDEN"})
    focal_length: FloatProperty(
        name="Focal Length",
        description="35 mm-equivalent focal length of the camera that filmed it, on the image's long side "
        "(phones and action cams: about 26-30 mm)",
        default=video.DEFAULT_FOCAL_MM,
        min=1.0,
        max=500.0,
        unit="CAMERA",
    )

    @classmethod
    def poll(cls, context):
        """Needs a scene."""
        if context.scene is None:
            cls.poll_message_set("Needs a scene")
            return False
        return True

    def execute(self, context):
        """Headless: decode and set up synchronously. In the UI: decode from a timer, ESC cancels."""
        self._t0 = time.perf_counter()
        try:
            self._job = video.FootageImport(self.filepath)
        except DoAsIDoError as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        if not modal_job.interactive(context):
            try:
                info = self._job.run()
            except DoAsIDoError as err:
                self.report({"ERROR"}, str(err))
                return {"CANCELLED"}
            return self._finish(context.scene, info)
        # Interactive: one chunk of steps per timer tick (modal operators never tick headless).
        self._scene_name = context.scene.name
        self._steps = self._job.steps()
        self._timer = modal_job.begin(self, context, 0.01, progress_max=1000)
        modal_job.status(context, "Hashing …")
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        """Advance the decode on TIMER events; ESC cancels and leaves the cache clean."""
        if event.type == "ESC":
            self._job.cancel()
            self._end_modal(context)
            self.report({"WARNING"}, f"Import of '{Path(self.filepath).name}' cancelled; nothing was changed")
            return {"CANCELLED"}
        if event.type != "TIMER" or event.timer is not self._timer:
            return {"PASS_THROUGH"}
        try:
            step, done = modal_job.advance(self._steps, _TICK_BUDGET_S)
            if not done:
                what = "Hashing" if step.phase == "hash" else f"Decoding frame {step.done}/{step.total}"
                text = f"{what} of '{Path(self.filepath).name}' (ESC to cancel)"
                modal_job.show_progress(context, step.fraction * 1000, text)
                return {"RUNNING_MODAL"}
            info = self._job.result
            scene = bpy.data.scenes.get(self._scene_name)
            if scene is None:
                raise FootageError(f"scene '{self._scene_name}' was removed during the import")
        except DoAsIDoError as err:
            self._job.cancel()
            self._end_modal(context)
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        self._end_modal(context)
        return self._finish(scene, info)

    def cancel(self, context):
        """Blender stopped the operator (window closed): drop the partial decode."""
        self._job.cancel()
        self._end_modal(context)

    def _end_modal(self, context):
        modal_job.end(context, getattr(self, "_timer", None))
        self._timer = None

    def _finish(self, scene, info):
        try:
            footage.setup_scene(scene, info, focal_mm=self.focal_length)
        except DoAsIDoError as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        for w in info.warnings:
            self.report({"WARNING"}, w)
        self.report(
            {"INFO"},
            f"Imported {info.n_frames} frames {info.width}×{info.height} at {info.fps:.4g} fps "
            f"in {time.perf_counter() - self._t0:.1f} s{' (cached)' if info.cached else ''}",
        )
        return {"FINISHED"}


CLASSES = (DOASIDO_OT_import_source_video,)
