"""Left/right label swaps of BlazePose landmarks (a body seen from behind), found per body half.

No bpy. Keypoints are image pixels; offsets are in torso lengths (see :func:`resolve_label_swaps`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, FloatArray, IntArray
from ..body.landmarks import N_LANDMARKS
from ..errors import SolverInputError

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
    d, w = _pair_offsets(kp, vis, frames)
    # states 0..3: (upper swapped, lower swapped) = divmod(state, 2)
    flips = np.array([[1.0 - 2.0 * (s // 2), 1.0 - 2.0 * (s % 2)] for s in range(4)])  # (4, 2)
    half = (np.array([a for a, _ in LR_PAIRS]) >= FIRST_LOWER_LANDMARK).astype(np.int64)
    sign = flips[:, half]  # (4, P) relabelling sign of each pair per state
    unary = _unary_costs(d, w, flips, half, swap_cost, agreement, min_offset)
    gap = np.diff(frames).astype(np.float64)
    state, cost = _viterbi(sign[None] * d[:, None, :], unary, w, gap, sigma, first_order)
    if np.count_nonzero(state) > frames.size // 2:
        # the minority labelling would be BlazePose's: the offsets are too noisy to tell, keep them
        state[:] = 0
    upper, low = none.copy(), none.copy()
    upper[frames] = state // 2 == 1
    low[frames] = state % 2 == 1
    jitter = np.zeros(n)
    jitter[frames] = _jitter(sign[state] * d, w)
    return LabelSwaps(upper=upper, lower=low, jitter=jitter, cost=cost)


def _pair_offsets(kp: FloatArray, vis: FloatArray, frames: IntArray) -> tuple[FloatArray, FloatArray]:
    """Signed left-right offsets (T, P) of the pairs across the torso, torso lengths, and weights (T, P).

    ``kp`` (F, 33, 2) pixels and ``vis`` (F, 33) over all frames; T = ``frames``, the valid ones. The
    weight is the smaller of the pair's visibilities, in [0, 1].
    """
    left = np.array([a for a, _ in LR_PAIRS])
    right = np.array([b for _, b in LR_PAIRS])
    p = kp[frames]
    axis = 0.5 * (p[:, 11] + p[:, 12]) - 0.5 * (p[:, 23] + p[:, 24])
    torso = np.linalg.norm(axis, axis=1)
    scale = np.maximum(torso, 0.5 * float(np.median(torso)) + 1e-9)
    u = axis / np.maximum(torso, 1e-9)[:, None]
    normal = np.stack([-u[:, 1], u[:, 0]], axis=1)
    d = np.einsum("fpc,fc->fp", p[:, left] - p[:, right], normal) / scale[:, None]  # (T, P)
    w = np.clip(np.minimum(vis[frames][:, left], vis[frames][:, right]), 0.0, 1.0)
    return d, w


def _unary_costs(
    d: FloatArray,
    w: FloatArray,
    flips: FloatArray,
    half: IntArray,
    swap_cost: float,
    agreement: float,
    min_offset: float,
) -> FloatArray:
    """(T, 4) per-frame cost of each labelling state: swaps, shoulder/hip agreement, side-on halves.

    ``d``, ``w`` (T, P) of :func:`_pair_offsets`; ``flips`` (4, 2) the states' signs of the upper and
    lower halves; ``half`` (P,) 0 upper, 1 lower.
    """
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
    out: FloatArray = unary + np.where(side_on.any(axis=2), np.inf, 0.0)
    return out


def _viterbi(
    c_all: FloatArray, unary: FloatArray, w: FloatArray, gap: FloatArray, sigma: float, first_order: float
) -> tuple[IntArray, float]:
    """The cheapest state path (T,) int64 and its cost, second order (see :func:`resolve_label_swaps`).

    ``c_all`` (T, 4, P) the offsets relabelled by each state, ``unary`` (T, 4), ``w`` (T, P) the
    weights, ``gap`` (T − 1,) the frames between consecutive valid frames.
    """
    n_t = c_all.shape[0]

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
    back = np.zeros((n_t, 4, 4), dtype=np.int64)  # back[t, b, c]: best a at t-2
    for t in range(2, n_t):
        s_prev, s_next = slope(t - 2), slope(t - 1)  # (a, b, P), (b, c, P)
        ww = np.minimum(np.minimum(w[t - 2], w[t - 1]), w[t])
        bend = s_next[None] - s_prev[:, :, None]  # (a, b, c, P)
        soft = min(1.0, 2.0 / (gap[t - 2] + gap[t - 1]))  # lost frames in between: less certain
        trans = soft * np.sum(ww * bend**2, axis=-1) / sigma**2  # (a, b, c)
        trans += (first_order * np.sum(ww * s_next**2 * gap[t - 1], axis=-1) / sigma**2)[None]
        total = pair_cost[:, :, None] + trans  # (a, b, c)
        back[t] = np.argmin(total, axis=0)
        pair_cost = np.min(total, axis=0) + unary[t][None]
    state = np.zeros(n_t, dtype=np.int64)
    b_last, c_last = np.unravel_index(int(np.argmin(pair_cost)), (4, 4))
    state[-2], state[-1] = int(b_last), int(c_last)
    for t in range(n_t - 1, 1, -1):
        state[t - 2] = back[t, state[t - 1], state[t]]
    return state, float(pair_cost.min())


def _jitter(c: FloatArray, w: FloatArray) -> FloatArray:
    """(T,) weighted RMS distance of each frame's relabelled offsets c (T, P) from its neighbours' mean."""
    nb = np.concatenate([c[1:2], 0.5 * (c[:-2] + c[2:]), c[-2:-1]]) if c.shape[0] > 2 else c[::-1]
    wj = np.minimum(w, np.concatenate([w[1:2], np.minimum(w[:-2], w[2:]), w[-2:-1]]) if c.shape[0] > 2 else w)
    out: FloatArray = np.sqrt(np.sum(wj * (c - nb) ** 2, axis=1) / np.maximum(wj.sum(axis=1), 1e-9))
    return out
