"""Build the target character from video(s) of the person: shape, texture, face (paper §3.3).

:class:`BuildTargetJob` does the numerical work without bpy (so it can run in a worker thread): decode
each video into the footage cache, track the person (BlazePose, by identity), fit one body shape to the
keypoints and silhouettes of all views (``solvers.target_shape``), bake the texture on MakeHuman's UV
layout from the fitted, posed meshes (``solvers.texture``) and fuse the face region. :func:`apply_target`
then builds the Blender side on the main thread: a "Target" body with that shape and an image texture.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..solvers.errors import DoAsIDoError, TrackingError
from . import body
from .motion import pose_track, read_frames, run_steps_in_thread

TARGET_NAME = "Target"


@dataclass
class TargetBuild:
    """What :class:`BuildTargetJob` produced.

    Attributes:
        fit: solvers.target_shape.TargetFit.
        texture: solvers.texture.TextureResult (the body texture, face fused in).
        face: the face fusion result (before / after enhancement), or None.
        footage: the decoded videos (solvers.video.FootageInfo), one per view.
        tracks: their pose tracks.
        warnings: one-line messages for the user (unseen area filled, short clip…).
        timings: seconds per stage.
    """

    fit: object
    texture: object
    face: object
    footage: list
    tracks: list
    warnings: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    face_enhance: bool = False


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
    """

    def __init__(self, videos, *, height_m=None, focal_mm=28.0, calibration=None, pose_model="full",
                 texture_size=1024, face_model=None, face_enhance=False):  # fmt: skip
        from ..solvers.errors import SolverInputError
        from ..solvers.video import validate_video_path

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
        if self.face_model is not None and not self.face_model.is_file():
            raise SolverInputError(
                f"face model {self.face_model} does not exist (an .onnx file, see the README)"
            )
        self.progress = 0.0
        self.stage = "starting"
        self.cancelled = threading.Event()
        self.result: TargetBuild | None = None
        self.error: Exception | None = None

    # ------------------------------------------------------------------------------------ stages
    def _decode(self, share):
        from ..solvers.video import FootageImport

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
        tracks = []
        for i, info in enumerate(infos):
            self.stage = f"tracking the person in {info.path.name}"

            def progress(frac, i=i):
                self.progress = start + share * (i + frac) / len(infos)

            track = pose_track(info.frames_dir, info.n_frames, info.hash, info.fps, self.pose_model,
                               progress=progress, cancelled=self.cancelled)  # fmt: skip
            if track is None:
                return None
            if not np.any(~track.lost):
                raise TrackingError(f"no person found in {info.path.name}: film the target person")
            tracks.append(track)
        return tracks

    def steps(self):
        """Run, yielding between stages; sets :attr:`result` (or stops early when cancelled)."""
        t = {"start": time.perf_counter()}
        infos = self._decode(0.15)
        yield self.progress
        if infos is None:
            return
        t["decode"] = time.perf_counter()
        tracks = self._track(infos, 0.15, 0.45)
        yield self.progress
        if tracks is None:
            return
        t["track"] = time.perf_counter()
        self.stage = "fitting the body shape"
        fit, views = self._fit(infos, tracks)
        self.progress = 0.8
        yield self.progress
        if self.cancelled.is_set():
            return
        t["fit"] = time.perf_counter()
        self.stage = "baking the texture"
        texture, face, warnings = self._bake(infos, tracks, fit, views)
        t["bake"] = time.perf_counter()
        timings = {
            "decode_s": t["decode"] - t["start"],
            "track_s": t["track"] - t["decode"],
            "fit_s": t["fit"] - t["track"],
            "texture_s": t["bake"] - t["fit"],
        }
        self.result = TargetBuild(fit, texture, face, infos, tracks, warnings, timings, self.face_enhance)
        self.progress = 1.0
        yield self.progress

    def run_in_thread(self):
        """Start :meth:`steps` in a daemon thread; errors land in :attr:`error`."""
        return run_steps_in_thread(self, "doasido-build-target")

    def _cameras(self, infos):
        """Per view: (K, distortion or None, T_cam_from_world in metres or None)."""
        from ..solvers.errors import SolverInputError
        from ..solvers.video import K_from_focal

        if self.calibration is None:
            return [(K_from_focal(i.width, i.height, self.focal_mm), None, None) for i in infos]
        from ..solvers.multiview import parse_qca

        cams = parse_qca(self.calibration)
        if len(cams) != len(infos):
            raise SolverInputError(
                f"{self.calibration.name} has {len(cams)} cameras for {len(infos)} videos: "
                "give one video per camera, in the calibration's order"
            )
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

        from ..solvers.multiview import undistort_pixels
        from ..solvers.target_shape import TargetView, fit_target_shape

        self._cams = self._cameras(infos)
        views = []
        for (k, cam, t), track in zip(self._cams, tracks, strict=True):
            view = TargetView.from_track(track, k, t)
            if cam is not None:
                view = replace(view, keypoints=undistort_pixels(cam, view.keypoints))
            views.append(view)
        fit = fit_target_shape(body.get_model(), views, height_m=self.height_m)
        return fit, views

    def _bake(self, infos, tracks, fit, views):
        import cv2

        from ..solvers.texture import Observation, bake_texture, fuse_face, makehuman_uv_layout

        model = body.get_model()
        rest = model.rest(fit.shape)
        layout = makehuman_uv_layout(model, rest, size=self.texture_size)
        observations = []
        for (k, cam, _t), info, track, vf in zip(self._cams, infos, tracks, fit.views, strict=True):
            posed = model.pose(rest, vf.pose, vf.trans).vertices  # (F_sel, V, 3) fit frame
            cam_v = posed @ vf.T_cam_from_fit[:3, :3].T + vf.T_cam_from_fit[:3, 3]
            for n, (img, f) in enumerate(zip(footage_frames(info, vf.frames), vf.frames, strict=True)):
                if self.cancelled.is_set():
                    return None, None, []
                if cam is not None:
                    img = cv2.undistort(img, cam.k_matrix, cam.distortion)
                observations.append(Observation(cam_v[n], k, img, track.masks[f]))
        tex = bake_texture(layout, observations)
        warnings = []
        if tex.unseen_fraction > 0.25:
            warnings.append(
                f"{100 * tex.unseen_fraction:.0f}% of the body was never seen (filled by mirroring and "
                "inpainting): film the person from all sides for a better texture"
            )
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
    from ..solvers.errors import SceneError

    build = job.result
    if build is None:
        raise SceneError("Build Target has no result to apply (it was cancelled or failed)")
    rgb = texture_image(build)
    fit = build.fit
    summary = (
        f"Target: height {fit.height_m:.3f} m, silhouette IoU {fit.silhouette_iou:.3f}, "
        f"keypoints {fit.keypoint_rms_px:.1f} px, texture {rgb.shape[0]}² "
        f"({100 * (1 - build.texture.unseen_fraction):.0f}% seen), "
        f"{len(build.footage)} video(s), {sum(len(v.frames) for v in fit.views)} frames fitted"
    )
    arm = apply_target_body(context, fit.shape, rgb, texture_path, summary)
    return arm, summary


def apply_target_body(context, shape, rgb, texture_path=None, summary=""):
    """Build (or replace) the "Target" body: a doasido body of ``shape`` with ``rgb`` as its texture.

    Args:
        context: Blender context.
        shape: (6,) body shape β.
        rgb: (S, S, 3) uint8 RGB texture on the MakeHuman UV layout, row 0 at the top (V = 1).
        texture_path: where to write the texture PNG, or None to pack it into the .blend.
        summary: the status line stored on the body.

    Returns:
        The armature. On failure the scene is unchanged.
    """
    import bpy

    from .render import write_atomically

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
        objs = body.add_body(context, shape, name="Target build", color=(0.8, 0.8, 0.8))
        made += [objs.armature, objs.mesh]
        mat = objs.mesh.data.materials[0]
        nodes, links = mat.node_tree.nodes, mat.node_tree.links
        tex = nodes.new("ShaderNodeTexImage")
        tex.image = img
        bsdf = nodes.get("Principled BSDF")
        links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
        bsdf.inputs["Roughness"].default_value = 0.6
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
