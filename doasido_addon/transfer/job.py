"""The end-to-end transfer (issue #6 §3): source video + target video(s) → the target doing the source motion.

Stages, in order (:data:`STAGES`); each reports its status, time and numbers, and each reuses its cache
when its inputs did not change, so a re-run after an interruption or after moving a contact empty only
redoes what changed:

=========  ==================================================================  =============================
stage      what it does                                                        cached as
=========  ==================================================================  =============================
import     decode the source video; scene rate, range, Source Camera            footage cache (content hash)
estimate   track the person, eq. 1 fit, eq. 3 smoothing → keyed "Source" body   pose cache + ``estimate/``
target     decode + track the target video(s), fit shape, bake texture          pose cache + ``target/``
contacts   contact empties from the source's foot/hand contacts (or a file)     (fast: recomputed)
retarget   the eq. 4–6 windowed solve → the "Target" body's Action              (fast: recomputed)
plate      actor masks (segmentation ∪ projected source body) → median plate    ``plates/`` (mask digest)
render     Cycles + the compositor, one PNG per frame                           ``render/`` (per-frame key)
encode     H.264 MP4 through Blender's FFmpeg (+ the PNG sequence)              —
quality    SSIM, missed detections, limb agreement, residuals, skate           —
=========  ==================================================================  =============================

The rendered frames are keyed per frame by everything that changes the picture (the target's pose and
root at that frame, its shape and texture, the camera, lights, plate and render settings): after the
artist moves one empty, only the frames whose motion moved are rendered again.

:class:`TransferJob` drives all of it as a generator (``steps(context)``) on Blender's main thread; the
heavy numerical work of the estimate, target, plate and quality stages runs in a worker thread while
the generator yields, so the UI (a timer-driven modal operator) stays responsive and Esc cancels
between steps. ``batch.py transfer`` simply drains it.

The stages are functions over one :class:`.transfer_state.TransferState` (each reads what it needs
from it and writes its results to it): :mod:`.transfer_stages` (import to plate, and quality) and
:mod:`.transfer_render` (render, encode); their cache keys are in :mod:`.transfer_keys`, the report
in ``solvers.pipeline.report``.

Caches live under ``solvers.body.assets.cache_dir()/transfer`` (the plates under ``.../plates``).
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from ...solvers.errors import DoAsIDoError, OutputError, SolverInputError
from ...solvers.pipeline.records import write_json
from ...solvers.pipeline.report import report_files, resolution_warnings, transfer_report
from . import page as transfer_page
from . import render as transfer_render
from . import stages as transfer_stages
from .blend import footage_dir_beside, plate_dir_beside, save_self_contained, texture_path_beside
from .state import CancelledError, TransferState

log = logging.getLogger(__name__)

STAGES = ("import", "estimate", "target", "contacts", "retarget", "plate", "render", "encode", "quality")
STAGE_LABELS = {
    "import": "Import source",
    "estimate": "Estimate motion",
    "target": "Build target",
    "contacts": "Contacts",
    "retarget": "Retarget",
    "plate": "Remove actor",
    "render": "Render",
    "encode": "Encode video",
    "quality": "Quality report",
}
#: Each stage's function, a generator ``fn(state, context, st)`` (see :mod:`.transfer_state`).
STAGE_FUNCTIONS = {
    "import": transfer_stages.import_footage,
    "estimate": transfer_stages.estimate,
    "target": transfer_stages.build_target,
    "contacts": transfer_stages.contacts,
    "retarget": transfer_stages.retarget,
    "plate": transfer_stages.plate,
    "render": transfer_render.render,
    "encode": transfer_render.encode,
    "quality": transfer_stages.quality,
}
CONTACT_MODES = ("auto", "none", "scene")
BLEND_MODES = ("over", "poisson")


@dataclass
class TransferSettings:
    """What the transfer does, beyond its inputs.

    Attributes:
        target_height_m: the target person's standing height, metres, or None (estimated).
        calibration: a Qualisys ``.qca`` of the target views (synchronised, in the videos' order), or None.
        contacts: "auto" (detected), "none", "scene" (the empties already in the scene) or a JSON file.
        foot_lock: detection preset: "auto", "always", "never" or "grounding".
        render_height: output height, pixels (the width follows the source's aspect, rounded to even).
        samples: Cycles samples per pixel.
        denoise: OpenImageDenoise on the rendered region.
        blend: "over" (alpha over, with the shadow pass) or "poisson" (the paper's post-pass).
        pose_model: BlazePose landmark variant.
        texture_size: target texture side, texels.
        source_focal_mm: 35 mm-equivalent focal length of the source camera, or None (the import default).
        frames: render only the first N scene frames (None: all).
        quality: compute the quality report's image measures (pose model on every output frame).
        source_pin: the person to follow in the source video (``solvers.source.tracking.Pin``, image pixels,
            frame from 0), or None for the most persistent large person.
        target_pins: one Pin (or None) per target video, or None to follow the largest person in each.
        cluster: render on this Ray cluster ("local": one started on this machine for the run, or a
            running cluster's HOST:PORT; ``solvers.pipeline.cluster``); "job": write the render job
            folder for a render farm and stop; None: render in this process.
    """

    target_height_m: float | None = None
    calibration: Path | None = None
    contacts: str = "auto"
    foot_lock: str = "auto"
    render_height: int = 720
    samples: int = 8
    denoise: bool = True
    blend: str = "over"
    pose_model: str = "full"
    texture_size: int = 1024
    source_focal_mm: float | None = None
    frames: int | None = None
    quality: bool = True
    source_pin: object = None
    target_pins: tuple | None = None
    cluster: str | None = None

    def check(self):
        """Raise SolverInputError with the fix for a bad setting."""
        if self.target_height_m is not None and not 0.5 <= float(self.target_height_m) <= 2.6:
            raise SolverInputError(
                f"target height {self.target_height_m} m is not a human standing height (0.5-2.6 m)"
            )
        if self.calibration is not None and not Path(self.calibration).is_file():
            raise SolverInputError(f"calibration {self.calibration} does not exist (a Qualisys .qca file)")
        if self.contacts not in CONTACT_MODES and not Path(self.contacts).is_file():
            raise SolverInputError(f"contacts {self.contacts}: no such file (or use auto, none, scene)")
        if self.foot_lock not in ("auto", "always", "never", "grounding"):
            raise SolverInputError(f"foot lock {self.foot_lock!r}: use auto, always, never or grounding")
        if not 64 <= int(self.render_height) <= 4320:
            raise SolverInputError(f"render height {self.render_height}: use 64-4320 pixels (720 for 720p)")
        if int(self.samples) < 1:
            raise SolverInputError(f"samples {self.samples}: use 1 or more")
        if self.blend not in BLEND_MODES:
            raise SolverInputError(f"blend {self.blend!r}: use one of {', '.join(BLEND_MODES)}")
        if int(self.texture_size) not in (512, 1024, 2048):
            raise SolverInputError(f"texture size {self.texture_size}: use 1024 (default) or 2048")
        if self.cluster is not None:
            from ...solvers.pipeline.cluster import ray_available

            if not str(self.cluster).strip():
                raise SolverInputError("--ray needs an address: local, or a running cluster's HOST:PORT")
            missing = ray_available() if self.cluster != "job" else None
            if missing:
                raise SolverInputError(missing)
        if self.frames is not None and int(self.frames) < 2:
            raise SolverInputError(f"frames {self.frames}: render at least 2 frames")

    def tag(self):
        """The render-relevant settings as a string (part of the render cache key)."""
        return f"h{self.render_height}-s{self.samples}-d{int(self.denoise)}-b{self.blend}"


@dataclass
class StageStatus:
    """One stage's state for the panel and the report.

    Attributes:
        name: one of :data:`STAGES`.
        state: "pending", "running", "done", "cached" (reused), "skipped" or "failed".
        seconds: wall time spent, s.
        summary: a one-line result for the panel.
        numbers: the stage's measured figures (JSON-able).
    """

    name: str
    state: str = "pending"
    seconds: float = 0.0
    summary: str = ""
    numbers: dict = field(default_factory=dict)


@dataclass(frozen=True)
class TransferOutputs:
    """Where the transfer writes (all checked before any work starts)."""

    mp4: Path | None = None
    report: Path | None = None
    blend: Path | None = None
    png_dir: Path | None = None
    overwrite: bool = False


def transfer_cache_dir():
    """``cache_dir()/transfer``."""
    from ...solvers.body.assets import cache_dir

    return cache_dir() / "transfer"


def check_outputs(outputs: TransferOutputs, inputs=None, *, report_page=True):
    """Validate every output before any work: suffix, writable folder, no silent overwrite, no input.

    Args:
        outputs: the outputs.
        inputs: ``{label: path or [paths]}`` of the files the transfer reads; an output that is one of
            them is refused even with ``overwrite`` (it would destroy the input).
        report_page: the report's page and overlay (``X.html``, ``X_overlay.mp4``) will be written
            beside ``outputs.report`` (the quality report is on).

    Raises:
        OutputError: with the fix.
    """
    from ..render.still import check_not_inputs, check_output

    files = {"--out": outputs.mp4, "--report": outputs.report, "--blend": outputs.blend}
    page = report_files(outputs.report) if outputs.report is not None and report_page else None
    if page is not None:
        files["the report page"], files["the report overlay"] = page.html, page.overlay
    if outputs.blend is not None:
        files["the .blend's texture"] = texture_path_beside(outputs.blend)
    if inputs:
        check_not_inputs(files, inputs)
        if outputs.png_dir is not None:
            pngs = Path(outputs.png_dir)
            for label, value in inputs.items():
                for p in value if isinstance(value, list | tuple) else [value]:
                    if p is not None and Path(p).name.startswith("frame_") and Path(p).suffix == ".png":
                        if os.path.realpath(Path(p).parent) == os.path.realpath(pngs):
                            raise OutputError(
                                f"--png-dir {pngs} holds the {label} input {Path(p).name}: choose another "
                                "folder for the PNG frames"
                            )
    if outputs.mp4 is not None:
        check_output(outputs.mp4, overwrite=outputs.overwrite, suffixes=(".mp4",))
    if outputs.report is not None:
        check_output(outputs.report, overwrite=outputs.overwrite, suffixes=(".json",))
    if page is not None:
        check_output(page.html, overwrite=outputs.overwrite, suffixes=(".html",))
        check_output(page.overlay, overwrite=outputs.overwrite, suffixes=(".mp4",))
        if outputs.mp4 is not None and os.path.abspath(page.overlay) == os.path.abspath(outputs.mp4):
            raise OutputError(f"--out {outputs.mp4} is the report's overlay video: choose another name")
    if outputs.blend is not None:
        check_output(outputs.blend, overwrite=outputs.overwrite, suffixes=(".blend",))
        check_output(texture_path_beside(outputs.blend), overwrite=outputs.overwrite, suffixes=(".png",))
        for folder in (plate_dir_beside(outputs.blend), footage_dir_beside(outputs.blend)):
            if folder.exists() and not outputs.overwrite:
                raise OutputError(f"{folder} exists: pass --overwrite to replace it")
            if folder.exists() and not folder.is_dir():
                raise OutputError(f"{folder} is not a folder: move it away (the .blend's frames go there)")
    if outputs.png_dir is not None:
        p = Path(outputs.png_dir)
        if p.exists() and not p.is_dir():
            raise OutputError(f"{p} is not a folder: pass a folder for the PNG frames")
        if p.is_dir() and any(p.glob("frame_*.png")) and not outputs.overwrite:
            raise OutputError(f"{p} already holds frame_*.png: pass --overwrite to replace them")
        parent = p if p.exists() else p.parent
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        if not os.access(parent, os.W_OK):
            raise OutputError(f"cannot write into {parent}: choose another output folder")
    for p in (outputs.mp4, outputs.report, outputs.blend):
        if p is None:
            continue
        parent = Path(p).parent
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        if not os.access(parent, os.W_OK):
            raise OutputError(f"cannot write into {parent}: choose another output folder")


def check_pins_in_videos(pairs):
    """Every ``(video, pin)`` pin (None: no pin) inside its video, before any work (the size is probed).

    Raises:
        SolverInputError: a pin outside its video, naming both.
    """
    from ...solvers.io.video import probe_video
    from ...solvers.source.tracking import check_pin

    for video, pin in pairs:
        if pin is not None:
            check_pin(pin, *probe_video(video))


class TransferJob:
    """The transfer as a generator of steps on the main thread (see the module docstring).

    Args:
        source: the source video (the motion and the scene).
        targets: one or more videos of the target person (views or clips); empty to use a "Target"
            body already in the scene (the UI's Run All after Build Target).
        settings: :class:`TransferSettings`.
        outputs: :class:`TransferOutputs`; every path is checked here, before anything runs.
        reuse_scene: keep what the scene already has when it matches (the UI): imported footage of the
            same file, the Source body estimated from it, the Target body, the artist's contact empties.

    Attributes:
        state: the :class:`.transfer_state.TransferState` the stages read and write.
        status: one :class:`StageStatus` per stage, in :data:`STAGES` order.
        stage: the running stage's label.
        report: the report, once every stage ran.
        stopped_at: the stage a cancel stopped (None after the last one).

    Raises:
        FootageError, SolverInputError, OutputError: bad inputs, before anything changes.
    """

    def __init__(self, source, targets, settings=None, outputs=None, *, reuse_scene=False):
        from ...solvers.io.video import validate_video_path

        settings = settings or TransferSettings()
        settings.check()
        outputs = outputs or TransferOutputs()
        source = validate_video_path(source)
        targets = [validate_video_path(t) for t in targets]
        for t in targets:
            if t.resolve() == source.resolve():
                raise SolverInputError(
                    f"{t.name} is both the source and a target video: give a video of another person"
                )
        pins = settings.target_pins
        if pins is not None and len(pins) != len(targets):
            raise SolverInputError(
                f"{len(pins)} target person pins for {len(targets)} target videos: give one per video"
            )
        target_pins = pins if pins is not None else [None] * len(targets)
        check_pins_in_videos([(source, settings.source_pin), *zip(targets, target_pins, strict=True)])
        contacts_file = None if settings.contacts in CONTACT_MODES else Path(settings.contacts)
        check_outputs(
            outputs,
            {"--source": source, "--target": targets, "--calibration": settings.calibration,
             "--contacts": contacts_file},
            report_page=bool(settings.quality),
        )  # fmt: skip
        self.state = TransferState(
            source=source, targets=targets, settings=settings, outputs=outputs, reuse_scene=bool(reuse_scene)
        )
        self.status = {name: StageStatus(name) for name in STAGES}
        self.stage = "starting"
        self.report: dict | None = None
        self.error: Exception | None = None
        self.stopped_at: str | None = None  # the stage a cancel stopped
        self.render_job = None  # --ray job: the render.RenderJobWritten (the job folder, its frames)
        self._t0 = time.perf_counter()

    @property
    def outputs(self):
        """The :class:`TransferOutputs`."""
        return self.state.outputs

    @property
    def cancelled(self):
        """The Event that stops the run between steps (and inside the worker threads' loops)."""
        return self.state.cancelled

    @property
    def progress(self):
        """The run's progress, 0..1."""
        return self.state.progress

    # ----------------------------------------------------------------------------------- driving
    def steps(self, context):
        """Run every stage; yields after each unit of work (frames, threads polled). Sets :attr:`report`."""
        state = self.state
        state.cache_dir = transfer_cache_dir()
        state.n_stages = len(STAGES)
        for i, name in enumerate(STAGES):
            st = self.status[name]
            st.state = "running"
            self.stage = STAGE_LABELS[name]
            state.stage_index = i
            t0 = time.perf_counter()
            try:
                try:
                    yield from STAGE_FUNCTIONS[name](state, context, st)
                finally:  # a stage that fails or is cancelled leaves no local Ray cluster running
                    if state.cluster_session is not None:
                        state.cluster_session.close()
                        state.cluster_session = None
            except CancelledError:
                st.state = "pending"
                st.seconds += time.perf_counter() - t0
                self.stopped_at = name
                return
            except transfer_render.RenderJobWritten as done:  # --ray job: a farm renders the frames
                st.state = "pending"
                st.seconds += time.perf_counter() - t0
                st.summary = str(done)
                self.stopped_at = name
                self.render_job = done
                return
            except GeneratorExit:  # the UI closed the generator (Esc): not a failure
                st.state = "pending"
                st.seconds += time.perf_counter() - t0
                raise
            except BaseException:
                st.state = "failed"
                st.seconds += time.perf_counter() - t0
                raise
            st.seconds += time.perf_counter() - t0
            if st.state == "running":
                st.state = "done"
            state.progress = (i + 1) / len(STAGES)
            yield state.progress
            if state.cancelled.is_set():
                self.stopped_at = STAGES[i + 1] if i + 1 < len(STAGES) else None
                return
        report = self._make_report()
        if state.outputs.report is not None:
            if state.settings.quality:
                yield from transfer_page.write_report_media(state, report)
            else:
                for old in transfer_page.stale_media(state.outputs):
                    if state.outputs.overwrite:
                        old.unlink()
                    else:
                        note = f"{old.name} is from an earlier run (this one has --no-quality)"
                        report["warnings"].append(note)
            write_json(state.outputs.report, report)
        self.report = report
        if state.outputs.blend is not None:
            save_self_contained(
                context.scene, state.outputs.blend, state.footage, overwrite=state.outputs.overwrite
            )

    def interrupted_message(self):
        """One line after a cancelled run: where it stopped, what is cached, how to resume."""
        if self.stopped_at == "render":
            return f"interrupted; {len(self.state.frame_pngs)} frames cached, run again to resume"
        if self.stopped_at is None:
            return "interrupted after the last stage; run again to write the report"
        return (
            f"interrupted at '{STAGE_LABELS[self.stopped_at]}'; the finished stages are cached, run again "
            "to resume"
        )

    def run_blocking(self, context, progress=None):
        """Drain :meth:`steps` (batch); ``progress(job)`` after each step. Returns :attr:`report`."""
        for _ in self.steps(context):
            if progress is not None:
                progress(self)
        return self.report

    def _make_report(self):
        state = self.state
        outputs = state.outputs
        warnings = state.warnings + resolution_warnings(
            self.status["target"].numbers, state.track, state.render_numbers, state.footage.height
        )
        return transfer_report(
            source=state.source, targets=state.targets,
            outputs={"out": outputs.mp4, "blend": outputs.blend, "report": outputs.report},
            settings=state.settings, stages=self.status, total_s=time.perf_counter() - self._t0,
            fps=state.footage.fps, render=state.render_numbers, warnings=warnings,
        )  # fmt: skip


def stage_rows(job):
    """(label, state, seconds, summary) per stage, for the panel."""
    return [
        (STAGE_LABELS[n], job.status[n].state, job.status[n].seconds, job.status[n].summary) for n in STAGES
    ]


def store_limb_agreement(scene, report):
    """Keep a finished run's limb agreement and appearance on ``scene.doasido.transfer_result`` (the panel).

    -1 where it was not measured (quality off, or no frame compared).
    """
    res = scene.doasido.transfer_result
    limbs = report.get("limb_agreement") or {}

    def num(key):
        value = limbs.get(key)
        return -1.0 if value is None else float(value)

    res.limb_visible_deg = num("visible_median_deg")
    res.limb_occluded_deg = num("occluded_median_deg")
    res.limb_over_45_rate = num("frames_with_limb_over_45deg")
    res.limb_frames = int(limbs.get("frames_compared", -1))
    look = report.get("appearance") or {}
    lum = look.get("luminance_ratio_vs_source_actor") or {}
    chroma = look.get("chroma_delta_vs_target") or {}
    for attr, value in (
        ("luminance_torso", lum.get("torso")), ("luminance_legs", lum.get("legs")),
        ("chroma_torso", chroma.get("torso")), ("chroma_legs", chroma.get("legs")),
        ("blown_share", look.get("blown_share")), ("blown_share_target", look.get("blown_share_target")),
    ):  # fmt: skip
        setattr(res, attr, -1.0 if value is None else float(value))


__all__ = [
    "BLEND_MODES",
    "CONTACT_MODES",
    "STAGES",
    "STAGE_FUNCTIONS",
    "STAGE_LABELS",
    "DoAsIDoError",
    "StageStatus",
    "TransferJob",
    "TransferOutputs",
    "TransferSettings",
    "check_outputs",
    "stage_rows",
    "store_limb_agreement",
    "transfer_cache_dir",
]
