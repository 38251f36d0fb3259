"""Build the target character from video(s) of the person: shape, texture, face (paper §3.3).

:class:`BuildTargetJob` does the numerical work without bpy (so it can run in a worker thread): decode
each video into the footage cache, track the person (BlazePose, by identity), fit one body shape to the
keypoints and silhouettes of all views (``solvers.target.shape``), bake the texture on MakeHuman's UV
layout from the fitted, posed meshes (``solvers.target.texture``) and fuse the face region.
:func:`apply_target`
then builds the Blender side on the main thread: a "Target" body with that shape and an image texture.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...solvers.errors import Cancelled, DoAsIDoError, TrackingError
from . import body
from .motion import pose_track, read_frames, run_steps_in_thread

TARGET_NAME = "Target"
#: The status line's note on where an estimated height came from (``TargetFit.height_source``).
HEIGHT_NOTES = {
    "world_landmarks": " (BlazePose's estimate from one camera: enter the height if you know it)",
    "unmeasured": " (a guess: enter the height)",
}


@dataclass
class TargetBuild:
    """What :class:`BuildTargetJob` produced.

    Attributes:
        fit: solvers.target.data.TargetFit.
        texture: solvers.target.texture.TextureResult (the body texture, face fused in).
        face: the face fusion result (before / after enhancement), or None.
        footage: the decoded videos (solvers.io.video.FootageInfo), one per view.
        tracks: their pose tracks.
        warnings: one-line messages for the user (unseen area filled, short clip, frames or views left
            out by the input checks…).
        timings: seconds per stage.
        face_enhance: the enhanced face was asked for.
        checks: solvers.target.checks.InputCheck: per view the person's height, masks and identity,
            and which views and frames were used (``footage`` and ``tracks`` hold the used views only).
    """

    fit: object
    texture: object
    face: object
    footage: list
    tracks: list
    warnings: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    face_enhance: bool = False
    checks: object = None

    @property
    def unseen_fraction(self):
        """Fraction of the body's texels no frame saw (filled by mirroring and inpainting), [0, 1]."""
        return float(self.texture.unseen_fraction)


class BuildTargetJob:
    """Decode → track → fit the shape → bake the texture, as steps (no bpy).

    Args:
        videos: one or more video files of the target person (several views or clips).
        height_m: the person's standing height if known (metres), else None (estimated).
        focal_mm: 35 mm-equivalent focal length of uncalibrated videos (the import default).
        calibration: a Qualisys .qca calibration whose cameras match the videos in order (synchronised
            views), or None.
        pose_model: BlazePose variant.
        texture_size: texture side, texels (1024 or 2048).
        face_model: optional user ONNX image-restoration model for the face (see README), or None.
        face_enhance: also sharpen the fused face (edge-preserving detail enhancement). Off by default: on
            the bench it lowers the face SSIM (BENCHMARKS.md); the registered multi-frame fusion is kept.
        offsets: also fit free-form vertex offsets along the normals to the silhouettes (loose clothing,
            hair; ``TargetSettings.offsets``, ``solvers.target.offsets``). Off by default; the texture is
            then baked on, and the body built with, the offset mesh.
        pins: the person to follow in each video (``solvers.source.tracking.Pin``: a point or a box, image
            pixels, at a frame from 0; None in a video follows the most persistent large person), one
            per video, or None for all.
    """

    def __init__(self, videos, *, height_m=None, focal_mm=28.0, calibration=None, pose_model="full",
                 texture_size=1024, face_model=None, face_enhance=False, offsets=False,
                 pins=None):  # fmt: skip
        from ...solvers.errors import SolverInputError
        from ...solvers.io.video import validate_video_path

        self.videos = [validate_video_path(v) for v in videos]
        if not self.videos:
            raise SolverInputError("give at least one video of the target person")
        if height_m is not None and not 0.5 <= float(height_m) <= 2.6:
            raise SolverInputError(f"height {height_m} m is not a human standing height (0.5-2.6 m)")
        if texture_size not in (512, 1024, 2048):
            raise SolverInputError(f"texture size {texture_size}: use 1024 (default) or 2048")
        self.height_m = None if height_m is None else float(height_m)
        self.focal_mm = float(focal_mm)
        self.calibration = None if calibration is None else Path(calibration)
        if self.calibration is not None and not self.calibration.is_file():
            raise SolverInputError(f"calibration {self.calibration} does not exist (a Qualisys .qca file)")
        self.pose_model = pose_model
        self.texture_size = int(texture_size)
        self.face_model = None if face_model is None else Path(face_model)
        self.face_enhance = bool(face_enhance)
        self.offsets = bool(offsets)
        if self.face_model is not None and not self.face_model.is_file():
            raise SolverInputError(
                f"face model {self.face_model} does not exist (an .onnx file, see the README)"
            )
        if self.face_model is not None:  # a broken model fails now, not after the fit and the bake
            from ...solvers.target.face import check_face_model

            check_face_model(self.face_model)
        self.pins = [None] * len(self.videos) if pins is None else list(pins)
        if len(self.pins) != len(self.videos):
            raise SolverInputError(
                f"{len(self.pins)} person pins for {len(self.videos)} videos: give one per video, in order"
            )
        from ...solvers.io.video import probe_video
        from ...solvers.source.tracking import check_pin

        for video, pin in zip(self.videos, self.pins, strict=True):  # a pin outside its video: now
            if pin is not None:
                check_pin(pin, *probe_video(video))
        self.progress = 0.0
        self.stage = "starting"
        self.cancelled = threading.Event()
        self.result: TargetBuild | None = None
        self.error: Exception | None = None
        self._view_index = None  # the input views fitted and baked (set by the input checks)

    # ------------------------------------------------------------------------------------ stages
    def _decode(self, share):
        from ...solvers.io.video import FootageImport

        infos = []
        for i, v in enumerate(self.videos):
            self.stage = f"decoding {v.name}"
            job = FootageImport(v)
            for step in job.steps():
                self.progress = share * (i + step.fraction) / len(self.videos)
                if self.cancelled.is_set():
                    job.cancel()
                    return None
            infos.append(job.result)
        return infos

    def _track(self, infos, start, share):
        """Per view the person's track, or None for a view with nobody in it (all None: an error)."""
        tracks = []
        for i, info in enumerate(infos):
            self.stage = f"tracking the person in {info.path.name}"

            def progress(frac, i=i):
                self.progress = start + share * (i + frac) / len(infos)

            pin = self.pins[i]
            try:
                track = pose_track(info.frames_dir, info.n_frames, info.hash, info.fps, self.pose_model,
                                   pin=pin, progress=progress, cancelled=self.cancelled)  # fmt: skip
            except TrackingError as err:  # nobody plausible in the clip (its pin advice does not apply here)
                if pin is not None or "no person found" not in str(err):  # nobody at a pin: an error
                    raise
                track = False
            if track is None:
                return None
            tracks.append(track if track is not False and np.any(~track.lost) else None)
        if all(t is None for t in tracks):
            names = ", ".join(i.path.name for i in infos)
            raise TrackingError(
                f"no person found in {names}: film the target person, whole and upright, from the first "
                "frames on"
            )
        return tracks

    def _check(self, infos, tracks):
        """The input checks (``solvers.target.checks``) before anything is fitted or built.

        Returns:
            (infos, tracks) of the views used, the tracks with the frames left out marked lost and their
            masks cleared (so the fit and the bake skip them); the warnings; the InputCheck.
        """
        from dataclasses import replace

        from ...solvers.target.checks import ViewInput, check_views

        inputs = []
        for info, t in zip(infos, tracks, strict=True):
            if t is None:  # nobody in this view: no frames to check
                kp, vis, valid = np.zeros((0, 33, 2)), np.zeros((0, 33)), np.zeros(0, dtype=bool)
                masks, scale = np.zeros((0, 8, 8), np.uint8), 1.0
            else:
                kp, vis, valid, masks, scale = t.keypoints_2d, t.visibility, ~t.lost, t.masks, t.mask_scale
            inputs.append(ViewInput(info.path.name, kp, vis, valid, masks, scale, info.fps))

        def descriptors(i, frames):
            self.stage = f"checking the person in {infos[i].path.name}"
            return self._descriptors(infos[i], tracks[i], frames)

        check = check_views(inputs, descriptors)
        used = list(check.used)
        kept = []
        for i in used:
            t, keep = tracks[i], check.views[i].keep
            masks = np.where(keep[:, None, None], t.masks, 0).astype(np.uint8)
            kept.append(replace(t, lost=~keep, masks=masks))
        self._view_index = used
        return [infos[i] for i in used], kept, list(check.warnings), check

    def _descriptors(self, info, track, frames):
        """(n, 2, 128) appearance of the person in ``frames`` (0-based), read at the masks' resolution."""
        import cv2

        from ...solvers.errors import FootageError
        from ...solvers.io.video import frame_name
        from ...solvers.target.checks import appearance_descriptor

        h, w = track.masks.shape[1:]
        reduce = max(r for r in (1, 2, 4, 8) if r <= 1.0 / track.mask_scale + 1e-6)
        flag = {1: cv2.IMREAD_COLOR, 2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4,
                8: cv2.IMREAD_REDUCED_COLOR_8}[reduce]  # fmt: skip
        out = np.full((len(frames), 2, 128), np.nan)
        for n, f in enumerate(frames):
            if self.cancelled.is_set():
                break
            img = cv2.imread(str(Path(info.frames_dir) / frame_name(int(f) + 1)), flag)
            if img is None:
                raise FootageError(
                    f"frame {int(f) + 1} of {info.frames_dir} is unreadable: import the video again"
                )
            if img.shape[:2] != (h, w):
                img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
            out[n] = appearance_descriptor(img, track.masks[f], track.keypoints_2d[f] * track.mask_scale)
        return out

    def steps(self):
        """Run, yielding between stages; sets :attr:`result` (or stops early when cancelled)."""
        t = {"start": time.perf_counter()}
        self._view_index = None
        infos = self._decode(0.15)
        yield self.progress
        if infos is None:
            return
        t["decode"] = time.perf_counter()
        self._cameras(infos)  # a calibration that does not match the videos fails before the tracking
        tracks = self._track(infos, 0.15, 0.45)
        yield self.progress
        if tracks is None:
            return
        t["track"] = time.perf_counter()
        self.stage = "checking the input"
        infos, tracks, check_warnings, checks = self._check(infos, tracks)
        if (yield from self._checkpoint(0.62)):
            return
        t["check"] = time.perf_counter()
        self.stage = "fitting the body shape"
        try:
            fit, views = self._fit(infos, tracks)
        except Cancelled:  # Esc / Ctrl-C during the fit: stop now, nothing half-built
            return
        if (yield from self._checkpoint(0.8)):
            return
        t["fit"] = time.perf_counter()
        self.stage = "baking the texture"
        texture, face, warnings = self._bake(infos, tracks, fit, views)
        t["bake"] = time.perf_counter()
        timings = {
            "decode_s": t["decode"] - t["start"],
            "track_s": t["track"] - t["decode"],
            "check_s": t["check"] - t["track"],
            "fit_s": t["fit"] - t["check"],
            "texture_s": t["bake"] - t["fit"],
        }
        self.result = TargetBuild(fit, texture, face, infos, tracks,
                                  check_warnings + list(fit.warnings) + warnings, timings,
                                  self.face_enhance, checks)  # fmt: skip
        self.progress = 1.0
        yield self.progress

    def _checkpoint(self, progress):
        """Set and yield ``progress`` (a sub-generator of :meth:`steps`); True if the job was cancelled."""
        self.progress = progress
        yield progress
        return self.cancelled.is_set()

    def run_in_thread(self):
        """Start :meth:`steps` in a daemon thread; errors land in :attr:`error`."""
        return run_steps_in_thread(self, "doasido-build-target")

    def _cameras(self, infos):
        """Per view: (K, distortion or None, T_cam_from_world in metres or None)."""
        from ...solvers.errors import SolverInputError
        from ...solvers.io.video import K_from_focal

        if self.calibration is None:
            return [(K_from_focal(i.width, i.height, self.focal_mm), None, None) for i in infos]
        from ...solvers.target.multiview import parse_qca

        cams = parse_qca(self.calibration)
        if len(cams) != len(self.videos):
            raise SolverInputError(
                f"{self.calibration.name} has {len(cams)} cameras for {len(self.videos)} videos: "
                "give one video per camera, in the calibration's order"
            )
        if self._view_index is not None:  # views the input checks left out have no camera here
            cams = [cams[i] for i in self._view_index]
        out = []
        for cam, info in zip(cams, infos, strict=True):
            # The calibrated field of view may be padded by a few pixels (Pose2Sim: 1088 for 1080 wide).
            cw, ch = cam.image_size
            if abs(cw - info.width) > 0.02 * cw or abs(ch - info.height) > 0.02 * ch:
                raise SolverInputError(
                    f"camera {cam.name} is calibrated for {cam.image_size[0]}x{cam.image_size[1]} but "
                    f"{info.path.name} is {info.width}x{info.height}: "
                    "give the videos in the calibration's order"
                )
            t = np.eye(4)
            t[:3, :3] = cam.R_cam_from_world
            t[:3, 3] = cam.t_cam_from_world / 1000.0  # the calibration is in millimetres
            out.append((cam.k_matrix, cam, t))
        return out

    def _fit(self, infos, tracks):
        from dataclasses import replace

        from ...solvers.target.data import TargetSettings, TargetView
        from ...solvers.target.multiview import undistort_pixels
        from ...solvers.target.shape import fit_target_shape

        self._cams = self._cameras(infos)
        views = []
        for (k, cam, t), track in zip(self._cams, tracks, strict=True):
            view = TargetView.from_track(track, k, t)
            if cam is not None:
                view = replace(view, keypoints=undistort_pixels(cam, view.keypoints))
            views.append(view)
        settings = TargetSettings(offsets=True) if self.offsets else None
        fit = fit_target_shape(body.get_model(), views, height_m=self.height_m, settings=settings,
                               should_stop=self.cancelled.is_set)  # fmt: skip
        return fit, views

    def _bake(self, infos, tracks, fit, views):
        import cv2

        from ...solvers.target.checks import unseen_warning
        from ...solvers.target.face import fuse_face
        from ...solvers.target.texture import Observation, bake_texture
        from ...solvers.target.uv_layout import makehuman_uv_layout

        model = body.get_model()
        rest = body.offset_rest(model.rest(fit.shape), fit.offsets)  # the free-form offsets, when fitted
        layout = makehuman_uv_layout(model, rest, size=self.texture_size)
        observations = []
        for (k, cam, _t), info, track, vf in zip(self._cams, infos, tracks, fit.views, strict=True):
            posed = model.pose(rest, vf.pose, vf.trans).vertices  # (F_sel, V, 3) fit frame
            cam_v = posed @ vf.T_cam_from_fit[:3, :3].T + vf.T_cam_from_fit[:3, 3]
            k_fit = np.array(k, dtype=np.float64)
            k_fit[:2, 2] += vf.principal_shift_px  # the fit's refinement of a calibrated view's centre
            for n, (img, f) in enumerate(zip(footage_frames(info, vf.frames), vf.frames, strict=True)):
                if self.cancelled.is_set():
                    return None, None, []
                if cam is not None:
                    img = cv2.undistort(img, cam.k_matrix, cam.distortion)
                observations.append(Observation(cam_v[n], k_fit, img, track.masks[f]))
        tex = bake_texture(layout, observations)
        warnings = []
        unseen = unseen_warning(tex.unseen_fraction)
        if unseen is not None:
            warnings.append(unseen)
        face = None
        try:
            face = fuse_face(layout, observations, tex, restore_model_path=self.face_model)
        except DoAsIDoError as err:  # no observation sees the face: keep the plain bake, say so
            warnings.append(f"face not enhanced: {err}")
        return tex, face, warnings


def footage_frames(info, indices):
    """RGB uint8 frames of decoded footage at 0-based ``indices`` (a list of (H, W, 3) arrays)."""
    import cv2

    return [cv2.cvtColor(img, cv2.COLOR_BGR2RGB) for img in read_frames(info.frames_dir, info.n_frames, None,
                                                                        indices)]  # fmt: skip


def texture_image(build):
    """(S, S, 3) uint8 RGB texture of a build: with the face re-fused when the face step ran.

    The user's restoration model's output when one was given, else the enhanced face when
    ``face_enhance`` was asked for, else the registered multi-frame fusion.
    """
    if build.face is not None:
        if build.face.restored is not None:
            return build.face.restored
        return build.face.enhanced if build.face_enhance else build.face.fused
    return build.texture.image


def apply_target(context, job, texture_path=None):
    """Build the "Target" body with the fitted shape and the baked texture (main thread).

    The texture becomes an Image datablock: written to ``texture_path`` (PNG) when given, else packed
    into the .blend. An earlier "Target" body is replaced. On failure the scene is unchanged.

    Returns:
        (armature, summary line).

    Raises:
        SceneError: the job has no result.
    """
    from ...solvers.errors import SceneError

    build = job.result
    if build is None:
        raise SceneError("Build Target has no result to apply (it was cancelled or failed)")
    rgb = texture_image(build)
    fit = build.fit
    source = HEIGHT_NOTES.get(fit.height_source, "")
    summary = (
        f"Target: height {fit.height_m:.3f} m{source}, silhouette IoU {fit.silhouette_iou:.3f}, "
        f"keypoints {fit.keypoint_rms_px:.1f} px, texture {rgb.shape[0]}² "
        f"({100 * (1 - build.texture.unseen_fraction):.0f}% seen), "
        f"{len(build.footage)} video(s), {sum(len(v.frames) for v in fit.views)} frames fitted"
    )
    arm = apply_target_body(context, fit.shape, rgb, texture_path, summary, offsets=fit.offsets)
    return arm, summary


def apply_target_body(context, shape, rgb, texture_path=None, summary="", offsets=None):
    """Build (or replace) the "Target" body: a doasido body of ``shape`` with ``rgb`` as its texture.

    Args:
        context: Blender context.
        shape: (6,) body shape β.
        rgb: (S, S, 3) uint8 RGB texture on the MakeHuman UV layout, row 0 at the top (V = 1).
        texture_path: where to write the texture PNG, or None to pack it into the .blend.
        summary: the status line stored on the body.
        offsets: (V, 3) float free-form vertex offsets (metres, body space, ``TargetFit.offsets``) or
            None. They are kept on the mesh as the ``body.OFFSETS_ATTRIBUTE`` attribute and re-added
            whenever the shape sliders rebuild the body.

    Returns:
        The armature. On failure the scene is unchanged.
    """
    import bpy

    from ..render.still import write_atomically

    size = rgb.shape[0]
    made = []
    old = bpy.data.objects.get(TARGET_NAME)
    try:
        img = bpy.data.images.new(f"{TARGET_NAME} texture", size, size, alpha=False)
        made.append(img)
        rgba = np.concatenate(
            [rgb[::-1].astype(np.float32) / 255.0, np.ones((size, size, 1), np.float32)], axis=2
        )
        img.pixels.foreach_set(rgba.ravel())  # Blender stores rows bottom-up
        objs = body.add_body(context, shape, name="Target build", color=(0.8, 0.8, 0.8))
        made += [objs.armature, objs.mesh]
        if offsets is not None:
            body.set_offsets(objs.armature, offsets, context)
        mat = objs.mesh.data.materials[0]
        nodes, links = mat.node_tree.nodes, mat.node_tree.links
        tex = nodes.new("ShaderNodeTexImage")
        tex.image = img
        bsdf = nodes.get("Principled BSDF")
        links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
        bsdf.inputs["Roughness"].default_value = 0.6
        # the texture file last: nothing is written when building the body failed
        if texture_path is not None:
            import cv2

            path = Path(texture_path)
            bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
            write_atomically(path, lambda tmp: {"FINISHED"} if cv2.imwrite(str(tmp), bgr) else set())
            img.filepath_raw = str(path)
            img.source = "FILE"
            img.reload()
        else:
            img.pack()
    except BaseException:
        for idb in reversed(made):
            if isinstance(idb, bpy.types.Object) and idb.type == "ARMATURE":
                body.remove_body(idb)
            elif isinstance(idb, bpy.types.Image):
                bpy.data.images.remove(idb)
        raise
    if old is not None and body.body_of(old) is old:
        body.remove_body(old)
    for ob, name in ((objs.armature, TARGET_NAME), (objs.mesh, f"{TARGET_NAME} mesh")):
        ob.name = name
    objs.armature.doasido.status = summary
    return objs.armature
