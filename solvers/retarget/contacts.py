"""Automatic contact detection: feet planted on the floor, hands held still ("Detect Contacts").

No bpy; numpy only. Units: metres, seconds, frames (0-based; an interval ``(start, end)`` is inclusive at
both ends). Positions are given in one of two frames, chosen by ``up``:

* ``"y"``: the body frame of SMPL and of OpenSim marker files (Y up), the default;
* ``"z"``: Blender's world frame (Z up).

The height of a point is its ``up`` coordinate; the floor is the horizontal plane ``height = floor``.

Detection (:func:`detect_point_contacts`), per point and frame, with ``d`` = height above the floor minus
the point's own standing height (a heel marker rests some centimetres above the floor, an ankle joint
higher still) and ``s`` = speed relative to the ground:

* a contact starts where ``d < height_on_m`` **and** ``s < speed_on_mps``;
* it lasts until ``d > height_off_m`` **or** ``s > speed_off_mps`` (hysteresis: the off thresholds are
  looser than the on thresholds, so noise around one threshold does not make contacts chatter);
* then breaks of at most ``max_gap_frames`` between two contacts are filled, and contacts shorter than
  ``min_frames`` are dropped.

A threshold set to ``None`` leaves that condition out. On a treadmill the ground moves: pass its velocity
(or ``"estimate"``, see :func:`estimate_ground_velocity`) and speeds are taken relative to it.

:func:`detect_contacts` applies this to SMPL-24 joint trajectories (ankles and toes on the floor, hands
held still) and returns :class:`Contact` records for the retargeter, and :func:`contact_scores` scores
detected contacts against a ground truth with a tolerance of a few frames (the OpenSim marker and
force-plate readers are in :mod:`solvers.io.opensim`, the support surfaces in
:mod:`solvers.retarget.support`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, FloatArray
from ..body.skeleton import N_JOINTS, joint_index
from ..errors import SolverInputError

#: Which coordinate is up: ``"y"`` (SMPL body frame, OpenSim) or ``"z"`` (Blender world).
UpAxis = Literal["y", "z"]
#: Foot-lock presets (see :func:`detect_contacts`).
FootLockMode = Literal["auto", "always", "never", "grounding"]
#: ``"floor"``: a foot planted (position locked); ``"fixed"``: a hand held in place (position locked);
#: ``"ground"``: only a lower bound on the height (the foot may slide, it may not go through the floor).
ContactKind = Literal["floor", "fixed", "ground"]
#: An inclusive frame interval (start, end).
Interval = tuple[int, int]

FOOT_LOCK_MODES: tuple[str, ...] = ("auto", "always", "never", "grounding")
_UP_INDEX = {"y": 1, "z": 2}


@dataclass(frozen=True)
class ContactThresholds:
    """Thresholds of the contact detector; ``None`` leaves a condition out.

    Attributes:
        height_on_m: a contact may start below this height above the point's standing height, metres.
        height_off_m: a contact ends above this height, metres (>= ``height_on_m``).
        speed_on_mps: a contact may start below this speed, m/s (relative to the ground).
        speed_off_mps: a contact ends above this speed, m/s (>= ``speed_on_mps``).
        min_frames: contacts shorter than this many frames are dropped (after gap filling).
        max_gap_frames: breaks of at most this many frames between two contacts are filled.
        speed_window_frames: w, frames: the speed at frame t is the smaller of the mean speeds over
            the w frames before and after t (:func:`point_speeds`; larger w smooths noisy tracks).
    """

    height_on_m: float | None = 0.05
    height_off_m: float | None = 0.08
    speed_on_mps: float | None = 0.5
    speed_off_mps: float | None = 1.0
    min_frames: int = 3
    max_gap_frames: int = 2
    speed_window_frames: int = 1


#: Feet (heel/ankle and toe points). Tuned on the OpenSim gait2354 walk (heel and toe-tip markers,
#: force plates as truth, see BENCHMARKS.md). The speeds are that high because a heel still slows down
#: after the force plate already carries it.
FOOT_THRESHOLDS = ContactThresholds()
#: Feet in the ``"always"`` preset: height only, speed ignored.
FOOT_HEIGHT_ONLY_THRESHOLDS = replace(FOOT_THRESHOLDS, speed_on_mps=None, speed_off_mps=None)
#: Hands: nearly still for at least 15 frames (0.5 s at 30 fps); no height condition unless a surface
#: height is given to :func:`detect_contacts` (then within ``height_on_m`` of it).
HAND_THRESHOLDS = ContactThresholds(
    height_on_m=0.05,
    height_off_m=0.08,
    speed_on_mps=0.1,
    speed_off_mps=0.2,
    min_frames=15,
    max_gap_frames=3,
    speed_window_frames=2,
)


@dataclass(frozen=True)
class PointContacts:
    """Contacts of K points over F frames (result of :func:`detect_point_contacts`).

    Attributes:
        mask: (F, K) bool, True where the point is in contact.
        intervals: per point, its contacts as inclusive frame intervals, in time order.
        floor_height_m: the floor's height (given or estimated), metres, in the input frame.
        standing_height_m: (K,) float64 each point's height above the floor when planted, metres.
        ground_velocity_mps: (3,) float64 velocity of the ground the speeds are relative to, m/s.
    """

    mask: BoolArray
    intervals: tuple[tuple[Interval, ...], ...]
    floor_height_m: float
    standing_height_m: FloatArray
    ground_velocity_mps: FloatArray


@dataclass(frozen=True, eq=False)
class Contact:
    """One contact of one SMPL joint (compared by identity: ``position`` is an array).

    Attributes:
        joint: SMPL joint index (:data:`solvers.body.skeleton.JOINT_NAMES`).
        start: first frame, inclusive.
        end: last frame, inclusive.
        kind: ``"floor"`` (foot planted: lock the position), ``"fixed"`` (hand held: lock the position) or
            ``"ground"`` (keep the joint's height at or above ``position``'s up coordinate only).
        position: (3,) float64, metres, input frame: the joint's mean position over the interval; for
            ``"ground"`` its up coordinate is the lowest allowed height (floor + the joint's standing
            height).
        weight: confidence in [0, 1]: the fraction of the interval's frames that meet the start
            conditions themselves (the rest are held by hysteresis or filled gaps); 1 for ``"ground"``.
    """

    joint: int
    start: int
    end: int
    kind: ContactKind
    position: FloatArray
    weight: float

    @property
    def n_frames(self) -> int:
        """Length of the contact, frames."""
        return self.end - self.start + 1


@dataclass(frozen=True)
class ContactScore:
    """Frame-wise scores with a tolerance (see :func:`contact_scores`).

    Attributes:
        precision: matched predicted frames / predicted frames (1 when nothing is predicted).
        recall: matched true frames / true frames (1 when there is no true contact).
        f1: 2 P R / (P + R) (0 when both are 0).
        predicted_frames: frames predicted in contact.
        true_frames: frames truly in contact.
        matched_predicted_frames: predicted frames with a true contact frame within the tolerance.
        matched_true_frames: true frames with a predicted contact frame within the tolerance.
    """

    precision: float
    recall: float
    f1: float
    predicted_frames: int
    true_frames: int
    matched_predicted_frames: int
    matched_true_frames: int


@dataclass(frozen=True)
class ContactScores:
    """Scores per column (foot) and pooled over all columns (frame counts summed).

    Attributes:
        pooled: all columns together.
        per_column: one score per column of the masks.
        tolerance_frames: the tolerance used, frames.
    """

    pooled: ContactScore
    per_column: tuple[ContactScore, ...]
    tolerance_frames: int

    @property
    def f1(self) -> float:
        """Pooled F1."""
        return self.pooled.f1

    @property
    def precision(self) -> float:
        """Pooled precision."""
        return self.pooled.precision

    @property
    def recall(self) -> float:
        """Pooled recall."""
        return self.pooled.recall


# --------------------------------------------------------------------------------------------- checks


def check_up(up: str) -> int:
    """Index (1 or 2) of the up coordinate ``up`` (:data:`UpAxis`).

    Raises:
        SolverInputError: neither ``"y"`` nor ``"z"``.
    """
    if up not in _UP_INDEX:
        raise SolverInputError(f"up axis '{up}' is not valid; use 'y' (SMPL body, OpenSim) or 'z' (Blender)")
    return _UP_INDEX[up]


def check_fps(fps: float) -> float:
    """``fps`` as a float, frames per second.

    Raises:
        SolverInputError: not a finite positive number.
    """
    f = float(fps)
    if not math.isfinite(f) or f <= 0.0:
        raise SolverInputError(f"fps must be a positive number, got {fps}")
    return f


def check_points(points: npt.ArrayLike, what: str = "points") -> FloatArray:
    """(F, K, 3) float64 copy of point trajectories, metres (F >= 2 frames, K >= 1 points).

    Raises:
        SolverInputError: wrong shape, fewer than 2 frames, NaN or inf (named ``what`` in the message).
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 3 or p.shape[2] != 3 or p.shape[1] == 0:
        raise SolverInputError(f"{what} must have shape (F, K, 3), got {p.shape}")
    if p.shape[0] < 2:
        raise SolverInputError(f"{what} need at least 2 frames to measure speeds, got {p.shape[0]}")
    if not np.all(np.isfinite(p)):
        raise SolverInputError(
            f"{what} contain NaN or inf (missing markers?): fill the gaps first, e.g. by interpolation"
        )
    return p


def _check_thresholds(t: ContactThresholds) -> None:
    for on, off, name in (
        (t.height_on_m, t.height_off_m, "height"),
        (t.speed_on_mps, t.speed_off_mps, "speed"),
    ):
        if (on is None) != (off is None):
            raise SolverInputError(f"{name} thresholds: set both on and off, or neither (None)")
        if on is not None and off is not None:
            if not (math.isfinite(on) and math.isfinite(off)):
                raise SolverInputError(f"{name} thresholds must be finite, got on={on}, off={off}")
            if off < on:
                raise SolverInputError(f"{name} off threshold {off} must be >= the on threshold {on}")
    if t.speed_on_mps is not None and t.speed_on_mps <= 0.0:
        raise SolverInputError(f"speed_on_mps must be positive, got {t.speed_on_mps}")
    if t.min_frames < 1 or t.max_gap_frames < 0 or t.speed_window_frames < 1:
        raise SolverInputError(
            "thresholds need min_frames >= 1, max_gap_frames >= 0 and speed_window_frames >= 1, got "
            f"{t.min_frames}, {t.max_gap_frames}, {t.speed_window_frames}"
        )


# ------------------------------------------------------------------------------------------ intervals


def mask_to_intervals(mask: npt.ArrayLike) -> tuple[Interval, ...]:
    """Inclusive (start, end) runs of True in a (F,) bool mask, in time order."""
    m = np.asarray(mask, dtype=bool)
    if m.ndim != 1:
        raise SolverInputError(f"mask must be 1-D (F,), got shape {m.shape}")
    padded = np.concatenate(([False], m, [False])).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return tuple((int(s), int(e) - 1) for s, e in zip(edges[::2], edges[1::2], strict=True))


def intervals_to_mask(intervals: tuple[Interval, ...] | list[Interval], n_frames: int) -> BoolArray:
    """(F,) bool mask of inclusive intervals (clipped to the clip)."""
    m = np.zeros(n_frames, dtype=bool)
    for s, e in intervals:
        m[max(int(s), 0) : min(int(e), n_frames - 1) + 1] = True
    return m


def _clean(mask: BoolArray, min_frames: int, max_gap_frames: int) -> BoolArray:
    """Fill inner breaks of <= max_gap_frames, then drop runs shorter than min_frames; (F,) bool."""
    runs = list(mask_to_intervals(mask))
    merged: list[Interval] = []
    for s, e in runs:
        if merged and s - merged[-1][1] - 1 <= max_gap_frames:
            merged[-1] = (merged[-1][0], e)
        else:
            merged.append((s, e))
    return intervals_to_mask([(s, e) for s, e in merged if e - s + 1 >= min_frames], mask.shape[0])


def _hysteresis(start: BoolArray, stop: BoolArray) -> BoolArray:
    """(F, K) state: off -> on where ``start``, on -> off where ``stop``."""
    out = np.empty(start.shape, dtype=bool)
    state = np.zeros(start.shape[1], dtype=bool)
    for f in range(start.shape[0]):
        state = np.where(state, ~stop[f], start[f])
        out[f] = state
    return out


def point_speeds(
    points: npt.ArrayLike,
    fps: float,
    *,
    window_frames: int = 1,
    ground_velocity: npt.ArrayLike = (0.0, 0.0, 0.0),
) -> FloatArray:
    """(F, K) float64 speeds relative to the ground, m/s, as the detector measures them.

    The speed at frame t is the smaller of the mean speeds over the ``w`` frames before t and the ``w``
    frames after it (one side at the clip's ends): a point that stays put going into a frame or coming
    out of it is still there, so a contact's first and last frames are not lost to the motion just
    before or after it (as with central differences).

    Args:
        points: (F, K, 3) float, metres, any frame.
        fps: frames per second.
        window_frames: w, frames (1: one-frame differences; larger w smooths noisy tracks).
        ground_velocity: (3,) m/s, the ground's velocity in the same frame (a treadmill belt).
    """
    p = check_points(points)
    fps = check_fps(fps)
    if window_frames < 1:
        raise SolverInputError(f"window_frames must be >= 1, got {window_frames}")
    return _speeds(p, fps, window_frames, np.asarray(ground_velocity, dtype=np.float64))


def _speeds(p: FloatArray, fps: float, w: int, v_ground: FloatArray) -> FloatArray:
    n = p.shape[0]
    t = np.arange(n)
    sides = []
    for other in (np.minimum(t + w, n - 1), np.maximum(t - w, 0)):
        dt = (other - t) / fps
        safe = np.where(dt == 0, 1.0, dt)
        v = np.linalg.norm((p[other] - p[t]) / safe[:, None, None] - v_ground, axis=-1)
        sides.append(np.where((dt == 0)[:, None], np.inf, v))
    speeds: FloatArray = np.minimum(sides[0], sides[1])
    return speeds


def _velocities(p: FloatArray, fps: float, w: int) -> FloatArray:
    """(F, K, 3) central-difference velocities over ±w frames (one-sided at the ends), m/s."""
    n = p.shape[0]
    t = np.arange(n)
    hi, lo = np.minimum(t + w, n - 1), np.maximum(t - w, 0)
    vel: FloatArray = (p[hi] - p[lo]) * (fps / (hi - lo))[:, None, None]
    return vel


# ------------------------------------------------------------------------------------------ detection


def estimate_floor_height(points: npt.ArrayLike, *, up: UpAxis = "y", percentile: float = 2.0) -> float:
    """Floor height from foot points: a low percentile of the lowest point's height per frame, metres.

    For joints inside the foot (SMPL ankles, toes) and markers on the shoe this is the height of the
    lowest point when planted, which lies above the true floor by that point's sole offset; pass the
    true floor height where it is known.

    Args:
        points: (F, K, 3) float, metres, input frame (see the module docstring).
        up: the up axis.
        percentile: 0-100; low, to ignore a few frames of tracking noise below the floor.
    """
    p = check_points(points)
    a = check_up(up)
    return float(np.percentile(p[:, :, a].min(axis=1), percentile))


def estimate_ground_velocity(
    points: npt.ArrayLike,
    fps: float,
    *,
    up: UpAxis = "y",
    floor_height: float | None = None,
    height_on_m: float = 0.05,
) -> FloatArray:
    """(3,) float64 velocity of the ground in the input frame, m/s (zero for a fixed floor).

    On a treadmill the planted feet move with the belt. The low samples (each point within
    ``height_on_m`` of its standing height) are mostly planted feet, so the component-wise median of
    their horizontal velocities is the belt's velocity; for overground motion it is close to zero. The
    up component is zero.

    Args:
        points: (F, K, 3) float, metres, input frame: foot points.
        fps: frames per second.
        up: the up axis.
        floor_height: the floor's height, metres (default: :func:`estimate_floor_height`).
        height_on_m: how close to its standing height a sample must be to count as low, metres.
    """
    p = check_points(points)
    fps = check_fps(fps)
    a = check_up(up)
    floor = estimate_floor_height(p, up=up) if floor_height is None else float(floor_height)
    h = p[:, :, a] - floor
    d = h - np.percentile(h, 10.0, axis=0)
    vel = _velocities(p, fps, 1)
    low = d < height_on_m
    out = np.zeros(3)
    if low.any():
        out = np.median(vel[low], axis=0)
    out[a] = 0.0
    return out


def detect_point_contacts(
    points: npt.ArrayLike,
    fps: float,
    *,
    up: UpAxis = "y",
    floor_height: float | None = None,
    standing_height: npt.ArrayLike | None = None,
    thresholds: ContactThresholds = FOOT_THRESHOLDS,
    ground_velocity: npt.ArrayLike | Literal["estimate"] | None = None,
) -> PointContacts:
    """Detect the contacts of K points from their trajectories (rules in the module docstring).

    Args:
        points: (F, K, 3) float, metres, input frame (``up`` says which axis is up): foot points
            (heels, ankles, toes) or any points that rest on the floor.
        fps: frames per second.
        up: the up axis, ``"y"`` (SMPL body frame, OpenSim; default) or ``"z"`` (Blender world).
        floor_height: the floor's height, metres (default: :func:`estimate_floor_height`).
        standing_height: (K,) or scalar, each point's height above the floor when planted, metres
            (default: the 10th percentile of its height above the floor over the clip).
        thresholds: the detector's thresholds (:data:`FOOT_THRESHOLDS` by default).
        ground_velocity: (3,) m/s velocity of the ground in the input frame (a treadmill belt),
            ``"estimate"`` (:func:`estimate_ground_velocity`), or None for a fixed floor.

    Returns:
        PointContacts with the (F, K) mask and the intervals per point.

    Raises:
        SolverInputError: bad shapes, non-finite values, inconsistent thresholds.
    """
    p = check_points(points)
    fps = check_fps(fps)
    a = check_up(up)
    _check_thresholds(thresholds)
    k = p.shape[1]
    floor = estimate_floor_height(p, up=up) if floor_height is None else float(floor_height)
    if not math.isfinite(floor):
        raise SolverInputError(f"floor_height must be finite, got {floor_height}")
    h = p[:, :, a] - floor
    if standing_height is None:
        stand = np.percentile(h, 10.0, axis=0)
    else:
        stand = np.broadcast_to(np.asarray(standing_height, dtype=np.float64), (k,)).copy()
        if not np.all(np.isfinite(stand)):
            raise SolverInputError("standing_height must be finite")
    if isinstance(ground_velocity, str):
        if ground_velocity != "estimate":
            raise SolverInputError(
                f"ground_velocity '{ground_velocity}' is not valid; use a (3,) velocity, 'estimate' or None"
            )
        v_ground = estimate_ground_velocity(
            p, fps, up=up, floor_height=floor, height_on_m=thresholds.height_on_m or 0.05
        )
    elif ground_velocity is None:
        v_ground = np.zeros(3)
    else:
        v_ground = np.asarray(ground_velocity, dtype=np.float64)
        if v_ground.shape != (3,) or not np.all(np.isfinite(v_ground)):
            raise SolverInputError(
                f"ground_velocity must be a finite (3,) vector, got shape {v_ground.shape}"
            )
    d = h - stand
    speed = _speeds(p, fps, thresholds.speed_window_frames, v_ground)
    mask, _ = _detect(d, speed, thresholds)
    intervals = tuple(mask_to_intervals(mask[:, j]) for j in range(k))
    return PointContacts(
        mask=mask,
        intervals=intervals,
        floor_height_m=floor,
        standing_height_m=stand,
        ground_velocity_mps=v_ground,
    )


def _detect(d: FloatArray | None, speed: FloatArray, t: ContactThresholds) -> tuple[BoolArray, BoolArray]:
    """(F, K) contact mask and (F, K) "start conditions met" mask from heights d and speeds."""
    start = np.ones(speed.shape, dtype=bool)
    stop = np.zeros(speed.shape, dtype=bool)
    if d is not None and t.height_on_m is not None and t.height_off_m is not None:
        start &= d < t.height_on_m
        stop |= d > t.height_off_m
    if t.speed_on_mps is not None and t.speed_off_mps is not None:
        start &= speed < t.speed_on_mps
        stop |= speed > t.speed_off_mps
    raw = _hysteresis(start, stop)
    mask = np.stack([_clean(raw[:, j], t.min_frames, t.max_gap_frames) for j in range(raw.shape[1])], axis=1)
    return mask, start


#: SMPL joints used as foot points (heel side, toe side) and as hands by :func:`detect_contacts`.
FOOT_JOINTS: tuple[str, ...] = ("left_ankle", "left_foot", "right_ankle", "right_foot")
HAND_JOINTS: tuple[str, ...] = ("left_hand", "right_hand")


def detect_contacts(
    joints: npt.ArrayLike,
    fps: float,
    *,
    mode: FootLockMode = "auto",
    up: UpAxis = "y",
    floor_height: float | None = None,
    foot_thresholds: ContactThresholds = FOOT_THRESHOLDS,
    hands: bool = True,
    hand_thresholds: ContactThresholds = HAND_THRESHOLDS,
    hand_surface_height: float | None = None,
    ground_velocity: npt.ArrayLike | Literal["estimate"] | None = None,
) -> tuple[Contact, ...]:
    """Foot and hand contacts of an SMPL-24 joint trajectory.

    Feet are :data:`FOOT_JOINTS` (ankles and toe joints), each detected on its own; hands are
    :data:`HAND_JOINTS`. Foot-lock presets (``mode``):

    * ``"auto"``: feet planted where low and slow (:func:`detect_point_contacts` with
      ``foot_thresholds``), kind ``"floor"``.
    * ``"always"``: feet planted whenever low, whatever their speed (``foot_thresholds`` without its
      speed conditions: start below ``height_on_m``, end above ``height_off_m``, same gap filling and
      minimum duration), kind ``"floor"``. For clips where feet slide in the tracking but should not.
    * ``"never"``: no foot contacts.
    * ``"grounding"``: no planting; one ``"ground"`` contact per foot joint over the whole clip, whose
      ``position``'s up coordinate is the lowest height allowed to the joint (floor + its standing
      height): the feet may slide but not go through the floor.

    Hands (``hands=True``; independent of ``mode``): kind ``"fixed"`` where the hand is nearly still
    (``hand_thresholds``' speeds, in the input frame: a hand on a railing stays put even on a treadmill)
    for at least ``hand_thresholds.min_frames`` frames. With ``hand_surface_height`` the hand must also be
    within ``hand_thresholds.height_on_m`` of that height (leaving beyond ``height_off_m``); without it
    there is no height condition and no floor is needed, so arms hanging still while the person stands
    idle count too (on the CMU 131 walks: at the start and end of the clip); pass
    ``hand_surface_height`` or ``hands=False`` where that is unwanted.

    Args:
        joints: (F, 24, 3) float, metres, input frame (SMPL body frame, Y up, by default).
        fps: frames per second.
        mode: the foot-lock preset.
        up: the up axis, ``"y"`` or ``"z"``.
        floor_height: the floor's height, metres (default: estimated from the foot joints,
            :func:`estimate_floor_height`).
        foot_thresholds: thresholds for the feet.
        hands: also detect hand contacts.
        hand_thresholds: thresholds for the hands.
        hand_surface_height: height of a surface the hands rest on, metres, or None.
        ground_velocity: the ground's (3,) velocity in m/s, ``"estimate"`` or None (fixed floor); see
            :func:`detect_point_contacts`.

    Returns:
        Contacts sorted by start frame, then joint.

    Raises:
        SolverInputError: bad shapes or values, unknown mode.
    """
    j = np.asarray(joints, dtype=np.float64)
    if j.ndim != 3 or j.shape[1:] != (N_JOINTS, 3):
        raise SolverInputError(f"joints must have shape (F, {N_JOINTS}, 3) (SMPL-24), got {j.shape}")
    j = check_points(j, "joints")
    fps = check_fps(fps)
    a = check_up(up)
    if mode not in FOOT_LOCK_MODES:
        raise SolverInputError(
            f"foot-lock mode '{mode}' is not valid; available: {', '.join(FOOT_LOCK_MODES)}"
        )
    _check_thresholds(foot_thresholds)
    _check_thresholds(hand_thresholds)
    if hand_surface_height is not None and not math.isfinite(hand_surface_height):
        raise SolverInputError(f"hand_surface_height must be finite or None, got {hand_surface_height}")
    n = j.shape[0]
    feet = [joint_index(name) for name in FOOT_JOINTS]
    out: list[Contact] = []
    if mode != "never":
        thresholds = foot_thresholds
        if mode == "always":
            thresholds = replace(foot_thresholds, speed_on_mps=None, speed_off_mps=None)
        pts = j[:, feet]
        found = detect_point_contacts(
            pts, fps, up=up, floor_height=floor_height, thresholds=thresholds, ground_velocity=ground_velocity
        )
        if mode == "grounding":
            for c, ji in enumerate(feet):
                pos = pts[:, c].mean(axis=0)
                pos[a] = found.floor_height_m + found.standing_height_m[c]
                out.append(Contact(ji, 0, n - 1, "ground", _frozen(pos), 1.0))
        else:
            d = pts[:, :, a] - found.floor_height_m - found.standing_height_m
            speed = _speeds(pts, fps, thresholds.speed_window_frames, found.ground_velocity_mps)
            _, start = _detect(d, speed, thresholds)
            for c, ji in enumerate(feet):
                out.extend(_contacts(pts[:, c], start[:, c], found.intervals[c], ji, "floor"))
    if hands:
        hidx = [joint_index(name) for name in HAND_JOINTS]
        pts = j[:, hidx]
        speed = _speeds(pts, fps, hand_thresholds.speed_window_frames, np.zeros(3))
        near = None if hand_surface_height is None else np.abs(pts[:, :, a] - float(hand_surface_height))
        mask, start = _detect(near, speed, hand_thresholds)
        for c, ji in enumerate(hidx):
            out.extend(_contacts(pts[:, c], start[:, c], mask_to_intervals(mask[:, c]), ji, "fixed"))
    return tuple(sorted(out, key=lambda c: (c.start, c.joint)))


def _frozen(a: FloatArray) -> FloatArray:
    a = np.array(a, dtype=np.float64)
    a.flags.writeable = False
    return a


def _contacts(
    traj: FloatArray, start: BoolArray, intervals: tuple[Interval, ...], joint: int, kind: ContactKind
) -> list[Contact]:
    return [
        Contact(
            joint,
            s,
            e,
            kind,
            _frozen(traj[s : e + 1].mean(axis=0)),
            float(start[s : e + 1].mean()),
        )
        for s, e in intervals
    ]


def contact_mask(contacts: tuple[Contact, ...] | list[Contact], n_frames: int) -> BoolArray:
    """(F, 24) bool: True where an SMPL joint has a contact (of any kind)."""
    m = np.zeros((n_frames, N_JOINTS), dtype=bool)
    for c in contacts:
        m[max(c.start, 0) : min(c.end, n_frames - 1) + 1, c.joint] = True
    return m


# --------------------------------------------------------------------------------------------- scores


def _dilate(m: BoolArray, r: int) -> BoolArray:
    """(F, K) True within r frames of a True."""
    out = m.copy()
    for s in range(1, r + 1):
        out[s:] |= m[:-s]
        out[:-s] |= m[s:]
    return out


def _score(pred: BoolArray, true: BoolArray, r: int) -> ContactScore:
    mp = int((pred & _dilate(true, r)).sum())
    mt = int((true & _dilate(pred, r)).sum())
    n_p, n_t = int(pred.sum()), int(true.sum())
    p = mp / n_p if n_p else 1.0
    rc = mt / n_t if n_t else 1.0
    f1 = 2 * p * rc / (p + rc) if p + rc > 0 else 0.0
    return ContactScore(p, rc, f1, n_p, n_t, mp, mt)


def contact_scores(pred: npt.ArrayLike, truth: npt.ArrayLike, tolerance_frames: int = 2) -> ContactScores:
    """Frame-wise precision, recall and F1 with a tolerance, per column and pooled.

    A predicted contact frame is correct if a true contact frame of the same column lies within
    ±``tolerance_frames`` of it (precision = correct predicted frames / predicted frames); a true contact
    frame is found if a predicted contact frame lies within ±``tolerance_frames`` of it (recall = found
    true frames / true frames). So contact boundaries off by up to the tolerance cost nothing, and a
    missed or spurious contact costs its length beyond the tolerance. Pooled: the frame counts of all
    columns summed.

    Args:
        pred: (F,) or (F, K) bool, predicted contact per frame (and foot).
        truth: (F,) or (F, K) bool, true contact, same shape.
        tolerance_frames: >= 0.

    Raises:
        SolverInputError: shapes differ or are not 1-D/2-D, negative tolerance.
    """
    p, t = np.asarray(pred), np.asarray(truth)
    if p.shape != t.shape or p.ndim not in (1, 2) or p.shape[0] == 0:
        raise SolverInputError(
            f"pred and truth must have the same (F,) or (F, K) shape, got {p.shape} and {t.shape}"
        )
    if tolerance_frames < 0:
        raise SolverInputError(f"tolerance_frames must be >= 0, got {tolerance_frames}")
    p2 = p.astype(bool).reshape(p.shape[0], -1)
    t2 = t.astype(bool).reshape(t.shape[0], -1)
    r = int(tolerance_frames)
    cols = tuple(_score(p2[:, [c]], t2[:, [c]], r) for c in range(p2.shape[1]))
    return ContactScores(pooled=_score(p2, t2, r), per_column=cols, tolerance_frames=r)
