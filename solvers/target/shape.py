"""Body shape of the target person from video: keypoints and silhouettes of one or several views.

No bpy. Frames and units:
    * camera frame: OpenCV's, x right, y down, z forward, metres; image pixels with the origin at the
      top-left corner of the top-left pixel (u right, v down); mask pixels are image pixels times
      ``mask_scale`` (mask pixel (row i, column j) has its centre at image pixel ``(j + ½, i + ½) / s``).
    * fit frame: the frame the body's root pose lives in. For a calibrated view (``T_cam_from_world``
      given) it is the world, metres; for an uncalibrated (monocular) view it is the body space of
      :mod:`solvers.source.motion_fit`, seen by the camera as ``q_cam = R_CAM_FROM_BODY @ p_fit``.
    * body space: MakeHuman / SMPL, Y up, facing +Z, left +X, metres. Poses are SMPL axis-angle
      (24, 3) radians, each joint in its parent's frame; translations are the root translation.

Inputs: one or several :class:`TargetView`. Synchronised calibrated views share one pose per frame (in
the world); every other view has its own poses. Only up to ``max_frames`` frames per pose group are
fitted (:func:`select_frames`: evenly spread, the best-seen frame of each run).

Unknowns: one shape β (the six MakeHuman macros in [0, 1], :mod:`solvers.body.makehuman`) shared by every
frame and view, and per selected frame a pose block of D = 75 parameters ``(τ (3), ω_0 … ω_23 (72))``;
τ is the root translation, or for a block seen by one camera the root joint's position relative to
that camera over the body scale (:class:`ShapeProblem`), so that a change of height slides the body
along the camera's rays. Parameters: ``x = (β (6), block_0 (75), …, block_{B-1} (75))``.

Energy (residual rows, all unitless):
    1. keypoints, (K, 2): ``s_k (π(K (R q_l + t)) − x_l) / σ_kp`` for the BlazePose landmarks the body
       carries (:func:`solvers.body.landmarks.makehuman_correspondence`), Cauchy-robust; s_k² = visibility ×
       trust. Joint-centre landmarks are the shaped joints; the mesh landmarks (nose, eyes, ears,
       heels, toes) are anchored to a rest vertex by index plus a fixed offset, so they follow β.
    2. model contour → observed silhouette, (A,): ``s_a (d(π(v_a)) − o_a) / σ_sil`` with d the signed
       distance (image pixels, + outside) to the observed mask's boundary, bilinear on the mask grid,
       over the posed mesh's contour-generator vertices that project onto the outer boundary of the
       rendered model silhouette; o_a is the vertex's own signed distance to the rendered model outline
       (contour vertices of a polygon mesh lie up to a pixel inside it; without o the term inflated the
       body). Cauchy-robust.
    3. observed silhouette → model contour, (C,): ``s_c (n_c · (π(v_c) − c) − o_c) / σ_sil`` for the
       observed boundary points c (outward normal n_c), each matched to its nearest model contour
       vertex v_c. 2 and 3 are a symmetric chamfer between the two outlines; each (frame, view) weighs
       as ``contour_points`` rows per direction whatever its sampling.
    4. pose prior, (B, 69): ``sqrt(λ_prior) ω_j`` for j ≥ 1 (joint limits are box constraints); twist
       prior, (B, T): ``sqrt(λ_twist) d_j · ω_j`` over :data:`TWIST_JOINTS`, d_j the joint's rest bone
       direction (a twist about the bone barely changes keypoints or silhouettes but turns the texture
       round the limb).
    5. shape prior, (6,): ``sqrt(λ_shape) (β − β_0)``; and when the height H is given, (1,):
       ``(height(β) − H) / σ_h`` (σ_h = 1 mm). At the end the height macro is re-solved exactly
       (:meth:`MakeHumanBody.solve_height`, the other macros kept) so the body has height H to 0.1 mm;
       the poses are not refitted after that sub-millimetre change. Without H, when no pose group is
       seen by two or more calibrated views (the images cannot measure the size), the same row holds
       the height of the views' BlazePose world landmarks instead (σ_h = 3 mm, not re-solved;
       :attr:`TargetSettings.world_height`).
    6. temporal smoothness, (M,): ``sqrt(λ / g) (x_a − x_b)`` between the same parameter (ω_1 … ω_23, and
       the root translation τ) of consecutive fitted frames of a pose group, g frames apart
       (:func:`temporal_pairs`; off by default: the held pose below did far better).

Held poses (``TargetSettings.hold_pose``, "auto" by default): a person turning round in an A-pose keeps
every joint but the root still. Then one limb pose ω_1 … ω_23 is shared by all frames of a pose group
and each frame keeps only its root rotation and translation (a reparametrisation ``x = z[tie]``; the
damped normal equations are then solved as one sparse system instead of by the Schur complement).
"auto" runs stage 1 both ways and keeps the shared pose when it fits the keypoints nearly as well.
Measured on ``bench-target`` (48-frame synthetic turnaround, height given): reprojection error of the
fitted mesh 9.44 → 3.2 px (max 35 → 4.3), texture SSIM 0.327 → 0.45, SSIM against the true-pose bake
0.42 → 0.65, silhouette IoU 0.904 → 0.948, vertex error 4.4 → 2.1 mm (with ``twist_prior`` 1). The
temporal term at λ = 10 gave 8.1 px / 0.346; the twist prior alone at λ = 10 10.5 px / 0.333. On the
Pose2Sim person (4 calibrated views, stepping about) "auto" keeps a pose per frame.

Solver: each frame is initialised from its keypoints alone (several headings from an A-pose, batched
per-frame LM of :func:`solvers.source.motion_fit.fit_frames`, linear root translations over all its views);
with synchronised calibrated views, each instant's start is instead fitted in 3D to the robust
triangulation of its keypoints (:func:`pose_from_points`) where that reprojects them better; then three
stages of ICP-style Gauss-Newton / Levenberg-Marquardt: keypoints with β free; keypoints and
silhouettes with β fixed; both with β free. Each linearisation renders the model silhouettes
(:func:`render_silhouette`), picks the contour vertices and the observed-to-model matches (held fixed
for that step), and forms the normal equations with exact pose derivatives (skinning × FK × projection
× distance-field gradient) and β derivatives from forward differences of the rest body; the pose
blocks are eliminated (Schur complement) to a 6 × 6 system in β. A joint step rather than an
alternation (poses by LM, β by a derivative-free search, which was not tried): β and the depths are
coupled, and each β trial would need the poses re-fitted. The τ reparametrisation brought the
monocular height macro to its plateau in about 5 linearisations instead of about 20.

Measured (synthetic, 360 × 480 images, masks at scale 0.5, 1 px keypoint noise, 2 shared cores; the
test settings ``contour_points=150``, 8/4/10 iterations, ≈ 6-8 s a fit):
    * turnaround, one uncalibrated camera, 12 frames, height given: height exact, rest-vertex error
      0.5-3.4 mm after rigid alignment (the default macros with that height: 8.5 mm), IoU 0.97;
    * the same without the height: the shape up to scale is found (0.8-2.3 mm after a similarity
      alignment) but not the size from the images: height −2.5 to −7.4 cm, and the same turnaround at
      150 and 1080 px wide 1 to 10 cm apart. One camera sees a body and a larger one farther away
      alike, and MakeHuman's height macro is close to a pure scale (the 2.05 m body and a 1.96 m one
      differ by 3.4 mm after scaling). So the size comes from the world landmarks: within 1.6 cm of
      the truth and 0.6 cm between the two sizes (``tests/unit/test_target_height.py``, whose world
      landmarks are the truth's; BlazePose's are a guess): give the height, or use calibrated views;
    * two calibrated views, 6 frames, height not given: height within 0.4 cm, vertex error 0.9-1.7 mm.

Free-form offsets (``TargetSettings.offsets``, off by default): after the shape stage, a scalar offset
per rest vertex along its normal is fitted to the silhouettes with the shape and poses held
(:func:`solvers.target.offsets.fit_offsets`: contour chamfer, Laplacian, left/right symmetry and
magnitude terms), for loose clothing and hair; ``TargetFit.offsets`` then holds them and the views'
silhouette IoU is that of the body with them.

Not done: lens distortion (undistort the keypoints and masks first).
"""

from __future__ import annotations

import logging
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import cv2
import numpy as np
import numpy.typing as npt
from scipy import sparse
from scipy.sparse import linalg as sparse_linalg
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from ..body.body_model import RestBody
from ..body.camera import MIN_DEPTH_M, R_CAM_FROM_BODY, project
from ..body.kinematic_jacobian import (
    AttachedPoints,
    ancestors,
    attached_positions,
    point_jacobian,
    so3_left_jacobian,
)
from ..body.kinematics import FKResult, FloatArray, forward_kinematics
from ..body.landmarks import N_LANDMARKS, makehuman_correspondence
from ..body.makehuman import SHAPE_NAMES, MakeHumanBody
from ..body.skeleton import N_JOINTS, PARENTS, joint_index, pose_bounds
from ..errors import Cancelled, SolverInputError, TrackingError
from ..source.motion_fit import (
    D,
    FitWeights,
    LMSettings,
    SolveStatus,
    WindowProblem,
    fit_frames,
    initial_translation,
)
from .checks import person_height_px

if TYPE_CHECKING:
    from ..source.pose_video import PoseTrack

log = logging.getLogger(__name__)

IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
UInt8Array = npt.NDArray[np.uint8]

S = len(SHAPE_NAMES)
#: Observed mask pixels >= this are the person.
MASK_THRESHOLD = 128
#: A (frame, view) silhouette with fewer person pixels than this is not used.
MIN_MASK_PIXELS = 20
_ANCESTORS = ancestors(PARENTS)


# --------------------------------------------------------------------------------------------------
# Public data
# --------------------------------------------------------------------------------------------------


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
    """Settings of :func:`fit_target_shape`.

    The defaults were chosen on the synthetic turnarounds of ``tests/unit/test_target_shape.py``.

    Attributes:
        max_frames: frames used per pose group: the usable frames are split into this many equal runs
            and the best-seen frame of each is kept (a turnaround's headings stay evenly covered).
        yaw_hypotheses: initial headings tried per frame; the best keypoint fit is kept.
        init_iterations: linearisations of the per-frame keypoint fit that initialises each frame.
        init_pose_prior: that fit's pull towards the A-pose guess, per radian² (0.01 left the heading
            to the spine: root errors up to 58°; 3 kept them within 13°).
        keypoint_iterations: stage 1, keypoints only, shape free (gives the metric size with several
            calibrated views: 40 cm of height error otherwise left the poses distorted).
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
            rest, so the shifts are not calibration corrections to reuse. On the Pose2Sim views it raised
            the four views' IoU from 0.78/0.88/0.76/0.89 to 0.91/0.90/0.89/0.90 (BENCHMARKS.md). Never done
            for one or two views.
        principal_rounds: rounds of (shift by the median residuals, refit the keypoint stage) before
            the pose stage; one more shift follows the pose stage. One round left 9 px of a synthetic
            9 px error spread over all three views.
        max_principal_shift: the shift is clipped to this fraction of the image's longer side.
        sigma_reference_px: the two σ above are for a person this tall in the image (median vertical
            extent of the visible keypoints, eyes to heels, over the views' tracked frames); a taller
            person scales both up in proportion (BlazePose runs on a crop of the person, so its errors
            grow with the person's size), never down. None: the σ are absolute. On the bench-target
            turnaround at 1080×1920 (a person 825 px tall) the unscaled σ gave IoU 0.880 and +147 mm of
            height error without the height, scaled 0.906 and −60 mm (at 540×960: 0.948, −64 mm).
        robust_keypoint: Cauchy scale of the keypoint term, in σ units (3 let a leg stay crossed in a
            back view, IoU 0.61; 6 did not).
        robust_silhouette: Cauchy scale of the silhouette terms, in σ units.
        silhouette: λ of the silhouette terms (0.03 to 1 gave 2.6-4.1 mm vertex error alike; 0.3
            balances keypoint RMS against IoU).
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
            crop of the person, so the evidence does not depend on the person's pixel count (on
            Pose2Sim cam01, 30 frames, 104 to 723 px tall: 1.656-1.667 m). It is the network's guess,
            not a measurement (the same person measures 1.77 m from the 4 calibrated views). Off, or
            without world landmarks, the height is left to the images' faint cues (the height macro is
            not quite a scale; that gave 1.47-1.86 m on the same clip at 240-1080 px wide) and
            :attr:`TargetFit.warnings` says it is a guess.
        world_height_sigma_m: σ of that height row, metres. The images' pull on the size is spurious
            and changes with the image size, so the row must hold: 0.01 left the fit up to 1.1 cm off
            the evidence on that clip, 0.003 within 0.1 cm.
        min_visibility: keypoints below this visibility are not used.
        joint_limits: keep the joints within :func:`solvers.body.skeleton.pose_bounds`.
        fit_macros: names of the macros fitted (the others keep the start shape's values).
        xtol: converged after two steps in a row moving no macro more than this and no pose entry more
            than ten times this (radians, metres).
        fix_label_swaps: relabel the frames whose left/right landmark labels are swapped
            (:func:`resolve_label_swaps`) before fitting; without it the back views of a turnaround fit a
            body turned round (regression for #5).
        swap_cross_view: with two or more synchronised calibrated views, choose those views' labels in
            their common frames by agreement across the views
            (:func:`solvers.target.multiview.resolve_label_agreement`: the labelling that triangulates
            consistently); the single-view resolver keeps the cells it cannot decide (a frame seen by one
            view, a half seen side-on). On the Pose2Sim person (4 views, no height) it relabelled 26 of
            cam02's frames 41-74, where BlazePose swaps left and right almost every frame and the
            single-view resolver declines: cam02's keypoint RMS 161 -> 38 px, the other views' 50.6 /
            39.6 / 44.7 -> 42.6 / 36.4 / 46.3 px; silhouette IoU unchanged (0.772 mean); about 8 s for
            100 frames.
        init_triangulated: with two or more synchronised calibrated views, initialise each instant from
            the robust triangulation of its (relabelled) keypoints (:func:`pose_from_points`: the root by
            Procrustes on the torso, then a per-frame LM of the landmarks onto the 3D points) where that
            reprojects the keypoints of all views better than the best one-view fit. On the Pose2Sim
            person (4 views, no height; issue #5) it was kept in all 24 frames: silhouette IoU per view
            0.733 / 0.830 / 0.710 / 0.817 -> 0.777 / 0.872 / 0.741 / 0.884, keypoint RMS 42.6 / 38.4 / 36.4
            / 46.3 -> 29.8 / 24.1 / 30.3 / 24.3 px, fitted landmarks to the triangulation 5.2 -> 4.3 cm
            median (90th percentile 14.3 -> 8.9 cm). On 3 synthetic views of a pose far from the A-pose
            the start's joint error fell from 121 to 11 mm (median). Without a given height the start
            body is scaled to the triangulated limb lengths (:func:`_size_ratio`; the default-size start
            left a 2.05 m synthetic person at 1.83 m).
        init_heading_smoothness: the initial headings' continuity weight per radian² per frame
            (:func:`choose_hypotheses`); 0 keeps each frame's best keypoint fit.
        swap_sigma: :func:`resolve_label_swaps`'s ``sigma``, torso lengths per frame; also the jitter
            scale of the frame scores (a frame's score is divided by ``1 + (jitter / 2 swap_sigma)²``).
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
            depths are too ambiguous in one view, 0.23 m of wrist and ankle spread on a held turnaround
            against 0.45 m on a person stepping about.)
        hold_tolerance: ``hold_pose="auto"`` shares the limb pose of a group when its keypoint error
            with the shared pose exceeds that with a pose per frame by at most this fraction of the
            person's image height (the keypoints' median vertical extent). Measured excess: 2.7 % on the
            bench-target turnaround (held), 6.5 % on a synthetic arm raised every other frame, 11.8 % on
            the Pose2Sim person stepping about.
        offsets: after the fit, fit free-form offsets along the rest normals to the silhouettes
            (:func:`solvers.target.offsets.fit_offsets`, shape and poses held; it uses
            ``sigma_silhouette_px``, ``robust_silhouette`` and ``contour_points`` too). Off by default
            (see that module for measurements); kept only when they raise the mean silhouette IoU.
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
            steps from shrinking below ``xtol``; FAILED on non-finite parameters).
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


# --------------------------------------------------------------------------------------------------
# Left/right label swaps (BlazePose on a body seen from behind)
# --------------------------------------------------------------------------------------------------

#: BlazePose (left, right) landmark pairs; the nose (0) has no partner.
LR_PAIRS: tuple[tuple[int, int], ...] = (
    (1, 4),
    (2, 5),
    (3, 6),
    (7, 8),
    (9, 10),
    *((i, i + 1) for i in range(11, N_LANDMARKS, 2)),
)
#: (33,) int64: each BlazePose landmark's mirror partner (the nose is its own).
MIRROR_LANDMARKS: IntArray = np.arange(N_LANDMARKS, dtype=np.int64)
for _l, _r in LR_PAIRS:
    MIRROR_LANDMARKS[_l], MIRROR_LANDMARKS[_r] = _r, _l
#: First landmark of the lower body (hips, knees, ankles, heels, toes); face and arms come before it.
FIRST_LOWER_LANDMARK = 23


@dataclass(frozen=True)
class LabelSwaps:
    """Frames whose left/right landmark labels were found swapped, per body half.

    Attributes:
        upper: (F,) bool, the face and arm labels (BlazePose landmarks 1-22) are swapped.
        lower: (F,) bool, the hip and leg labels (23-32) are swapped.
        jitter: (F,) float64, torso lengths: visibility-weighted RMS distance of a frame's relabelled
            left-right offsets from the mean of its neighbours' (0 where not valid). Large where
            BlazePose misplaced limbs for a frame (a hand pulled onto the body in a back view).
        cost: the path's cost (unitless, see :func:`resolve_label_swaps`).
    """

    upper: BoolArray
    lower: BoolArray
    jitter: FloatArray
    cost: float

    @property
    def n_swapped(self) -> int:
        """Frames with either half swapped."""
        return int(np.count_nonzero(self.upper | self.lower))

    def apply(self, keypoints: npt.ArrayLike, visibility: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Keypoints and visibility with the swapped halves' labels exchanged back.

        Args:
            keypoints: (F, 33, 2) float, image pixels.
            visibility: (F, 33) float in [0, 1].

        Returns:
            (F, 33, 2) float64 keypoints and (F, 33) float64 visibility, relabelled.
        """
        kp = np.array(keypoints, dtype=np.float64)
        vis = np.array(visibility, dtype=np.float64)
        lower = np.arange(N_LANDMARKS) >= FIRST_LOWER_LANDMARK
        for rows, half in ((self.upper, ~lower), (self.lower, lower)):
            idx = np.where(half, MIRROR_LANDMARKS, np.arange(N_LANDMARKS))
            f = np.flatnonzero(rows)
            kp[f] = kp[f][:, idx]
            vis[f] = vis[f][:, idx]
        return kp, vis


def resolve_label_swaps(
    keypoints: npt.ArrayLike,
    visibility: npt.ArrayLike,
    valid: npt.ArrayLike | None = None,
    *,
    sigma: float = 0.1,
    first_order: float = 0.05,
    swap_cost: float = 1.0,
    agreement: float = 100.0,
    min_offset: float = 0.15,
) -> LabelSwaps:
    """Find the frames of a track whose left/right labels are swapped (a body seen from behind).

    BlazePose often labels a body seen from behind as if it faced the camera: left and right swap, and a
    body turned round (the mirror explanation of the same 2D points) then fits them best. The swap itself
    is the cue: across the image, a person's left-right offsets move continuously (they pass through
    zero only as the body turns side-on), while a label swap flips them all at once. For each left/right
    landmark pair p the signed offset ``d_p = (x_left - x_right) · n / L`` (n the image direction
    perpendicular to the torso, hip centre to shoulder centre; L the torso length; both unchanged by a
    swap) is followed through the valid frames with a Viterbi over four labellings per frame, one swap
    flag for the upper body (face and arms) and one for the lower body (hips and legs), BlazePose
    swapping them separately near the back view. Costs, with c = ±d the offsets relabelled by a state
    and s = Δc / g the slope between consecutive valid frames (g frames apart):

    * over three consecutive valid frames, the bend ``Σ_p w_p (s_next,p − s_prev,p)² / σ²`` (second
      order: an offset crossing zero at a side view goes straight on, where a swap there would bounce
      back; a first-order cost would prefer the bounce), plus ``first_order · Σ_p w_p s_p² g / σ²``;
      w_p the smallest of the pair's visibilities in those frames;
    * per frame, ``swap_cost`` per swapped half (so the labelling seen in most frames is kept: the
      relabelling of every frame explains the offsets equally well), and ``agreement · w ·
      max(0, −c_shoulders c_hips)`` (shoulders and hips face the same way; the legs may cross); a half
      whose visibility-weighted RMS offset is below ``min_offset`` (seen side-on: no evidence either
      way) is never relabelled.

    A track without a discontinuity (a front-facing video) is left as it is, and so is one where the
    path would relabel most frames (offsets too noisy to trust). Not resolved: a swap that
    starts exactly at a side view (the offsets are near zero there), and a back-only video (every frame
    swapped alike).

    Args:
        keypoints: (F, 33, 2) float BlazePose landmarks, image pixels.
        visibility: (F, 33) float in [0, 1].
        valid: (F,) bool, frames with the person tracked (None: all); the others are never swapped.
        sigma: expected bend (change of slope) of an offset between consecutive frames, torso lengths.
        first_order: weight of the slope term relative to the bend.
        swap_cost: cost of relabelling one half of one frame.
        agreement: weight of the upper/lower agreement term, per torso length².
        min_offset: RMS offset below which a half is not relabelled, torso lengths.

    Returns:
        LabelSwaps.

    Raises:
        SolverInputError: bad shapes or a non-positive sigma.
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    vis = np.asarray(visibility, dtype=np.float64)
    n = kp.shape[0] if kp.ndim == 3 else -1
    ok = np.ones(max(n, 0), dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    if kp.shape != (n, N_LANDMARKS, 2) or vis.shape != (n, N_LANDMARKS) or ok.shape != (n,):
        raise SolverInputError(
            f"resolve_label_swaps needs keypoints (F, 33, 2), visibility (F, 33) and valid (F,), got "
            f"{kp.shape}, {vis.shape}, {ok.shape}"
        )
    if not sigma > 0:
        raise SolverInputError(f"sigma must be positive (torso lengths per frame), got {sigma}")
    none = np.zeros(n, dtype=bool)
    ok = ok & np.all(np.isfinite(kp), axis=(1, 2)) & np.all(np.isfinite(vis), axis=1)
    frames = np.flatnonzero(ok)
    if frames.size < 2:
        return LabelSwaps(none, none.copy(), np.zeros(n), 0.0)
    left = np.array([a for a, _ in LR_PAIRS])
    right = np.array([b for _, b in LR_PAIRS])
    lower = left >= FIRST_LOWER_LANDMARK
    p = kp[frames]
    axis = 0.5 * (p[:, 11] + p[:, 12]) - 0.5 * (p[:, 23] + p[:, 24])
    torso = np.linalg.norm(axis, axis=1)
    scale = np.maximum(torso, 0.5 * float(np.median(torso)) + 1e-9)
    u = axis / np.maximum(torso, 1e-9)[:, None]
    normal = np.stack([-u[:, 1], u[:, 0]], axis=1)
    d = np.einsum("fpc,fc->fp", p[:, left] - p[:, right], normal) / scale[:, None]  # (T, P)
    w = np.clip(np.minimum(vis[frames][:, left], vis[frames][:, right]), 0.0, 1.0)
    # states 0..3: (upper swapped, lower swapped) = divmod(state, 2)
    flips = np.array([[1.0 - 2.0 * (s // 2), 1.0 - 2.0 * (s % 2)] for s in range(4)])  # (4, 2)
    half = lower.astype(np.int64)
    sign = flips[:, half]  # (4, P) relabelling sign of each pair per state
    # torso: shoulders (upper half) and hips (lower half) face the same way
    sh, hp = LR_PAIRS.index((11, 12)), LR_PAIRS.index((23, 24))
    torso_w = np.minimum(w[:, sh], w[:, hp])
    twist = (flips[:, 0] * flips[:, 1])[None] * (d[:, sh] * d[:, hp])[:, None]  # (T, 4) c_sh c_hip
    unary = swap_cost * np.sum(flips < 0, axis=1)[None] + agreement * torso_w[:, None] * np.maximum(
        0.0, -twist
    )
    # a half seen side-on (all its offsets small) carries no evidence of a swap: never relabel it
    rms = np.stack(
        [
            np.sqrt(
                np.sum((w * d**2)[:, half == h], axis=1) / np.maximum(np.sum(w[:, half == h], axis=1), 1e-9)
            )
            for h in (0, 1)
        ],
        axis=1,
    )  # (T, 2)
    side_on = (rms < min_offset)[:, None, :] & (flips < 0)[None]  # (T, 4, 2)
    unary = unary + np.where(side_on.any(axis=2), np.inf, 0.0)
    gap = np.diff(frames).astype(np.float64)
    c_all = sign[None] * d[:, None, :]  # (T, 4, P) offsets relabelled by each state

    def slope(t: int) -> FloatArray:  # (4 at t, 4 at t+1, P)
        out: FloatArray = (c_all[t + 1][None] - c_all[t][:, None]) / gap[t]
        return out

    # second-order chain: the Viterbi state at t is the pair (state at t-1, state at t), 16 values
    w01 = np.minimum(w[0], w[1])
    pair_cost = (
        unary[0][:, None]
        + unary[1][None]
        + first_order * np.sum(w01 * slope(0) ** 2 * gap[0], axis=-1) / sigma**2
    )  # (4 a, 4 b)
    back = np.zeros((frames.size, 4, 4), dtype=np.int64)  # back[t, b, c]: best a at t-2
    for t in range(2, frames.size):
        s_prev, s_next = slope(t - 2), slope(t - 1)  # (a, b, P), (b, c, P)
        ww = np.minimum(np.minimum(w[t - 2], w[t - 1]), w[t])
        bend = s_next[None] - s_prev[:, :, None]  # (a, b, c, P)
        soft = min(1.0, 2.0 / (gap[t - 2] + gap[t - 1]))  # lost frames in between: less certain
        trans = soft * np.sum(ww * bend**2, axis=-1) / sigma**2  # (a, b, c)
        trans += (first_order * np.sum(ww * s_next**2 * gap[t - 1], axis=-1) / sigma**2)[None]
        total = pair_cost[:, :, None] + trans  # (a, b, c)
        back[t] = np.argmin(total, axis=0)
        pair_cost = np.min(total, axis=0) + unary[t][None]
    state = np.zeros(frames.size, dtype=np.int64)
    b_last, c_last = np.unravel_index(int(np.argmin(pair_cost)), (4, 4))
    state[-2], state[-1] = int(b_last), int(c_last)
    for t in range(frames.size - 1, 1, -1):
        state[t - 2] = back[t, state[t - 1], state[t]]
    cost = pair_cost
    if np.count_nonzero(state) > frames.size // 2:
        # the minority labelling would be BlazePose's: the offsets are too noisy to tell, keep them
        state[:] = 0
    upper, low = none.copy(), none.copy()
    upper[frames] = state // 2 == 1
    low[frames] = state % 2 == 1
    c = sign[state] * d  # (T, P) relabelled offsets
    nb = np.concatenate([c[1:2], 0.5 * (c[:-2] + c[2:]), c[-2:-1]]) if frames.size > 2 else c[::-1]
    wj = np.minimum(
        w, np.concatenate([w[1:2], np.minimum(w[:-2], w[2:]), w[-2:-1]]) if frames.size > 2 else w
    )
    jitter = np.zeros(n)
    jitter[frames] = np.sqrt(np.sum(wj * (c - nb) ** 2, axis=1) / np.maximum(wj.sum(axis=1), 1e-9))
    return LabelSwaps(upper=upper, lower=low, jitter=jitter, cost=float(cost.min()))


# --------------------------------------------------------------------------------------------------
# Silhouettes
# --------------------------------------------------------------------------------------------------


def render_silhouette(
    vertices_cam: npt.ArrayLike,
    faces: npt.ArrayLike,
    k_matrix: npt.ArrayLike,
    size: tuple[int, int],
    *,
    closed: bool = False,
) -> UInt8Array:
    """Binary silhouette of a triangle mesh: the union of its projected triangles.

    A pixel is set when its centre lies inside (or on an edge of) a projected triangle; triangles with a
    vertex behind ``MIN_DEPTH_M`` are skipped. Vectorised edge-function rasterisation (cv2.fillPoly with
    many polygons fills by parity, so overlapping triangles would cancel). About 10 ms for the MakeHuman
    body at 180 x 240 with ``closed=True`` (2 cores).

    Args:
        vertices_cam: (V, 3) float, metres, OpenCV camera frame.
        faces: (T, 3) int triangle vertex indices (counter-clockwise seen from outside when ``closed``).
        k_matrix: (3, 3) intrinsics of the output image, pixels (for a mask at scale s of an image with
            intrinsics K use ``diag(s, s, 1) @ K``).
        size: (width, height) of the output, pixels.
        closed: the mesh is closed (watertight, like the MakeHuman body): only the triangles facing the
            camera are drawn, which gives the same silhouette in half the time.

    Returns:
        (height, width) uint8, 255 inside, 0 outside.

    Raises:
        SolverInputError: bad shapes or size.
    """
    v = np.asarray(vertices_cam, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    w, h = int(size[0]), int(size[1])
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or w < 1 or h < 1:
        raise SolverInputError(
            f"render_silhouette needs vertices (V, 3), faces (T, 3) and a positive size, "
            f"got {v.shape}, {f.shape}, {size}"
        )
    if f.size and (f.min() < 0 or f.max() >= v.shape[0]):
        raise SolverInputError(f"faces index vertices 0..{v.shape[0] - 1}, got {f.min()}..{f.max()}")
    out = np.zeros((h, w), dtype=np.uint8)
    z = v[:, 2] > MIN_DEPTH_M
    f = f[z[f[:, 0]] & z[f[:, 1]] & z[f[:, 2]]]
    if closed:
        f = f[_facing(v, f)]
    if f.size == 0:
        return out
    uv = project(k_matrix, v) - 0.5  # pixel-index coordinates: pixel centres at integers
    x0, x1, x2 = uv[f[:, 0], 0], uv[f[:, 1], 0], uv[f[:, 2], 0]
    y0, y1, y2 = uv[f[:, 0], 1], uv[f[:, 1], 1], uv[f[:, 2], 1]
    lx = np.maximum(np.ceil(np.minimum(np.minimum(x0, x1), x2) - 1e-9), 0).astype(np.int64)
    ly = np.maximum(np.ceil(np.minimum(np.minimum(y0, y1), y2) - 1e-9), 0).astype(np.int64)
    hx = np.minimum(np.floor(np.maximum(np.maximum(x0, x1), x2) + 1e-9), w - 1).astype(np.int64)
    hy = np.minimum(np.floor(np.maximum(np.maximum(y0, y1), y2) + 1e-9), h - 1).astype(np.int64)
    area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
    keep = np.flatnonzero((hx >= lx) & (hy >= ly) & (np.abs(area) > 1e-12))
    flip = area[keep] < 0  # make every triangle counter-clockwise in (x right, y down) coordinates
    tri = np.stack([x0[keep], y0[keep], x1[keep], y1[keep], x2[keep], y2[keep]], axis=1)
    tri[flip, 2:4], tri[flip, 4:6] = tri[flip, 4:6], tri[flip, 2:4].copy()
    lx, ly, ex, ey = lx[keep], ly[keep], hx[keep] - lx[keep] + 1, hy[keep] - ly[keep] + 1
    side = np.maximum(ex, ey)
    for lo_side, hi_side in ((1, 1), (2, 2), (3, 4), (5, 8), (9, 16), (17, 64), (65, 1 << 30)):
        sel = np.flatnonzero((side >= lo_side) & (side <= hi_side))
        if sel.size == 0:
            continue
        m = int(side[sel].max())
        oy, ox = np.divmod(np.arange(m * m), m)
        step = max(1, 2_000_000 // (m * m))
        for s0 in range(0, sel.size, step):
            idx = sel[s0 : s0 + step]
            px = lx[idx, None] + ox[None]
            py = ly[idx, None] + oy[None]
            ok = (ox[None] < ex[idx, None]) & (oy[None] < ey[idx, None])
            t = tri[idx]
            for a, b in ((0, 2), (2, 4), (4, 0)):
                ax, ay, bx, by = t[:, a, None], t[:, a + 1, None], t[:, b, None], t[:, b + 1, None]
                ok &= (bx - ax) * (py - ay) - (by - ay) * (px - ax) >= -1e-9
            out[py[ok], px[ok]] = 255
    return out


def _facing(v_cam: FloatArray, faces: npt.NDArray[np.int64]) -> BoolArray:
    """(T,) bool, the triangle's outward normal points towards the camera (counter-clockwise faces)."""
    a, b, c = v_cam[faces[:, 0]], v_cam[faces[:, 1]], v_cam[faces[:, 2]]
    # (b - a) × (c - a) · (-a) = -a · (b × c)
    det = (
        a[:, 0] * (b[:, 1] * c[:, 2] - b[:, 2] * c[:, 1])
        + a[:, 1] * (b[:, 2] * c[:, 0] - b[:, 0] * c[:, 2])
        + a[:, 2] * (b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0])
    )
    return np.asarray(det < 0)


def silhouette_iou(model_mask: npt.ArrayLike, observed_mask: npt.ArrayLike) -> float:
    """Intersection over union of two masks of the same size.

    Args:
        model_mask: (h, w) bool, or uint8 0..255 (>= 128 is inside).
        observed_mask: (h, w) the same.

    Returns:
        IoU in [0, 1]; 1.0 when both are empty.

    Raises:
        SolverInputError: the masks differ in shape.
    """
    a, b = _binary(model_mask), _binary(observed_mask)
    if a.shape != b.shape:
        raise SolverInputError(f"masks differ in shape: {a.shape} and {b.shape}; render at the mask's size")
    union = int(np.count_nonzero(a | b))
    return 1.0 if union == 0 else float(np.count_nonzero(a & b)) / union


def _binary(mask: npt.ArrayLike) -> BoolArray:
    m = np.asarray(mask)
    if m.dtype == np.bool_:
        return m
    return np.asarray(m >= MASK_THRESHOLD)


def signed_distance(mask: npt.ArrayLike) -> FloatArray:
    """Signed distance to a binary mask's boundary, pixels: + outside, − inside, 0 half-way between.

    Args:
        mask: (h, w) bool, or uint8 (>= 128 is inside).

    Returns:
        (h, w) float64, at the pixel centres.
    """
    m = _binary(mask)
    if not m.any():
        return np.full(m.shape, float(np.hypot(m.shape[0], m.shape[1])))
    if m.all():
        return np.full(m.shape, -float(np.hypot(m.shape[0], m.shape[1])))
    m8 = m.astype(np.uint8)
    outside = cv2.distanceTransform(1 - m8, cv2.DIST_L2, cv2.DIST_MASK_PRECISE).astype(np.float64)
    inside = cv2.distanceTransform(m8, cv2.DIST_L2, cv2.DIST_MASK_PRECISE).astype(np.float64)
    out: FloatArray = np.where(m, 0.5 - inside, outside - 0.5)
    return out


def _bilinear(grid: FloatArray, xy: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Bilinear value (N,) and exact gradient (N, 2) of ``grid`` at index coordinates xy (N, 2) = (col, row).

    Outside the grid the value is clamped and the gradient across that border is zero.
    """
    h, w = grid.shape
    x = np.clip(xy[:, 0], 0.0, w - 1.0)
    y = np.clip(xy[:, 1], 0.0, h - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), max(w - 2, 0))
    y0 = np.minimum(np.floor(y).astype(np.int64), max(h - 2, 0))
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = x - x0, y - y0
    g00, g01, g10, g11 = grid[y0, x0], grid[y0, x1], grid[y1, x0], grid[y1, x1]
    val = (1 - fy) * ((1 - fx) * g00 + fx * g01) + fy * ((1 - fx) * g10 + fx * g11)
    gx = (1 - fy) * (g01 - g00) + fy * (g11 - g10)
    gy = (1 - fx) * (g10 - g00) + fx * (g11 - g01)
    inside_x = (xy[:, 0] >= 0.0) & (xy[:, 0] <= w - 1.0)
    inside_y = (xy[:, 1] >= 0.0) & (xy[:, 1] <= h - 1.0)
    return val, np.stack([gx * inside_x, gy * inside_y], axis=1)


def _observed_contour(sdf: FloatArray, n_max: int) -> tuple[FloatArray, FloatArray]:
    """Boundary points (N, 2) of an observed mask and their outward normals (N, 2), mask index coords.

    Inside pixels with an outside 4-neighbour, moved half a pixel outwards; pixels on the image border
    are left out (the person is cut there, not outlined). At most ``n_max``, evenly strided.
    """
    inside = sdf < 0
    edge = np.zeros_like(inside)
    edge[1:-1, 1:-1] = inside[1:-1, 1:-1] & ~(
        inside[:-2, 1:-1] & inside[2:, 1:-1] & inside[1:-1, :-2] & inside[1:-1, 2:]
    )
    rows, cols = np.nonzero(edge)
    if rows.size == 0:
        return np.zeros((0, 2)), np.zeros((0, 2))
    stride = max(1, int(np.ceil(rows.size / n_max)))
    pts = np.stack([cols, rows], axis=1).astype(np.float64)[::stride]
    val, grad = _bilinear(sdf, pts)
    norm = np.linalg.norm(grad, axis=1, keepdims=True)
    n = grad / np.maximum(norm, 1e-9)
    return pts - val[:, None] * n, n


# --------------------------------------------------------------------------------------------------
# Skinned sample points and the fixed structure of one linearisation
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SkinnedPoints:
    """Body points that follow both pose and shape: ``q = Σ_k w_k (p_jk + R_jk (r(β) − J_jk(β)))``.

    ``r(β) = A(β)[source] + delta`` with ``A = [rest vertices (V); rest joints (24)]`` (a joint centre is
    source ``V + j``). Mesh vertices carry their skinning weights; landmarks ride on one joint.

    Attributes:
        block: (N,) int64 pose block of each point.
        unit: (N,) int64 observation unit (frame, view) of each point.
        source: (N,) int64 row of A.
        delta: (N, 3) float64 metres, body space, fixed rest offset from that row.
        joints: (N, 4) int64 influencing joints.
        weights: (N, 4) float64 influence weights (rows sum to 1; unused slots 0).
    """

    block: IntArray
    unit: IntArray
    source: IntArray
    delta: FloatArray
    joints: IntArray
    weights: FloatArray

    @property
    def size(self) -> int:
        """N."""
        return int(self.block.size)

    @staticmethod
    def concat(parts: list[SkinnedPoints]) -> SkinnedPoints:
        """Stack several point sets."""
        if not parts:
            return _empty_points()
        return SkinnedPoints(
            block=np.concatenate([p.block for p in parts]),
            unit=np.concatenate([p.unit for p in parts]),
            source=np.concatenate([p.source for p in parts]),
            delta=np.concatenate([p.delta for p in parts]),
            joints=np.concatenate([p.joints for p in parts]),
            weights=np.concatenate([p.weights for p in parts]),
        )


def _empty_points() -> SkinnedPoints:
    z = np.zeros(0, dtype=np.int64)
    return SkinnedPoints(z, z, z, np.zeros((0, 3)), np.zeros((0, 4), np.int64), np.zeros((0, 4)))


@dataclass(frozen=True)
class _Landmarks:
    """The 33 BlazePose landmarks as skinned-point templates (trusted ones only)."""

    ids: IntArray  # (P,) landmark indices used
    trust: FloatArray  # (P,)
    source: IntArray  # (P,)
    delta: FloatArray  # (P, 3)
    joint: IntArray  # (P,)


def _landmarks(model: MakeHumanBody, rest: RestBody) -> _Landmarks:
    corr = makehuman_correspondence(model, rest)
    ids = np.flatnonzero(corr.trust > 0)
    n_v = rest.vertices.shape[0]
    src = np.zeros(ids.size, dtype=np.int64)
    delta = np.zeros((ids.size, 3))
    joint = corr.points.joints[ids].astype(np.int64)
    for k, i in enumerate(ids):
        off = corr.points.offsets[i]
        if np.allclose(off, 0.0):
            src[k] = n_v + joint[k]
        else:
            p = rest.joints[joint[k]] + off
            nearest = int(np.argmin(np.sum((rest.vertices - p) ** 2, axis=1)))
            src[k], delta[k] = nearest, p - rest.vertices[nearest]
    return _Landmarks(ids=ids.astype(np.int64), trust=corr.trust[ids], source=src, delta=delta, joint=joint)


@dataclass(frozen=True)
class ShapeProblem:
    """Everything one linearisation of the energy holds fixed (see the module docstring for the terms).

    U observation units, each one (pose block, view). Units index the per-unit arrays.

    Attributes:
        model: the MakeHuman body.
        n_blocks: B pose blocks.
        unit_block: (U,) int64 pose block of each unit.
        R_cam_from_fit: (U, 3, 3) float64.
        t_cam_from_fit: (U, 3) float64 metres.
        k_matrix: (U, 3, 3) float64 intrinsics, image pixels.
        mask_scale: (U,) float64 mask pixels per image pixel.
        sdf: per unit, (h, w) float64 signed distance to the observed mask boundary, mask pixels (an
            empty (0, 0) array when the unit has no silhouette).
        kp_points: landmark points observed (one per unit and used landmark).
        kp_target: (Nk, 2) float64 observed keypoints, image pixels.
        kp_scale: (Nk,) float64 ``sqrt(weight) / σ_kp``.
        a_points: model contour points (term 2).
        a_scale: (Na,) float64 their ``sqrt(weight) / σ_sil``.
        a_offset: (Na,) float64 image pixels, each point's signed distance to the rendered model outline
            when it was picked (≤ 0: contour-generator vertices of a polygon mesh lie on or just inside
            the outline); subtracted so that the term compares outlines, not vertices, and is unbiased.
        b_points: model vertices matched to observed boundary points (term 3).
        b_target: (Nb, 2) float64 observed boundary points, image pixels.
        b_normal: (Nb, 2) float64 their outward unit normals.
        b_scale: (Nb,) float64.
        b_offset: (Nb,) float64 image pixels, the matched vertices' outline offsets (as a_offset).
        robust_keypoint: Cauchy scale of term 1, σ units.
        robust_silhouette: Cauchy scale of terms 2 and 3, σ units.
        pose_prior: sqrt(λ_prior).
        shape_center: (6,) β_0.
        shape_prior: sqrt(λ_shape).
        height_m: the height the height row holds (given, or the world landmarks' evidence), or None.
        height_sigma_m: σ_h.
        free_shape: (6,) bool, macros being fitted.
        pose_bounds: (24, 3, 2) joint limits, or None.
        scaled_blocks: (B,) bool, blocks seen by a single camera. Their first three parameters are
            ``τ = (J_0(β) + t − c) / ρ(β)``: the root joint's position relative to that camera's centre
            c, over the body scale ``ρ(β) = height(β) / height_ref_m``. A change of height then moves the
            body along the camera's rays, which keeps its image: the monocular size/depth valley becomes
            a single parameter direction, which the damped steps follow far better than a diagonal one.
        scale_centre: (B, 3) float64 metres, fit frame: c of each block (the origin for an uncalibrated
            view, whose fit frame has the camera at its origin; unused where not scaled).
        height_ref_m: the body scale's reference height, metres.
        twist_joints: (T,) int64 joints of the twist prior (empty when it is off).
        twist_axes: (T, 3) float64 ``sqrt(λ_twist) d_j``, d_j the unit rest direction of joint j's bone
            (body space, the start shape's rest); a twist row is ``twist_axes[t] · ω_j``.
        pair_a: (M,) int64 parameter indices of the temporal rows ``pair_scale (x[a] − x[b])``.
        pair_b: (M,) int64 the other parameter of each row.
        pair_scale: (M,) float64 ``sqrt(λ / gap)``.
    """

    model: MakeHumanBody
    n_blocks: int
    unit_block: IntArray
    R_cam_from_fit: FloatArray
    t_cam_from_fit: FloatArray
    k_matrix: FloatArray
    mask_scale: FloatArray
    sdf: tuple[FloatArray, ...]
    kp_points: SkinnedPoints
    kp_target: FloatArray
    kp_scale: FloatArray
    a_points: SkinnedPoints
    a_scale: FloatArray
    a_offset: FloatArray
    b_points: SkinnedPoints
    b_target: FloatArray
    b_normal: FloatArray
    b_scale: FloatArray
    b_offset: FloatArray
    robust_keypoint: float
    robust_silhouette: float
    pose_prior: float
    shape_center: FloatArray
    shape_prior: float
    height_m: float | None
    height_sigma_m: float
    free_shape: BoolArray
    pose_bounds: FloatArray | None
    scaled_blocks: BoolArray
    scale_centre: FloatArray
    height_ref_m: float
    twist_joints: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    twist_axes: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    pair_a: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    pair_b: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    pair_scale: FloatArray = field(default_factory=lambda: np.zeros(0))

    @property
    def n_parameters(self) -> int:
        """6 + 75 B."""
        return S + D * self.n_blocks


def pack(shape: npt.ArrayLike, pose: npt.ArrayLike, trans: npt.ArrayLike) -> FloatArray:
    """(6,) β, (B, 24, 3) pose and (B, 3) translation -> (6 + 75 B,) parameters."""
    p = np.asarray(pose, dtype=np.float64)
    blocks = np.concatenate([np.asarray(trans, np.float64), p.reshape(p.shape[0], -1)], axis=1)
    return np.concatenate([np.asarray(shape, np.float64).reshape(S), blocks.ravel()])


def unpack(x: npt.ArrayLike, n_blocks: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(6 + 75 B,) parameters -> (6,) β, (B, 24, 3) pose, (B, 3) translation."""
    a = np.asarray(x, dtype=np.float64)
    blocks = a[S:].reshape(n_blocks, D)
    return a[:S].copy(), blocks[:, 3:].reshape(n_blocks, N_JOINTS, 3), blocks[:, :3]


def _rest_array(rest: RestBody) -> FloatArray:
    return np.concatenate([rest.vertices, rest.joints])


def _rest_derivative(
    model: MakeHumanBody, shape: FloatArray, free: BoolArray, base: FloatArray, step: float = 1e-2
) -> FloatArray:
    """(V + 24, 3, 6) d A / d β by forward differences (backward at the upper bound); 0 for fixed macros.

    ``base`` is A at ``shape``. The macro rule is piecewise linear in β, so a one-sided difference is the
    exact slope on its side of a kink (central differences would average two slopes at the kinks).
    """
    out = np.zeros((base.shape[0], 3, S))
    for i in np.flatnonzero(free):
        b = shape.copy()
        b[i] = shape[i] + step if shape[i] + step <= 1.0 else shape[i] - step
        out[..., i] = (_rest_array(model.rest(b)) - base) / (b[i] - shape[i])
    return out


def _positions(pts: SkinnedPoints, rest_a: FloatArray, fk: FKResult) -> tuple[FloatArray, FloatArray]:
    """Per-influence positions (N, 4, 3) and blended positions (N, 3), fit frame."""
    j = pts.joints
    r = rest_a[pts.source] + pts.delta  # (N, 3)
    joints_rest = rest_a[-N_JOINTS:]
    rot = fk.rotations[pts.block[:, None], j]  # (N, 4, 3, 3)
    lever = r[:, None, :] - joints_rest[j]
    qk = fk.joints[pts.block[:, None], j] + np.einsum("nkab,nkb->nka", rot, lever)
    q = np.einsum("nk,nka->na", pts.weights, qk)
    return qk, q


def _point_jacobians(
    pts: SkinnedPoints,
    qk: FloatArray,
    fk: FKResult,
    axes: FloatArray,
    d_rest: FloatArray,
    d_joint_pos: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Derivatives d q / d block (N, 3, 75) and d q / d β (N, 3, 6) of skinned points.

    With u_{a,i} the world axis of ω_a's component i, ``d q / d ω_a,i = u_{a,i} × L_a``,
    ``L_a = Σ_k w_k [a is j_k or above] (q_k − p_a)``; translation moves every point one to one.
    """
    n = pts.size
    m = _ANCESTORS[pts.joints]  # (N, 4, 24)
    wm = pts.weights[..., None] * m  # (N, 4, 24)
    big_w = wm.sum(axis=1)  # (N, 24)
    big_q = np.einsum("nkj,nka->nja", wm, qk)  # (N, 24, 3)
    lever = big_q - big_w[..., None] * fk.joints[pts.block]  # (N, 24, 3)
    u = axes[pts.block]  # (N, 24, 3 xyz, 3 i)
    jr = np.empty((n, N_JOINTS, 3, 3))  # (N, J, xyz, i)
    for i in range(3):
        jr[..., i] = np.cross(u[..., i], lever)
    d_block = np.empty((n, 3, D))
    d_block[:, :, :3] = np.eye(3)
    d_block[:, :, 3:] = jr.transpose(0, 2, 1, 3).reshape(n, 3, 3 * N_JOINTS)
    j = pts.joints
    rot = fk.rotations[pts.block[:, None], j]  # (N, 4, 3, 3)
    dr = d_rest[pts.source][:, None] - d_rest[-N_JOINTS:][j]  # (N, 4, 3, S)
    dqk = np.einsum("nkab,nkbs->nkas", rot, dr) + d_joint_pos[pts.block[:, None], j]
    d_shape = np.einsum("nk,nkas->nas", pts.weights, dqk)
    return d_block, d_shape


def _joint_position_derivative(fk: FKResult, d_rest: FloatArray) -> FloatArray:
    """(B, 24, 3, 6) d p_j / d β of the posed joints (FK is linear in the rest joints)."""
    dj = d_rest[-N_JOINTS:]  # (24, 3, S)
    out = np.empty((fk.joints.shape[0], N_JOINTS, 3, S))
    out[:, 0] = dj[0]
    for j in range(1, N_JOINTS):
        k = int(PARENTS[j])
        out[:, j] = out[:, k] + fk.rotations[:, k] @ (dj[j] - dj[k])
    return out


@dataclass(frozen=True)
class _Evaluation:
    """Residual rows, their Jacobian blocks and robust grouping at one x."""

    r: FloatArray  # (R,)
    jx: FloatArray | None  # (R, 75) derivative by the row's pose block (zero rows for block -1)
    jb: FloatArray | None  # (R, 6)
    block: IntArray  # (R,) pose block, -1 for shape-only rows
    group: IntArray  # (R,) robust group (keypoint pairs share one)
    scale: FloatArray  # (R,) Cauchy scale in residual units (inf = plain least squares)
    kind: IntArray  # (R,) 0 keypoint, 1 model contour, 2 observed contour, 3 prior


def physical_translation(
    tau: npt.ArrayLike,
    rest: RestBody,
    scaled_blocks: npt.ArrayLike,
    scale_centre: npt.ArrayLike,
    height_ref_m: float,
) -> FloatArray:
    """Root translations from the blocks' first three parameters (see :class:`ShapeProblem`).

    Args:
        tau: (B, 3) float, the blocks' first three parameters.
        rest: the shaped rest body.
        scaled_blocks: (B,) bool.
        scale_centre: (B, 3) float metres, fit frame.
        height_ref_m: reference height of the body scale, metres.

    Returns:
        (B, 3) float64 root translations, metres, fit frame.
    """
    t = np.asarray(tau, dtype=np.float64)
    c = np.asarray(scale_centre, dtype=np.float64)
    rho = rest.standing_height / height_ref_m
    out: FloatArray = np.where(np.asarray(scaled_blocks)[:, None], c + rho * t - rest.joints[0], t)
    return out


def _block_parameters(
    trans: FloatArray, rest: RestBody, scaled_blocks: BoolArray, scale_centre: FloatArray, height_ref_m: float
) -> FloatArray:
    """Inverse of :func:`physical_translation`."""
    rho = rest.standing_height / height_ref_m
    out: FloatArray = np.where(scaled_blocks[:, None], (trans + rest.joints[0] - scale_centre) / rho, trans)
    return out


def _evaluate(x: FloatArray, prob: ShapeProblem, jac: bool) -> _Evaluation:
    beta, pose, tau = unpack(x, prob.n_blocks)
    beta = np.clip(beta, 0.0, 1.0)
    rest = prob.model.rest(beta)
    rest_a = _rest_array(rest)
    trans = physical_translation(tau, rest, prob.scaled_blocks, prob.scale_centre, prob.height_ref_m)
    fk = forward_kinematics(PARENTS, rest.joints, pose, trans)
    pts = SkinnedPoints.concat([prob.kp_points, prob.a_points, prob.b_points])
    nk, na, nb = prob.kp_points.size, prob.a_points.size, prob.b_points.size
    qk, q = _positions(pts, rest_a, fk)
    u = pts.unit
    rc, tc, kc = prob.R_cam_from_fit[u], prob.t_cam_from_fit[u], prob.k_matrix[u]
    qc = np.einsum("nab,nb->na", rc, q) + tc
    uv = _project_each(kc, qc)

    rows_r: list[FloatArray] = []
    # keypoints: 2 rows each
    e_kp = (uv[:nk] - prob.kp_target) * prob.kp_scale[:, None]
    rows_r.append(e_kp.ravel())
    # model contour: signed distance of the observed mask, image pixels
    e_a = np.zeros(na)
    g_a = np.zeros((na, 2))
    ua = u[nk : nk + na]
    for unit in np.unique(ua):
        sel = np.flatnonzero(ua == unit)
        s = prob.mask_scale[unit]
        val, grad = _bilinear(prob.sdf[unit], uv[nk + sel] * s - 0.5)
        e_a[sel], g_a[sel] = val / s, grad
    rows_r.append((e_a - prob.a_offset) * prob.a_scale)
    e_b = (np.sum((uv[nk + na :] - prob.b_target) * prob.b_normal, axis=1) - prob.b_offset) * prob.b_scale
    rows_r.append(e_b)
    s_pri = prob.pose_prior
    r_pri = (pose[:, 1:].reshape(prob.n_blocks, -1) * s_pri).ravel()
    rows_r.append(r_pri)
    n_tw = prob.twist_joints.size
    r_tw = np.einsum("btc,tc->bt", pose[:, prob.twist_joints], prob.twist_axes).ravel()
    rows_r.append(r_tw)
    r_shape = (beta - prob.shape_center) * prob.shape_prior * prob.free_shape
    rows_r.append(r_shape)
    if prob.height_m is not None:
        rows_r.append(np.array([(rest.standing_height - prob.height_m) / prob.height_sigma_m]))
    r = np.concatenate(rows_r)

    n_pri = r_pri.size + r_tw.size
    n_tail = S + (1 if prob.height_m is not None else 0)
    block = np.concatenate(
        [
            np.repeat(pts.block[:nk], 2),
            pts.block[nk:],
            np.repeat(np.arange(prob.n_blocks), 3 * (N_JOINTS - 1)),
            np.repeat(np.arange(prob.n_blocks), n_tw),
            np.full(n_tail, -1),
        ]
    ).astype(np.int64)
    n_rows = r.size
    group = np.arange(n_rows, dtype=np.int64)
    group[: 2 * nk] = np.repeat(np.arange(nk), 2)
    inf = np.inf
    scale = np.concatenate(
        [
            np.repeat(prob.robust_keypoint * prob.kp_scale, 2),
            prob.robust_silhouette * prob.a_scale,
            prob.robust_silhouette * prob.b_scale,
            np.full(n_pri + n_tail, inf),
        ]
    )
    kind = np.concatenate([np.zeros(2 * nk), np.ones(na), np.full(nb, 2), np.full(n_pri + n_tail, 3)]).astype(
        np.int64
    )
    if not jac:
        return _Evaluation(r, None, None, block, group, scale, kind)

    parent_rot = np.concatenate(
        [np.broadcast_to(np.eye(3), (prob.n_blocks, 1, 3, 3)), fk.rotations[:, PARENTS[1:]]], axis=1
    )
    axes = parent_rot @ so3_left_jacobian(pose)  # (B, 24, 3, 3)
    free = prob.free_shape
    d_rest = _rest_derivative(prob.model, beta, free, rest_a)
    d_jpos = _joint_position_derivative(fk, d_rest)
    dpi = _project_jacobian_each(kc, qc) @ rc  # (N, 2, 3): d uv / d q_fit
    # d residual / d q_fit per point row, then chain with the point Jacobians, in chunks
    lin = np.zeros((nk * 2 + na + nb, 3))
    lin[: 2 * nk] = (dpi[:nk] * prob.kp_scale[:, None, None]).reshape(-1, 3)
    lin[2 * nk : 2 * nk + na] = np.einsum("na,nab->nb", g_a, dpi[nk : nk + na]) * prob.a_scale[:, None]
    lin[2 * nk + na :] = np.einsum("na,nab->nb", prob.b_normal, dpi[nk + na :]) * prob.b_scale[:, None]
    row_point = np.concatenate([np.repeat(np.arange(nk), 2), nk + np.arange(na + nb)])
    jx = np.zeros((n_rows, D))
    jb = np.zeros((n_rows, S))
    n_pt_rows = row_point.size
    chunk = 4096
    for c0 in range(0, pts.size, chunk):
        c1 = min(c0 + chunk, pts.size)
        sub = SkinnedPoints(
            pts.block[c0:c1],
            pts.unit[c0:c1],
            pts.source[c0:c1],
            pts.delta[c0:c1],
            pts.joints[c0:c1],
            pts.weights[c0:c1],
        )
        d_block, d_shape = _point_jacobians(sub, qk[c0:c1], fk, axes, d_rest, d_jpos)
        rows = np.flatnonzero((row_point >= c0) & (row_point < c1))
        loc = row_point[rows] - c0
        jx[rows] = np.einsum("ra,rad->rd", lin[rows], d_block[loc])
        jb[rows] = np.einsum("ra,ras->rs", lin[rows], d_shape[loc])
    scaled = prob.scaled_blocks[np.maximum(block, 0)] & (block >= 0)
    if scaled.any():
        # t = ρ(β) τ − J_0(β): d r / d τ = ρ d r / d t, and d r / d β gains d r / d t (τ dρ/dβ − dJ_0/dβ)
        top, bottom = int(np.argmax(rest.vertices[:, 1])), int(np.argmin(rest.vertices[:, 1]))
        d_rho = (d_rest[top, 1] - d_rest[bottom, 1]) / prob.height_ref_m  # (S,)
        rho = rest.standing_height / prob.height_ref_m
        rows = np.flatnonzero(scaled)
        dt = jx[rows, :3].copy()
        d_t_beta = tau[block[rows]][:, :, None] * d_rho[None, None, :] - d_rest[-N_JOINTS][None]  # (n, 3, S)
        jb[rows] += np.einsum("ra,ras->rs", dt, d_t_beta)
        jx[rows, :3] = rho * dt
    pri_rows = n_pt_rows + np.arange(r_pri.size)
    jx[pri_rows, 6 + np.arange(r_pri.size) % (3 * (N_JOINTS - 1))] = s_pri
    if n_tw:
        tw_rows = (n_pt_rows + r_pri.size + np.arange(r_tw.size)).reshape(prob.n_blocks, n_tw)
        cols = 3 + 3 * prob.twist_joints[:, None] + np.arange(3)[None]  # (T, 3) within the block
        jx[tw_rows[:, :, None], np.broadcast_to(cols, (prob.n_blocks, n_tw, 3))] = prob.twist_axes[None]
    shape_rows = n_pt_rows + n_pri + np.arange(S)
    jb[shape_rows, np.arange(S)] = prob.shape_prior * free
    if prob.height_m is not None:
        top, bottom = int(np.argmax(rest.vertices[:, 1])), int(np.argmin(rest.vertices[:, 1]))
        jb[-1] = (d_rest[top, 1] - d_rest[bottom, 1]) / prob.height_sigma_m
    return _Evaluation(r, jx, jb, block, group, scale, kind)


def _project_each(k: FloatArray, q: FloatArray) -> FloatArray:
    """(N, 2) pixels of camera points q (N, 3) under per-point intrinsics k (N, 3, 3)."""
    z = np.maximum(q[:, 2], MIN_DEPTH_M)
    x, y = q[:, 0] / z, q[:, 1] / z
    return np.stack([k[:, 0, 0] * x + k[:, 0, 1] * y + k[:, 0, 2], k[:, 1, 1] * y + k[:, 1, 2]], axis=1)


def _project_jacobian_each(k: FloatArray, q: FloatArray) -> FloatArray:
    """(N, 2, 3) derivative of :func:`_project_each` by the camera point, pixels per metre."""
    z = np.maximum(q[:, 2], MIN_DEPTH_M)
    iz = 1.0 / z
    out = np.zeros((q.shape[0], 2, 3))
    out[:, 0, 0] = k[:, 0, 0] * iz
    out[:, 0, 1] = k[:, 0, 1] * iz
    out[:, 0, 2] = -(k[:, 0, 0] * q[:, 0] + k[:, 0, 1] * q[:, 1]) * iz * iz
    out[:, 1, 1] = k[:, 1, 1] * iz
    out[:, 1, 2] = -k[:, 1, 1] * q[:, 1] * iz * iz
    return out


def residuals(x: npt.ArrayLike, problem: ShapeProblem) -> FloatArray:
    """Stacked residual rows of the energy (plain least squares, before the Cauchy weights).

    Args:
        x: (6 + 75 B,) parameters.
        problem: the fixed structure of this linearisation.

    Returns:
        (R,) float64: keypoints (2 Nk), model contour (Na), observed contour (Nb), pose prior (69 B),
        twist prior (T B), shape prior (6), the height row when a height is given, then the temporal
        rows (M, :func:`temporal_residuals`).
    """
    a = np.asarray(x, dtype=np.float64)
    return np.concatenate([_evaluate(a, problem, jac=False).r, temporal_residuals(a, problem)])


def jacobian(x: npt.ArrayLike, problem: ShapeProblem) -> FloatArray:
    """Jacobian of :func:`residuals` (exact in the pose; forward differences of the rest body in β).

    Args:
        x: (6 + 75 B,) parameters.
        problem: the fixed structure of this linearisation.

    Returns:
        (R, 6 + 75 B) float64, dense (tests and debugging; the solver uses the per-block rows).
    """
    ev = _evaluate(np.asarray(x, dtype=np.float64), problem, jac=True)
    if ev.jx is None or ev.jb is None:
        raise RuntimeError("internal: _evaluate(jac=True) returned no Jacobian")
    out = np.zeros((ev.r.size, problem.n_parameters))
    out[:, :S] = ev.jb
    rows = np.flatnonzero(ev.block >= 0)
    cols = S + ev.block[rows, None] * D + np.arange(D)[None]
    out[rows[:, None], cols] = ev.jx[rows]
    return np.concatenate([out, temporal_jacobian(problem)])


def jacobian_sparsity(problem: ShapeProblem) -> BoolArray:
    """(R, 6 + 75 B) bool pattern of :func:`jacobian`.

    A row may depend on β and on its own pose block only; a temporal row on its two parameters.
    """
    ev = _evaluate(np.zeros(problem.n_parameters) + _neutral(problem), problem, jac=False)
    out = np.zeros((ev.r.size, problem.n_parameters), dtype=bool)
    out[:, :S] = True
    rows = np.flatnonzero(ev.block >= 0)
    out[rows[:, None], S + ev.block[rows, None] * D + np.arange(D)[None]] = True
    return np.concatenate([out, temporal_jacobian(problem) != 0])


def temporal_residuals(x: npt.ArrayLike, problem: ShapeProblem) -> FloatArray:
    """Temporal smoothness rows ``pair_scale (x[pair_a] − x[pair_b])`` (unitless).

    Args:
        x: (6 + 75 B,) parameters.
        problem: the fixed structure of this linearisation.

    Returns:
        (M,) float64.
    """
    a = np.asarray(x, dtype=np.float64)
    out: FloatArray = problem.pair_scale * (a[problem.pair_a] - a[problem.pair_b])
    return out


def temporal_jacobian(problem: ShapeProblem) -> FloatArray:
    """Jacobian of :func:`temporal_residuals` (the rows are linear: constant).

    Args:
        problem: the fixed structure of this linearisation.

    Returns:
        (M, 6 + 75 B) float64, dense: ``+pair_scale`` at pair_a, ``−pair_scale`` at pair_b.
    """
    m = problem.pair_a.size
    out = np.zeros((m, problem.n_parameters))
    out[np.arange(m), problem.pair_a] += problem.pair_scale
    out[np.arange(m), problem.pair_b] -= problem.pair_scale
    return out


def temporal_pairs(
    group_blocks: list[npt.NDArray[np.int64]] | tuple[npt.NDArray[np.int64], ...],
    group_frames: list[npt.NDArray[np.int64]] | tuple[npt.NDArray[np.int64], ...],
    joints_weight: float,
    translation_weight: float,
) -> tuple[IntArray, IntArray, FloatArray]:
    """The temporal rows between consecutive fitted frames of each pose group.

    For consecutive blocks b, b' of a group, fitted at frames f < f' (g = f' − f), one row per joint
    rotation component of ω_1 … ω_23 with scale ``sqrt(joints_weight / g)`` and one per root translation
    parameter with ``sqrt(translation_weight / g)``; a zero weight gives no rows.

    Args:
        group_blocks: per group, (n,) int pose block indices in frame order.
        group_frames: per group, (n,) int increasing frame indices of those blocks.
        joints_weight: λ of the joint rotations, per radian² per frame of gap.
        translation_weight: λ of the translation parameters, per metre² per frame of gap.

    Returns:
        (M,) int64 pair_a, (M,) int64 pair_b (parameter indices, a the later frame), (M,) float64 scales.
    """
    cols: list[IntArray] = []
    weights: list[float] = []
    if joints_weight > 0:
        cols.append(np.arange(6, D, dtype=np.int64))
        weights.append(joints_weight)
    if translation_weight > 0:
        cols.append(np.arange(3, dtype=np.int64))
        weights.append(translation_weight)
    pa: list[IntArray] = []
    pb: list[IntArray] = []
    ps: list[FloatArray] = []
    for blocks, frames in zip(group_blocks, group_frames, strict=True):
        b = np.asarray(blocks, dtype=np.int64)
        f = np.asarray(frames, dtype=np.float64)
        for k in range(b.size - 1):
            gap = max(float(f[k + 1] - f[k]), 1.0)
            for c, lam in zip(cols, weights, strict=True):
                pa.append(S + D * int(b[k + 1]) + c)
                pb.append(S + D * int(b[k]) + c)
                ps.append(np.full(c.size, np.sqrt(lam / gap)))
    if not pa:
        z = np.zeros(0, dtype=np.int64)
        return z, z.copy(), np.zeros(0)
    return np.concatenate(pa), np.concatenate(pb), np.concatenate(ps)


def _neutral(problem: ShapeProblem) -> FloatArray:
    x = np.zeros(problem.n_parameters)
    x[:S] = problem.shape_center
    return x


def _robust(ev: _Evaluation) -> tuple[float, FloatArray]:
    """Robust cost ``0.5 Σ_groups c² log(1 + |r_g|² / c²)`` (plain where c = inf) and row IRLS weights."""
    r2 = np.bincount(ev.group, weights=ev.r**2)
    c = np.full(r2.size, np.inf)
    c[ev.group] = ev.scale
    plain = ~np.isfinite(c)
    cc = np.where(plain, 1.0, c) ** 2
    rho = np.where(plain, r2, cc * np.log1p(r2 / cc))
    w = np.where(plain, 1.0, 1.0 / (1.0 + r2 / cc))
    return 0.5 * float(rho.sum()), w[ev.group]


# --------------------------------------------------------------------------------------------------
# Correspondences (the ICP step): model contour vertices and observed-to-model matches
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Unit:
    """One (pose block, view) observation and its fixed data."""

    block: int
    view: int
    frame: int
    R_cam_from_fit: FloatArray  # (3, 3)
    t_cam_from_fit: FloatArray  # (3,)
    k_matrix: FloatArray  # (3, 3)
    mask_scale: float
    mask_size: tuple[int, int]  # (w, h)
    kp: FloatArray  # (P, 2) observed keypoints of the used landmarks
    kp_weight: FloatArray  # (P,)
    sdf: FloatArray  # (h, w) or (0, 0)
    observed: BoolArray  # (h, w) mask, or (0, 0)
    contour: FloatArray  # (M, 2) observed boundary points, mask index coords
    normal: FloatArray  # (M, 2)


@dataclass(frozen=True)
class _Mesh:
    """Mesh data for contour extraction."""

    faces: npt.NDArray[np.int64]  # (T, 3)
    edge_vertices: npt.NDArray[np.int64]  # (E, 2)
    edge_faces: npt.NDArray[np.int64]  # (E, 2)
    skin_joints: IntArray  # (V, 4)
    skin_weights: FloatArray  # (V, 4)


def mesh_edges(faces: npt.NDArray[np.int64]) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Unique edges of a triangle mesh and their faces.

    Args:
        faces: (T, 3) int64 vertex indices.

    Returns:
        (E, 2) int64 edge vertices (sorted per edge), and (E, 2) int64 their one or two faces (−1 where
        the edge has one).
    """
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    face_of = np.tile(np.arange(faces.shape[0]), 3)
    key = np.sort(e, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, face_of = key[order], face_of[order]
    first = np.ones(key.shape[0], dtype=bool)
    first[1:] = np.any(key[1:] != key[:-1], axis=1)
    starts = np.flatnonzero(first)
    counts = np.diff(np.append(starts, key.shape[0]))
    second = np.where(counts >= 2, face_of[np.minimum(starts + 1, key.shape[0] - 1)], -1)
    return key[starts], np.stack([face_of[starts], second], axis=1)


def _mesh(model: MakeHumanBody) -> _Mesh:
    f = model.faces.astype(np.int64)
    edge_vertices, edge_faces = mesh_edges(f)
    w = model.weights.tocsr()
    n_v = w.shape[0]
    joints = np.zeros((n_v, 4), dtype=np.int64)
    weights = np.zeros((n_v, 4))
    nnz = np.diff(w.indptr)
    rows = np.repeat(np.arange(n_v), nnz)
    slot = np.arange(w.indices.size) - np.repeat(w.indptr[:-1], nnz)
    keep = slot < 4
    joints[rows[keep], slot[keep]] = w.indices[keep]
    weights[rows[keep], slot[keep]] = w.data[keep]
    weights /= np.maximum(weights.sum(axis=1, keepdims=True), 1e-12)
    return _Mesh(
        faces=f,
        edge_vertices=edge_vertices,
        edge_faces=edge_faces,
        skin_joints=joints,
        skin_weights=weights,
    )


def _vertex_points(mesh: _Mesh, verts: IntArray, block: int, unit: int) -> SkinnedPoints:
    n = verts.size
    return SkinnedPoints(
        block=np.full(n, block, dtype=np.int64),
        unit=np.full(n, unit, dtype=np.int64),
        source=verts.astype(np.int64),
        delta=np.zeros((n, 3)),
        joints=mesh.skin_joints[verts],
        weights=mesh.skin_weights[verts],
    )


def _contour_vertices(
    mesh: _Mesh, v_cam: FloatArray, unit: _Unit
) -> tuple[IntArray, FloatArray, FloatArray, UInt8Array]:
    """Contour-generator vertices on the rendered silhouette's outer boundary.

    Returns the vertex ids (n,), their mask index coordinates (n, 2), their signed distance to the
    rendered model outline (n,), mask pixels, and the rendered model mask (h, w).
    """
    s = unit.mask_scale
    k_mask = np.diag([s, s, 1.0]) @ unit.k_matrix
    facing = _facing(v_cam, mesh.faces)
    model_mask = render_silhouette(v_cam, mesh.faces[facing], k_mask, unit.mask_size)
    ef = mesh.edge_faces
    sil = (ef[:, 1] < 0) | (facing[ef[:, 0]] != facing[np.maximum(ef[:, 1], 0)])
    cand = np.unique(mesh.edge_vertices[sil])
    cand = cand[v_cam[cand, 2] > MIN_DEPTH_M]
    xy = project(k_mask, v_cam[cand]) - 0.5
    sd_model = signed_distance(model_mask)
    val, _ = _bilinear(sd_model, xy)
    on = val > -1.5
    return cand[on].astype(np.int64), xy[on], val[on], model_mask


@dataclass(frozen=True)
class _Context:
    """What stays fixed through the whole solve."""

    units: list[_Unit]
    lms: _Landmarks
    mesh: _Mesh
    model: MakeHumanBody
    n_blocks: int
    st: TargetSettings
    shape_center: FloatArray
    height_m: float | None
    height_sigma_m: float
    scaled_blocks: BoolArray
    scale_centre: FloatArray
    height_ref_m: float
    twist_joints: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    twist_axes: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    pairs: tuple[IntArray, IntArray, FloatArray] | None = None
    tie: IntArray | None = None  # (6 + 75 B,) parameter -> reduced parameter, or None
    should_stop: Callable[[], bool] | None = None  # asked at every linearisation; True raises Cancelled


def _build_problem(x: FloatArray, ctx: _Context, free_shape: BoolArray, use_silhouette: bool) -> ShapeProblem:
    """Render the model at x, pick contour vertices and matches, and freeze them in a ShapeProblem."""
    units, lms, mesh, model, n_blocks, st = ctx.units, ctx.lms, ctx.mesh, ctx.model, ctx.n_blocks, ctx.st
    scaled_blocks, height_ref_m, scale_centre = ctx.scaled_blocks, ctx.height_ref_m, ctx.scale_centre
    beta, pose, tau = unpack(x, n_blocks)
    rest = model.rest(np.clip(beta, 0.0, 1.0))
    trans = physical_translation(tau, rest, scaled_blocks, scale_centre, height_ref_m)
    posed = model.pose(rest, pose, trans).vertices if use_silhouette else None
    kp_parts, kp_t, kp_s = [], [], []
    a_parts, a_s, a_o, b_parts, b_t, b_n, b_s, b_o = [], [], [], [], [], [], [], []
    n_ref = float(st.contour_points)
    sig_kp, sig_sil = st.sigma_keypoint_px, st.sigma_silhouette_px
    lam = np.sqrt(st.silhouette)
    for ui, un in enumerate(units):
        used = un.kp_weight > 0
        if used.any():
            p = int(used.sum())
            kp_parts.append(
                SkinnedPoints(
                    block=np.full(p, un.block, dtype=np.int64),
                    unit=np.full(p, ui, dtype=np.int64),
                    source=lms.source[used],
                    delta=lms.delta[used],
                    joints=np.pad(lms.joint[used, None], ((0, 0), (0, 3))),
                    weights=np.pad(np.ones((p, 1)), ((0, 0), (0, 3))),
                )
            )
            kp_t.append(un.kp[used])
            kp_s.append(np.sqrt(un.kp_weight[used]) / sig_kp)
        if posed is None or un.sdf.size == 0:
            continue
        v_cam = posed[un.block] @ un.R_cam_from_fit.T + un.t_cam_from_fit
        cand, xy, off, _ = _contour_vertices(mesh, v_cam, un)
        if cand.size == 0:
            continue
        stride = max(1, int(np.ceil(cand.size / st.contour_points)))
        va = cand[::stride]
        a_parts.append(_vertex_points(mesh, va, un.block, ui))
        a_o.append(off[::stride] / un.mask_scale)
        a_s.append(np.full(va.size, lam * np.sqrt(n_ref / va.size) / sig_sil))
        if un.contour.shape[0]:
            _, nearest = cKDTree(xy).query(un.contour)
            nearest = np.asarray(nearest, dtype=np.int64)
            vb = cand[nearest]
            b_parts.append(_vertex_points(mesh, vb, un.block, ui))
            b_t.append((un.contour + 0.5) / un.mask_scale)
            b_n.append(un.normal)
            b_o.append(off[nearest] / un.mask_scale)
            b_s.append(np.full(vb.size, lam * np.sqrt(n_ref / vb.size) / sig_sil))

    def cat(parts: list[FloatArray], shape: tuple[int, ...]) -> FloatArray:
        return np.concatenate(parts) if parts else np.zeros(shape)

    return ShapeProblem(
        model=model,
        n_blocks=n_blocks,
        unit_block=np.array([u.block for u in units], dtype=np.int64),
        R_cam_from_fit=np.stack([u.R_cam_from_fit for u in units]),
        t_cam_from_fit=np.stack([u.t_cam_from_fit for u in units]),
        k_matrix=np.stack([u.k_matrix for u in units]),
        mask_scale=np.array([u.mask_scale for u in units]),
        sdf=tuple(u.sdf for u in units),
        kp_points=SkinnedPoints.concat(kp_parts),
        kp_target=cat(kp_t, (0, 2)),
        kp_scale=cat(kp_s, (0,)),
        a_points=SkinnedPoints.concat(a_parts),
        a_scale=cat(a_s, (0,)),
        a_offset=cat(a_o, (0,)),
        b_points=SkinnedPoints.concat(b_parts),
        b_target=cat(b_t, (0, 2)),
        b_normal=cat(b_n, (0, 2)),
        b_scale=cat(b_s, (0,)),
        b_offset=cat(b_o, (0,)),
        robust_keypoint=st.robust_keypoint,
        robust_silhouette=st.robust_silhouette,
        pose_prior=float(np.sqrt(st.pose_prior)),
        shape_center=ctx.shape_center,
        shape_prior=float(np.sqrt(st.shape_prior)),
        height_m=ctx.height_m,
        height_sigma_m=ctx.height_sigma_m,
        free_shape=free_shape,
        pose_bounds=pose_bounds() if st.joint_limits else None,
        scaled_blocks=scaled_blocks,
        scale_centre=scale_centre,
        height_ref_m=height_ref_m,
        twist_joints=ctx.twist_joints,
        twist_axes=ctx.twist_axes,
        pair_a=np.zeros(0, dtype=np.int64) if ctx.pairs is None else ctx.pairs[0],
        pair_b=np.zeros(0, dtype=np.int64) if ctx.pairs is None else ctx.pairs[1],
        pair_scale=np.zeros(0) if ctx.pairs is None else ctx.pairs[2],
    )


# --------------------------------------------------------------------------------------------------
# Levenberg-Marquardt with the pose blocks eliminated
# --------------------------------------------------------------------------------------------------


def _normal_equations(
    ev: _Evaluation, w: FloatArray, n_blocks: int
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """H_xx (B, 75, 75), H_xβ (B, 75, 6), H_ββ (6, 6), g_x (B, 75), g_β (6,) of the IRLS-weighted rows."""
    if ev.jx is None or ev.jb is None:
        raise RuntimeError("internal: normal equations need the Jacobian rows")
    sw = np.sqrt(w)
    jx, jb, r = ev.jx * sw[:, None], ev.jb * sw[:, None], ev.r * sw
    hxx = np.zeros((n_blocks, D, D))
    hxb = np.zeros((n_blocks, D, S))
    gx = np.zeros((n_blocks, D))
    order = np.argsort(ev.block, kind="stable")
    bounds = np.searchsorted(ev.block[order], np.arange(-1, n_blocks + 1))
    for b in range(n_blocks):
        rows = order[bounds[b + 1] : bounds[b + 2]]
        jxb = jx[rows]
        hxx[b] = jxb.T @ jxb
        hxb[b] = jxb.T @ jb[rows]
        gx[b] = jxb.T @ r[rows]
    return hxx, hxb, jb.T @ jb, gx, jb.T @ r


def _solve_step(
    hxx: FloatArray,
    hxb: FloatArray,
    hbb: FloatArray,
    gx: FloatArray,
    gb: FloatArray,
    damp_x: FloatArray,
    damp_b: FloatArray,
    free: BoolArray,
) -> tuple[FloatArray, FloatArray]:
    """Damped step (h_β (6,), h_x (B, 75)) by eliminating the pose blocks (Schur complement on β)."""
    n_blocks = hxx.shape[0]
    idx = np.arange(D)
    a = hxx.copy()
    a[:, idx, idx] += damp_x
    fi = np.flatnonzero(free)
    rhs = np.concatenate([hxb[:, :, fi], gx[..., None]], axis=2)  # (B, 75, S_free + 1)
    sol = np.linalg.solve(a, rhs)
    hb = np.zeros(S)
    if fi.size:
        xb, xg = sol[..., :-1], sol[..., -1]
        schur = hbb[np.ix_(fi, fi)] + np.diag(damp_b[fi]) - np.einsum("bds,bdt->st", hxb[:, :, fi], xb)
        rhs_b = -gb[fi] + np.einsum("bds,bd->s", hxb[:, :, fi], xg)
        hb[fi] = np.linalg.solve(schur, rhs_b)
        hx = -(xg + np.einsum("bds,s->bd", xb, hb[fi]))
    else:
        hx = -sol[..., -1]
    return hb, hx.reshape(n_blocks, D)


def _coupled_system(
    hxx: FloatArray,
    hxb: FloatArray,
    hbb: FloatArray,
    gx: FloatArray,
    gb: FloatArray,
    prob: ShapeProblem,
    x: FloatArray,
    tie: IntArray | None,
) -> tuple[sparse.csr_matrix, FloatArray, IntArray]:
    """Sparse normal equations of the block rows plus the temporal rows, in the reduced parameters.

    Returns H (Z, Z), g (Z,) over the Z reduced parameters (``x = z[tie]``; the identity map when tie is
    None), and the map used.
    """
    n_blocks = hxx.shape[0]
    n = S + D * n_blocks
    off = S + D * np.arange(n_blocks)
    loc = np.arange(D)
    ii = [
        np.broadcast_to(off[:, None, None] + loc[None, :, None], hxx.shape).ravel(),
        np.broadcast_to(off[:, None, None] + loc[None, :, None], hxb.shape).ravel(),
        np.broadcast_to(np.arange(S)[None, :, None], (n_blocks, S, D)).ravel(),
        np.repeat(np.arange(S), S),
    ]
    jj = [
        np.broadcast_to(off[:, None, None] + loc[None, None, :], hxx.shape).ravel(),
        np.broadcast_to(np.arange(S)[None, None, :], hxb.shape).ravel(),
        np.broadcast_to(off[:, None, None] + loc[None, None, :], (n_blocks, S, D)).ravel(),
        np.tile(np.arange(S), S),
    ]
    vv = [hxx.ravel(), hxb.ravel(), hxb.transpose(0, 2, 1).ravel(), hbb.ravel()]
    g = np.concatenate([gb, gx.ravel()])
    pa, pb, ps = prob.pair_a, prob.pair_b, prob.pair_scale
    if pa.size:
        w = ps**2
        ii += [pa, pb, pa, pb]
        jj += [pa, pb, pb, pa]
        vv += [w, w, -w, -w]
        rt = temporal_residuals(x, prob)
        np.add.at(g, pa, ps * rt)
        np.add.at(g, pb, -ps * rt)
    m = np.arange(n, dtype=np.int64) if tie is None else tie
    n_z = int(m.max()) + 1
    h = sparse.coo_matrix(
        (np.concatenate(vv), (m[np.concatenate(ii)], m[np.concatenate(jj)])), shape=(n_z, n_z)
    ).tocsr()
    gz: FloatArray = np.bincount(m, weights=g, minlength=n_z).astype(np.float64)
    return h, gz, m


def _solve_coupled(h: sparse.csr_matrix, g: FloatArray, damp: FloatArray, active: BoolArray) -> FloatArray:
    """Damped step (Z,) of the reduced system over the active parameters (0 elsewhere).

    Raises:
        np.linalg.LinAlgError: the damped system is singular.
    """
    idx = np.flatnonzero(active)
    a = h[idx][:, idx] + sparse.diags(damp[idx])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sparse_linalg.MatrixRankWarning)
        step = sparse_linalg.spsolve(a.tocsc(), -g[idx])
    if not np.all(np.isfinite(step)):
        raise np.linalg.LinAlgError("singular damped system")
    out = np.zeros(g.size)
    out[idx] = step
    return out


def _clip(x: FloatArray, n_blocks: int, bounds: FloatArray | None) -> FloatArray:
    out = x.copy()
    out[:S] = np.clip(out[:S], 0.0, 1.0)
    if bounds is not None:
        blocks = out[S:].reshape(n_blocks, D)
        blocks[:, 3:] = np.clip(blocks[:, 3:], bounds[..., 0].ravel(), bounds[..., 1].ravel())
    return out


def _lm(
    x0: FloatArray, ctx: _Context, free: BoolArray, use_silhouette: bool, iterations: int
) -> tuple[FloatArray, int, bool, float]:
    """ICP-style Levenberg-Marquardt: re-render and re-match at every linearisation.

    Each linearisation freezes the correspondences (:func:`_build_problem`), takes one damped step on
    the robust cost with those (the damping raised until the cost drops), then re-matches. Converged
    after two accepted steps in a row that move no macro by more than ``xtol`` and no pose entry by more
    than ``10 xtol``, or when no step lowers the cost.

    Returns x, linearisations, converged, and the final robust cost.
    """
    n_blocks, st = ctx.n_blocks, ctx.st
    x = x0.copy()
    lam = 1e-3
    dmax_x = np.zeros((n_blocks, D))
    dmax_b = np.zeros(S)
    coupled = ctx.tie is not None or (ctx.pairs is not None and ctx.pairs[0].size > 0)
    dmax_z = np.zeros(0)
    cost = np.inf
    converged = False
    it = 0
    n_small = 0

    def total_cost(xx: FloatArray, prob: ShapeProblem) -> float:
        c, _ = _robust(_evaluate(xx, prob, jac=False))
        return c + 0.5 * float(np.sum(temporal_residuals(xx, prob) ** 2))

    for it in range(1, iterations + 1):
        if ctx.should_stop is not None and ctx.should_stop():
            raise Cancelled("the target shape fit was stopped")
        prob = _build_problem(x, ctx, free, use_silhouette)
        ev = _evaluate(x, prob, jac=True)
        cost, w = _robust(ev)
        cost += 0.5 * float(np.sum(temporal_residuals(x, prob) ** 2))
        hxx, hxb, hbb, gx, gb = _normal_equations(ev, w, n_blocks)
        idx = np.arange(D)
        dmax_x = np.maximum(dmax_x, hxx[:, idx, idx])
        dmax_b = np.maximum(dmax_b, np.diag(hbb))
        if coupled:
            h_z, g_z, tie = _coupled_system(hxx, hxb, hbb, gx, gb, prob, x, ctx.tie)
            dmax_z = np.maximum(dmax_z, h_z.diagonal()) if dmax_z.size else h_z.diagonal()
            active = np.ones(g_z.size, dtype=bool)
            active[tie[:S]] = free
            floor = 1e-9 * max(float(dmax_z.max()), 1e-12)
        else:
            floor = 1e-9 * max(float(dmax_x.max()), float(dmax_b.max()), 1e-12)
        accepted = False
        for _ in range(10):
            try:
                if coupled:
                    full = _solve_coupled(h_z, g_z, lam * np.maximum(dmax_z, floor), active)[tie]
                else:
                    hb, hx = _solve_step(
                        hxx,
                        hxb,
                        hbb,
                        gx,
                        gb,
                        lam * np.maximum(dmax_x, floor),
                        lam * np.maximum(dmax_b, floor),
                        free,
                    )
                    full = np.concatenate([hb, hx.ravel()])
            except np.linalg.LinAlgError:
                lam *= 4.0
                continue
            x_new = _clip(x + full, n_blocks, prob.pose_bounds)
            cost_new = total_cost(x_new, prob)
            if np.isfinite(cost_new) and cost_new < cost:
                step = x_new - x
                x = x_new
                lam = max(lam / 3.0, 1e-9)
                accepted = True
                small = np.max(np.abs(step[:S])) < st.xtol and np.max(np.abs(step[S:])) < 10.0 * st.xtol
                n_small = n_small + 1 if small else 0
                log.debug(
                    "target shape it %d cost %.4g -> %.4g lam %.2g beta %s",
                    it,
                    cost,
                    cost_new,
                    lam,
                    x[:S].round(4),
                )
                cost = cost_new
                converged = n_small >= 2
                break
            lam *= 4.0
        if not accepted:
            converged = True
        if converged:
            break
    return x, it, converged, cost


# --------------------------------------------------------------------------------------------------
# Input checks, frame selection, initialisation
# --------------------------------------------------------------------------------------------------


def _check_view(i: int, v: TargetView) -> None:
    name = f"view {i}"
    f = v.n_frames
    k = np.asarray(v.k_matrix)
    if k.shape != (3, 3) or not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise SolverInputError(
            f"{name}: k_matrix must be a finite (3, 3) intrinsic matrix, got shape {k.shape}"
        )
    if v.T_cam_from_world is not None:
        t = np.asarray(v.T_cam_from_world)
        if t.shape != (4, 4) or not np.allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3), atol=1e-6):
            raise SolverInputError(f"{name}: T_cam_from_world must be a (4, 4) rigid transform (metres)")
    expect = {
        "keypoints": (np.shape(v.keypoints), (f, N_LANDMARKS, 2)),
        "visibility": (np.shape(v.visibility), (f, N_LANDMARKS)),
        "valid": (np.shape(v.valid), (f,)),
    }
    if v.world is not None:
        expect["world"] = (np.shape(v.world), (f, N_LANDMARKS, 3))
    for arr, (got, want) in expect.items():
        if got != want:
            raise SolverInputError(f"{name}: {arr} has shape {got}, expected {want} (F = {f} frames)")
    m = np.asarray(v.masks)
    if m.ndim != 3 or m.shape[0] != f or m.dtype != np.uint8:
        raise SolverInputError(f"{name}: masks must be (F = {f}, h, w) uint8, got {m.shape} {m.dtype}")
    w, h = v.image_size
    if w <= 0 or h <= 0 or not v.mask_scale > 0:
        raise SolverInputError(
            f"{name}: image_size {v.image_size} and mask_scale {v.mask_scale} must be positive"
        )
    exp_h, exp_w = h * v.mask_scale, w * v.mask_scale
    if abs(m.shape[1] - exp_h) > 1.5 or abs(m.shape[2] - exp_w) > 1.5:
        raise SolverInputError(
            f"{name}: masks are {m.shape[2]}x{m.shape[1]} px, but image_size {w}x{h} at mask_scale "
            f"{v.mask_scale:g} gives {exp_w:.0f}x{exp_h:.0f}; pass the scale the masks were made at"
        )
    if m.shape[1] < 8 or m.shape[2] < 8:
        raise SolverInputError(f"{name}: masks of {m.shape[2]}x{m.shape[1]} px are too small (need >= 8x8)")
    if f < 1 or not np.any(v.valid):
        raise TrackingError(
            f"{name}: the person is not tracked in any frame (valid is all False); nothing to fit"
        )
    if not np.all(np.isfinite(np.asarray(v.keypoints)[np.asarray(v.valid)])):
        raise SolverInputError(f"{name}: keypoints of valid frames must be finite (found NaN or inf)")
    area = np.count_nonzero(m >= MASK_THRESHOLD, axis=(1, 2))
    if not np.any(area[np.asarray(v.valid)] >= MIN_MASK_PIXELS):
        raise TrackingError(
            f"{name}: every person mask of the tracked frames is empty; track with segmentation masks on "
            "(or check mask_scale / thresholding: the person is >= 128)"
        )


def _frame_scores(
    v: TargetView, lms: _Landmarks, st: TargetSettings, swaps: LabelSwaps | None = None
) -> FloatArray:
    """(F,) usefulness of each frame: mean visibility of the used landmarks, 0 if unusable.

    With ``swaps``, a frame whose landmarks jump away from its neighbours' and back is worth less:
    the score is divided by ``1 + (jitter / (2 swap_sigma))²``.
    """
    vis = np.asarray(v.visibility, dtype=np.float64)[:, lms.ids]
    seen = vis >= st.min_visibility
    area = np.count_nonzero(np.asarray(v.masks) >= MASK_THRESHOLD, axis=(1, 2))
    ok = np.asarray(v.valid) & (seen.sum(axis=1) >= 8) & (area >= MIN_MASK_PIXELS)
    score = np.where(seen, vis, 0.0).mean(axis=1) + 1e-3
    if swaps is not None:
        score = score / (1.0 + (swaps.jitter / (2.0 * st.swap_sigma)) ** 2)
    out: FloatArray = np.where(ok, score, 0.0)
    return out


def select_frames(scores: npt.ArrayLike, max_frames: int) -> IntArray:
    """Up to ``max_frames`` frames spread evenly over the usable ones, the best-scored in each bin.

    Args:
        scores: (F,) float >= 0, 0 = unusable.
        max_frames: the most frames to keep (>= 1).

    Returns:
        (F_sel,) int64 increasing frame indices; empty when no frame is usable.
    """
    s = np.asarray(scores, dtype=np.float64)
    cand = np.flatnonzero(s > 0)
    if cand.size == 0:
        return np.zeros(0, dtype=np.int64)
    n = min(max(1, max_frames), cand.size)
    out = [int(b[np.argmax(s[b])]) for b in np.array_split(cand, n)]
    return np.asarray(out, dtype=np.int64)


def _rigid(r: FloatArray, t: FloatArray) -> FloatArray:
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = r, t
    return out


@dataclass(frozen=True)
class _Group:
    views: tuple[int, ...]
    frames: IntArray
    T_cam_from_fit: tuple[FloatArray, ...]  # per view of the group


def _attached(lms: _Landmarks, rest: RestBody) -> AttachedPoints:
    r = _rest_array(rest)[lms.source] + lms.delta
    return AttachedPoints(
        joints=lms.joint, offsets=r - rest.joints[lms.joint], names=tuple(map(str, lms.ids))
    )


def _a_pose_guess(yaw: float) -> FloatArray:
    pose = np.zeros((N_JOINTS, 3))
    pose[0] = [0.0, yaw, 0.0]
    pose[joint_index("left_shoulder")] = [0.0, 0.0, -np.radians(45.0)]
    pose[joint_index("right_shoulder")] = [0.0, 0.0, np.radians(45.0)]
    return pose


def _init_view_frames(
    v: TargetView, frames: IntArray, lms: _Landmarks, rest: RestBody, st: TargetSettings
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Keypoints-only per-frame fit in the camera's own fit frame, best of several headings.

    Returns pose (n, 24, 3), trans (n, 3) in that frame (``q_cam = R_CAM_FROM_BODY p``), and the per-frame
    robust keypoint cost (n,).
    """
    n, h = frames.size, max(1, st.yaw_hypotheses)
    pts = _attached(lms, rest)
    vis = np.asarray(v.visibility, dtype=np.float64)[frames][:, lms.ids]
    kw = np.where(vis >= st.min_visibility, vis, 0.0) * lms.trust[None]
    kp = np.asarray(v.keypoints, dtype=np.float64)[frames][:, lms.ids]
    kw_h, kp_h = np.tile(kw, (h, 1)), np.tile(kp, (h, 1, 1))
    yaws = 2.0 * np.pi * np.arange(h) / h
    pose0 = np.stack([_a_pose_guess(float(y)) for y in yaws for _ in range(n)])
    prior = np.broadcast_to(_a_pose_guess(0.0), pose0.shape).copy()
    prob = WindowProblem(
        rest_joints=rest.joints,
        points=pts,
        k_matrix=np.asarray(v.k_matrix, dtype=np.float64),
        keypoints=kp_h,
        keypoint_weights=kw_h,
        bones=np.array([[0, 1]], dtype=np.int64),
        directions=np.tile([[[1.0, 0.0, 0.0]]], (n * h, 1, 1)),
        direction_weights=np.zeros((n * h, 1)),
        prior_pose=prior,
        weights=FitWeights(direction=0.0, pose_prior=st.init_pose_prior, sigma_px=st.sigma_keypoint_px),
        pose_bounds=pose_bounds() if st.joint_limits else None,
    )
    res = fit_frames(
        prob,
        pose0,
        initial_translation(prob, pose0),
        robust_scale_px=st.robust_keypoint * st.sigma_keypoint_px,
        lm_settings=LMSettings(max_iterations=st.init_iterations),
    )
    fk = forward_kinematics(PARENTS, rest.joints, res.pose, res.trans)
    uv = project(v.k_matrix, attached_positions(fk, pts) @ R_CAM_FROM_BODY.T)
    e2 = np.sum((uv - kp_h) ** 2, axis=-1) / st.sigma_keypoint_px**2
    c2 = st.robust_keypoint**2
    cost = np.sum(kw_h * c2 * np.log1p(e2 / c2), axis=1).reshape(h, n)
    facing = Rotation.from_rotvec(res.pose[:, 0]).apply([0.0, 0.0, 1.0])  # body +Z in the fit frame
    heading = np.arctan2(facing[:, 0], facing[:, 2]).reshape(h, n)
    best = choose_hypotheses(cost, heading, frames, st.init_heading_smoothness)
    pick = best * n + np.arange(n)
    return res.pose[pick], res.trans[pick], cost[best, np.arange(n)]


def choose_hypotheses(
    cost: npt.ArrayLike, heading: npt.ArrayLike, frames: npt.ArrayLike, smoothness: float
) -> IntArray:
    """Per frame, one of H fitted hypotheses: low fit cost along a heading that changes smoothly.

    Minimises ``Σ_k cost[i_k, k] + smoothness Σ_k Δ_k² / (f_{k+1} − f_k)`` over the choices i_k by
    dynamic programming, Δ_k the heading change between consecutive chosen hypotheses, wrapped to
    (−π, π]. A nearly flat body (an A-pose seen from the front or the back) fits its keypoints almost
    equally well turned by +θ or −θ; the heading's continuity through the clip picks the side.

    Args:
        cost: (H, n) float, each hypothesis's fit cost per frame (unitless).
        heading: (H, n) float, radians, each hypothesis's heading about the vertical.
        frames: (n,) int increasing frame indices.
        smoothness: weight per radian² per frame; 0 picks each frame's cheapest hypothesis.

    Returns:
        (n,) int64 hypothesis index per frame.
    """
    c = np.asarray(cost, dtype=np.float64)
    hd = np.asarray(heading, dtype=np.float64)
    f = np.asarray(frames, dtype=np.float64)
    h, n = c.shape
    if smoothness <= 0 or n < 2 or h < 2:
        return np.asarray(np.argmin(c, axis=0), dtype=np.int64)
    gap = np.maximum(np.diff(f), 1.0)
    total = c[:, 0].copy()
    back = np.zeros((n, h), dtype=np.int64)
    for k in range(1, n):
        dh = np.angle(np.exp(1j * (hd[None, :, k] - hd[:, None, k - 1])))  # (from, to)
        step = total[:, None] + smoothness * dh**2 / gap[k - 1]
        back[k] = np.argmin(step, axis=0)
        total = step[back[k], np.arange(h)] + c[:, k]
    out = np.zeros(n, dtype=np.int64)
    out[-1] = int(np.argmin(total))
    for k in range(n - 1, 0, -1):
        out[k - 1] = back[k, out[k]]
    return out


def _to_fit_frame(
    pose: FloatArray,
    trans: FloatArray,
    rest: RestBody,
    T_fit_from_mono: FloatArray,  # noqa: N803
) -> None:
    """Re-express root poses from a camera's mono fit frame in another frame (in place)."""
    r, t = T_fit_from_mono[:3, :3], T_fit_from_mono[:3, 3]
    root = Rotation.from_matrix(r @ Rotation.from_rotvec(pose[:, 0]).as_matrix()).as_rotvec()
    j0 = rest.joints[0]
    trans[:] = (j0 + trans) @ r.T + t - j0
    pose[:, 0] = root


def _linear_translation(
    units: list[_Unit], lms: _Landmarks, rest: RestBody, pose: FloatArray, trans: FloatArray
) -> None:
    """Root translations that best reproject the keypoints over all of a block's views (linear, in place)."""
    pts = _attached(lms, rest)
    fk = forward_kinematics(PARENTS, rest.joints, pose)
    p0 = attached_positions(fk, pts)  # (B, P, 3) at zero translation
    rows: dict[int, list[tuple[FloatArray, FloatArray]]] = {}
    for un in units:
        ok = un.kp_weight > 0
        if ok.sum() < 2:
            continue
        xn = np.linalg.solve(un.k_matrix, np.concatenate([un.kp[ok], np.ones((int(ok.sum()), 1))], 1).T).T
        x, y = xn[:, 0], xn[:, 1]
        r, tc = un.R_cam_from_fit, un.t_cam_from_fit
        q = p0[un.block, ok] @ r.T + tc
        ax = r[0][None] - x[:, None] * r[2][None]
        ay = r[1][None] - y[:, None] * r[2][None]
        sw = np.sqrt(un.kp_weight[ok])
        a = np.concatenate([ax, ay]) * np.tile(sw, 2)[:, None]
        b = np.concatenate([x * q[:, 2] - q[:, 0], y * q[:, 2] - q[:, 1]]) * np.tile(sw, 2)
        rows.setdefault(un.block, []).append((a, b))
    for blk, parts in rows.items():
        a = np.concatenate([p[0] for p in parts])
        b = np.concatenate([p[1] for p in parts])
        trans[blk] = np.linalg.lstsq(a, b, rcond=None)[0]


def _block_keypoint_cost(
    units: list[_Unit],
    lms: _Landmarks,
    rest: RestBody,
    pose: FloatArray,
    trans: FloatArray,
    st: TargetSettings,
) -> FloatArray:
    """(B,) robust keypoint cost of each pose block over all of its views (the init's Cauchy, σ units)."""
    fk = forward_kinematics(PARENTS, rest.joints, pose, trans)
    p = attached_positions(fk, _attached(lms, rest))  # (B, P, 3)
    c2 = st.robust_keypoint**2
    out = np.zeros(pose.shape[0])
    for un in units:
        uv = project(un.k_matrix, p[un.block] @ un.R_cam_from_fit.T + un.t_cam_from_fit)
        e2 = np.sum((uv - un.kp) ** 2, axis=1) / st.sigma_keypoint_px**2
        out[un.block] += float(np.sum(un.kp_weight * c2 * np.log1p(e2 / c2)))
    return out


# --------------------------------------------------------------------------------------------------
# Initialisation from triangulated keypoints (synchronised calibrated views)
# --------------------------------------------------------------------------------------------------

#: σ of :func:`pose_from_points`'s landmark-to-point residuals, metres.
POINTS_SIGMA_M = 0.02
#: Their Cauchy scale, in σ units.
POINTS_ROBUST = 3.0
#: BlazePose's shoulders and hips: the root rotation is first aligned on these (Procrustes).
TORSO_LANDMARKS: tuple[int, ...] = (11, 12, 23, 24)


@dataclass(frozen=True)
class PointsFit:
    """Per-frame poses fitted to 3D landmark positions (:func:`pose_from_points`).

    Attributes:
        pose: (n, 24, 3) float64 radians.
        trans: (n, 3) float64 metres, the targets' frame: root translation.
        ok: (n,) bool, the frame had enough points (3 torso points, 8 in all) and was fitted; elsewhere
            pose and trans are zero.
        rms_m: (n,) float64 weighted RMS distance of the landmarks to their targets, metres (NaN where
            not ok).
    """

    pose: FloatArray
    trans: FloatArray
    ok: BoolArray
    rms_m: FloatArray


def pose_from_points(
    rest: RestBody,
    points: AttachedPoints,
    targets: npt.ArrayLike,
    weights: npt.ArrayLike,
    torso: npt.ArrayLike,
    *,
    pose_prior: float = 0.1,
    twist: tuple[IntArray, FloatArray] | None = None,
    bounds: FloatArray | None = None,
    iterations: int = 30,
) -> PointsFit:
    """Fit each frame's pose so that the body's attached points reach 3D targets (triangulated keypoints).

    The root is first aligned on the torso points by Procrustes from an A-pose (no heading hypotheses
    needed: the torso fixes it in 3D); then a batched per-frame Levenberg-Marquardt of all the points
    (Cauchy-robust, σ = :data:`POINTS_SIGMA_M`, scale :data:`POINTS_ROBUST` σ) with a pull of the joint
    rotations ω_1 … ω_23 towards zero and an optional twist prior, inside the joint limits.

    Args:
        rest: the rest body (its joints are the skeleton).
        points: P attached points (body space offsets on their joints).
        targets: (n, P, 3) float metres, the frame the pose lives in (world); NaN where unknown.
        weights: (n, P) float >= 0, per-point weight (0 = unused).
        torso: (T,) int indices into P of the torso points for the root alignment.
        pose_prior: λ of the pull of ω_1 … ω_23 towards zero, per radian² (residuals in σ units).
        twist: (joints (T,), scaled axes (T, 3)) of :func:`twist_axes`, or None.
        bounds: (24, 3, 2) joint limits (:func:`solvers.body.skeleton.pose_bounds`), or None.
        iterations: LM iterations.

    Returns:
        PointsFit.
    """
    tgt = np.asarray(targets, dtype=np.float64)
    w0 = np.where(np.isfinite(tgt).all(axis=-1), np.asarray(weights, dtype=np.float64), 0.0)
    tgt = np.nan_to_num(tgt)
    n = tgt.shape[0]
    tor = np.asarray(torso, dtype=np.int64)
    ok = (np.count_nonzero(w0[:, tor] > 0, axis=1) >= 3) & (np.count_nonzero(w0 > 0, axis=1) >= 8)
    pose = np.zeros((n, N_JOINTS, 3))
    trans = np.zeros((n, 3))
    rms = np.full(n, np.nan)
    if not ok.any():
        return PointsFit(pose, trans, ok, rms)
    idx = np.flatnonzero(ok)
    a_pose = _a_pose_guess(0.0)
    ref = attached_positions(forward_kinematics(PARENTS, rest.joints, a_pose[None]), points)[0]  # (P, 3)
    j0 = rest.joints[0]
    for k in idx:
        use = tor[w0[k, tor] > 0]
        src, dst = ref[use], tgt[k, use]
        ms, md = src.mean(axis=0), dst.mean(axis=0)
        u, _, vt = np.linalg.svd((dst - md).T @ (src - ms))
        r = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt)) or 1.0]) @ vt
        pose[k] = a_pose
        pose[k, 0] = Rotation.from_matrix(r).as_rotvec()
        trans[k] = md - r @ ms + r @ j0 - j0  # p = R (q - J_0) + J_0 + t for q at zero translation
    x = np.concatenate([trans[idx], pose[idx].reshape(idx.size, -1)], axis=1)  # (m, 75)
    w = w0[idx]
    t_pts = tgt[idx]
    lam_pri = np.zeros(D)
    lam_pri[6:] = pose_prior
    tw_j, tw_a = twist if twist is not None else (np.zeros(0, dtype=np.int64), np.zeros((0, 3)))
    h_tw = np.zeros((D, D))
    for j, a in zip(tw_j, tw_a, strict=True):
        c = 3 + 3 * int(j) + np.arange(3)
        h_tw[np.ix_(c, c)] += np.outer(a, a)
    c2 = POINTS_ROBUST**2
    lo = np.full(D, -np.inf)
    hi = np.full(D, np.inf)
    if bounds is not None:
        lo[3:], hi[3:] = bounds[..., 0].ravel(), bounds[..., 1].ravel()

    def state(xx: FloatArray) -> tuple[FloatArray, FloatArray, FKResult]:
        p = xx[:, 3:].reshape(-1, N_JOINTS, 3)
        fk = forward_kinematics(PARENTS, rest.joints, p, xx[:, :3])
        e = (attached_positions(fk, points) - t_pts) / POINTS_SIGMA_M  # (m, P, 3)
        e2 = np.sum(e**2, axis=-1)
        pri = 0.5 * np.sum(lam_pri * xx**2, axis=1) + 0.5 * np.einsum("md,de,me->m", xx, h_tw, xx)
        cost = 0.5 * np.sum(w * c2 * np.log1p(e2 / c2), axis=1) + pri
        return cost, e, fk

    cost, e, fk = state(x)
    damp = np.full(idx.size, 1e-2)
    for _ in range(iterations):
        jac = point_jacobian(PARENTS, x[:, 3:].reshape(-1, N_JOINTS, 3), fk, points) / POINTS_SIGMA_M
        wr = w / (1.0 + np.sum(e**2, axis=-1) / c2)  # (m, P) IRLS weights
        h = np.einsum("mp,mpai,mpaj->mij", wr, jac, jac) + np.diag(lam_pri) + h_tw
        g = np.einsum("mp,mpai,mpa->mi", wr, jac, e) + lam_pri * x + x @ h_tw
        diag = np.maximum(np.einsum("mii->mi", h), 1e-6)
        step = np.linalg.solve(h + damp[:, None, None] * diag[:, :, None] * np.eye(D), -g[..., None])[..., 0]
        x_new = np.clip(x + step, lo, hi)
        cost_new, e_new, _ = state(x_new)
        better = cost_new < cost
        x = np.where(better[:, None], x_new, x)
        cost = np.where(better, cost_new, cost)
        e = np.where(better[:, None, None], e_new, e)
        damp = np.where(better, np.maximum(damp / 3.0, 1e-7), damp * 4.0)
        fk = forward_kinematics(PARENTS, rest.joints, x[:, 3:].reshape(-1, N_JOINTS, 3), x[:, :3])
        if np.all(np.abs(np.where(better[:, None], step, 0.0)) < 1e-5):
            break
    trans[idx] = x[:, :3]
    pose[idx] = x[:, 3:].reshape(-1, N_JOINTS, 3)
    d2 = np.sum(e**2, axis=-1) * POINTS_SIGMA_M**2
    rms[idx] = np.sqrt(np.sum(w * d2, axis=1) / np.maximum(w.sum(axis=1), 1e-12))
    return PointsFit(pose, trans, ok, rms)


#: BlazePose landmark pairs along the limbs and the torso sides: the body size from triangulated points.
SIZE_SEGMENTS: tuple[tuple[int, int], ...] = (
    (11, 13), (13, 15), (12, 14), (14, 16), (23, 25), (25, 27), (24, 26), (26, 28), (11, 23), (12, 24),
)  # fmt: skip


def _size_ratio(points: FloatArray, lms: _Landmarks, rest: RestBody) -> float:
    """Median ratio of triangulated segment lengths to the rest body's (NaN when none is seen).

    ``points``: (n, P, 3) float64 metres, the used landmarks (``lms.ids``); NaN where not triangulated.
    """
    ref = _rest_array(rest)[lms.source] + lms.delta  # (P, 3)
    pos = {int(i): k for k, i in enumerate(lms.ids)}
    ratios = []
    for a, b in SIZE_SEGMENTS:
        if a in pos and b in pos:
            ka, kb = pos[a], pos[b]
            length = np.linalg.norm(points[:, ka] - points[:, kb], axis=-1)
            ratios.append(length / max(float(np.linalg.norm(ref[ka] - ref[kb])), 1e-6))
    r = np.concatenate(ratios) if ratios else np.zeros(0)
    r = r[np.isfinite(r)]
    return float(np.median(r)) if r.size else float("nan")


def _triangulate_group(
    views: tuple[TargetView, ...], g: _Group, lms: _Landmarks, st: TargetSettings
) -> FloatArray:
    """(n, P, 3) float64 metres, world: robust triangulation of a synchronised group's used landmarks."""
    from .multiview import CameraCalibration, triangulate_robust

    cams, kps, viss = [], [], []
    for i in g.views:
        v = views[i]
        t_cam_from_world = np.asarray(v.T_cam_from_world)
        # the keypoints are undistorted pixels (TargetView): cameras without distortion, metres
        cams.append(
            CameraCalibration(
                f"view {i}",
                v.image_size,
                np.asarray(v.k_matrix),
                np.zeros(5),
                t_cam_from_world[:3, :3],
                t_cam_from_world[:3, 3],
            )
        )
        kps.append(np.asarray(v.keypoints, dtype=np.float64)[g.frames])
        vis = np.asarray(v.visibility, dtype=np.float64)[g.frames]
        viss.append(np.where(np.asarray(v.valid)[g.frames, None], vis, 0.0))
    tri = triangulate_robust(
        cams, np.stack(kps, axis=2), np.stack(viss, axis=2), min_visibility=st.min_visibility
    )
    out: FloatArray = tri.points[:, lms.ids]
    return out


def _triangulated_init(points: FloatArray, lms: _Landmarks, rest: RestBody, st: TargetSettings) -> PointsFit:
    """:func:`pose_from_points` on a group's triangulated landmarks (n, P, 3)."""
    torso = np.flatnonzero(np.isin(lms.ids, TORSO_LANDMARKS))
    weights = np.broadcast_to(lms.trust, (points.shape[0], lms.ids.size))
    return pose_from_points(
        rest,
        _attached(lms, rest),
        points,
        weights,
        torso,
        twist=twist_axes(rest, st.twist_prior),
        bounds=pose_bounds() if st.joint_limits else None,
    )


def _use_triangulated_init(
    points: FloatArray,
    g: _Group,
    blocks: IntArray,
    units: list[_Unit],
    lms: _Landmarks,
    rest: RestBody,
    st: TargetSettings,
    pose: FloatArray,
    trans: FloatArray,
) -> None:
    """Replace a synchronised group's one-view initial poses by :func:`_triangulated_init` (in place).

    ``points``: (n, P, 3) the group's triangulated landmarks (:func:`_triangulate_group`).

    Per frame, the triangulated start is kept where its robust keypoint cost over all the group's views
    (:func:`_block_keypoint_cost`) is no higher than that of the one-view start (with linear root
    translations over all views).
    """
    t0 = time.perf_counter()
    fit = _triangulated_init(points, lms, rest, st)
    old_t = trans.copy()
    _linear_translation(units, lms, rest, pose, old_t)
    cand_p, cand_t = pose.copy(), trans.copy()
    cand_p[blocks[fit.ok]], cand_t[blocks[fit.ok]] = fit.pose[fit.ok], fit.trans[fit.ok]
    c_old = _block_keypoint_cost(units, lms, rest, pose, old_t, st)[blocks]
    c_new = _block_keypoint_cost(units, lms, rest, cand_p, cand_t, st)[blocks]
    keep = fit.ok & (c_new <= c_old)
    pose[blocks[keep]], trans[blocks[keep]] = fit.pose[keep], fit.trans[keep]
    log.info(
        "target shape: views %s, triangulated start kept in %d of %d frames (%d triangulated; landmark "
        "RMS %.1f cm median; keypoint cost %.0f -> %.0f), %.1f s",
        list(g.views),
        int(keep.sum()),
        g.frames.size,
        int(fit.ok.sum()),
        100.0 * float(np.nanmedian(fit.rms_m)) if fit.ok.any() else float("nan"),
        float(c_old.sum()),
        float(np.where(keep, c_new, c_old).sum()),
        time.perf_counter() - t0,
    )


# --------------------------------------------------------------------------------------------------
# The solve
# --------------------------------------------------------------------------------------------------


def _principal_shifts(
    x: FloatArray, ctx: _Context, views: tuple[TargetView, ...], st: TargetSettings
) -> FloatArray:
    """(n_views, 2) float64 pixels: per view the median keypoint residual (observed − model) at x.

    Clipped to ``max_principal_shift`` of the image's longer side; zeros for a view with no keypoints.
    """
    prob = _build_problem(x, ctx, np.zeros(S, dtype=bool), False)
    nk = prob.kp_points.size
    ev = _evaluate(x, prob, jac=False)
    used = prob.kp_scale > 0
    e = -ev.r[: 2 * nk].reshape(nk, 2) / np.where(used, prob.kp_scale, 1.0)[:, None]
    view_of = np.array([u.view for u in ctx.units], dtype=np.int64)[prob.kp_points.unit]
    out = np.zeros((len(views), 2))
    for vi, v in enumerate(views):
        sel = used & (view_of == vi)
        if sel.sum() >= 20:
            lim = st.max_principal_shift * max(v.image_size)
            out[vi] = np.clip(np.median(e[sel], axis=0), -lim, lim)
    return out


def _shifted_k(k_matrix: npt.ArrayLike, shift_px: npt.ArrayLike) -> FloatArray:
    """(3, 3) intrinsics with the principal point moved by ``shift_px`` (2,) pixels."""
    k = np.array(k_matrix, dtype=np.float64)
    k[:2, 2] += np.asarray(shift_px, dtype=np.float64)
    return k


def _shift_units(units: list[_Unit], shifts: FloatArray) -> list[_Unit]:
    """The units with each view's principal point moved by ``shifts[view]`` (pixels)."""
    return [replace(u, k_matrix=_shifted_k(u.k_matrix, shifts[u.view])) for u in units]


def scaled_sigmas(views: tuple[TargetView, ...], settings: TargetSettings) -> TargetSettings:
    """``settings`` with the keypoint and silhouette σ scaled to the person's image size.

    See :attr:`TargetSettings.sigma_reference_px`: factor max(1, h / reference), h the median over
    views of :func:`solvers.target.checks.person_height_px`.
    """
    if settings.sigma_reference_px is None:
        return settings
    if settings.sigma_reference_px <= 0:
        raise SolverInputError(f"sigma_reference_px must be > 0 or None, got {settings.sigma_reference_px}")
    heights = [h for h in (person_height_px(v.keypoints, v.visibility, v.valid) for v in views) if h > 0]
    factor = max(1.0, float(np.median(heights)) / settings.sigma_reference_px) if heights else 1.0
    return replace(
        settings,
        sigma_keypoint_px=settings.sigma_keypoint_px * factor,
        sigma_silhouette_px=settings.sigma_silhouette_px * factor,
    )


def fit_target_shape(
    model: MakeHumanBody,
    views: list[TargetView] | tuple[TargetView, ...],
    *,
    height_m: float | None = None,
    shape0: npt.ArrayLike | None = None,
    synchronized: bool | None = None,
    settings: TargetSettings | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> TargetFit:
    """Fit the target person's MakeHuman shape (and a pose per selected frame) to keypoints and masks.

    Stages: select up to ``max_frames`` frames per pose group (:func:`select_frames`); initialise each
    frame from its keypoints alone (``yaw_hypotheses`` headings from an A-pose, batched per-frame LM of
    :func:`solvers.source.motion_fit.fit_frames` in the best-seeing view, then linear root translations over
    all
    of a frame's views); fit the poses with the shape fixed (``pose_iterations``); then shape and poses
    together (``iterations``). See the module docstring for the energy.

    Args:
        model: the MakeHuman body.
        views: one or more views of the same person.
        height_m: the person's standing height in metres when known (the height macro is then solved so
            the body has exactly this height); None to estimate it.
        shape0: (6,) β to start from and to regularise towards (None: MakeHuman's defaults).
        synchronized: the views film the same moments (frame k of every view is one pose in the world);
            needs every view calibrated and the same frame count. None: True when that holds and there
            are several views.
        settings: solver settings.
        should_stop: called before every linearisation; when it returns True the fit stops by raising
            :class:`~solvers.errors.Cancelled` (Esc in the UI, Ctrl-C on the command line).

    Returns:
        TargetFit.

    Raises:
        SolverInputError: inconsistent arrays, an unknown macro name, an unreachable height, or
            ``synchronized`` with uncalibrated views.
        TrackingError: a view has no tracked frame, no usable mask or too few visible keypoints.
    """
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    st = settings or TargetSettings()
    views = tuple(views)
    if not views:
        raise SolverInputError("give at least one TargetView")
    for i, v in enumerate(views):
        _check_view(i, v)
    if st.hold_pose not in HOLD_MODES:
        raise SolverInputError(f"hold_pose '{st.hold_pose}' is not one of {', '.join(HOLD_MODES)}")
    if min(st.twist_prior, st.temporal, st.temporal_translation) < 0:
        raise SolverInputError("twist_prior, temporal and temporal_translation must be >= 0 (0: off)")
    unknown = [n for n in st.fit_macros if n not in SHAPE_NAMES]
    if unknown:
        raise SolverInputError(f"unknown macro(s) {unknown}; available: {', '.join(SHAPE_NAMES)}")
    free = np.array([n in st.fit_macros for n in SHAPE_NAMES])
    calibrated = [v.T_cam_from_world is not None for v in views]
    same_f = len({v.n_frames for v in views}) == 1
    if synchronized is None:
        synchronized = len(views) > 1 and all(calibrated) and same_f
    if synchronized and not (all(calibrated) and same_f):
        raise SolverInputError(
            "synchronized views need T_cam_from_world on every view and the same frame count; "
            "pass synchronized=False to fit each view's poses separately"
        )
    st = scaled_sigmas(views, st)
    beta0 = model.check_shape(shape0)
    fit_warnings: list[str] = []
    # the size: given, measured by several calibrated views of one pose group, or BlazePose's metric guess
    height_prior, height_sigma = (None if height_m is None else float(height_m)), st.height_sigma_m
    unmeasured = ""
    if height_prior is not None:
        height_source = "given"
    elif synchronized and len(views) >= 2:
        height_source = "views"
    else:
        height_prior, unmeasured = _world_height(model, views, beta0, st)
        height_source = "unmeasured" if height_prior is None else "world_landmarks"
        height_sigma = st.world_height_sigma_m
    views, swaps = _fix_label_swaps(views, st, synchronized)
    if height_m is not None:
        beta0 = model.solve_height(float(height_m), beta0).shape
    elif height_prior is not None:
        try:
            beta0 = model.solve_height(height_prior, beta0).shape
        except SolverInputError as err:  # the start's other macros cannot reach it: the height row pulls
            log.info("target shape: start shape not at the world landmarks' height (%s)", err)
    rest0 = model.rest(beta0)
    lms = _landmarks(model, rest0)
    mesh = _mesh(model)

    # frame selection: one group of shared poses (synchronised) or one group per view
    scores = [_frame_scores(v, lms, st, sw) for v, sw in zip(views, swaps, strict=True)]
    groups: list[_Group] = []
    if synchronized:
        sel = select_frames(np.sum(scores, axis=0), st.max_frames)
        groups.append(_Group(tuple(range(len(views))), sel, tuple(_view_transform(v) for v in views)))
    else:
        for i, v in enumerate(views):
            groups.append(_Group((i,), select_frames(scores[i], st.max_frames), (_view_transform(v),)))
    for g in groups:
        if g.frames.size == 0:
            raise TrackingError(
                f"view(s) {list(g.views)}: no frame has the person tracked with >= 8 landmarks seen at "
                f"visibility >= {st.min_visibility} and a non-empty mask"
            )
    timings["select"] = time.perf_counter() - t_start

    # units and initial poses
    t0 = time.perf_counter()
    units: list[_Unit] = []
    pose_blocks: list[FloatArray] = []
    trans_blocks: list[FloatArray] = []
    group_blocks: list[IntArray] = []
    for g in groups:
        start = len(pose_blocks)
        n = g.frames.size
        pose = np.zeros((n, N_JOINTS, 3))
        trans = np.zeros((n, 3))
        best = np.full(n, np.inf)
        for gi, vi in enumerate(g.views):
            v = views[vi]
            ok = np.asarray(v.valid)[g.frames]
            if not ok.any():
                continue
            fr = np.flatnonzero(ok)
            p, t, c = _init_view_frames(v, g.frames[fr], lms, rest0, st)
            t_cam_from_mono = _rigid(R_CAM_FROM_BODY, np.zeros(3))
            _to_fit_frame(p, t, rest0, np.linalg.inv(g.T_cam_from_fit[gi]) @ t_cam_from_mono)
            better = c < best[fr]
            pose[fr[better]], trans[fr[better]], best[fr[better]] = p[better], t[better], c[better]
        for k in range(n):
            blk = start + k
            for gi, vi in enumerate(g.views):
                v = views[vi]
                f = int(g.frames[k])
                if not v.valid[f]:
                    continue
                units.append(_make_unit(v, vi, f, blk, g.T_cam_from_fit[gi], lms, st))
        pose_blocks.append(pose)
        trans_blocks.append(trans)
        group_blocks.append(np.arange(start, start + n))
    pose_all = np.concatenate(pose_blocks)
    trans_all = np.concatenate(trans_blocks)
    n_blocks = pose_all.shape[0]
    # synchronised calibrated groups: start from the triangulated keypoints, the body scaled to their size
    tri_points = {
        gi: _triangulate_group(views, g, lms, st)
        for gi, g in enumerate(groups)
        if st.init_triangulated and len(g.views) >= 2
    }
    beta_start = beta0
    if tri_points and height_m is None:
        ratio = _size_ratio(np.concatenate(list(tri_points.values())), lms, rest0)
        if np.isfinite(ratio) and ratio > 0:
            try:
                beta_start = model.solve_height(ratio * rest0.standing_height, beta0).shape
                log.info(
                    "target shape: start height %.3f m from the triangulated keypoints",
                    ratio * rest0.standing_height,
                )
            except SolverInputError as err:
                log.info("target shape: start height from the triangulation not reachable (%s)", err)
    rest_start = model.rest(beta_start) if beta_start is not beta0 else rest0
    for gi, pts in tri_points.items():
        _use_triangulated_init(
            pts, groups[gi], group_blocks[gi], units, lms, rest_start, st, pose_all, trans_all
        )
    held = [st.hold_pose != "never" and b.size > 1 for b in group_blocks]
    pose_held = pose_all.copy()
    for blocks, h in zip(group_blocks, held, strict=True):
        if h:  # start the shared limb pose from the per-frame fits' median
            pose_held[blocks, 1:] = np.median(pose_all[blocks, 1:], axis=0)
    trans_held = trans_all.copy()
    _linear_translation(units, lms, rest_start, pose_all, trans_all)
    _linear_translation(units, lms, rest_start, pose_held, trans_held)
    scaled = np.zeros(n_blocks, dtype=bool)
    centre = np.zeros((n_blocks, 3))
    for g, blocks in zip(groups, group_blocks, strict=True):
        if len(g.views) == 1:
            t_cf = g.T_cam_from_fit[0]
            scaled[blocks] = True
            centre[blocks] = -t_cf[:3, :3].T @ t_cf[:3, 3]
    h_ref = rest0.standing_height
    x = pack(beta_start, pose_all, _block_parameters(trans_all, rest_start, scaled, centre, h_ref))
    x_held = pack(beta_start, pose_held, _block_parameters(trans_held, rest_start, scaled, centre, h_ref))
    timings["init"] = time.perf_counter() - t0

    tw_joints, tw_axes = twist_axes(rest0, st.twist_prior)

    def context(held_groups: list[bool]) -> _Context:
        pa, pb, ps = [], [], []
        for g, blocks, h in zip(groups, group_blocks, held_groups, strict=True):
            a, b, c = temporal_pairs([blocks], [g.frames], 0.0 if h else st.temporal, st.temporal_translation)
            pa.append(a)
            pb.append(b)
            ps.append(c)
        tie = _tie_map(n_blocks, group_blocks, held_groups) if any(held_groups) else None
        return _Context(
            units, lms, mesh, model, n_blocks, st, beta0, height_prior, height_sigma, scaled, centre, h_ref,
            tw_joints, tw_axes, (np.concatenate(pa), np.concatenate(pb), np.concatenate(ps)), tie,
            should_stop=should_stop,
        )  # fmt: skip

    t0 = time.perf_counter()
    n_kp = 0
    if any(held):
        x_held, n_kp, _, _ = _lm(x_held, context(held), free, False, st.keypoint_iterations)
    if st.hold_pose == "auto" and any(held):
        x, n_free, _, _ = _lm(x, context([False] * len(groups)), free, False, st.keypoint_iterations)
        n_kp += n_free
        ctx_free = context([False] * len(groups))
        for gi, blocks in enumerate(group_blocks):
            if not held[gi]:
                continue
            e_held = _keypoint_error_px(x_held, ctx_free, blocks)
            e_free = _keypoint_error_px(x, ctx_free, blocks)
            extent = [
                np.ptp(u.kp[u.kp_weight > 0, 1]) for u in units if u.block in blocks and u.kp_weight.any()
            ]
            height_px = float(np.median(extent)) if extent else 0.0
            held[gi] = e_held - e_free <= st.hold_tolerance * height_px
            log.info(
                "target shape: group %d, keypoint error (90th percentile) %.1f px with one limb pose, "
                "%.1f px with a pose per frame (person %.0f px tall): %s",
                gi,
                e_held,
                e_free,
                height_px,
                "one limb pose" if held[gi] else "a pose per frame",
            )
        if any(held):  # β from the shared-pose fit; each group's blocks from the reading it keeps
            x_mix = x_held.copy()
            for blocks, h in zip(group_blocks, held, strict=True):
                if not h:
                    for b in blocks:
                        x_mix[S + D * b : S + D * (b + 1)] = x[S + D * b : S + D * (b + 1)]
            x = x_mix
    elif any(held):
        x = x_held
    else:
        x, n_kp, _, _ = _lm(x, context(held), free, False, st.keypoint_iterations)
    ctx = context(held)
    timings["keypoints"] = time.perf_counter() - t0
    shifts = np.zeros((len(views), 2))
    refine = st.refine_principal_point and any(
        len(g.views) >= 3 and all(views[vi].T_cam_from_world is not None for vi in g.views) for g in groups
    )
    if refine:
        refinable = np.zeros(len(views), dtype=bool)
        for g in groups:
            if len(g.views) >= 3:
                refinable[list(g.views)] = True
        for _ in range(st.principal_rounds):  # alternate: shift by the residuals, refit the keypoints
            step = _principal_shifts(x, ctx, views, st) * refinable[:, None]
            shifts += step
            units = _shift_units(units, step)
            ctx = context(held)
            x, n_more, _, _ = _lm(x, ctx, free, False, st.keypoint_iterations)
            n_kp += n_more
    t0 = time.perf_counter()
    x, n_pose, _, _ = _lm(x, ctx, np.zeros(S, dtype=bool), True, st.pose_iterations)
    if refine:
        lim = st.max_principal_shift * np.array([max(v.image_size) for v in views])[:, None]
        step = np.clip(shifts + _principal_shifts(x, ctx, views, st), -lim, lim) * refinable[:, None] - shifts
        shifts += step
        units = _shift_units(units, step)
        ctx = context(held)
        log.info("target shape: principal points shifted by %s px", np.round(shifts, 1).tolist())
    timings["pose"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    x, n_shape, converged, cost = _lm(x, ctx, free, True, st.iterations)
    timings["shape"] = time.perf_counter() - t0
    beta, pose_all, tau = unpack(x, n_blocks)
    beta = np.clip(beta, 0.0, 1.0)
    if height_m is not None:
        try:
            beta = model.solve_height(float(height_m), beta).shape
        except SolverInputError as err:  # the fitted other macros cannot reach it: keep the penalised fit
            log.warning("target shape: height not re-solved exactly (%s)", err)
    status = SolveStatus.CONVERGED if converged else SolveStatus.MAX_ITERATIONS
    if not np.all(np.isfinite(x)):
        status = SolveStatus.FAILED

    t0 = time.perf_counter()
    rest = model.rest(beta)
    trans_all = physical_translation(tau, rest, scaled, centre, h_ref)
    posed = model.pose(rest, pose_all, trans_all).vertices
    view_fits = []
    for gi_group, g in enumerate(groups):
        blocks = group_blocks[gi_group]
        for gi, vi in enumerate(g.views):
            ious = np.full(g.frames.size, np.nan)
            err2, wsum = 0.0, 0.0
            for un in units:
                if un.view != vi or un.block not in blocks:
                    continue
                k = int(np.flatnonzero(blocks == un.block)[0])
                v_cam = posed[un.block] @ un.R_cam_from_fit.T + un.t_cam_from_fit
                if un.sdf.size:
                    s = un.mask_scale
                    k_mask = np.diag([s, s, 1.0]) @ un.k_matrix
                    m = render_silhouette(v_cam, mesh.faces, k_mask, un.mask_size, closed=True)
                    ious[k] = silhouette_iou(m > 0, un.observed)
                fk = forward_kinematics(PARENTS, rest.joints, pose_all[un.block], trans_all[un.block])
                q = attached_positions(fk, _attached(lms, rest))[0] @ un.R_cam_from_fit.T + un.t_cam_from_fit
                e2 = np.sum((project(un.k_matrix, q) - un.kp) ** 2, axis=1)
                used = un.kp_weight > 0
                err2 += float(np.sum(e2[used]))
                wsum += float(used.sum())
            view_fits.append(
                ViewFit(
                    frames=g.frames.copy(),
                    pose=pose_all[blocks].copy(),
                    trans=trans_all[blocks].copy(),
                    T_cam_from_fit=g.T_cam_from_fit[gi].copy(),
                    silhouette_iou=float(np.nanmean(ious)) if np.any(np.isfinite(ious)) else float("nan"),
                    silhouette_iou_frames=ious,
                    keypoint_rms_px=float(np.sqrt(err2 / wsum)) if wsum > 0 else float("nan"),
                    label_swaps=swaps[vi],
                    held_pose=held[gi_group],
                    principal_shift_px=shifts[vi].copy(),
                )
            )
    timings["metrics"] = time.perf_counter() - t0
    offsets = None
    if st.offsets:
        from .offsets import OffsetSettings, fit_offsets  # target_offsets imports this module

        off = fit_offsets(
            model,
            beta,
            tuple(
                replace(v, k_matrix=_shifted_k(v.k_matrix, vf.principal_shift_px))
                for v, vf in zip(views, view_fits, strict=True)
            ),
            view_fits,
            settings=OffsetSettings(
                iterations=st.offset_iterations,
                sigma_silhouette_px=st.sigma_silhouette_px,
                robust_silhouette=st.robust_silhouette,
                contour_points=st.contour_points,
                laplacian=st.offset_laplacian,
                symmetry=st.offset_symmetry,
                magnitude=st.offset_magnitude,
                max_outward_m=st.offset_max_m,
                max_inward_m=st.offset_max_m / 3.0,
            ),
        )
        if off.accepted:
            offsets = off.offsets
            view_fits = [
                replace(vf, silhouette_iou=iou, silhouette_iou_frames=frames)
                for vf, iou, frames in zip(view_fits, off.iou_after, off.iou_frames, strict=True)
            ]
        timings["offsets"] = off.timings_s["total"]
    timings["total"] = time.perf_counter() - t_start
    if height_source == "unmeasured":
        fit_warnings.append(
            f"the height {rest.standing_height:.2f} m is a guess: one uncalibrated camera sees a person and "
            f"a larger one farther away alike, and {unmeasured}; enter the person's height (or film them "
            "with two or more calibrated cameras)"
        )
        log.warning("target shape: %s", fit_warnings[-1])
    return TargetFit(
        shape=beta,
        height_m=float(rest.standing_height),
        height_source=height_source,
        views=tuple(view_fits),  # groups hold the views in order
        offsets=offsets,
        status=status,
        iterations=n_kp + n_pose + n_shape,
        cost=float(cost),
        timings_s=timings,
        warnings=tuple(fit_warnings),
    )


def _world_height(
    model: MakeHumanBody, views: tuple[TargetView, ...], shape0: FloatArray, st: TargetSettings
) -> tuple[float | None, str]:
    """The height BlazePose's world landmarks give, pooled over the views' tracked frames.

    :func:`solvers.source.shape_estimation.estimate_shape` (height, gender and proportions fitted to the
    median limb lengths) from ``shape0``. Returns (metres, "") or (None, why it is not available).
    """
    if not st.world_height:
        return None, "the world-landmark height evidence is off (TargetSettings.world_height)"
    seen = [v for v in views if v.world is not None]
    if not seen:
        return None, "the views carry no BlazePose world landmarks"
    from ..source.shape_estimation import estimate_shape, measure_segments

    world = np.concatenate([np.asarray(v.world, dtype=np.float64) for v in seen])
    vis = np.concatenate([np.asarray(v.visibility, dtype=np.float64) for v in seen])
    vis = np.where(np.isfinite(world).all(axis=-1), vis, 0.0)
    world = np.nan_to_num(world)
    valid = np.concatenate([np.asarray(v.valid, dtype=bool) for v in seen])
    measured, _ = measure_segments(world, vis, valid)
    if len(measured) < 2:
        return None, (
            f"BlazePose's world landmarks measured only {len(measured)} limb segment(s) (need 2 seen "
            "clearly in 5+ frames)"
        )
    est = estimate_shape(model, world, vis, valid, shape0=shape0)
    log.info(
        "target shape: height %.3f m from the world landmarks' limb lengths (%d frames; %s)",
        est.height_m,
        est.frames_used,
        ", ".join(f"{k} {100 * v:.1f} cm" for k, v in sorted(est.measured_m.items())),
    )
    return est.height_m, ""


def _fix_label_swaps(
    views: tuple[TargetView, ...], st: TargetSettings, synchronized: bool | None = None
) -> tuple[tuple[TargetView, ...], list[LabelSwaps | None]]:
    """The views with their swapped left/right labels exchanged back, and the swaps found per view.

    Each view's labels come from :func:`resolve_label_swaps` on its own frames. With ``swap_cross_view``,
    two or more calibrated views and ``synchronized`` not False (frame k of every view is one instant),
    the cells (view, frame, body half) that :func:`solvers.target.multiview.resolve_label_agreement` decides
    in
    the calibrated views' common frames take its labels instead (up to
    :data:`solvers.target.multiview.MAX_AGREEMENT_VIEWS` calibrated views; more keep the single-view labels).
    A
    combined labelling's ``jitter`` and ``cost`` are those of the single-view path that keeps it.
    """
    if not st.fix_label_swaps:
        return views, [None] * len(views)
    found = [
        resolve_label_swaps(
            v.keypoints,
            v.visibility,
            v.valid,
            sigma=st.swap_sigma,
            swap_cost=st.swap_cost,
            agreement=st.swap_agreement,
        )
        for v in views
    ]
    from .multiview import MAX_AGREEMENT_VIEWS

    calibrated = [i for i, v in enumerate(views) if v.T_cam_from_world is not None]
    n_cross = dict.fromkeys(range(len(views)), 0)
    if st.swap_cross_view and synchronized is not False and 2 <= len(calibrated) <= MAX_AGREEMENT_VIEWS:
        from .multiview import CameraCalibration, resolve_label_agreement

        cams = []
        for i in calibrated:
            t_cam_from_world = np.asarray(views[i].T_cam_from_world)
            # the keypoints are undistorted pixels (TargetView): cameras without distortion
            cams.append(
                CameraCalibration(
                    f"view {i}",
                    views[i].image_size,
                    np.asarray(views[i].k_matrix),
                    np.zeros(5),
                    t_cam_from_world[:3, :3],
                    t_cam_from_world[:3, 3],
                )
            )
        agree = resolve_label_agreement(
            cams,
            [views[i].keypoints for i in calibrated],
            [views[i].visibility for i in calibrated],
            [views[i].valid for i in calibrated],
            mirror=MIRROR_LANDMARKS,
            lower=np.arange(N_LANDMARKS) >= FIRST_LOWER_LANDMARK,
            min_visibility=st.min_visibility,
        )
        keep_labels = 1e9  # a swap_cost that lets the single-view path relabel nothing
        for n, i in enumerate(calibrated):
            v, sw = views[i], found[i]
            upper = np.where(agree.decided_upper[n], agree.upper[n], sw.upper)
            lower = np.where(agree.decided_lower[n], agree.lower[n], sw.lower)
            n_cross[i] = int(np.count_nonzero(agree.decided_upper[n] | agree.decided_lower[n]))
            kp, vis = LabelSwaps(upper, lower, sw.jitter, sw.cost).apply(v.keypoints, v.visibility)
            path = resolve_label_swaps(
                kp, vis, v.valid, sigma=st.swap_sigma, swap_cost=keep_labels, agreement=st.swap_agreement
            )
            found[i] = LabelSwaps(upper, lower, path.jitter, path.cost)
    out: list[TargetView] = []
    for i, (v, sw) in enumerate(zip(views, found, strict=True)):
        if sw.n_swapped:
            kp, vis = sw.apply(v.keypoints, v.visibility)
            v = replace(v, keypoints=kp, visibility=vis)
            log.info(
                "target shape: view %d, left/right labels exchanged back in %d of %d frames (upper body "
                "%d, lower body %d; %d frames decided across views)",
                i,
                sw.n_swapped,
                v.n_frames,
                int(sw.upper.sum()),
                int(sw.lower.sum()),
                n_cross[i],
            )
        out.append(v)
    return tuple(out), [*found]


def _keypoint_error_px(x: FloatArray, ctx: _Context, blocks: IntArray) -> float:
    """90th percentile of the image distances of the weighted keypoints of ``blocks`` at x, pixels.

    A high quantile rather than the median: one moving limb moves only a few of the keypoints. inf when
    the blocks have none.
    """
    prob = _build_problem(x, ctx, np.zeros(S, dtype=bool), False)
    nk = prob.kp_points.size
    ev = _evaluate(x, prob, jac=False)
    e = ev.r[: 2 * nk].reshape(nk, 2) / np.maximum(prob.kp_scale, 1e-12)[:, None]
    sel = np.isin(prob.kp_points.block, blocks) & (prob.kp_scale > 0)
    return float(np.quantile(np.linalg.norm(e[sel], axis=1), 0.9)) if sel.any() else float("inf")


def _tie_map(n_blocks: int, group_blocks: list[IntArray], held: list[bool]) -> IntArray:
    """(6 + 75 B,) int64 map of the parameters onto the reduced ones (``x = z[map]``).

    β and each block's τ and ω_0 are their own; ω_1 … ω_23 are shared by all blocks of a held group.
    """
    out = np.full(S + D * n_blocks, -1, dtype=np.int64)
    out[:S] = np.arange(S)
    nxt = S
    for blocks, h in zip(group_blocks, held, strict=True):
        shared = np.arange(nxt, nxt + D - 6) if h else None
        if shared is not None:
            nxt += D - 6
        for b in blocks:
            o = S + D * int(b)
            out[o : o + 6] = np.arange(nxt, nxt + 6)
            nxt += 6
            if shared is None:
                out[o + 6 : o + D] = np.arange(nxt, nxt + D - 6)
                nxt += D - 6
            else:
                out[o + 6 : o + D] = shared
    return out


def twist_axes(rest: RestBody, weight: float) -> tuple[IntArray, FloatArray]:
    """The twist prior's joints and scaled bone axes (see :attr:`ShapeProblem.twist_axes`).

    Args:
        rest: the rest body whose bone directions are used.
        weight: λ_twist per radian²; 0 gives no rows.

    Returns:
        (T,) int64 joints and (T, 3) float64 ``sqrt(weight) d_j`` (body space, unit d_j).
    """
    if weight <= 0:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    joints = np.array([joint_index(j) for j, _ in TWIST_JOINTS], dtype=np.int64)
    child = np.array([joint_index(c) for _, c in TWIST_JOINTS], dtype=np.int64)
    d = rest.joints[child] - rest.joints[joints]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return joints, np.sqrt(weight) * d


def _view_transform(v: TargetView) -> FloatArray:
    if v.T_cam_from_world is None:
        return _rigid(R_CAM_FROM_BODY, np.zeros(3))
    return np.asarray(v.T_cam_from_world, dtype=np.float64)


def _make_unit(
    v: TargetView,
    vi: int,
    f: int,
    blk: int,
    T_cam_from_fit: FloatArray,  # noqa: N803
    lms: _Landmarks,
    st: TargetSettings,
) -> _Unit:
    vis = np.asarray(v.visibility, dtype=np.float64)[f, lms.ids]
    kw = np.where(vis >= st.min_visibility, vis, 0.0) * lms.trust
    mask = np.asarray(v.masks)[f]
    observed = mask >= MASK_THRESHOLD
    if np.count_nonzero(observed) >= MIN_MASK_PIXELS:
        sdf = signed_distance(observed)
        contour, normal = _observed_contour(sdf, st.contour_points)
    else:
        sdf, observed = np.zeros((0, 0)), np.zeros((0, 0), dtype=bool)
        contour, normal = np.zeros((0, 2)), np.zeros((0, 2))
    return _Unit(
        block=blk,
        view=vi,
        frame=f,
        R_cam_from_fit=T_cam_from_fit[:3, :3].copy(),
        t_cam_from_fit=T_cam_from_fit[:3, 3].copy(),
        k_matrix=np.asarray(v.k_matrix, dtype=np.float64),
        mask_scale=float(v.mask_scale),
        mask_size=(int(mask.shape[1]), int(mask.shape[0])),
        kp=np.asarray(v.keypoints, dtype=np.float64)[f, lms.ids],
        kp_weight=kw,
        sdf=sdf,
        observed=observed,
        contour=contour,
        normal=normal,
    )
