"""Source motion from a pose track: windowed eq. 1 fit, floor and world frame, eq. 3 smoothing.

No bpy. Frames used here:
    * camera frame: OpenCV's, x right, y down, z forward, metres;
    * fit frame: the body space the fit runs in; ``q_cam = R_CAM_FROM_BODY @ p_fit`` (no offset);
    * world frame: Z up, metres, the floor is z = 0; ``T_world_from_fit`` is found from the stance feet.
    BlazePose world landmarks are camera-aligned (x right, y down, z forward), hip-centred, metres.
Poses are SMPL axis-angle (F, 24, 3) radians; translations are the root translation in the fit frame.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

from ..arrays import FloatArray
from ..body.body_model import RestBody
from ..body.camera import R_CAM_FROM_BODY
from ..body.kinematic_jacobian import AttachedPoints, attached_positions, point_jacobian
from ..body.kinematics import forward_kinematics
from ..body.landmarks import LANDMARK_NAMES, Correspondence
from ..body.poses import relaxed_pose
from ..body.skeleton import END_EFFECTORS, JOINT_NAMES, N_JOINTS, PARENTS, joint_index, pose_bounds
from ..errors import SolverInputError, TrackingError
from ..optim.linalg import block_groups, solve_frames
from ..optim.windows import stitch
from .motion_fit import LMSettings, WindowResult, fit_frames, fit_window, initial_translation
from .motion_problem import FitWeights, WindowProblem


@dataclass(frozen=True)
class Observations:
    """Per-frame 2D/3D pose of the tracked person.

    Attributes:
        keypoints: (F, 33, 2) float64 image pixels.
        visibility: (F, 33) float64 in [0, 1].
        world: (F, 33, 3) float64 metres, BlazePose world frame (camera-aligned, hip-centred).
        valid: (F,) bool, False where the person was lost (those frames are interpolated and down-weighted).
        fps: frames per second.
    """

    keypoints: FloatArray
    visibility: FloatArray
    world: FloatArray
    valid: npt.NDArray[np.bool_]
    fps: float

    @property
    def n_frames(self) -> int:
        """F."""
        return int(self.keypoints.shape[0])


@dataclass(frozen=True)
class EstimateSettings:
    """Settings of :func:`iter_estimate`."""

    window: int = 60  # frames (2 s at 30 fps): on bench-motion 30 gave 87-91 mm root error, 60 gave 65-80
    overlap: int = 8
    weights: FitWeights = field(default_factory=FitWeights)
    smoothing_sigma_frames: float = 1.5
    gamma: float = 10.0  # eq. 3: end-effector orientation weight
    min_visibility: float = 0.3
    # A direction pair with an end below min_visibility keeps BlazePose's world-landmark guess at this weight
    # (0 pulled a hidden limb to the prior; issue #13): the limb follows a plausible pose, never the T-pose.
    hidden_direction_weight: float = 0.3
    # The same for a hidden landmark's 2D keypoint (the network's guess) in the reprojection term.
    hidden_keypoint_weight: float = 0.0
    # Undo BlazePose's own left/right label swaps before the fit (label_swaps: the cost of one mirrored
    # frame, m²; 0 turns it off).
    swap_cost_m2: float = 0.02
    # Through an occlusion a pair's direction is carried, in the torso frame, from the frames where it was
    # seen, blended into the guess with share exp(-(gap / (carry_s * fps))²); none beyond max_carry_s.
    # 0.25 s (BENCHMARKS.md, issue #13): 0.5 was best on bench-motion's 3D truth, 0 on the demo's limb
    # agreement (a swinging forearm is not where it was half a second before).
    carry_s: float = 0.25
    max_carry_s: float = 1.5
    joint_limits: bool = True  # keep joints within solvers.body.skeleton.pose_bounds (not pelvis, shoulders)
    # Per-frame batched LM (no temporal term) that starts the windows; 0 starts them from the facing
    # direction alone. Then each window's LM adds the temporal term, up to window_iterations linearisations
    # per phase (plain, robust). Chosen on bench-motion (BENCHMARKS.md): 8 / 10.
    frame_iterations: int = 8
    window_iterations: int = 10


@dataclass(frozen=True)
class FloorFit:
    """The ground plane found from the stance feet.

    Attributes:
        normal_fit: (3,) unit normal (up) in the fit frame.
        offset: plane ``normal · x = offset`` in the fit frame, metres.
        stance_fraction: share of foot samples used as stance.
        rms_m: RMS distance of the stance soles to the plane, metres.
    """

    normal_fit: FloatArray
    offset: float
    stance_fraction: float
    rms_m: float


@dataclass(frozen=True)
class MotionEstimate:
    """The estimated source motion.

    Attributes:
        pose: (F, 24, 3) float64 radians, smoothed (eq. 3).
        trans: (F, 3) float64 metres, fit frame: root translation. A body armature whose object transform is
            ``T_world_from_fit`` plays the motion in the world.
        raw_pose: (F, 24, 3) eq. 1 result before smoothing.
        raw_trans: (F, 3) the same, fit frame.
        T_world_from_fit: (4, 4) rigid transform, fit frame -> world (Z up, floor z = 0).
        T_world_from_cam: (4, 4) rigid transform of the OpenCV camera frame into the world.
        floor: the ground plane fit.
        windows: per-window results of the eq. 1 solve.
        jitter_before: mean joint acceleration before smoothing, m/s².
        jitter_after: the same after smoothing, m/s².
        timings_s: seconds per stage.
        label_swaps: (F, 2) bool, frames whose face-and-arms / legs labels were mirrored back before the
            fit (:func:`label_swaps`); None when not computed.
    """

    pose: FloatArray
    trans: FloatArray
    raw_pose: FloatArray
    raw_trans: FloatArray
    T_world_from_fit: FloatArray
    T_world_from_cam: FloatArray
    floor: FloorFit
    windows: tuple[WindowResult, ...]
    jitter_before: float
    jitter_after: float
    timings_s: dict[str, float]
    label_swaps: npt.NDArray[np.bool_] | None = None


@dataclass(frozen=True)
class DirectionTargets:
    """The 3D direction term's targets for a whole clip.

    Attributes:
        directions: (F, B, 3) float64 unit vectors, camera frame: BlazePose's world-landmark direction of
            each pair, and for a hidden pair that blended with the direction carried from where it was seen.
        weights: (F, B) float64 >= 0 (visibility, the hidden floor, the lost-frame factor).
        hidden: (F, B) bool, True where an end of the pair is below ``min_visibility``.
        carried: (F, B) float64 in [0, 1], the carried direction's share in the target (0 where seen).
    """

    directions: FloatArray
    weights: FloatArray
    hidden: npt.NDArray[np.bool_]
    carried: FloatArray


def torso_frames(world: npt.ArrayLike) -> FloatArray:
    """(F, 3, 3) rotation camera_from_torso per frame from the world landmarks' hips and shoulders.

    Columns: left (right hip to left hip, shoulders averaged in), up (mid-hip to mid-shoulder,
    orthogonalised), and their cross product. A degenerate frame gets the identity.

    Args:
        world: (F, 33, 3) BlazePose world landmarks, metres, camera-aligned.
    """
    w = np.asarray(world, dtype=np.float64)
    x = 0.5 * (w[:, 23] + w[:, 11]) - 0.5 * (w[:, 24] + w[:, 12])
    up = 0.5 * (w[:, 11] + w[:, 12]) - 0.5 * (w[:, 23] + w[:, 24])
    out = np.broadcast_to(np.eye(3), (w.shape[0], 3, 3)).copy()
    nx = np.linalg.norm(x, axis=-1)
    ok = (nx > 1e-6) & (np.linalg.norm(up, axis=-1) > 1e-6)
    x = x[ok] / nx[ok, None]
    y = up[ok] - x * np.sum(x * up[ok], axis=-1, keepdims=True)
    ny = np.linalg.norm(y, axis=-1)
    ok2 = ny > 1e-6
    idx = np.nonzero(ok)[0][ok2]
    x, y = x[ok2], y[ok2] / ny[ok2, None]
    out[idx] = np.stack([x, y, np.cross(x, y)], axis=-1)
    return out


def direction_targets(obs: Observations, corr: Correspondence, st: EstimateSettings) -> DirectionTargets:
    """Direction targets and weights of every pair over the whole clip (issue #13's hidden limbs).

    A pair whose ends are both at visibility >= ``min_visibility`` is seen: BlazePose's world-landmark
    direction at weight min(visibility). A hidden pair keeps the network's guess at weight
    ``hidden_direction_weight``; within ``max_carry_s`` of a frame where it was seen, the direction it had
    there, expressed in the torso frame (:func:`torso_frames`) and interpolated between the seen frames
    before and after, is blended in with share ``exp(-(gap / (carry_s fps))²)`` (gap: frames to the nearer
    seen frame) and the weight rises towards that of a seen pair by the same share.

    ``max_carry_s`` and ``carry_s`` are times in seconds; ``carry_s`` 0 turns the carry off.
    """
    vis = np.asarray(obs.visibility, dtype=np.float64)
    a, b = corr.pairs[:, 0], corr.pairs[:, 1]
    d = obs.world[:, b] - obs.world[:, a]  # (F, B, 3)
    norm = np.linalg.norm(d, axis=-1)
    dirs = d / np.maximum(norm, 1e-9)[..., None]
    pair_vis = np.minimum(vis[:, a], vis[:, b])
    seen = (pair_vis >= st.min_visibility) & obs.valid[:, None]
    hidden = pair_vis < st.min_visibility
    weights = np.where(hidden, st.hidden_direction_weight, pair_vis)
    carried = np.zeros(pair_vis.shape)
    n = obs.n_frames
    tau = max(st.carry_s * obs.fps, 1e-9)
    max_gap = st.max_carry_s * obs.fps
    if st.carry_s > 0 and np.any(hidden & seen.any(axis=0)):
        rot = torso_frames(obs.world)  # camera_from_torso
        local = np.einsum("fji,fbj->fbi", rot, dirs)  # torso frame
        frames = np.arange(n)
        for j in np.nonzero(np.any(hidden, axis=0) & np.any(seen, axis=0))[0]:
            s_idx = np.nonzero(seen[:, j])[0]
            pos = np.searchsorted(s_idx, frames)  # first seen frame >= k
            prev = s_idx[np.clip(pos - 1, 0, s_idx.size - 1)]
            nxt = s_idx[np.clip(pos, 0, s_idx.size - 1)]
            has_prev = pos > 0
            has_next = pos < s_idx.size
            gap_p = np.where(has_prev, frames - prev, np.inf)
            gap_n = np.where(has_next, nxt - frames, np.inf)
            gap = np.minimum(gap_p, gap_n)
            todo = hidden[:, j] & (gap <= max_gap)
            if not np.any(todo):
                continue
            both = has_prev & has_next
            span = np.maximum(nxt - prev, 1)
            u = np.where(both, (frames - prev) / span, np.where(has_prev, 0.0, 1.0))
            lp = local[prev, j]
            ln = local[nxt, j]
            lc = (1.0 - u)[:, None] * lp + u[:, None] * ln
            lc /= np.maximum(np.linalg.norm(lc, axis=-1, keepdims=True), 1e-9)
            share = np.where(todo, np.exp(-((gap / tau) ** 2)), 0.0)
            dc = np.einsum("fij,fj->fi", rot, lc)
            mix = (1.0 - share)[:, None] * dirs[:, j] + share[:, None] * dc
            mix /= np.maximum(np.linalg.norm(mix, axis=-1, keepdims=True), 1e-9)
            dirs[todo, j] = mix[todo]
            w_seen = np.where(has_prev, pair_vis[prev, j], 0.0)
            w_seen = np.maximum(w_seen, np.where(has_next, pair_vis[nxt, j], 0.0))
            weights[todo, j] += share[todo] * np.maximum(w_seen[todo] - weights[todo, j], 0.0)
            carried[todo, j] = share[todo]
    valid = obs.valid.astype(np.float64)[:, None]
    weights = weights * (norm > 1e-6) * (0.05 + 0.95 * valid)
    return DirectionTargets(directions=dirs, weights=weights, hidden=hidden, carried=carried)


#: BlazePose landmark index of each landmark's mirror image (left and right swapped; the nose kept).
MIRROR = np.array(
    [LANDMARK_NAMES.index(n.replace("left", "@").replace("right", "left").replace("@", "right"))
     for n in LANDMARK_NAMES]
)  # fmt: skip
#: The two halves whose labels BlazePose swaps on its own: face and arms (0-22), hips and legs (23-32).
LABEL_HALVES: tuple[tuple[int, int], ...] = ((0, 23), (23, 33))


def label_swaps(obs: Observations, swap_cost_m2: float = 0.02) -> npt.NDArray[np.bool_]:
    """Frames where BlazePose swapped the left and right labels of a body half, by temporal agreement.

    Per half (:data:`LABEL_HALVES`), a two-state Viterbi over the frames: each frame's labels as detected
    or mirrored (:data:`MIRROR`); the cost of a path is the sum over consecutive tracked frames of the
    squared motion of the half's world landmarks (hip-centred, metres) under the chosen labels, plus
    ``swap_cost_m2`` per mirrored frame (the detector is right unless its labels jump). A person turning
    round moves a little each frame and keeps its labels; a swap jumps the wrists across the body (about
    0.5 m² of squared motion in and out) and is undone.

    Args:
        obs: the observations; lost frames (``valid`` False) are skipped (never swapped).
        swap_cost_m2: cost of one mirrored frame, m².

    Returns:
        (F, 2) bool: True where the half's labels are to be mirrored.
    """
    valid = np.nonzero(obs.valid)[0]
    out = np.zeros((obs.n_frames, len(LABEL_HALVES)), dtype=bool)
    if valid.size < 2:
        return out
    w = np.asarray(obs.world, dtype=np.float64)[valid]
    for h, (lo, hi) in enumerate(LABEL_HALVES):
        idx = np.arange(lo, hi)
        states = np.stack([w[:, idx], w[:, MIRROR[idx]]], axis=1)  # (V, 2, L, 3)
        step = np.sum((states[1:, :, None] - states[:-1, None, :]) ** 2, axis=(-1, -2))  # (V-1, to, from)
        cost = np.array([0.0, swap_cost_m2])
        back = np.zeros((valid.size, 2), dtype=np.int64)
        for k in range(1, valid.size):
            total = cost[None, :] + step[k - 1]  # (to, from)
            back[k] = np.argmin(total, axis=1)
            cost = total[np.arange(2), back[k]] + np.array([0.0, swap_cost_m2])
        state = int(np.argmin(cost))
        for k in range(valid.size - 1, -1, -1):
            out[valid[k], h] = state == 1
            state = int(back[k, state])
    return out


def unswap_labels(obs: Observations, swaps: npt.ArrayLike) -> Observations:
    """The observations with the halves :func:`label_swaps` found mirrored given their labels back.

    Args:
        obs: the observations.
        swaps: (F, 2) bool from :func:`label_swaps`.
    """
    sw = np.asarray(swaps, dtype=bool)
    kp, vis, world = obs.keypoints.copy(), obs.visibility.copy(), obs.world.copy()
    for h, (lo, hi) in enumerate(LABEL_HALVES):
        f = np.nonzero(sw[:, h])[0]
        if f.size == 0:
            continue
        idx = np.arange(lo, hi)
        src = MIRROR[idx]
        kp[np.ix_(f, idx)] = obs.keypoints[np.ix_(f, src)]
        vis[np.ix_(f, idx)] = obs.visibility[np.ix_(f, src)]
        world[np.ix_(f, idx)] = obs.world[np.ix_(f, src)]
    return Observations(keypoints=kp, visibility=vis, world=world, valid=obs.valid, fps=obs.fps)


def _window_problem(
    obs: Observations,
    corr: Correspondence,
    rest: RestBody,
    k_matrix: FloatArray,
    s: int,
    e: int,
    st: EstimateSettings,
    targets: DirectionTargets | None = None,
) -> WindowProblem:
    """Frames s..e-1 as a fit problem, over the landmarks the correspondence trusts (the others dropped).

    The pose prior is centred on :func:`solvers.body.poses.relaxed_pose` (never the T-pose, θ = 0).
    """
    used = np.nonzero(corr.trust > 0)[0]
    col = np.full(corr.trust.size, -1)
    col[used] = np.arange(used.size)
    vis = obs.visibility[s:e]
    vis = np.where(vis >= st.min_visibility, vis, st.hidden_keypoint_weight)
    valid = obs.valid[s:e].astype(np.float64)[:, None]
    kw = vis * corr.trust[None, :] * (0.05 + 0.95 * valid)
    a, b = corr.pairs[:, 0], corr.pairs[:, 1]
    if np.any(col[a] < 0) or np.any(col[b] < 0):
        raise SolverInputError("a direction pair uses a landmark the correspondence does not trust")
    tg = targets if targets is not None else direction_targets(obs, corr, st)
    dirs, dw = tg.directions[s:e], tg.weights[s:e]
    pts = corr.points
    return WindowProblem(
        rest_joints=rest.joints,
        points=AttachedPoints(
            joints=pts.joints[used], offsets=pts.offsets[used], names=tuple(pts.names[i] for i in used)
        ),
        k_matrix=k_matrix,
        keypoints=obs.keypoints[s:e][:, used],
        keypoint_weights=kw[:, used],
        bones=np.stack([col[a], col[b]], axis=1).astype(np.int64),
        directions=dirs,
        direction_weights=dw,
        prior_pose=np.broadcast_to(relaxed_pose(), (e - s, N_JOINTS, 3)),
        weights=st.weights,
        pose_bounds=pose_bounds() if st.joint_limits else None,
    )


def _facing_init(obs: Observations, s: int, e: int) -> FloatArray:
    """(F, 3) root axis-angle from the world landmarks' hips and shoulders (fit frame)."""
    w = obs.world[s:e]
    out = np.zeros((e - s, 3))
    r_bc = R_CAM_FROM_BODY.T
    left = (0.5 * (w[:, 23] + w[:, 11])) @ r_bc.T
    right = (0.5 * (w[:, 24] + w[:, 12])) @ r_bc.T
    up = (0.5 * (w[:, 11] + w[:, 12]) - 0.5 * (w[:, 23] + w[:, 24])) @ r_bc.T
    x = left - right
    ok = (np.linalg.norm(x, axis=1) >= 1e-6) & (np.linalg.norm(up, axis=1) >= 1e-6)
    if not ok.any():
        return out
    x, up = x[ok], up[ok]
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = up - x * np.sum(x * up, axis=1, keepdims=True)
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    z = np.cross(x, y)
    out[ok] = Rotation.from_matrix(np.stack([x, y, z], axis=2)).as_rotvec()
    return out


def iter_estimate(
    obs: Observations,
    corr: Correspondence,
    rest: RestBody,
    k_matrix: npt.ArrayLike,
    settings: EstimateSettings | None = None,
) -> Iterator[WindowResult]:
    """Solve eq. 1 window by window (overlapping, warm-started), yielding each window's result.

    Args:
        obs: the tracked person's per-frame observations.
        corr: landmark-to-body correspondence for the clip's shape.
        rest: the clip's shaped rest body.
        k_matrix: (3, 3) intrinsics, pixels.
        settings: window size, overlap, weights.

    Raises:
        TrackingError: no frame has enough visible keypoints.
        SolverInputError: bad settings.
    """
    st = settings or EstimateSettings()
    k = np.asarray(k_matrix, dtype=np.float64)
    n = obs.n_frames
    if st.window < 3 or not 0 <= st.overlap < st.window:
        raise SolverInputError(
            f"window {st.window} / overlap {st.overlap}: need window >= 3 and 0 <= overlap < window"
        )
    if n < 2:
        raise SolverInputError(f"a motion needs at least 2 frames, got {n}")
    if not np.any(obs.valid):
        raise TrackingError("the person was not tracked in any frame: nothing to fit")
    step = st.window - st.overlap
    prev: WindowResult | None = None
    lm = LMSettings(max_iterations=st.window_iterations)
    frames: WindowResult | None = None
    targets = direction_targets(obs, corr, st)
    if st.frame_iterations > 0:
        prob_all = _window_problem(obs, corr, rest, k, 0, n, st, targets)
        pose_all = np.tile(relaxed_pose(), (n, 1, 1))
        pose_all[:, 0] = _facing_init(obs, 0, n)
        frames = fit_frames(
            prob_all, pose_all, initial_translation(prob_all, pose_all),
            lm_settings=LMSettings(max_iterations=st.frame_iterations),
        )  # fmt: skip
    s = 0
    while True:
        e = min(s + st.window, n)
        prob = _window_problem(obs, corr, rest, k, s, e, st, targets)
        pose0 = np.tile(relaxed_pose(), (e - s, 1, 1))
        pose0[:, 0] = _facing_init(obs, s, e)
        if frames is not None:
            pose0 = frames.pose[s:e].copy()
            trans0 = frames.trans[s:e].copy()
        if prev is not None:
            carried = prev.start + prev.pose.shape[0] - s
            pose0[:carried] = prev.pose[s - prev.start :]
            if frames is None:
                pose0[carried:] = prev.pose[-1]
        if frames is None or prev is not None:
            trans0 = initial_translation(prob, pose0)
        res = fit_window(prob, pose0, trans0, start=s, lm_settings=lm)
        yield res
        prev = res
        if e == n:
            return
        s += step


def fit_floor(
    points_fit: npt.ArrayLike,
    fps: float,
    *,
    speed_mps: float = 0.25,
    sole_offset_m: npt.ArrayLike | float = 0.0,
    up_hint: npt.ArrayLike = (0.0, 1.0, 0.0),
    min_spread_m: float = 0.3,
    max_tilt_deg: float = 25.0,
    no_roll: bool = True,
) -> FloorFit:
    """Ground plane through the feet where they stand still.

    The plane's tilt is taken from the stance feet only when they spread over an area (the second
    singular value of their scatter above ``min_spread_m``) and agree with ``up_hint`` within
    ``max_tilt_deg``; feet along a line (walking straight) or in one spot leave the tilt undetermined,
    and then the normal is ``up_hint`` (the body's mean up direction: people stand upright on average).

    Args:
        points_fit: (F, K, 3) float, metres, fit frame: foot points (heels, toe tips) per frame.
        fps: frames per second (for speeds).
        speed_mps: a foot point slower than this is in stance.
        sole_offset_m: (K,) or scalar height of each point above the sole at rest, metres.
        up_hint: (3,) the expected up direction in the fit frame.
        min_spread_m: spread needed to trust the feet's own plane, metres.
        max_tilt_deg: largest accepted angle between that plane's normal and ``up_hint``.
        no_roll: assume the camera was held without roll (its x axis level): the normal is kept in the
            fit frame's y-z plane, leaving only the pitch to the feet. Most footage is shot so.

    Returns:
        FloorFit with the normal on the side of ``up_hint``.
    """
    p = np.asarray(points_fit, dtype=np.float64)
    vel = np.zeros(p.shape[:2])
    vel[1:] = np.linalg.norm(np.diff(p, axis=0), axis=-1) * fps
    vel[0] = vel[1] if p.shape[0] > 1 else 0.0
    stance = vel < speed_mps
    if stance.sum() < 3:
        stance = vel <= np.quantile(vel, 0.3)
    # The lowest stance samples per frame carry the floor; start from "up = +Y".
    pts = p[stance]
    off = np.broadcast_to(np.asarray(sole_offset_m, dtype=np.float64), p.shape[1])[np.nonzero(stance)[1]]
    up = np.asarray(up_hint, dtype=np.float64).copy()
    if no_roll:  # the fit frame's x axis is the camera's x axis
        up[0] = 0.0
    up = up / np.linalg.norm(up)
    normal = up.copy()
    cos_max = np.cos(np.radians(max_tilt_deg))
    for _ in range(5):
        d = pts @ normal - off
        h = float(np.median(d))
        keep = np.abs(d - h) < max(0.03, 2.5 * float(np.median(np.abs(d - h))))
        if keep.sum() < 3:
            break
        c = pts[keep].mean(axis=0)
        _, sv, vt = np.linalg.svd(pts[keep] - c, full_matrices=False)
        n_new = vt[-1] * np.sign(vt[-1] @ up)
        if no_roll:
            n_new[0] = 0.0
            n_new /= np.linalg.norm(n_new)
        spread = sv[1] / np.sqrt(keep.sum()) if sv.size > 1 else 0.0
        if spread < min_spread_m or n_new @ up < cos_max:  # no area, or implausible tilt: keep the hint
            normal = up
            break
        normal = n_new
    d = pts @ normal - off
    h = float(np.median(d))
    keep = np.abs(d - h) < 0.05
    offset = float(np.mean(d[keep])) if keep.any() else h
    rms = float(np.sqrt(np.mean((d[keep] - offset) ** 2))) if keep.any() else float("nan")
    return FloorFit(normal_fit=normal, offset=offset, stance_fraction=float(stance.mean()), rms_m=rms)


def world_from_fit(floor: FloorFit, origin_fit: npt.ArrayLike) -> FloatArray:
    """(4, 4) T_world_from_fit: Z = floor normal, X = the camera's right projected on the floor.

    Args:
        floor: the plane.
        origin_fit: (3,) point whose floor projection becomes the world origin.
    """
    z = floor.normal_fit
    x_cam_in_fit = R_CAM_FROM_BODY.T @ np.array([1.0, 0.0, 0.0])
    x = x_cam_in_fit - z * (x_cam_in_fit @ z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    r_fit_from_world = np.stack([x, y, z], axis=1)
    o = np.asarray(origin_fit, dtype=np.float64)
    o_floor = o - z * (o @ z - floor.offset)
    t = np.eye(4)
    t[:3, :3] = r_fit_from_world.T
    t[:3, 3] = -r_fit_from_world.T @ o_floor
    return t


def jitter(points: npt.ArrayLike, fps: float) -> float:
    """Mean magnitude of the second time difference, m/s² (points: (F, K, 3) metres)."""
    p = np.asarray(points, dtype=np.float64)
    if p.shape[0] < 3:
        return 0.0
    return float(np.mean(np.linalg.norm(p[2:] - 2 * p[1:-1] + p[:-2], axis=-1)) * fps * fps)


def smooth_motion(
    rest: RestBody,
    pose: npt.ArrayLike,
    trans: npt.ArrayLike,
    *,
    sigma_frames: float = 1.5,
    gamma: float = 10.0,
    iterations: int = 5,
) -> tuple[FloatArray, FloatArray]:
    """Eq. 3: IK onto temporally filtered joint positions (all 24) and end-effector orientations (5).

    Targets are Gaussian-filtered (σ in frames) positions and orientations (quaternions, sign-aligned) of the
    input motion. The objective ``Σ_j |p_j − p̃_j|² + γ Σ_e |R_e − R̃_e|²_F`` splits exactly: the five end
    effectors (hands, feet, head) are leaves of the SMPL tree, so their own rotations move no joint, and
    with the rest of the pose fixed ``R_e = R̃_e`` is reached by ``ω_e = log(R_parent(e)ᵀ R̃_e)``. So the
    positions are solved first by batched Gauss-Newton over the other joints (exact Jacobians, from the
    input pose), then the end effectors are set in closed form. The optimum does not depend on γ > 0.

    Args:
        rest: shaped rest body.
        pose: (F, 24, 3) radians.
        trans: (F, 3) metres.
        sigma_frames: temporal filter width.
        gamma: end-effector orientation weight (the paper's γ = 10); must be positive.
        iterations: Gauss-Newton steps of the position part.

    Returns:
        smoothed pose (F, 24, 3) and trans (F, 3).

    Raises:
        SolverInputError: gamma is not positive.
    """
    if not gamma > 0:
        raise SolverInputError(f"gamma must be positive, got {gamma}")
    p = np.asarray(pose, dtype=np.float64).copy()
    t = np.asarray(trans, dtype=np.float64).copy()
    n = p.shape[0]
    fk = forward_kinematics(PARENTS, rest.joints, p, t)
    target_p = gaussian_filter1d(fk.joints, sigma_frames, axis=0, mode="nearest")
    ee = [joint_index(e) for e in END_EFFECTORS]
    if np.isin(ee, PARENTS).any():  # the closed form below needs leaves
        raise SolverInputError("smooth_motion needs the end effectors to be leaves of the skeleton")
    q = Rotation.from_matrix(fk.rotations[:, ee].reshape(-1, 3, 3)).as_quat().reshape(n, len(ee), 4)
    if n > 1:  # each frame's quaternion into the hemisphere of the previous (sign-aligned) one's
        flips = np.cumprod(np.sign(np.sum(q[1:] * q[:-1], axis=-1, keepdims=True) + 1e-12), axis=0)
        q[1:] *= flips
    q = gaussian_filter1d(q, sigma_frames, axis=0, mode="nearest")
    target_r = Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(n, len(ee), 3, 3)
    others = [j for j in range(N_JOINTS) if j not in ee]
    pts = AttachedPoints.joint_centres(np.array(others), tuple(JOINT_NAMES[j] for j in others))
    d = 3 + 3 * N_JOINTS
    cols = np.ones(d, dtype=bool)
    for e in ee:
        cols[3 + 3 * e : 6 + 3 * e] = False
    target_o = target_p[:, others]
    for _ in range(iterations):
        fk = forward_kinematics(PARENTS, rest.joints, p, t)
        r = (fk.joints[:, others] - target_o).reshape(n, -1)
        jac = point_jacobian(PARENTS, p, fk, pts).reshape(n, -1, d)[..., cols]  # (F, R, D')
        jt = jac.transpose(0, 2, 1)
        jtj = jt @ jac + 1e-6 * np.eye(jac.shape[-1])
        # the legs, arms and spine are uncoupled given the root: exact zeros in every frame
        groups = block_groups(np.any(jtj[:, 6:, 6:] != 0.0, axis=0))
        step = np.zeros((n, d))
        step[:, cols] = solve_frames(jtj, -(jt @ r[..., None])[..., 0], 6, groups)
        t += step[:, :3]
        p += step[:, 3:].reshape(n, N_JOINTS, 3)
    fk = forward_kinematics(PARENTS, rest.joints, p, t)
    parent_rot = fk.rotations[:, PARENTS[ee]]  # (F, E, 3, 3)
    local = np.swapaxes(parent_rot, -1, -2) @ target_r
    p[:, ee] = Rotation.from_matrix(local.reshape(-1, 3, 3)).as_rotvec().reshape(n, len(ee), 3)
    return p, t


def estimate_motion(
    obs: Observations,
    corr: Correspondence,
    rest: RestBody,
    k_matrix: npt.ArrayLike,
    settings: EstimateSettings | None = None,
    *,
    sole_offsets_m: tuple[float, float] = (0.02, 0.012),
) -> MotionEstimate:
    """The whole source-motion estimate: eq. 1 windows, stitching, eq. 3 smoothing, floor, world frame.

    Args:
        obs: per-frame observations of the tracked person.
        corr: correspondence (its heel and foot-index points define the soles).
        rest: the clip's shaped rest body.
        k_matrix: (3, 3) intrinsics.
        settings: see EstimateSettings.
        sole_offsets_m: rest height of the heel and toe-tip points above the sole, metres.

    Returns:
        MotionEstimate, world frame Z up with the floor at z = 0.
    """
    st = settings or EstimateSettings()
    t0 = time.perf_counter()
    swaps = label_swaps(obs, st.swap_cost_m2) if st.swap_cost_m2 > 0 else np.zeros((obs.n_frames, 2), bool)
    if swaps.any():
        obs = unswap_labels(obs, swaps)
    windows = list(iter_estimate(obs, corr, rest, k_matrix, st))
    t1 = time.perf_counter()
    raw_pose, raw_trans = stitch(
        [(w.start, (w.pose, w.trans)) for w in windows], obs.n_frames, "linear", rotations=(True, False)
    )
    pose, trans = smooth_motion(
        rest, raw_pose, raw_trans, sigma_frames=st.smoothing_sigma_frames, gamma=st.gamma
    )
    t2 = time.perf_counter()
    fk_raw = forward_kinematics(PARENTS, rest.joints, raw_pose, raw_trans)
    fk = forward_kinematics(PARENTS, rest.joints, pose, trans)
    feet = [
        corr.points.names.index(n) for n in ("left_heel", "right_heel", "left_foot_index", "right_foot_index")
    ]
    foot_pts = attached_positions(fk, corr.points)[:, feet]
    # The body's mean up direction (pelvis to neck) is the fallback for the floor normal.
    spine = fk.joints[:, joint_index("neck")] - fk.joints[:, 0]
    up_hint = np.mean(spine / np.linalg.norm(spine, axis=1, keepdims=True), axis=0)
    floor = fit_floor(
        foot_pts, obs.fps, sole_offset_m=[sole_offsets_m[0]] * 2 + [sole_offsets_m[1]] * 2, up_hint=up_hint
    )
    t_wf = world_from_fit(floor, fk.joints[0, 0])
    t_fc = np.eye(4)
    t_fc[:3, :3] = R_CAM_FROM_BODY.T
    t3 = time.perf_counter()
    return MotionEstimate(
        pose=pose,
        trans=trans,
        raw_pose=raw_pose,
        raw_trans=raw_trans,
        T_world_from_fit=t_wf,
        T_world_from_cam=t_wf @ t_fc,
        floor=floor,
        windows=tuple(windows),
        jitter_before=jitter(fk_raw.joints, obs.fps),
        jitter_after=jitter(fk.joints, obs.fps),
        timings_s={"fit": t1 - t0, "smooth": t2 - t1, "floor": t3 - t2},
        label_swaps=swaps,
    )
