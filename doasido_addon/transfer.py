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

Caches live under ``solvers.body.assets.cache_dir()/transfer`` (the plates under ``.../plates``).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import bpy
import numpy as np

from ..solvers.errors import DoAsIDoError, FootageError, OutputError, SceneError, SolverInputError
from . import body
from .transfer_blend import (
    footage_dir_beside,
    link_or_copy,
    plate_dir_beside,
    save_self_contained,
    texture_path_beside,
)
from .transfer_keys import (
    SUPPORT_KEY,
    key_digest,
    levels_key,
    lighting_key,
    model_files_digest,
    scene_objects_key,
    stage_code_digest,
)

log = logging.getLogger(__name__)

#: Bump when a stage's cached output would differ for the same inputs.
CACHE_VERSION = 1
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
CONTACT_MODES = ("auto", "none", "scene")
BLEND_MODES = ("over", "poisson")
LPIPS_UNAVAILABLE = "unavailable: LPIPS needs learned network weights that no package ships"
#: Quantisation of a frame's target pose (radians) and root (metres) in its render key: changes below
#: these are invisible (0.006°, 0.1 mm), and a re-solve after moving one empty moves the other windows'
#: frames by less, so they keep their cached renders.
KEY_RAD = 1e-4
KEY_M = 1e-4
#: Gaussian sigma (frames) of the smoothing applied to the source trajectory before contact detection.
CONTACT_SMOOTH_FRAMES = 2.0
#: Margin around the footprint of a raised surface's shadow catcher, metres.
SUPPORT_MARGIN_M = 0.5
#: Output frames per target-video pixel below which the texture will look soft (warned about).
SOFT_TEXTURE_RATIO = 1.5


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
    from ..solvers.body.assets import cache_dir

    return cache_dir() / "transfer"


def _atomic(path, write):
    """Call ``write(tmp)`` on a temporary file beside ``path``, then move it onto ``path`` (0644)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _write_npz_atomically(path, **arrays):
    _atomic(path, lambda tmp: np.savez(tmp, **arrays))


def _load_npz(path):
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, KeyError):
        return None


def check_outputs(outputs: TransferOutputs, inputs=None):
    """Validate every output before any work: suffix, writable folder, no silent overwrite, no input.

    Args:
        outputs: the outputs.
        inputs: ``{label: path or [paths]}`` of the files the transfer reads; an output that is one of
            them is refused even with ``overwrite`` (it would destroy the input).

    Raises:
        OutputError: with the fix.
    """
    from .render import check_not_inputs, check_output

    files = {"--out": outputs.mp4, "--report": outputs.report, "--blend": outputs.blend}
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


def _check_pins_in_videos(pairs):
    """Every ``(video, pin)`` pin (None: no pin) inside its video, before any work (the size is probed).

    Raises:
        SolverInputError: a pin outside its video, naming both.
    """
    from ..solvers.io.video import probe_video
    from ..solvers.source.tracking import check_pin

    for video, pin in pairs:
        if pin is not None:
            check_pin(pin, *probe_video(video))


def render_size(width, height, render_height):
    """(w, h) of the output: ``render_height`` rows (at most the source's), the source aspect, even sizes."""
    h = min(int(render_height), int(height))
    h -= h % 2
    w = round(width * h / height / 2.0) * 2
    return max(w, 2), max(h, 2)


class CancelledError(Exception):
    """Raised inside the job when the user cancelled (not an error)."""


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

    Raises:
        FootageError, SolverInputError, OutputError: bad inputs, before anything changes.
    """

    def __init__(self, source, targets, settings=None, outputs=None, *, reuse_scene=False):
        from ..solvers.io.video import validate_video_path

        self.settings = settings or TransferSettings()
        self.settings.check()
        self.outputs = outputs or TransferOutputs()
        self.source = validate_video_path(source)
        self.targets = [validate_video_path(t) for t in targets]
        for t in self.targets:
            if t.resolve() == self.source.resolve():
                raise SolverInputError(
                    f"{t.name} is both the source and a target video: give a video of another person"
                )
        pins = self.settings.target_pins
        if pins is not None and len(pins) != len(self.targets):
            raise SolverInputError(
                f"{len(pins)} target person pins for {len(self.targets)} target videos: give one per video"
            )
        target_pins = pins if pins is not None else [None] * len(self.targets)
        _check_pins_in_videos(
            [(self.source, self.settings.source_pin), *zip(self.targets, target_pins, strict=True)]
        )
        s = self.settings
        contacts_file = None if s.contacts in CONTACT_MODES else Path(s.contacts)
        check_outputs(
            self.outputs,
            {"--source": self.source, "--target": self.targets, "--calibration": s.calibration,
             "--contacts": contacts_file},
        )  # fmt: skip
        self.reuse_scene = bool(reuse_scene)
        self.status = {name: StageStatus(name) for name in STAGES}
        self.stage = "starting"
        self.progress = 0.0
        self.cancelled = threading.Event()
        self.warnings: list[str] = []
        self.report: dict | None = None
        self.error: Exception | None = None
        self.stopped_at: str | None = None  # the stage a cancel stopped
        self._t0 = time.perf_counter()
        # set by the stages
        self.footage = None
        self.track = None
        self.source_arm = None
        self.target_arm = None
        self.run = None
        self.plate = None
        self.frame_pngs: list[Path] = []
        self.lighting = None
        self.levels: tuple = ()
        self.ground_shift_m = 0.0
        self._render_numbers: dict = {}
        self._hidden_for_render: list = []

    # ----------------------------------------------------------------------------------- driving
    def steps(self, context):
        """Run every stage; yields after each unit of work (frames, threads polled). Sets :attr:`report`."""
        stages = [
            ("import", self._import),
            ("estimate", self._estimate),
            ("target", self._target),
            ("contacts", self._contacts),
            ("retarget", self._retarget),
            ("plate", self._plate),
            ("render", self._render),
            ("encode", self._encode),
            ("quality", self._quality),
        ]
        for i, (name, fn) in enumerate(stages):
            st = self.status[name]
            st.state = "running"
            self.stage = STAGE_LABELS[name]
            t0 = time.perf_counter()
            try:
                yield from fn(context, st)
            except CancelledError:
                st.state = "pending"
                st.seconds += time.perf_counter() - t0
                self.stopped_at = name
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
            self.progress = (i + 1) / len(stages)
            yield self.progress
            if self.cancelled.is_set():
                self.stopped_at = stages[i + 1][0] if i + 1 < len(stages) else None
                return
        self.report = self._make_report()
        if self.outputs.report is not None:
            _write_json(self.outputs.report, self.report)
        if self.outputs.blend is not None:
            save_self_contained(
                context.scene, self.outputs.blend, self.footage, overwrite=self.outputs.overwrite
            )

    def interrupted_message(self):
        """One line after a cancelled run: where it stopped, what is cached, how to resume."""
        if self.stopped_at == "render":
            return f"interrupted; {len(self.frame_pngs)} frames cached, run again to resume"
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

    def _wait(self, fn, share=None):
        """Run ``fn()`` (no bpy) in a worker thread, yielding while it runs; returns its result."""
        box: dict = {}

        def work():
            try:
                box["value"] = fn()
            except BaseException as err:  # handed to the main thread
                box["error"] = err

        th = threading.Thread(target=work, name="doasido-transfer", daemon=True)
        th.start()
        while th.is_alive():
            th.join(0.05)
            if share is not None:
                self.progress = share()
            yield self.progress
        if "error" in box:
            raise box["error"]
        if self.cancelled.is_set():
            raise CancelledError()
        return box.get("value")

    def _check_cancel(self):
        if self.cancelled.is_set():
            raise CancelledError()

    # ----------------------------------------------------------------------------------- stages
    def _import(self, context, st):
        from ..solvers.io.video import FootageImport
        from .footage import setup_scene

        scene = context.scene
        job = FootageImport(self.source)
        it = job.steps()
        while True:
            try:
                next(it)
            except StopIteration:
                break
            self._check_cancel()
            yield self.progress
        info = job.result
        self.footage = info
        same = self.reuse_scene and scene.doasido.source_hash == info.hash and scene.doasido.source_camera
        if same:
            st.state = "cached"
        else:
            setup_scene(scene, info, focal_mm=self.settings.source_focal_mm)
            st.state = "cached" if info.cached else "done"
        self.warnings += list(info.warnings)
        st.numbers = {
            "frames": info.n_frames,
            "size": [info.width, info.height],
            "fps": round(info.fps, 3),
            "decoded_cached": bool(info.cached),
        }
        st.summary = (
            f"{info.path.name}: {info.n_frames} frames, {info.width}x{info.height}, {info.fps:.2f} fps"
        )

    def _source_key(self, ref):
        from ..solvers.io.cache_key import quantised
        from ..solvers.source.tracking import pin_tag

        return key_digest(
            "estimate", CACHE_VERSION, ref.hash, int(quantised(ref.focal_mm, 1e-4)), self.settings.pose_model,
            pin_tag(self.settings.source_pin), stage_code_digest("estimate"),
            model_files_digest(self.settings.pose_model),
        )  # fmt: skip

    def _estimate(self, context, st):
        from . import motion

        scene = context.scene
        ref = motion.FootageRef.from_scene(scene)
        key = self._source_key(ref)
        path = transfer_cache_dir() / "estimate" / f"{key[:40]}.npz"
        existing = bpy.data.objects.get("Source")
        if (
            self.reuse_scene
            and existing is not None
            and body.body_of(existing) is existing
            and (
                existing.get("doasido_estimate_key") == key
                or existing.get("doasido_footage_hash") == ref.hash
            )
        ):
            self.source_arm = existing
            self.track = yield from self._wait(lambda: self._pose_track(ref))
            self._ground(context)
            st.state = "cached"
            st.summary = existing.doasido.status
            st.numbers = self._source_numbers(ref, _load_npz(path))
            return
        rec = _load_npz(path)
        if rec is None:
            job = motion.SourceMotionJob(ref, body.get_model(context).shape_default, self.settings.pose_model,
                                         pin=self.settings.source_pin, fit_shape=True)  # fmt: skip
            job.cancelled = self.cancelled  # a cancel reaches the tracking loop, not only between steps
            yield from self._wait(
                lambda: _drain(job, self.cancelled), lambda: self._share("estimate", job.progress)
            )
            track, est = job.result
            rms = float(np.median([w.reprojection_rms_px for w in est.windows]))
            rec = {
                "shape": job.shape,
                "pose": est.pose,
                "trans": est.trans,
                "T_world_from_fit": est.T_world_from_fit,
                "T_world_from_cam": est.T_world_from_cam,
                "reprojection_rms_px": np.float64(rms),
                "jitter": np.array([est.jitter_before, est.jitter_after]),
                "height_m": np.float64(job.shape_estimate.height_m if job.shape_estimate else np.nan),
                "pose_s": np.float64(job.timings.get("pose_s", 0.0)),
                "fit_s": np.float64(job.timings.get("fit_s", 0.0)),
            }
            _write_npz_atomically(path, **rec)
            self.track = track
        else:
            st.state = "cached"
            self.track = yield from self._wait(lambda: self._pose_track(ref))
        n_tracked = int(np.sum(~self.track.lost))
        summary = (
            f"Source motion: {rec['pose'].shape[0]} frames, {n_tracked} tracked, height "
            f"{float(rec['height_m']):.2f} m (estimated), "
            f"reprojection {float(rec['reprojection_rms_px']):.1f} px"
        )
        arm = motion.apply_source_motion(
            context, rec["shape"], rec["pose"], rec["trans"], ref.fps, rec["T_world_from_fit"],
            rec["T_world_from_cam"], summary,
        )  # fmt: skip
        arm["doasido_estimate_key"] = key
        self.source_arm = arm
        self._ground(context)
        st.summary = summary
        st.numbers = self._source_numbers(ref, rec)
        lost = motion.lost_frame_ranges(self.track.lost)
        if lost:
            self.warnings.append(f"the source person was lost in frames {lost} (the motion is interpolated)")

    def _ground(self, context):
        """Find the surfaces the source stands on; put the lowest at z = 0 (Source body and camera moved)."""
        from mathutils import Matrix

        from ..solvers.body.kinematics import forward_kinematics
        from ..solvers.body.skeleton import PARENTS, joint_index
        from ..solvers.retarget.contacts import FOOT_JOINTS, support_levels
        from .mocap import animated_range
        from .retarget import read_motion

        arm = self.source_arm
        lo, hi = animated_range(arm)
        pose, trans = read_motion(arm, lo, hi)
        rest = body.get_model(context).rest(body.shape_of(arm))
        feet = [joint_index(n) for n in FOOT_JOINTS]
        fk = forward_kinematics(PARENTS, rest.joints, pose, trans)
        mw = np.array(arm.matrix_world)
        world = fk.joints[:, feet] @ mw[:3, :3].T + mw[:3, 3]  # (F, 4, 3) metres, Z up
        offsets = rest.joints[feet, 1] - rest.floor_offset
        fps = context.scene.render.fps / context.scene.render.fps_base
        levels = support_levels(world, fps, up="z", sole_offsets=offsets)
        dz = -levels[0].height
        if abs(dz) > 1e-4:
            shift = Matrix.Translation((0.0, 0.0, dz))
            arm.matrix_world = shift @ arm.matrix_world
            cam = context.scene.doasido.source_camera
            if cam is not None:
                cam.matrix_world = shift @ cam.matrix_world
            from dataclasses import replace

            levels = tuple(replace(lv, height=lv.height + dz) for lv in levels)
        self.levels = levels
        self.ground_shift_m = dz

    def _source_numbers(self, ref, rec):
        from ..solvers.source.tracking import describe_pin

        n = int(self.track.lost.shape[0])
        who = self.track.person_box()
        pin = self.settings.source_pin
        out = {
            "frames": n,
            "tracked_frames": int(np.sum(~self.track.lost)),
            "coverage": float(np.mean(~self.track.lost)),
            # who was followed: the box of the visible keypoints at the first tracked frame (from 1)
            "person_box": None if who is None else [round(v, 1) for v in who[1]],
            "person_box_frame": None if who is None else who[0] + 1,
            "person_pin": None if pin is None else describe_pin(pin),
        }
        if rec is not None:
            out.update(
                height_m=round(float(rec["height_m"]), 4),
                reprojection_rms_px=round(float(rec["reprojection_rms_px"]), 3),
                jitter_before_m_s2=round(float(rec["jitter"][0]), 4),
                jitter_after_m_s2=round(float(rec["jitter"][1]), 4),
            )
        return out

    def _pose_track(self, ref):
        from .motion import pose_track

        return pose_track(ref.frames_dir, ref.n_frames, ref.hash, ref.fps, self.settings.pose_model,
                          pin=self.settings.source_pin, cancelled=self.cancelled)  # fmt: skip

    def _share(self, name, frac):
        i = STAGES.index(name)
        return (i + min(max(float(frac), 0.0), 1.0)) / len(STAGES)

    def _target_key(self):
        s = self.settings
        from ..solvers.io.cache_key import file_digest, quantised
        from ..solvers.source.tracking import pin_tag

        calib = None if s.calibration is None else file_digest(s.calibration)
        pins = [pin_tag(p) for p in (s.target_pins or [None] * len(self.targets))]
        height = None if s.target_height_m is None else int(quantised(s.target_height_m, 1e-4))
        return key_digest(
            "target", CACHE_VERSION, [file_digest(v) for v in self.targets], height, calib,
            s.texture_size, s.pose_model, pins, stage_code_digest("target"), model_files_digest(s.pose_model),
        )  # fmt: skip

    def _target(self, context, st):
        from . import target as target_mod

        if not self.targets:
            arm = bpy.data.objects.get(target_mod.TARGET_NAME)
            if arm is None or body.body_of(arm) is not arm:
                raise SceneError(
                    "give a target video, or build the Target body first (Target › Build Target)"
                )
            self.target_arm = arm
            st.state = "skipped"
            st.summary = f"the scene's '{arm.name}' body ({arm.doasido.standing_height:.2f} m)"
            st.numbers = {"height_m": round(arm.doasido.standing_height, 4)}
            return
        key = self._target_key()
        folder = transfer_cache_dir() / "target" / key[:40]
        existing = bpy.data.objects.get(target_mod.TARGET_NAME)
        if self.reuse_scene and existing is not None and existing.get("doasido_target_key") == key:
            self.target_arm = existing
            st.state = "cached"
            st.summary = existing.doasido.status
            st.numbers = _read_json(folder / "target.json") or {}
            return
        rec = _read_json(folder / "target.json")
        tex_path = folder / "texture.png"
        if rec is None or not tex_path.is_file():
            s = self.settings
            job = target_mod.BuildTargetJob(
                self.targets, height_m=s.target_height_m, calibration=s.calibration,
                pose_model=s.pose_model, texture_size=s.texture_size, pins=s.target_pins,
            )  # fmt: skip
            job.cancelled = self.cancelled  # a cancel reaches the decoding and tracking loops
            yield from self._wait(
                lambda: _drain(job, self.cancelled), lambda: self._share("target", job.progress)
            )
            build = job.result
            rgb = target_mod.texture_image(build)
            fit = build.fit
            rec = {
                "shape": [float(v) for v in fit.shape],
                "height_m": round(float(fit.height_m), 4),
                "height_given_m": s.target_height_m,
                "height_source": fit.height_source,
                "silhouette_iou": [round(float(v.silhouette_iou), 4) for v in fit.views],
                "keypoint_rms_px": [round(float(v.keypoint_rms_px), 3) for v in fit.views],
                "frames_fitted": [len(v.frames) for v in fit.views],
                "texture_unseen_fraction": round(float(build.texture.unseen_fraction), 4),
                "face_fused": build.face is not None,
                "face_enhanced": build.face is not None and build.face_enhance,
                "person_height_px": [_person_height_px(t) for t in build.tracks],
                "video_size": [[int(f.width), int(f.height)] for f in build.footage],
                "videos_used": [str(f.path.name) for f in build.footage],
                "warnings": list(build.warnings),
                "timings_s": {k: round(float(v), 3) for k, v in build.timings.items()},
            }
            _write_texture(folder, rgb)
            _write_json(folder / "target.json", rec)
        else:
            st.state = "cached"
        import cv2

        bgr = cv2.imread(str(tex_path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise FootageError(f"the cached target texture {tex_path} is unreadable: delete {folder}")
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        summary = (
            f"Target: height {rec['height_m']:.3f} m, silhouette IoU {np.mean(rec['silhouette_iou']):.3f}, "
            f"texture {rgb.shape[0]}² ({100 * (1 - rec['texture_unseen_fraction']):.0f}% seen), "
            f"{len(rec.get('videos_used', self.targets))} of {len(self.targets)} video(s)"
        )
        tex_out = None
        if self.outputs.blend is not None:
            tex_out = texture_path_beside(self.outputs.blend)
        arm = target_mod.apply_target_body(context, np.asarray(rec["shape"]), rgb, tex_out, summary)
        arm["doasido_target_key"] = key
        self.target_arm = arm
        self.warnings += rec.get("warnings", [])
        st.summary = summary
        st.numbers = rec

    def _contacts(self, context, st):
        from . import retarget as rt

        mode = self.settings.contacts
        scene = context.scene
        tgt = self.target_arm
        existing = rt.contacts_of(scene, tgt)
        if mode == "scene" or (self.reuse_scene and existing and mode == "auto"):
            made = existing
            st.state = "cached" if existing else "done"
        elif mode == "none":
            rt.remove_contacts(existing)
            made = []
        elif mode == "auto":
            made = rt.detect_contacts(
                context, self.source_arm, tgt, mode=self.settings.foot_lock, levels=self.levels,
                smooth_frames=CONTACT_SMOOTH_FRAMES,
            )  # fmt: skip
        else:
            rt.remove_contacts(existing)
            made = rt.contacts_from_json(scene, tgt, mode)
        kinds: dict[str, int] = {}
        for ob in made:
            kinds[ob.doasido.contact.kind] = kinds.get(ob.doasido.contact.kind, 0) + 1
        st.numbers = {
            "contacts": len(made),
            "kinds": kinds,
            "mode": mode,
            "support_levels_m": [round(lv.height, 3) for lv in self.levels],
        }
        st.summary = (
            f"{len(made)} contacts ({', '.join(f'{v} {k.lower()}' for k, v in kinds.items()) or 'none'})"
        )
        yield self.progress

    def _retarget(self, context, st):
        from . import retarget as rt

        run = rt.retarget(
            context, self.source_arm, self.target_arm, grounding=self.settings.foot_lock == "grounding"
        )
        self.run = run
        res = run.result
        n = int(res.pose.shape[0])
        st.numbers = {
            "frames": n,
            "windows": len(res.windows),
            "solve_s": round(res.timings_s.total_s, 3),
            "scale": round(float(res.scale), 4),
        }
        worst = max((1000 * r.max_m for r in res.constraint_residuals), default=0.0)
        missed = rt.missed_contacts(run)
        self.warnings += missed
        st.numbers["contacts_missed"] = len(missed)
        st.summary = (
            f"{n} frames in {res.timings_s.total_s:.1f} s, {len(run.contacts)} contacts, worst {worst:.1f} mm"
            + (f", {len(missed)} NOT MET" if missed else "")
        )
        yield self.progress

    def _plate(self, context, st):
        from ..solvers.plate.build import PlateOptions, PlateSequenceJob, actor_masks

        info = self.footage
        # The plate at the render's size (the compositor then shows it pixel for pixel): a 4K clip
        # rendered at 240p builds a 240p plate, from frames and masks made at that size.
        size = render_size(info.width, info.height, self.settings.render_height)
        full = (info.width, info.height)
        silhouettes = self._source_silhouettes(context)
        masks = actor_masks(self.track.masks, size, extra=silhouettes, footage_size=full)
        job = PlateSequenceJob(info, masks, options=PlateOptions(keep_footage=True), size=size)

        def build():
            for step in job.steps():
                self._plate_frac = getattr(step, "fraction", 0.0)
                if self.cancelled.is_set():
                    return None
            return job.result

        self._plate_frac = 0.0
        seq = yield from self._wait(build, lambda: self._share("plate", self._plate_frac))
        self.plate = seq
        self.warnings += list(seq.warnings)
        st.state = "cached" if seq.cached else "done"
        st.numbers = {
            "seen_fraction": round(seq.seen_fraction, 5),
            "inpainted_fraction": round(seq.inpainted_fraction, 5),
            "size": list(size),
            "camera": seq.camera,
            "cache": str(seq.frames_dir),
        }
        static = seq.camera is None or not seq.camera.get("moving", False)
        st.summary = (
            f"plate: {100 * seq.seen_fraction:.1f}% seen, {100 * seq.inpainted_fraction:.2f}% inpainted, "
            f"camera {'static' if static else 'MOVING (the plate will smear)'}"
        )

    def _source_silhouettes(self, context):
        """(F, H, W) lazy masks of the Source body projected into the plate (OpenCV camera).

        (W, H) is the plate's size, the render's (:func:`render_size`); the silhouettes are rendered at
        a quarter of the footage's size, or at the plate's when that is smaller.
        """
        from ..solvers.io.video import K_from_focal
        from ..solvers.plate.build import BodySilhouettes
        from .mocap import animated_range
        from .retarget import read_motion

        info = self.footage
        arm = self.source_arm
        lo, hi = animated_range(arm)
        pose, trans = read_motion(arm, lo, hi)
        model = body.get_model(context)
        rest = model.rest(body.shape_of(arm))
        cam = context.scene.doasido.source_camera
        t_world_from_cam = np.array(cam.matrix_world) @ np.diag([1.0, -1.0, -1.0, 1.0])
        t_cam_from_fit = np.linalg.inv(t_world_from_cam) @ np.array(arm.matrix_world)
        k = K_from_focal(info.width, info.height, context.scene.doasido.source_focal_mm)
        w, h = render_size(info.width, info.height, self.settings.render_height)
        scale = 0.25
        if (w, h) != (info.width, info.height):
            k = np.diag([w / info.width, h / info.height, 1.0]) @ k  # the footage stretched to (w, h)
            scale = min(1.0, 0.25 * max(info.width, info.height) / max(w, h))
        frames = np.clip(np.arange(info.n_frames) + 1 - lo, 0, pose.shape[0] - 1)
        return BodySilhouettes(
            model, rest, pose[frames], trans[frames], t_cam_from_fit, k, (w, h), scale=scale
        )

    # ----------------------------------------------------------------------------------- render
    def _render_setup(self, context):
        import cv2

        from . import composite
        from .mocap import animated_range

        scene = context.scene
        info = self.footage
        w, h = render_size(info.width, info.height, self.settings.render_height)
        composite.setup_render(
            scene, resolution=(w, h), samples=self.settings.samples, denoise=self.settings.denoise
        )
        mid = self.plate.first_frame.with_name(
            self.plate.first_frame.name.replace("000001", f"{info.n_frames // 2 + 1:06d}")
        )
        bgr = cv2.imread(str(mid if mid.is_file() else self.plate.first_frame), cv2.IMREAD_COLOR)
        if bgr is None:
            raise FootageError(f"the plate frame {mid} is unreadable: delete {self.plate.frames_dir}")
        est = composite.estimate_lighting(bgr[..., ::-1])
        self.lighting = est
        floor = composite.add_shadow_catcher(scene)
        raised = _support_catchers(scene, self.levels[1:])
        lo = animated_range(self.source_arm)[0]
        for ob, lv in zip([floor, *raised], self.levels, strict=True):
            _key_visibility(ob, lv.frames, lo)
        composite.apply_lighting(scene, est)
        composite.build_compositor(scene, self.plate.first_frame, self.plate.n_frames, lighting=est)
        for ob in (self.source_arm, self.source_arm.doasido.mesh):
            if ob is not None:
                ob.hide_render = True
        for ob in scene.objects:
            if ob.type == "EMPTY" and ob.doasido.role == "CONTACT":
                ob.hide_render = True
        self._hidden_for_render = self._hide_other_bodies(scene)
        return w, h

    def _hide_other_bodies(self, scene):
        """Hide every doasido body but the Target (and the Source) for the render, with a warning.

        Returns:
            The objects hidden, to show again after the render. The scene's own objects, which the
            artist placed on purpose, keep rendering.
        """
        keep = {self.target_arm, self.source_arm}
        hidden, names = [], []
        for ob in scene.objects:
            arm = body.body_of(ob)
            if arm is None or arm in keep or ob.hide_render:
                continue
            hidden.append(ob)
            ob.hide_render = True
            if arm.name not in names:
                names.append(arm.name)
        for name in names:
            self.warnings.append(
                f"the body '{name}' was hidden for the render: only the Target renders (delete it, or "
                "make it the Target, if it should be in the shot)"
            )
        return hidden

    def _frame_keys(self, context, frames):
        """Per scene frame: a digest of everything that changes its picture."""
        from ..solvers.io.cache_key import quantised

        scene = context.scene
        tgt = self.target_arm
        mesh = tgt.doasido.mesh
        img = None
        for slot in mesh.material_slots:
            if slot.material and slot.material.node_tree is not None:
                for n in slot.material.node_tree.nodes:
                    if n.bl_idname == "ShaderNodeTexImage" and n.image is not None:
                        img = n.image
        tex = "none"
        if img is not None:
            px = np.empty(img.size[0] * img.size[1] * 4, np.float32)
            img.pixels.foreach_get(px)
            tex = key_digest(px)
        cam = scene.camera
        est = self.lighting
        levels = self.levels
        glob = key_digest(
            "render", CACHE_VERSION, self.settings.tag(), self.plate.key, tex,
            quantised(body.shape_of(tgt), 1e-6),
            quantised(np.array(tgt.matrix_world), 1e-6), quantised(np.array(cam.matrix_world), 1e-6),
            quantised([cam.data.lens, cam.data.sensor_width, cam.data.shift_x, cam.data.shift_y], 1e-6),
            cam.data.sensor_fit, lighting_key(est), scene.render.resolution_x, scene.render.resolution_y,
            levels_key(levels), scene_objects_key(scene), stage_code_digest("render"), bpy.app.version_string,
        )  # fmt: skip
        res = self.run.result
        lo = self.run_lo
        keys = {}
        for f in frames:
            i = min(max(f - lo, 0), res.pose.shape[0] - 1)
            keys[f] = key_digest(glob, quantised(res.pose[i], KEY_RAD), quantised(res.trans[i], KEY_M))[:24]
        return glob[:24], keys

    def _render(self, context, st):
        from . import composite
        from .mocap import animated_range

        scene = context.scene
        w, h = self._render_setup(context)
        self.run_lo = animated_range(self.target_arm)[0]
        n = (
            self.footage.n_frames
            if self.settings.frames is None
            else min(self.footage.n_frames, self.settings.frames)
        )
        scene.frame_start, scene.frame_end = 1, n
        frames = list(range(1, n + 1))
        glob, keys = self._frame_keys(context, frames)
        folder = transfer_cache_dir() / "render" / glob
        folder.mkdir(parents=True, exist_ok=True)
        mesh = self.target_arm.doasido.mesh
        settings = scene.render.image_settings
        saved = (scene.render.filepath, settings.media_type, settings.file_format, settings.color_mode)
        settings.media_type = "IMAGE"
        settings.file_format = "PNG"
        settings.color_mode = "RGB"
        settings.color_depth = "8"
        fg_node = None
        if self.settings.blend == "poisson":
            fg_node = _add_foreground_output(scene, folder)
        self.frame_pngs = []
        rendered, reused, seconds, borders = 0, 0, 0.0, []
        keep = scene.frame_current
        try:
            for f in frames:
                self._check_cancel()
                path = folder / f"frame_{f:05d}_{keys[f]}.png"
                fg = folder / f"fg_{f:05d}_{keys[f]}.png"
                if path.is_file() and (fg_node is None or fg.is_file()):
                    reused += 1
                    self.frame_pngs.append(path)
                    continue
                t0 = time.perf_counter()
                scene.frame_set(f)
                border = composite.fit_render_border(scene, [mesh], frames=[f], floor_z=self._floor_at(f))
                borders.append(1.0 if border is None else border.fraction)
                _render_still(scene, path, fg_node, fg, f)
                seconds += time.perf_counter() - t0
                rendered += 1
                self.frame_pngs.append(path)
                self.progress = self._share("render", len(self.frame_pngs) / n)
                yield self.progress
        finally:
            for ob in self._hidden_for_render:  # the artist's other bodies as they were
                ob.hide_render = False
            if fg_node is not None:
                fg_node.id_data.nodes.remove(fg_node)
            scene.render.filepath = saved[0]
            settings.media_type, settings.file_format = saved[1], saved[2]
            try:
                settings.color_mode = saved[3]
            except TypeError:
                pass
            scene.frame_set(keep)
        if self.settings.blend == "poisson":
            yield from self._poisson(folder, frames, keys)
        if reused == n:
            st.state = "cached"
        self._render_numbers = {
            "resolution": [w, h],
            "frames": n,
            "frames_rendered": rendered,
            "frames_from_cache": reused,
            "s_per_frame": round(seconds / rendered, 3) if rendered else None,
            "render_border_fraction_mean": round(float(np.mean(borders)), 4) if borders else None,
            "samples": self.settings.samples,
            "denoise": self.settings.denoise,
            "blend": self.settings.blend,
            "cache": str(folder),
        }
        st.numbers = dict(self._render_numbers)
        per = f", {seconds / rendered:.2f} s/frame" if rendered else ""
        st.summary = f"{w}x{h}: {rendered} frames rendered, {reused} from the cache{per}"

    def _floor_at(self, frame):
        """Height of the surface the person stands on at a scene frame (its catcher takes the shadow)."""
        i = frame - self.run_lo
        for lv in self.levels:
            if 0 <= i < lv.frames.shape[0] and lv.frames[i]:
                return float(lv.height)
        return 0.0

    def _poisson(self, folder, frames, keys):
        import cv2

        from . import composite

        out = []
        for f, path in zip(frames, self.frame_pngs, strict=True):
            p_path = folder / f"poisson_{f:05d}_{keys[f]}.png"
            if not p_path.is_file():
                comp = cv2.imread(str(path), cv2.IMREAD_COLOR)
                fg = cv2.imread(str(folder / f"fg_{f:05d}_{keys[f]}.png"), cv2.IMREAD_UNCHANGED)
                if comp is None or fg is None or fg.ndim != 3 or fg.shape[2] != 4:
                    raise FootageError(f"the rendered frame {path} is unreadable: delete {folder}")
                blended = composite.poisson_blend(comp, cv2.cvtColor(fg, cv2.COLOR_BGRA2RGBA))
                _imwrite_atomically(p_path, blended)
            out.append(p_path)
            self._check_cancel()
            yield self.progress
        self.frame_pngs = out

    def _encode(self, context, st):
        fps = self.footage.fps
        if self.outputs.mp4 is not None:
            encode_mp4(self.frame_pngs, fps, self.outputs.mp4, overwrite=self.outputs.overwrite)
            st.numbers["mp4"] = str(Path(self.outputs.mp4).resolve())
        if self.outputs.png_dir is not None:
            out = Path(self.outputs.png_dir)
            out.mkdir(parents=True, exist_ok=True)
            for i, src in enumerate(self.frame_pngs, start=1):
                link_or_copy(src, out / f"frame_{i:04d}.png")
            st.numbers["png_dir"] = str(out.resolve())
        if not st.numbers:
            st.state = "skipped"
        st.summary = ", ".join(f"{k} {v}" for k, v in st.numbers.items()) or "no video asked for"
        yield self.progress

    def _quality(self, context, st):
        if not self.settings.quality:
            st.state = "skipped"
            st.summary = "off"
            return
        numbers = yield from self._wait(self._quality_numbers, lambda: self._share("quality", self._q_frac))
        numbers.update(self._motion_numbers(context))
        st.numbers = numbers
        if numbers["limb_agreement_note"]:
            self.warnings.append(
                f"limb agreement: no frame compared, {numbers['limb_agreement_note']} of the output (where "
                "the source person first stands)"
            )
        st.summary = (
            f"SSIM consecutive {numbers['ssim_consecutive_mean']:.3f} "
            f"(min {numbers['ssim_consecutive_min']:.3f}), "
            f"missed detections {100 * numbers['missed_detection_rate']:.1f}%, "
            f"{_limbs_summary(numbers['limb_agreement'])}, "
            f"foot skate {numbers['foot_skate_mm_per_frame']:.2f} mm/frame"
        )

    _q_frac = 0.0

    def _quality_numbers(self):
        import cv2

        from ..solvers.quality.measures import (
            limb_agreement,
            output_pose_pass,
            rescale_pixels,
            ssim_consecutive,
        )
        from ..solvers.source.blazepose import BlazePose
        from ..solvers.source.tracking import Pin, describe_pin

        def frames():
            for p in self.frame_pngs:
                img = cv2.imread(str(p), cv2.IMREAD_COLOR)
                if img is None:
                    raise FootageError(f"output frame {p} is unreadable")
                yield img

        ssim = ssim_consecutive(frames())
        model = BlazePose.from_models(self.settings.pose_model)

        def progress(frac):
            self._q_frac = frac

        # One BlazePose pass over the output: each frame on its own (missed detections), and the person
        # at the source person's place followed through the clip (limb agreement).
        track = self.track
        n = len(self.frame_pngs)
        out_size = ssim.size  # the output frames' (width, height): SSIM ran at full size
        who = track.person_box()
        if who is None:
            raise SceneError("the source track has no observed frame: run Estimate Motion again")
        frame, box = who  # the first observed source frame, the box of its visible keypoints
        box = rescale_pixels(np.reshape(box, (2, 2)), track.image_size, out_size).ravel()
        pin = Pin(frame, box=tuple(float(v) for v in box))
        poses = output_pose_pass(
            frames(), model, pin, fps=track.fps, total=n, progress=progress, cancelled=self.cancelled
        )
        if poses is None:
            raise CancelledError()
        missed = poses.missed
        limbs = limb_agreement(
            track.keypoints_2d[:n], track.visibility[:n], ~track.lost[:n],
            rescale_pixels(poses.keypoints, out_size, track.image_size), poses.found,
        )  # fmt: skip
        return {
            "ssim_consecutive_mean": round(float(ssim.mean), 5),
            "ssim_consecutive_min": round(float(ssim.min), 5),
            "ssim_consecutive_argmin_frame": int(ssim.argmin) + 1,
            "missed_detection_rate": round(float(missed.missed_detection_rate), 5),
            "frames_without_person": int(missed.frames_without_person),
            "no_person_rate": round(float(missed.no_person_rate), 5),
            "mean_missing_keypoints": round(float(missed.mean_missing_keypoints), 3),
            "limb_agreement": limbs.as_report(),
            "limb_agreement_pin": describe_pin(pin),
            "limb_agreement_note": poses.note,
            "output_pose_runs": {
                "detector": poses.detector_runs,
                "landmark": poses.landmark_runs,
                "reused": poses.reused_runs,
            },
        }

    def _motion_numbers(self, context):
        from ..solvers.body.kinematics import forward_kinematics
        from ..solvers.body.skeleton import JOINT_NAMES, PARENTS
        from ..solvers.quality.measures import foot_skate

        res = self.run.result
        model = body.get_model(context)
        rest = model.rest(body.shape_of(self.target_arm)).joints
        fk = forward_kinematics(PARENTS, rest, res.pose, res.trans)
        mw = np.array(self.target_arm.matrix_world)
        world = fk.joints @ mw[:3, :3].T + mw[:3, 3]  # (F, 24, 3) metres, Z up
        contact = np.zeros(world.shape[:2], dtype=bool)
        lo = self.run_lo
        residuals = []
        for ob, r in zip(self.run.contacts, res.constraint_residuals, strict=True):
            c = ob.doasido.contact
            j = JOINT_NAMES.index(c.joint)
            if c.kind in ("FIXED", "FLOOR"):
                contact[max(c.frame_start - lo, 0) : max(c.frame_end - lo + 1, 0), j] = True
            residuals.append(
                {
                    "name": ob.name,
                    "joint": c.joint,
                    "kind": c.kind,
                    "frames": [c.frame_start, c.frame_end],
                    "mean_mm": round(1000 * r.mean_m, 3),
                    "max_mm": round(1000 * r.max_m, 3),
                }
            )
        skate = foot_skate(world, contact, up_axis="z")
        return {
            "constraint_residuals": residuals,
            "contact_residual_mean_mm": round(float(np.mean([r["mean_mm"] for r in residuals])), 3)
            if residuals
            else None,
            "contact_residual_max_mm": max((r["max_mm"] for r in residuals), default=None),
            "foot_skate_mm_per_frame": round(float(skate.mean_mm_per_frame), 4),
        }

    # ----------------------------------------------------------------------------------- report
    def _make_report(self):
        s = self.settings
        st = self.status
        q = st["quality"].numbers
        src = st["estimate"].numbers
        timings = {name: round(st[name].seconds, 3) for name in STAGES}
        timings["total"] = round(time.perf_counter() - self._t0, 3)
        warnings = list(dict.fromkeys(self.warnings + self._resolution_warnings()))
        report = {
            "command": "transfer",
            "source": str(self.source.resolve()),
            "targets": [str(t.resolve()) for t in self.targets],
            "out": None if self.outputs.mp4 is None else str(Path(self.outputs.mp4).resolve()),
            "blend": None if self.outputs.blend is None else str(Path(self.outputs.blend).resolve()),
            "report": None if self.outputs.report is None else str(Path(self.outputs.report).resolve()),
            "frames": self._render_numbers.get("frames"),
            "fps": round(self.footage.fps, 3),
            "resolution": self._render_numbers.get("resolution"),
            "settings": {
                "target_height_m": s.target_height_m,
                "contacts": str(s.contacts),
                "foot_lock": s.foot_lock,
                "samples": s.samples,
                "denoise": s.denoise,
                "blend": s.blend,
                "pose_model": s.pose_model,
            },
            "timings_s": timings,
            "render_s_per_frame": self._render_numbers.get("s_per_frame"),
            "stages": {
                name: {
                    "state": st[name].state,
                    "seconds": round(st[name].seconds, 3),
                    "summary": st[name].summary,
                }
                for name in STAGES
            },
            "ssim_consecutive_mean": q.get("ssim_consecutive_mean"),
            "ssim_consecutive_min": q.get("ssim_consecutive_min"),
            "missed_detection_rate": q.get("missed_detection_rate"),
            "frames_without_person": q.get("frames_without_person"),
            "mean_missing_keypoints": q.get("mean_missing_keypoints"),
            "limb_agreement": q.get("limb_agreement"),
            "lpips": LPIPS_UNAVAILABLE,
            "constraint_residuals": q.get("constraint_residuals"),
            "contact_residual_mean_mm": q.get("contact_residual_mean_mm"),
            "contact_residual_max_mm": q.get("contact_residual_max_mm"),
            "foot_skate_mm_per_frame": q.get("foot_skate_mm_per_frame"),
            "coverage": round(src.get("coverage", float("nan")), 5) if src else None,
            "source_motion": src,
            "target": st["target"].numbers,
            "retarget": st["retarget"].numbers,
            "plate": st["plate"].numbers,
            "render": self._render_numbers,
            "warnings": warnings,
        }
        return report

    def _resolution_warnings(self):
        """A warning when the target was filmed much smaller than it appears in the output."""
        rec = self.status["target"].numbers
        heights = [h for h in rec.get("person_height_px", []) if h]
        if not heights or self.track is None or not self._render_numbers:
            return []
        src_px = _person_height_px(self.track)
        if not src_px:
            return []
        h = self._render_numbers["resolution"][1]
        out_px = src_px * h / self.footage.height
        ratio = out_px / max(heights)
        if ratio > SOFT_TEXTURE_RATIO:
            return [
                f"the target is {max(heights):.0f} px tall in its video but {out_px:.0f} px in the output: "
                "its "
                "texture will look soft (film the target closer or at a higher resolution)"
            ]
        return []


# --------------------------------------------------------------------------------------------------
# helpers


def _drain(job, cancelled):
    for _ in job.steps():
        if cancelled.is_set():
            return None
    if job.result is None and not cancelled.is_set():
        raise SceneError(f"{type(job).__name__} stopped without a result")
    return job.result


def _limbs_summary(limbs):
    """The limb agreement (``LimbAgreement.as_report()``) in a few words, for the quality summary."""
    if not limbs["frames_compared"]:
        return "limb agreement: no frame compared"

    def deg(value):
        return "–" if value is None else f"{value:.1f}°"

    return (
        f"limbs off {deg(limbs['visible_median_deg'])} visible / {deg(limbs['occluded_median_deg'])} "
        f"occluded, {100 * limbs['frames_with_limb_over_45deg']:.1f}% of frames with one > 45°"
    )


def store_limb_agreement(scene, report):
    """Keep a finished run's limb agreement on ``scene.doasido.transfer_result`` for the Transfer panel.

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


def _person_height_px(track):
    """Median over tracked frames of the keypoints' vertical extent, image pixels (0 if never tracked)."""
    from ..solvers.target.checks import person_height_px

    return round(person_height_px(track.keypoints_2d, track.visibility, ~np.asarray(track.lost)), 1)


def _write_json(path, data):
    _atomic(path, lambda tmp: Path(tmp).write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8"))


def _read_json(path):
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _imwrite_atomically(path, img):
    import cv2

    def write(tmp):
        if not cv2.imwrite(str(tmp), img):
            raise OutputError(f"cannot write {path}: is the disk full?")

    _atomic(path, write)


def _write_texture(folder, rgb):
    import cv2

    Path(folder).mkdir(parents=True, exist_ok=True)
    _imwrite_atomically(Path(folder) / "texture.png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def _support_catchers(scene, levels):
    """Shadow catchers on the raised surfaces the source stood on (a box top), over their footprints.

    The ground (z = 0) has composite's full floor; each raised level gets a quad at its height covering
    the feet's footprint there grown by :data:`SUPPORT_MARGIN_M`. Earlier ones are replaced.
    """
    for ob in [o for o in bpy.data.objects if o.get(SUPPORT_KEY)]:
        me = ob.data
        bpy.data.objects.remove(ob)
        if me is not None and me.users == 0:
            bpy.data.meshes.remove(me)
    floor = next((o for o in scene.objects if o.get("doasido_composite") == "floor"), None)
    made = []
    for i, lv in enumerate(levels):
        (x0, y0), (x1, y1) = lv.lo - SUPPORT_MARGIN_M, lv.hi + SUPPORT_MARGIN_M
        me = bpy.data.meshes.new(f"doasido support {i + 1}")
        me.from_pydata([(x0, y0, 0.0), (x1, y0, 0.0), (x1, y1, 0.0), (x0, y1, 0.0)], [], [(0, 1, 2, 3)])
        if floor is not None and floor.data.materials:
            me.materials.append(floor.data.materials[0])
        ob = bpy.data.objects.new(f"doasido support {i + 1}", me)
        ob[SUPPORT_KEY] = i + 1
        ob.location = (0.0, 0.0, lv.height)
        ob.is_shadow_catcher = True
        scene.collection.objects.link(ob)
        made.append(ob)
    return made


def _key_visibility(ob, frames, first_frame, pad=2):
    """Key ``ob.hide_render`` so it renders only on ``frames`` (grown by ``pad``).

    A surface's shadow catcher then catches shadows only while the person stands on that surface (a
    body on a box casts none on the ground far behind it, which the box would hide in reality).

    Args:
        ob: the catcher object.
        frames: (F,) bool, motion frames on the surface (frame 0 = scene frame ``first_frame``).
        first_frame: the scene frame of motion frame 0.
        pad: frames of overlap at each change.
    """
    from scipy.ndimage import binary_dilation

    on = (
        binary_dilation(np.asarray(frames, dtype=bool), iterations=pad)
        if pad > 0
        else np.asarray(frames, bool)
    )
    if ob.animation_data is not None:
        ob.animation_data_clear()
    ob.hide_render = False
    if on.all():
        return
    prev = None
    for i, v in enumerate(on):
        if v != prev:
            ob.hide_render = not bool(v)
            ob.keyframe_insert("hide_render", frame=first_frame + i)
            prev = v


def _add_foreground_output(scene, folder):
    """A File Output node writing the graded character (straight RGBA) beside the composite."""
    from . import composite

    tree = scene.compositing_node_group
    node = tree.nodes.get("Exposure trim")
    if node is None:
        raise SceneError("the compositor has no 'Exposure trim' node: run build_compositor again")
    fo = tree.nodes.new("CompositorNodeOutputFile")
    fo.name = fo.label = "doasido foreground"
    fo.directory = str(Path(folder) / ".fg") + os.sep
    fo.file_name = "fg_"
    fo.format.media_type = "IMAGE"
    fo.format.file_format = "PNG"
    fo.format.color_mode = "RGBA"
    fo.format.color_depth = "8"
    fo.file_output_items.new("RGBA", "")
    tree.links.new(node.outputs["Image"], fo.inputs[0])
    del composite
    return fo


def _render_still(scene, path, fg_node, fg_path, frame):
    """Render the current frame through the compositor to ``path`` (and the foreground), atomically."""
    from .render import write_atomically

    def write(tmp):
        scene.render.filepath = str(tmp)
        return bpy.ops.render.render(write_still=True, scene=scene.name)

    fg_dir = None if fg_node is None else Path(fg_node.directory)
    if fg_dir is not None:  # a still render's File Output writes "fg_.png" (no frame number): one at a time
        shutil.rmtree(fg_dir, ignore_errors=True)
    write_atomically(path, write)
    if fg_dir is not None:
        made = sorted(fg_dir.glob("*.png")) if fg_dir.is_dir() else []
        if len(made) != 1:
            raise OutputError(f"Blender wrote no foreground layer for frame {frame}")
        os.replace(made[0], fg_path)


def encode_mp4(pngs, fps, out_mp4, *, overwrite=False, crf="HIGH", preset="GOOD"):
    """Encode a PNG sequence to H.264 MP4 with Blender's FFmpeg (a temporary sequencer scene), atomically.

    Args:
        pngs: the frames in order (same size, even width and height).
        fps: frames per second.
        out_mp4: the .mp4 path.
        overwrite: replace an existing file.
        crf: ``ffmpeg.constant_rate_factor`` ("HIGH", "MEDIUM", ...).
        preset: ``ffmpeg.ffmpeg_preset`` ("GOOD", "BEST", "REALTIME").

    Returns:
        The path written.

    Raises:
        OutputError: the file exists (without ``overwrite``), or FFmpeg wrote nothing.
        SolverInputError: no frames, or an odd size.
    """
    import cv2

    from ..solvers.io.video import blender_fps
    from . import composite
    from .render import check_output

    out = check_output(out_mp4, overwrite=overwrite, suffixes=(".mp4",))
    pngs = [Path(p) for p in pngs]
    if not pngs:
        raise SolverInputError("no frames to encode")
    first = cv2.imread(str(pngs[0]), cv2.IMREAD_UNCHANGED)
    if first is None:
        raise FootageError(f"frame {pngs[0]} is unreadable")
    h, w = first.shape[:2]
    if w % 2 or h % 2:
        raise SolverInputError(f"H.264 needs an even width and height, the frames are {w}x{h}")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.stem}.", suffix=".part", dir=out.parent))
    try:
        link = tmp / "frames"
        link.mkdir()
        for i, p in enumerate(pngs, start=1):  # the sequencer wants one folder of names
            os.symlink(p.resolve(), link / f"f_{i:06d}.png")
        composite.encode_png_sequence(
            sorted(link.iterdir()), tmp / "video_", size=(w, h), fps=blender_fps(fps), crf=crf, preset=preset
        )
        made = sorted(tmp.glob("*.mp4"))
        if len(made) != 1:
            raise OutputError(f"Blender wrote no video for {out}")
        os.replace(made[0], out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def stage_rows(job):
    """(label, state, seconds, summary) per stage, for the panel."""
    return [
        (STAGE_LABELS[n], job.status[n].state, job.status[n].seconds, job.status[n].summary) for n in STAGES
    ]


__all__ = [
    "BLEND_MODES",
    "CONTACT_MODES",
    "STAGES",
    "DoAsIDoError",
    "TransferJob",
    "TransferOutputs",
    "TransferSettings",
    "encode_mp4",
    "render_size",
]
