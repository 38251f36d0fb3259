"""Run All: the whole transfer from the scene (issue #6 §3), import → estimate → target → … → render.

Builds a :class:`doasido_addon.transfer.job.TransferJob` from the Transfer panel's settings that keeps what
the scene already has (``reuse_scene``): the imported footage, the Source body it estimated, the
artist's contact empties and the "Target" body of Build Target (when the scene has no Target body,
it is built from the videos Build Target was last given, ``Scene.doasido.target_videos``). Headless the
job is drained synchronously; in the UI a timer steps it for a few milliseconds per tick (its heavy
stages run in worker threads), the status bar shows the stage and Esc stops it: the finished stages
stay in the scene and in the caches, so the next Run All goes on from there. Each stage's state, time
and summary are copied onto ``Scene.doasido.transfer_stages`` (and the last run's numbers onto
``transfer_result``), which the Transfer panel draws after the operator has ended.
"""

import time
from pathlib import Path

import bpy

from .. import ids
from ..doasido_addon import modal_job
from ..doasido_addon.scene import body
from ..doasido_addon.scene.target import TARGET_NAME
from ..doasido_addon.transfer import job as transfer
from ..solvers.errors import DoAsIDoError, OutputError, SceneError

#: Seconds between the modal operator's timer ticks.
TICK_S = 0.1
#: Seconds of stepping per tick at most (the rest of the tick is the UI's).
STEP_BUDGET_S = 0.05
#: The modal Run All in progress, if any (one at a time).
_ACTIVE: list = []


def is_running():
    """True while a modal Run All is stepping its job."""
    return bool(_ACTIVE)


def output_paths(scene):
    """(MP4, report.json) of the transfer: the Output property and ``<stem>_report.json`` beside it.

    Raises:
        OutputError: no output set, or a ``//`` path in an unsaved file.
    """
    raw = scene.doasido.transfer_output.strip()
    if not raw:
        raise OutputError("set the Transfer panel's Output to an .mp4 file")
    if raw.startswith("//") and not bpy.data.filepath:
        raise OutputError(
            f"Output {raw} is relative to the .blend file: save the .blend first or give an absolute path"
        )
    mp4 = Path(bpy.path.abspath(raw))
    return mp4, mp4.with_name(f"{mp4.stem}_report.json")


def job_from_scene(context):
    """A TransferJob of the scene's source video, its "Target" body and the Transfer panel's settings.

    Raises:
        SceneError: no imported source video, or no Target body.
        OutputError, SolverInputError, FootageError: from the job's own checks (nothing changed yet).
    """
    scene = context.scene
    d = scene.doasido
    if not d.source_path:
        raise SceneError("import a source video first (Source › Import Source Video)")
    tgt = bpy.data.objects.get(TARGET_NAME)
    targets = []
    if tgt is None or body.body_of(tgt) is not tgt:
        targets = stored_target_videos(scene)
        if not targets:
            raise SceneError(
                f"no '{TARGET_NAME}' body and no target videos: run Target › Build Target once (Run All then "
                "rebuilds it from the same videos when it is missing)"
            )
    calibration = None
    if targets and d.target_calibration:
        calibration = Path(bpy.path.abspath(d.target_calibration))
    settings = transfer.TransferSettings(
        target_height_m=d.target_height if d.target_height > 0 else None,
        calibration=calibration,
        contacts="auto",  # with reuse_scene: the artist's empties if there are any, else detected
        foot_lock=d.foot_lock,
        render_height=d.transfer_height,
        samples=d.transfer_samples,
        denoise=d.transfer_denoise,
        blend=d.transfer_blend,
        frames=d.transfer_frames or None,
        quality=d.transfer_quality,
    )
    mp4, report = output_paths(scene)
    outputs = transfer.TransferOutputs(mp4=mp4, report=report, overwrite=True)
    return transfer.TransferJob(bpy.path.abspath(d.source_path), targets, settings, outputs, reuse_scene=True)


def stored_target_videos(scene):
    """The videos Build Target was last given (``Scene.doasido.target_videos``), as paths; [] if none."""
    import json

    try:
        paths = json.loads(scene.doasido.target_videos or "[]")
    except ValueError:
        return []
    return [Path(bpy.path.abspath(p)) for p in paths if isinstance(p, str) and p]


def store_rows(scene, job, *, cancelled=False):
    """Copy the job's per-stage status onto ``scene.doasido.transfer_stages`` (in place when possible)."""
    rows = scene.doasido.transfer_stages
    if [r.name for r in rows] != list(transfer.STAGES):
        rows.clear()
        for name in transfer.STAGES:
            rows.add().name = name
    for row, (label, state, seconds, summary) in zip(rows, transfer.stage_rows(job), strict=True):
        if cancelled and state in ("running", "failed"):  # stopped by Esc, not by an error
            state, summary = "pending", "cancelled"
        row.label, row.state, row.seconds, row.summary = label, state, seconds, summary


def _num(value, default=-1.0):
    return default if value is None else float(value)


def store_result(scene, job, replaced):
    """Keep the finished run's numbers on the scene; return the one-line summary."""
    rep = job.report
    res = scene.doasido.transfer_result
    res.frames = int(rep.get("frames") or 0)
    res.s_per_frame = _num(rep.get("render_s_per_frame"))
    res.ssim_mean = _num(rep.get("ssim_consecutive_mean"))
    res.ssim_min = _num(rep.get("ssim_consecutive_min"))
    res.missed_rate = _num(rep.get("missed_detection_rate"))
    res.foot_skate_mm = _num(rep.get("foot_skate_mm_per_frame"))
    res.contact_residual_mm = _num(rep.get("contact_residual_mean_mm"))
    res.mp4 = rep.get("out") or ""
    transfer.store_limb_agreement(scene, rep)
    scene.doasido.transfer_report = rep.get("report") or ""
    parts = [f"Transfer: {res.frames} frames"]
    if res.s_per_frame >= 0:
        parts.append(f"{res.s_per_frame:.2f} s/frame")
    else:
        parts.append("all frames from the render cache")
    if res.ssim_mean >= 0:
        parts.append(f"SSIM consecutive {res.ssim_mean:.3f}")
    if res.missed_rate >= 0:
        parts.append(f"missed detections {100 * res.missed_rate:.1f}%")
    if res.foot_skate_mm >= 0:
        parts.append(f"foot skate {res.foot_skate_mm:.2f} mm/frame")
    if res.limb_frames > 0:
        parts.append(f"{100 * res.limb_over_45_rate:.1f}% of frames with a limb > 45° off")
    parts.append(f"{'replaced' if replaced else 'wrote'} {res.mp4}")
    res.summary = ", ".join(parts)
    return res.summary


class DOASIDO_OT_run_all(bpy.types.Operator):
    """Run every transfer step in order (import, estimate, target, contacts, retarget, render); Esc stops"""

    bl_idname = ids.OP_RUN_ALL
    bl_label = "Run All"
    bl_options = {"REGISTER"}  # no UNDO: the stages write caches and files; a re-run replaces the result

    @classmethod
    def poll(cls, context):
        """Object Mode, one run at a time."""
        if context.scene is None or context.mode != "OBJECT":
            cls.poll_message_set("Switch to Object Mode")
            return False
        if is_running():
            cls.poll_message_set("A Run All is running (Esc stops it)")
            return False
        return True

    def execute(self, context):
        """Headless: drain the job. In the UI: a timer steps it (see the module docstring)."""
        self.t0 = time.perf_counter()
        scene = context.scene
        try:
            self.job = job_from_scene(context)
            self.replaced = bool(self.job.outputs.mp4 and Path(self.job.outputs.mp4).exists())
            self.steps = self.job.steps(bpy.context)
            store_rows(scene, self.job)
            if not modal_job.interactive(context):
                try:
                    for _ in self.steps:
                        pass
                finally:
                    store_rows(scene, self.job)
                return self._finish(context)
        except DoAsIDoError as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        self.timer = modal_job.begin(self, context, TICK_S)
        _ACTIVE.append(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        """Step the job for a few milliseconds per timer tick; Esc stops it."""
        scene = context.scene
        if event.type == "ESC":
            stage = self.job.stage
            self.cancel(context)
            self.report({"WARNING"}, f"Run All stopped at '{stage}'; the finished steps are kept")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        try:
            _step, done = modal_job.advance(self.steps, STEP_BUDGET_S)
        except DoAsIDoError as err:
            self._end(context)
            store_rows(scene, self.job)
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        except BaseException:
            self._end(context)
            store_rows(scene, self.job)
            raise
        store_rows(scene, self.job)
        if not done:
            pct = 100 * self.job.progress
            modal_job.show_progress(context, pct, f"doasido: {self.job.stage} {pct:.0f}% (Esc stops)")
            for area in context.screen.areas if context.screen else ():
                if area.type == "VIEW_3D":
                    area.tag_redraw()
            return {"RUNNING_MODAL"}
        self._end(context)
        return self._finish(context)

    def _finish(self, context):
        if self.job.report is None:  # the generator stopped early: cancelled from elsewhere
            self.report({"WARNING"}, f"Run All stopped at '{self.job.stage}'; the finished steps are kept")
            return {"CANCELLED"}
        summary = store_result(context.scene, self.job, self.replaced)
        self.report({"INFO"}, f"{summary} ({time.perf_counter() - self.t0:.1f} s)")
        for w in self.job.report.get("warnings", []):
            self.report({"WARNING"}, w)
        return {"FINISHED"}

    def cancel(self, context):
        """Esc, or Blender ending the modal (a file load, the window closing): stop the job."""
        if self not in _ACTIVE:
            return
        self.job.cancelled.set()
        self.steps.close()  # runs the stage's clean-up; a worker thread still busy is abandoned
        self._end(context)
        store_rows(context.scene, self.job, cancelled=True)

    def _end(self, context):
        if self in _ACTIVE:
            _ACTIVE.remove(self)
        modal_job.end(context, self.timer)


CLASSES = (DOASIDO_OT_run_all,)
