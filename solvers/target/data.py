"""The target shape fit's inputs, settings and results (:func:`solvers.target.shape.fit_target_shape`).

No bpy. Frames and units as in :mod:`solvers.target.shape`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, FloatArray, IntArray, UInt8Array
from ..body.makehuman import SHAPE_NAMES
from ..errors import SolverInputError
from ..optim.lm import SolveStatus
from .label_swaps import LabelSwaps
from .multiview import CameraCalibration

if TYPE_CHECKING:
    from ..source.pose_video import PoseTrack


@dataclass(frozen=True)
class TargetView:
    """One camera's observations of the target person.

    Attributes:
        k_matrix: (3, 3) float64 intrinsics, image pixels (undistorted image).
        T_cam_from_world: (4, 4) float64 rigid transform, world (metres) -> OpenCV camera frame; None
            for an uncalibrated view (the body is then fitted in this camera's own fit frame).
        keypoints: (F, 33, 2) float64 BlazePose landmarks, image pixels.
        visibility: (F, 33) float64 in [0, 1].
        masks: (F, h, w) uint8 person masks, 0..255 (>= 128 is the person), at ``mask_scale``.
        mask_scale: mask pixels per image pixel (h ≈ H · mask_scale).
        image_size: (W, H) image pixels.
        valid: (F,) bool, the person was tracked in that frame.
        world: (F, 33, 3) float64 BlazePose world landmarks, metres, hip-centred (BlazePose's frame), or
            None. The network's metric guess of the person's size, whatever their size in the image: the
            height evidence of views that cannot measure it (:attr:`TargetSettings.world_height`).
    """

    k_matrix: FloatArray
    T_cam_from_world: FloatArray | None
    keypoints: FloatArray
    visibility: FloatArray
    masks: UInt8Array
    mask_scale: float
    image_size: tuple[int, int]
    valid: BoolArray
    world: FloatArray | None = None

    @property
    def n_frames(self) -> int:
        """F."""
        return int(np.shape(self.keypoints)[0])

    def calibration(self, name: str) -> CameraCalibration:
        """The calibrated view as a camera without distortion (its keypoints are undistorted pixels).

        Args:
            name: the camera's name.

        Raises:
            SolverInputError: the view is not calibrated.
        """
        if self.T_cam_from_world is None:
            raise SolverInputError(f"{name} has no T_cam_from_world: not a calibrated view")
        t_cam_from_world = np.asarray(self.T_cam_from_world)
        return CameraCalibration(
            name,
            self.image_size,
            np.asarray(self.k_matrix),
            np.zeros(5),
            t_cam_from_world[:3, :3],
            t_cam_from_world[:3, 3],
        )

    @classmethod
    def from_track(
        cls,
        track: PoseTrack,
        k_matrix: npt.ArrayLike,
        T_cam_from_world: npt.ArrayLike | None = None,  # noqa: N803
    ) -> TargetView:
        """A view from a BlazePose track (its lost frames are not valid).

        Args:
            track: the person's pose track (keypoints, visibility, masks, world landmarks).
            k_matrix: (3, 3) intrinsics, image pixels.
            T_cam_from_world: (4, 4) world (metres) -> camera, or None for an uncalibrated view.
        """
        return cls(
            k_matrix=np.asarray(k_matrix, dtype=np.float64),
            T_cam_from_world=None if T_cam_from_world is None else np.asarray(T_cam_from_world, np.float64),
            keypoints=np.asarray(track.keypoints_2d, dtype=np.float64),
            visibility=np.asarray(track.visibility, dtype=np.float64),
            masks=np.asarray(track.masks, dtype=np.uint8),
            mask_scale=float(track.mask_scale),
            image_size=(int(track.image_size[0]), int(track.image_size[1])),
            valid=~np.asarray(track.lost, dtype=bool),
            world=np.asarray(track.world, dtype=np.float64),
        )


@dataclass(frozen=True)
class TargetSettings:
    """Settings of :func:`solvers.target.shape.fit_target_shape`.

    The defaults were chosen on the synthetic turnarounds of ``tests/unit/test_target_shape.py``.

    Attributes:
        max_frames: frames used per pose group: the usable frames are split into this many equal runs
            and the best-seen frame of each is kept (a turnaround's headings stay evenly covered).
        yaw_hypotheses: initial headings tried per frame; the best keypoint fit is kept.
        init_iterations: linearisations of the per-frame keypoint fit that initialises each frame.
        init_pose_prior: that fit's pull towards the A-pose guess, per radian² (a weak pull leaves the
            heading to the spine).
        keypoint_iterations: stage 1, keypoints only, shape free (gives the metric size with several
            calibrated views; a wrong size left the poses distorted).
        pose_iterations: stage 2, keypoints and silhouettes, shape fixed.
        iterations: stage 3, keypoints and silhouettes, shape free.
        sigma_keypoint_px: keypoint error that counts as one unit, image pixels.
        sigma_silhouette_px: contour distance that counts as one unit, image pixels.
        refine_principal_point: in a synchronised group of three or more calibrated views, shift each
            view's principal point by the median of its keypoint residuals (``principal_rounds`` times
            in the keypoint stage, once more after the pose stage): one body in the world cannot explain
            a view being off by a constant image offset, its calibration can. Only part of the shifts is
            observable (a shift common to all views is the body moving up or turning; with cameras
            round the person, sideways shifts are the body moving across the floor); the body takes the
            rest, so the shifts are not calibration corrections to reuse (BENCHMARKS.md has its effect).
            Never done for one or two views.
        principal_rounds: rounds of (shift by the median residuals, refit the keypoint stage) before
            the pose stage; one more shift follows the pose stage (one round leaves a single view's error
            spread over all the views).
        max_principal_shift: the shift is clipped to this fraction of the image's longer side.
        sigma_reference_px: the two σ above are for a person this tall in the image (median vertical
            extent of the visible keypoints, eyes to heels, over the views' tracked frames); a taller
            person scales both up in proportion (BlazePose runs on a crop of the person, so its errors
            grow with the person's size), never down. None: the σ are absolute.
        robust_keypoint: Cauchy scale of the keypoint term, in σ units (a smaller scale let a leg stay
            crossed in a back view).
        robust_silhouette: Cauchy scale of the silhouette terms, in σ units.
        silhouette: λ of the silhouette terms (the vertex error is flat over a wide range; 0.3 balances
            keypoint RMS against IoU).
        contour_points: samples per (frame, view) and direction; each (frame, view) silhouette weighs
            as this many rows whatever its sampling.
        pose_prior: pull of the joint rotations towards zero, per radian².
        shape_prior: pull of the macros towards the start shape, per macro unit².
        height_sigma_m: σ of the given-height penalty, metres.
        world_height: without a given height, when no pose group is seen by two or more calibrated
            views (one camera sees a body and a larger one farther away alike, so the images cannot
            measure the size), take the height from the views' BlazePose world landmarks: height,
            gender and proportions fitted to their median limb lengths
            (:func:`solvers.source.shape_estimation.estimate_shape`, as Estimate Motion sizes its actor). The
            start shape and the shape prior's centre get that height and a height row holds it; the
            images fit the rest of the shape. The network reads the metric size from its fixed-size
            crop of the person, so the evidence does not depend on the person's pixel count. It is the
            network's guess, not a measurement. Off, or without world landmarks, the height is left to
            the images' faint cues (the height macro is not quite a scale; they change with the image
            size) and :attr:`TargetFit.warnings` says it is a guess.
        world_height_sigma_m: σ of that height row, metres. The images' pull on the size is spurious
            and changes with the image size, so the row must hold (a loose row lets the fit drift off
            the evidence).
        min_visibility: keypoints below this visibility are not used.
        joint_limits: keep the joints within :func:`solvers.body.skeleton.pose_bounds`.
        fit_macros: names of the macros fitted (the others keep the start shape's values).
        xtol: converged after two steps in a row moving no macro more than this and no pose entry more
            than ten times this (radians, metres).
        fix_label_swaps: relabel the frames whose left/right landmark labels are swapped
            (:func:`solvers.target.label_swaps.resolve_label_swaps`) before fitting; without it the back views
            of a turnaround fit a body turned round (regression for #5).
        swap_cross_view: with two or more synchronised calibrated views, choose those views' labels in
            their common frames by agreement across the views
            (:func:`solvers.target.label_agreement.resolve_label_agreement`: the labelling that triangulates
            consistently); the single-view resolver keeps the cells it cannot decide (a frame seen by one
            view, a half seen side-on), which matters where BlazePose swaps left and right almost every
            frame and the single-view resolver declines.
        init_triangulated: with two or more synchronised calibrated views, initialise each instant from
            the robust triangulation of its (relabelled) keypoints
            (:func:`solvers.target.initial.pose_from_points`: the root by Procrustes on the torso, then a
            per-frame LM of the landmarks onto the 3D points) where that reprojects the keypoints of all views
            better than the best one-view fit (a pose far from the A-pose starts close to its answer).
            Without a given height the start body is scaled to the triangulated limb lengths
            (:func:`solvers.target.initial.triangulated_start`; a default-size start leaves a tall person
            short).
        init_heading_smoothness: the initial headings' continuity weight per radian² per frame
            (:func:`solvers.target.initial.choose_hypotheses`); 0 keeps each frame's best keypoint fit.
        swap_sigma: :func:`solvers.target.label_swaps.resolve_label_swaps`'s ``sigma``, torso lengths per
            frame; also the jitter scale of the frame scores (a frame's score is divided by ``1 + (jitter / 2
            swap_sigma)²``).
        swap_cost: its ``swap_cost``.
        swap_agreement: its ``agreement``.
        twist_prior: pull of the limb, spine and neck joints' rotation about their own bone
            (:data:`TWIST_JOINTS`) towards none, per radian², on ``ω_j · d_j`` (d_j the bone's rest
            direction). A twist barely changes keypoints or silhouettes but turns the texture round the
            limb; 0 turns the term off.
        temporal: pull of consecutive fitted frames' joint rotations (ω_1 … ω_23) towards each other,
            per radian² per frame of gap (a gap of g frames weighs 1/g); 0 turns the term off.
        temporal_translation: the same for the root translation parameters (τ), per metre²; 0: off.
        hold_pose: "auto": one limb pose (ω_1 … ω_23) shared by all frames of a pose group, each frame
            keeping its own root rotation and translation, when it explains the keypoints nearly as well
            as a pose per frame (a person holding a pose: a turnaround). Stage 1 is run both ways and
            the group's keypoint errors (90th percentile) compared (``hold_tolerance``). "always";
            "never": a pose per frame. (The spread of the per-frame initial fits' limbs is no test: their
            depths are too ambiguous in one view.)
        hold_tolerance: ``hold_pose="auto"`` shares the limb pose of a group when its keypoint error
            with the shared pose exceeds that with a pose per frame by at most this fraction of the
            person's image height (the keypoints' median vertical extent).
        offsets: after the fit, fit free-form offsets along the rest normals to the silhouettes
            (:func:`solvers.target.offsets.fit_offsets`, shape and poses held; it uses
            ``sigma_silhouette_px``, ``robust_silhouette`` and ``contour_points`` too). Off by default;
            kept only when they raise the mean silhouette IoU.
        offset_iterations: its linearisations.
        offset_laplacian: its Laplacian weight λ_L, per metre².
        offset_symmetry: its left/right symmetry weight, per metre².
        offset_magnitude: its pull towards no offset, per metre².
        offset_max_m: the largest outward offset, metres (inward: at most a third of it).
    """

    max_frames: int = 24
    yaw_hypotheses: int = 8
    init_iterations: int = 12
    init_pose_prior: float = 3.0
    keypoint_iterations: int = 10
    pose_iterations: int = 6
    iterations: int = 30
    sigma_keypoint_px: float = 4.0
    sigma_silhouette_px: float = 2.0
    sigma_reference_px: float | None = 420.0
    refine_principal_point: bool = True
    principal_rounds: int = 3
    max_principal_shift: float = 0.03
    robust_keypoint: float = 6.0
    robust_silhouette: float = 3.0
    silhouette: float = 0.3
    contour_points: int = 200
    pose_prior: float = 0.01
    shape_prior: float = 1.0
    height_sigma_m: float = 0.001
    world_height: bool = True
    world_height_sigma_m: float = 0.003
    min_visibility: float = 0.3
    joint_limits: bool = True
    fit_macros: tuple[str, ...] = SHAPE_NAMES
    xtol: float = 1e-3
    fix_label_swaps: bool = True
    swap_cross_view: bool = True
    init_triangulated: bool = True
    init_heading_smoothness: float = 0.0
    swap_sigma: float = 0.1
    swap_cost: float = 1.0
    swap_agreement: float = 100.0
    twist_prior: float = 1.0
    temporal: float = 0.0
    temporal_translation: float = 0.0
    hold_pose: str = "auto"
    hold_tolerance: float = 0.045
    offsets: bool = False
    offset_iterations: int = 8
    offset_laplacian: float = 1.0e6
    offset_symmetry: float = 1.0e4
    offset_magnitude: float = 10.0
    offset_max_m: float = 0.15


#: Joints whose rotation about their own bone :attr:`TargetSettings.twist_prior` penalises, each with the
#: child joint that gives the bone's rest direction.
TWIST_JOINTS: tuple[tuple[str, str], ...] = (
    ("spine1", "spine2"),
    ("spine2", "spine3"),
    ("spine3", "neck"),
    ("neck", "head"),
    ("left_collar", "left_shoulder"),
    ("right_collar", "right_shoulder"),
    ("left_shoulder", "left_elbow"),
    ("right_shoulder", "right_elbow"),
    ("left_elbow", "left_wrist"),
    ("right_elbow", "right_wrist"),
    ("left_wrist", "left_hand"),
    ("right_wrist", "right_hand"),
    ("left_hip", "left_knee"),
    ("right_hip", "right_knee"),
    ("left_knee", "left_ankle"),
    ("right_knee", "right_ankle"),
)


HOLD_MODES = ("auto", "always", "never")


@dataclass(frozen=True)
class ViewFit:
    """One view's fitted poses and fit quality.

    Attributes:
        frames: (F_sel,) int64 indices into the view's frames.
        pose: (F_sel, 24, 3) float64 radians.
        trans: (F_sel, 3) float64 metres, fit frame: root translation.
        T_cam_from_fit: (4, 4) float64 fit frame -> camera (the world transform for a calibrated view,
            ``R_CAM_FROM_BODY`` for an uncalibrated one).
        silhouette_iou: mean IoU of the model and observed masks over the frames with a mask.
        silhouette_iou_frames: (F_sel,) float64, NaN where the frame had no usable mask.
        keypoint_rms_px: RMS error of the weighted keypoints, image pixels (after relabelling).
        label_swaps: the view's frames whose left/right labels were exchanged back before the fit
            (over all F frames of the view), or None when ``fix_label_swaps`` was off.
        held_pose: one limb pose was shared by all of the view's fitted frames
            (:attr:`TargetSettings.hold_pose`).
        principal_shift_px: (2,) float64 image pixels (du, dv) added to the view's principal point by
            :attr:`TargetSettings.refine_principal_point` (zeros when not refined): the fitted body
            projects through ``K`` with ``K[0, 2] += du``, ``K[1, 2] += dv``.
    """

    frames: IntArray
    pose: FloatArray
    trans: FloatArray
    T_cam_from_fit: FloatArray
    silhouette_iou: float
    silhouette_iou_frames: FloatArray
    keypoint_rms_px: float
    label_swaps: LabelSwaps | None = None
    held_pose: bool = False
    principal_shift_px: FloatArray = field(default_factory=lambda: np.zeros(2))


@dataclass(frozen=True)
class TargetFit:
    """The target person's body.

    Attributes:
        shape: (6,) float64 β, MakeHuman macros in [0, 1] (order of ``SHAPE_NAMES``).
        height_m: standing height of that body, metres.
        height_source: where the size came from: "given" (``height_m`` was given), "views" (two or more
            calibrated views of one pose group measured it), "world_landmarks" (BlazePose's metric world
            landmarks, :attr:`TargetSettings.world_height`) or "unmeasured" (none of these: the height is a
            guess, see ``warnings``).
        views: per input view, its fitted poses and quality.
        offsets: (V, 3) float64 metres, rest body space: free-form vertex offsets to add to
            ``model.rest(shape).vertices``, or None (not asked for, or dropped because they lowered the
            silhouette IoU).
        status: how the last stage ended (MAX_ITERATIONS is usual: the re-matched contours keep the
            steps from shrinking below ``xtol``; STALLED when no step of a linearisation lowered the cost;
            FAILED on non-finite parameters).
        iterations: linearisations of the three stages together.
        cost: robust objective at the end of the last stage (unitless).
        timings_s: seconds per stage: "select", "init", "keypoints", "pose", "shape", "metrics",
            ("offsets" when fitted), "total".
        warnings: one-line messages for the user (an unmeasured height).
    """

    shape: FloatArray
    height_m: float
    height_source: str
    views: tuple[ViewFit, ...]
    offsets: FloatArray | None
    status: SolveStatus
    iterations: int
    cost: float
    timings_s: dict[str, float]
    warnings: tuple[str, ...] = ()

    @property
    def silhouette_iou(self) -> float:
        """Mean of the views' silhouette IoU."""
        return float(np.nanmean([v.silhouette_iou for v in self.views]))

    @property
    def keypoint_rms_px(self) -> float:
        """Mean of the views' keypoint RMS, pixels."""
        return float(np.nanmean([v.keypoint_rms_px for v in self.views]))
