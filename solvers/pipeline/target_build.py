"""The target character from video(s) of the person: shape, texture, face (paper §3.3).

:class:`BuildTargetJob` decodes each video into the footage cache, tracks the person (BlazePose, by
identity), checks the input (``solvers.target.checks``), fits one body shape to the keypoints and
silhouettes of all views (``solvers.target.shape``), bakes the texture on MakeHuman's UV layout from the
fitted, posed meshes (``solvers.target.texture``) and fuses the face region (``solvers.target.face``).
No bpy: the add-on runs it in a worker thread and builds the Target body from its :class:`TargetBuild`
on the main thread. The body model is passed in (the add-on's preferences choose its asset file).

Frames: 0-based. Cameras: ``T_cam_from_world`` maps world metres into the OpenCV camera frame (x right,
y down, z forward); a calibration file's translations are millimetres and are converted here.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Generator, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..arrays import FloatArray, IntArray, UInt8Array
from ..body.body_model import with_offsets
from ..body.makehuman import MakeHumanBody
from ..errors import Cancelled, DoAsIDoError, FootageError, SolverInputError, TrackingError
from ..io.video import FootageImport, FootageInfo, K_from_focal, frame_name, probe_video, validate_video_path
from ..quality.appearance import AppearanceStats, RegionStats
from ..source.pose_video import PoseTrack
from ..source.tracking import Pin, check_pin
from ..target.bake_mask import clean_bake_mask
from ..target.checks import (
    InputCheck,
    ViewInput,
    appearance_descriptor,
    check_views,
    colour_warnings,
    person_height_px,
    unseen_warning,
)
from ..target.data import TargetFit, TargetSettings, TargetView
from ..target.delight import DelightResult, delight_texture
from ..target.face import FaceResult, check_face_model, fuse_face
from ..target.multiview import CameraCalibration, parse_qca, undistort_pixels
from ..target.shape import fit_target_shape
from ..target.texture import Observation, TextureResult, bake_texture
from ..target.uv_layout import UVLayout, makehuman_uv_layout
from .jobs import ThreadJob, footage_frames, read_frames
from .pose_pass import pose_track

#: The status line's note on where an estimated height came from (``TargetFit.height_source``).
HEIGHT_NOTES = {
    "world_landmarks": " (BlazePose's estimate from one camera: enter the height if you know it)",
    "unmeasured": " (a guess: enter the height)",
}

#: The most frames :func:`footage_appearance` reads (spread evenly over the views' kept frames).
APPEARANCE_FRAMES = 48

#: One view's camera: (3, 3) K in pixels, its calibration (None for an uncalibrated view) and the
#: (4, 4) ``T_cam_from_world`` in metres (None for an uncalibrated view).
ViewCamera = tuple[FloatArray, CameraCalibration | None, FloatArray | None]


@dataclass
class TargetBuild:
    """What :class:`BuildTargetJob` produced.

    Attributes:
        fit: the body shape and per-view poses.
        texture: the body texture (before the face step).
        face: the face step's result (its candidates, the one chosen and their agreement scores), or None
            when no view saw the face; :func:`texture_image` gives the texture with the chosen face.
        footage: the decoded videos used, one per view.
        tracks: their pose tracks (frames left out by the input checks marked lost).
        warnings: one-line messages for the user (unseen area filled, short clip, frames or views left
            out by the input checks…).
        timings: seconds per stage (``decode_s``, ``track_s``, ``check_s``, ``fit_s``, ``texture_s``).
        face_enhance: the enhanced face was asked for (a candidate of the face step, kept only when the
            footage agrees with it best: ``face.chosen``).
        checks: per view the person's height, masks and identity, and which views and frames were used.
        delight: the footage's vertical shading divided out of the texture (``solvers.target.delight``),
            or None when not run; :func:`texture_image` gives its image when it was applied.
        appearance: how the person looks in the footage (median CIELAB of torso and legs, blown share, over
            the used views' kept frames): the colours the character's render is graded to (issue #15).
    """

    fit: TargetFit
    texture: TextureResult
    face: FaceResult | None
    footage: list[FootageInfo]
    tracks: list[PoseTrack]
    warnings: list[str] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    face_enhance: bool = False
    checks: InputCheck | None = None
    appearance: AppearanceStats | None = None
    delight: DelightResult | None = None

    @property
    def unseen_fraction(self) -> float:
        """Fraction of the body's texels no frame saw (filled by mirroring and inpainting), [0, 1]."""
        return float(self.texture.unseen_fraction)


def texture_image(build: TargetBuild) -> UInt8Array:
    """(S, S, 3) uint8 RGB texture of a build, row 0 at the top (V = 1), with the face step's choice.

    The face the step chose (``build.face.chosen``: the candidate that agrees best with the footage, see
    :func:`solvers.target.face.fuse_face`; the plain bake when no fusion beats it, the user's
    restoration model's output unless it agrees worse than the bake); the plain bake when the face step
    did not run; with the footage's shading divided out when the de-lighting applied (``build.delight``).
    """
    if build.delight is not None and build.delight.applied:
        return build.delight.image
    if build.face is not None:
        return build.face.image
    return build.texture.image


class BuildTargetJob(ThreadJob[TargetBuild]):
    """Decode → track → check → fit the shape → bake the texture, as steps.

    Args:
        videos: one or more video files of the target person (several views or clips).
        model: the body model.
        height_m: the person's standing height if known (metres), else None (estimated).
        focal_mm: 35 mm-equivalent focal length of uncalibrated videos (the import default), millimetres.
        calibration: a Qualisys .qca calibration whose cameras match the videos in order (synchronised
            views), or None.
        pose_model: BlazePose variant.
        texture_size: texture side, texels (512, 1024 or 2048).
        face_model: optional user ONNX image-restoration model for the face (see README), or None.
        face_enhance: also offer the sharpened fused face (edge-preserving detail enhancement) to the face
            step's choice. Off by default: on the bench it lowers the face SSIM (BENCHMARKS.md). Either way
            the face step keeps the candidate the footage agrees with best, the plain bake included.
        offsets: also fit free-form vertex offsets along the normals to the silhouettes (loose clothing,
            hair; ``TargetSettings.offsets``). Off by default; the texture is then baked on, and the body
            built with, the offset mesh.
        pins: the person to follow in each video (a ``Pin``: a point or a box, image pixels, at a frame from
            0; None in a video follows the most persistent large person), one per video, or None for all.

    Raises:
        SolverInputError, FootageError, ModelFileError: a bad setting, video, calibration, face model or
            pin (before anything is read or written).
    """

    def __init__(
        self,
        videos: Sequence[str | os.PathLike[str]],
        *,
        model: MakeHumanBody,
        height_m: float | None = None,
        focal_mm: float = 28.0,
        calibration: str | os.PathLike[str] | None = None,
        pose_model: str = "full",
        texture_size: int = 1024,
        face_model: str | os.PathLike[str] | None = None,
        face_enhance: bool = False,
        offsets: bool = False,
        pins: Sequence[Pin | None] | None = None,
    ) -> None:
        super().__init__()
        self.videos = [validate_video_path(v) for v in videos]
        if not self.videos:
            raise SolverInputError("give at least one video of the target person")
        if height_m is not None and not 0.5 <= float(height_m) <= 2.6:
            raise SolverInputError(f"height {height_m} m is not a human standing height (0.5-2.6 m)")
        if texture_size not in (512, 1024, 2048):
            raise SolverInputError(f"texture size {texture_size}: use 1024 (default) or 2048")
        self.model = model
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
            check_face_model(self.face_model)
        self.pins: list[Pin | None] = [None] * len(self.videos) if pins is None else list(pins)
        if len(self.pins) != len(self.videos):
            raise SolverInputError(
                f"{len(self.pins)} person pins for {len(self.videos)} videos: give one per video, in order"
            )
        for video, pin in zip(self.videos, self.pins, strict=True):  # a pin outside its video: now
            if pin is not None:
                check_pin(pin, *probe_video(video))
        self._view_index: list[int] | None = None  # the input views fitted and baked (set by the checks)
        self._cams: list[ViewCamera] = []
        self._layout: UVLayout | None = None

    # ------------------------------------------------------------------------------------ stages
    def _decode(self, share: float) -> list[FootageInfo] | None:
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

    def _track(self, infos: list[FootageInfo], start: float, share: float) -> list[PoseTrack | None] | None:
        """Per view the person's track, or None for a view with nobody in it (all None: an error).

        Returns None when cancelled.
        """
        tracks: list[PoseTrack | None] = []
        for i, info in enumerate(infos):
            self.stage = f"tracking the person in {info.path.name}"

            def progress(frac: float, i: int = i) -> None:
                self.progress = start + share * (i + frac) / len(infos)

            pin = self.pins[i]
            try:
                track = pose_track(info.frames_dir, info.n_frames, info.hash, info.fps, self.pose_model,
                                   pin=pin, progress=progress, cancelled=self.cancelled)  # fmt: skip
            except TrackingError as err:  # nobody plausible in the clip (its pin advice does not apply here)
                if pin is not None or "no person found" not in str(err):  # nobody at a pin: an error
                    raise
                tracks.append(None)
                continue
            if track is None:
                return None
            tracks.append(track if np.any(~track.lost) else None)
        if all(t is None for t in tracks):
            names = ", ".join(i.path.name for i in infos)
            raise TrackingError(
                f"no person found in {names}: film the target person, whole and upright, from the first "
                "frames on"
            )
        return tracks

    def _check(
        self, infos: list[FootageInfo], tracks: list[PoseTrack | None]
    ) -> tuple[list[FootageInfo], list[PoseTrack], list[str], InputCheck]:
        """The input checks (``solvers.target.checks``) before anything is fitted or built.

        Returns:
            The views used and their tracks (the frames left out marked lost and their masks cleared, so
            the fit and the bake skip them); the warnings; the checks.
        """
        inputs = []
        for info, t in zip(infos, tracks, strict=True):
            if t is None:  # nobody in this view: no frames to check
                inputs.append(ViewInput(info.path.name, np.zeros((0, 33, 2)), np.zeros((0, 33)),
                                        np.zeros(0, dtype=bool), np.zeros((0, 8, 8), np.uint8), 1.0,
                                        info.fps))  # fmt: skip
            else:
                inputs.append(ViewInput(info.path.name, t.keypoints_2d, t.visibility, ~t.lost, t.masks,
                                        t.mask_scale, info.fps))  # fmt: skip

        def descriptors(i: int, frames: IntArray) -> FloatArray:
            self.stage = f"checking the person in {infos[i].path.name}"
            track = tracks[i]
            if track is None:  # the checks ask only about views with a track
                return np.full((len(frames), 2, 128), np.nan)
            return self._descriptors(infos[i], track, frames)

        check = check_views(inputs, descriptors)
        used = list(check.used)
        kept = []
        for i in used:
            t, keep = tracks[i], check.views[i].keep
            if t is None:
                raise TrackingError(f"{infos[i].path.name}: no person tracked, yet the checks kept it")
            masks = np.where(keep[:, None, None], t.masks, 0).astype(np.uint8)
            kept.append(replace(t, lost=~keep, masks=masks))
        self._view_index = used
        return [infos[i] for i in used], kept, list(check.warnings), check

    def _descriptors(self, info: FootageInfo, track: PoseTrack, frames: IntArray) -> FloatArray:
        """(n, 2, 128) appearance of the person in ``frames`` (0-based), read at the masks' resolution."""
        import cv2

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

    def steps(self) -> Iterator[float]:
        """Run, yielding between stages; sets :attr:`result` (nothing when cancelled)."""
        t = {"start": time.perf_counter()}
        self._view_index = None
        decoded = self._decode(0.15)
        yield self.progress
        if decoded is None:
            return
        t["decode"] = time.perf_counter()
        self._cameras(decoded)  # a calibration that does not match the videos fails before the tracking
        tracked = self._track(decoded, 0.15, 0.45)
        yield self.progress
        if tracked is None:
            return
        t["track"] = time.perf_counter()
        self.stage = "checking the input"
        infos, tracks, check_warnings, checks = self._check(decoded, tracked)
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
        if texture is None:  # cancelled during the bake
            return
        timings = {
            "decode_s": t["decode"] - t["start"],
            "track_s": t["track"] - t["decode"],
            "check_s": t["check"] - t["track"],
            "fit_s": t["fit"] - t["check"],
            "texture_s": t["bake"] - t["fit"],
        }
        t0 = time.perf_counter()
        appearance = footage_appearance(infos, tracks, self.cancelled)
        timings["appearance_s"] = time.perf_counter() - t0
        build = TargetBuild(fit, texture, face, infos, tracks,
                            check_warnings + list(fit.warnings) + warnings, timings,
                            self.face_enhance, checks, appearance)  # fmt: skip
        if self._layout is not None:  # the footage's vertical shading out: the render lights it again
            t0 = time.perf_counter()
            rest = with_offsets(self.model.rest(fit.shape), fit.offsets)
            image = texture_image(build)
            build.delight = delight_texture(image, texture.observed, self._layout, rest, self.model.weights)
            timings["delight_s"] = time.perf_counter() - t0
        self.result = build
        self.progress = 1.0
        yield self.progress

    def _checkpoint(self, progress: float) -> Generator[float, None, bool]:
        """Set and yield ``progress`` (a sub-generator of :meth:`steps`); True if the job was cancelled."""
        self.progress = progress
        yield progress
        return self.cancelled.is_set()

    def run_in_thread(self, name: str = "doasido-build-target") -> threading.Thread:
        """Start :meth:`steps` in a daemon thread named ``name``; errors land in :attr:`error`."""
        return super().run_in_thread(name)

    def _cameras(self, infos: list[FootageInfo]) -> list[ViewCamera]:
        """Per view: (K, calibration or None, ``T_cam_from_world`` in metres or None).

        Raises:
            SolverInputError: the calibration does not match the videos.
        """
        if self.calibration is None:
            return [(K_from_focal(i.width, i.height, self.focal_mm), None, None) for i in infos]
        cams = list(parse_qca(self.calibration))
        if len(cams) != len(self.videos):
            raise SolverInputError(
                f"{self.calibration.name} has {len(cams)} cameras for {len(self.videos)} videos: "
                "give one video per camera, in the calibration's order"
            )
        if self._view_index is not None:  # views the input checks left out have no camera here
            cams = [cams[i] for i in self._view_index]
        out: list[ViewCamera] = []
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

    def _fit(self, infos: list[FootageInfo], tracks: list[PoseTrack]) -> tuple[TargetFit, list[TargetView]]:
        self._cams = self._cameras(infos)
        views = []
        for (k, cam, t), track in zip(self._cams, tracks, strict=True):
            view = TargetView.from_track(track, k, t)
            if cam is not None:
                view = replace(view, keypoints=undistort_pixels(cam, view.keypoints))
            views.append(view)
        settings = TargetSettings(offsets=True) if self.offsets else None
        fit = fit_target_shape(self.model, views, height_m=self.height_m, settings=settings,
                               should_stop=self.cancelled.is_set)  # fmt: skip
        return fit, views

    def _bake(
        self, infos: list[FootageInfo], tracks: list[PoseTrack], fit: TargetFit, views: list[TargetView]
    ) -> tuple[TextureResult | None, FaceResult | None, list[str]]:
        """The texture, the face step and their warnings; (None, None, []) when cancelled."""
        import cv2

        rest = with_offsets(self.model.rest(fit.shape), fit.offsets)  # the free-form offsets, when fitted
        layout = makehuman_uv_layout(self.model, rest, size=self.texture_size)
        self._layout = layout
        observations = []
        warnings = []
        for (k, cam, _t), info, track, vf in zip(self._cams, infos, tracks, fit.views, strict=True):
            posed = self.model.pose(rest, vf.pose, vf.trans).vertices  # (F_sel, V, 3) fit frame
            cam_v = posed @ vf.T_cam_from_fit[:3, :3].T + vf.T_cam_from_fit[:3, 3]
            k_fit = np.array(k, dtype=np.float64)
            k_fit[:2, 2] += vf.principal_shift_px  # the fit's refinement of a calibrated view's centre
            lights = []  # per frame: the light on the person (rim against core, contrast; #15)
            for n, (img, f) in enumerate(zip(footage_frames(info, vf.frames), vf.frames, strict=True)):
                if self.cancelled.is_set():
                    return None, None, []
                # the background kept out of the bake (#15), on the frame as the mask was made
                clean = clean_bake_mask(img, track.masks[f], track.keypoints_2d[f], track.visibility[f])
                mask, measured = clean.mask, clean.stats
                if measured is None or measured.kept_share == 0:  # nothing left: the mask as it was
                    mask = track.masks[f]
                else:
                    lights.append(measured)
                if cam is not None:
                    img = np.asarray(cv2.undistort(img, cam.k_matrix, cam.distortion), dtype=np.uint8)
                observations.append(Observation(cam_v[n], k_fit, img, mask))
            height = person_height_px(track.keypoints_2d, track.visibility, ~track.lost)
            warnings += colour_warnings(info.path.name, lights, height)
        tex = bake_texture(layout, observations)
        unseen = unseen_warning(tex.unseen_fraction)
        if unseen is not None:
            warnings.append(unseen)
        face = None
        try:
            face = fuse_face(layout, observations, tex, offer_enhanced=self.face_enhance,
                             restore_model_path=self.face_model)  # fmt: skip
        except DoAsIDoError as err:  # no observation sees the face: keep the plain bake, say so
            warnings.append(f"face not enhanced: {err}")
        return tex, face, warnings


def footage_appearance(
    infos: Sequence[FootageInfo],
    tracks: Sequence[PoseTrack],
    cancelled: threading.Event | None = None,
    max_frames: int = APPEARANCE_FRAMES,
) -> AppearanceStats:
    """How the tracked person looks in decoded footage, over at most ``max_frames`` of its tracked frames.

    Args:
        infos: the decoded videos.
        tracks: their pose tracks, one per video (lost frames are skipped).
        cancelled: set to stop early (the frames read so far count).
        max_frames: frames read, spread evenly over all views' tracked frames.
    """
    stats = RegionStats()
    kept = [np.flatnonzero(~t.lost) for t in tracks]
    total = sum(len(k) for k in kept)
    step = max(1, math.ceil(total / max(1, max_frames)))
    for info, track, frames in zip(infos, tracks, kept, strict=True):
        picked = [int(f) for f in frames[::step]]
        for f, img in zip(
            picked, read_frames(info.frames_dir, info.n_frames, cancelled, picked), strict=False
        ):
            stats.add(img, track.keypoints_2d[f], track.visibility[f], track.masks[f], track.mask_scale)
    return stats.result()
