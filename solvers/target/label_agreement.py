"""Left/right labels chosen by cross-view agreement (BlazePose swaps them in some views).

No bpy. Cameras, frames and pixels as in :mod:`solvers.target.multiview`: synchronised calibrated views
of one person, frame k of every view the same instant, observed (distorted) image pixels.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray
from ..errors import SolverInputError
from .multiview import CameraCalibration, triangulate_robust

#: Most views :func:`resolve_label_agreement` enumerates the labellings of (2^(V-1) per frame).
MAX_AGREEMENT_VIEWS = 8


@dataclass(frozen=True)
class LabelAgreement:
    """Per view and frame, whether a view's left/right labels are swapped, by agreement with the others.

    Frame k of every view is the same instant; the common frames are 0 … F_c − 1, F_c the shortest view's
    frame count. Per-view arrays cover the view's own F_v frames and are False / 0 past F_c. Halves: the
    upper body (landmarks with ``lower`` False: face and arms for BlazePose) and the lower body.

    Attributes:
        upper: V arrays (F_v,) bool, the view's upper-body labels are swapped in that frame (meaningful
            where ``decided_upper``; False elsewhere).
        lower: V arrays (F_v,) bool, the same for the lower body.
        decided_upper: V arrays (F_v,) bool, the cross-view test decided the cell: at least two views saw
            the half, this one with ``margin_upper >= min_margin`` and at least half of its observations of
            the half within ``2 threshold_px`` of the chosen triangulation, and the frame's labelling as a
            whole was fixed with ``continuity >= swap_cost``.
        decided_lower: V arrays (F_v,) bool, the same for the lower body.
        margin_upper: V arrays (F_v,) float64 >= 0, unitless (Cauchy units, see
            :func:`resolve_label_agreement`): the increase of the frame's robust reprojection cost when only
            this view's upper-body labels are taken the other way; 0 where the view did not see the half.
        margin_lower: V arrays (F_v,) float64, the same for the lower body.
        cost: (F_c, 2) float64, unitless: the robust reprojection cost of the chosen labelling per frame
            and half (0 upper, 1 lower); NaN where fewer than two views saw the half.
        n_views: (F_c, 2) int64, views that saw the half (>= ``min_pairs`` pairs visible).
        continuity: (F_c, 2) float64 >= 0, unitless: min-marginal margin of the frame's labelling as a
            whole (all views flipped together, which the reprojection cannot tell apart): the increase of
            the best path's cost (3D continuity + ``swap_cost`` per swapped view) when this frame takes
            the other one; 0 where fewer than two views saw the half.
    """

    upper: tuple[npt.NDArray[np.bool_], ...]
    lower: tuple[npt.NDArray[np.bool_], ...]
    decided_upper: tuple[npt.NDArray[np.bool_], ...]
    decided_lower: tuple[npt.NDArray[np.bool_], ...]
    margin_upper: tuple[FloatArray, ...]
    margin_lower: tuple[FloatArray, ...]
    cost: FloatArray
    n_views: npt.NDArray[np.int64]
    continuity: FloatArray

    @property
    def n_swapped(self) -> tuple[int, ...]:
        """Per view, frames with either half swapped."""
        return tuple(int(np.count_nonzero(u | lo)) for u, lo in zip(self.upper, self.lower, strict=True))


def _path_min_marginals(unary: FloatArray, pair: FloatArray) -> tuple[npt.NDArray[np.int64], FloatArray]:
    """Exact minimisation of a binary chain, with each node's min-marginal margin.

    Args:
        unary: (T, 2) float costs of each node's two states.
        pair: (T - 1, 2, 2) float transition costs ``pair[t, a, b]`` from state a at t to b at t + 1.

    Returns:
        (T,) int64 the best states and (T,) float64 ``min-marginal(other state) - min-marginal(best)``.
    """
    n = unary.shape[0]
    fwd = np.zeros((n, 2))
    bwd = np.zeros((n, 2))
    fwd[0] = unary[0]
    for t in range(1, n):
        fwd[t] = unary[t] + np.min(fwd[t - 1][:, None] + pair[t - 1], axis=0)
    for t in range(n - 2, -1, -1):
        bwd[t] = np.min(pair[t] + (unary[t + 1] + bwd[t + 1])[None], axis=1)
    marg = fwd + bwd
    state = np.argmin(marg, axis=1).astype(np.int64)
    return state, np.abs(marg[:, 1] - marg[:, 0])


def resolve_label_agreement(
    cams: tuple[CameraCalibration, ...] | list[CameraCalibration],
    keypoints: list[npt.ArrayLike] | tuple[npt.ArrayLike, ...],
    visibility: list[npt.ArrayLike] | tuple[npt.ArrayLike, ...],
    valid: list[npt.ArrayLike | None] | tuple[npt.ArrayLike | None, ...] | None = None,
    *,
    mirror: npt.ArrayLike,
    lower: npt.ArrayLike,
    min_visibility: float = 0.3,
    threshold_px: float = 25.0,
    min_pairs: int = 2,
    min_margin: float = 4.0,
    swap_cost: float = 1.0,
    sigma: float = 0.1,
) -> LabelAgreement:
    """Choose per (view, frame, body half) whether a view's left/right labels are swapped.

    For synchronised calibrated views of one person (frame k of every view is the same instant). A 2D
    pose estimator such as BlazePose labels a body seen from behind as if it faced the camera: the points
    are right, their left/right labels exchanged, sometimes for the legs only. Other views of the same
    instant tell which: the correct labelling triangulates consistently.

    Per common frame and half, every labelling of the V views (each view's half as labelled or mirrored,
    ``mirror``) is scored by the robust reprojection cost of its left/right landmarks:
    ``Σ_v Σ_j vis_vj log(1 + (e_vj / threshold_px)²)`` over the observations with visibility >=
    ``min_visibility``, e_vj the reprojection error (pixels) of the point triangulated by
    :func:`solvers.target.multiview.triangulate_robust` (pairs of views, inliers within ``threshold_px``,
    Cauchy reweighting), an untriangulated point's observations counting as ``e = 4 threshold_px``. Mirroring
    every view at once exchanges the triangulated left and right points and costs the same, so the 2^(V-1)
    labellings up to that global flip are enumerated (V <= :data:`MAX_AGREEMENT_VIEWS`) and the cheapest kept.
    The global flip of each frame is then chosen by a two-state path over the frames seen by >= 2 views:
    ``swap_cost`` per view it would swap (most views keep BlazePose's labels) plus 3D continuity between
    consecutive such frames, g frames apart, ``Σ_p (|L'_p − L_p|² + |R'_p − R_p|²) / (s σ g)²`` (L_p, R_p
    the triangulated left/right points of pair p, s the median left-right distance of all pairs over the
    frames: a person's left points do not jump onto the right ones between frames). With two views
    this settles which of two disagreeing views is swapped from the frames where they agree.

    Input pixels are the cameras' observed (distorted) pixels: they are undistorted with
    :func:`solvers.target.multiview.undistort_pixels` before triangulating. For pixels already undistorted,
    pass cameras with zero distortion.

    Args:
        cams: V >= 2 calibrated cameras (world units: any; reprojection in pixels).
        keypoints: V arrays (F_v, J, 2) float, observed image pixels of each view.
        visibility: V arrays (F_v, J) float in [0, 1]; NaN or below ``min_visibility``: not used.
        valid: V arrays (F_v,) bool (the person tracked in that frame) or None (all frames), or None.
        mirror: (J,) int, each landmark's left/right partner (itself for a landmark without one), an
            involution; for BlazePose :data:`solvers.target.label_swaps.MIRROR_LANDMARKS`.
        lower: (J,) bool, landmarks of the lower body (the legs, swapped separately); for BlazePose
            ``np.arange(33) >= solvers.target.label_swaps.FIRST_LOWER_LANDMARK``. A pair lies in one half.
        min_visibility: observations below this visibility are not used.
        threshold_px: robust scale of the reprojection error, pixels (triangulation inliers and cost).
        min_pairs: a view sees a half in a frame when at least this many of its pairs have both landmarks
            visible.
        min_margin: a cell is decided when only flipping it raises the frame's cost by at least this (4:
            about two observations 1.7 ``threshold_px`` off).
        swap_cost: path cost per swapped view and frame.
        sigma: expected 3D motion of a landmark between consecutive frames, in median left-right
            distances.

    Returns:
        LabelAgreement.

    Raises:
        SolverInputError: fewer than 2 or more than :data:`MAX_AGREEMENT_VIEWS` views, inconsistent shapes,
            a ``mirror`` that is not an involution or pairs a landmark across the halves, or a
            non-positive ``threshold_px`` / ``sigma``.
    """
    cams = tuple(cams)
    mir, low, kps, viss, oks = _check_agreement_inputs(
        cams, keypoints, visibility, valid, mirror, lower, threshold_px, sigma
    )
    n_v = len(cams)
    n_j = mir.shape[0]
    n_f = min(k.shape[0] for k in kps)
    left = np.flatnonzero(mir > np.arange(n_j))  # one landmark per pair
    pts = np.concatenate([left, mir[left]])  # (2P,) the pairs' landmarks, left ones first
    n_p = left.size
    half_p = low[left].astype(np.int64)  # (P,) 0 upper, 1 lower

    uv, vis, seen = _pair_observations(kps, viss, oks, pts, half_p, n_f, min_visibility, min_pairs)
    n_seen = seen.sum(axis=1)  # (F, 2)

    # labellings with the last view as labelled: bit v of c is view v's flip
    n_c = 2 ** (n_v - 1)
    flips = ((np.arange(n_c)[:, None] >> np.arange(n_v)[None]) & 1).astype(bool)  # (C, V)
    h2 = np.concatenate([half_p, half_p])  # (2P,) half of each point
    e, w, cost_c, x_c = _labelling_costs(cams, uv, vis, flips, h2, min_visibility, threshold_px)

    # the best labelling per (frame, half) and each view's single-flip margin
    best, best_cost, margins, agrees = _best_labellings(cost_c, e, w, seen, h2, threshold_px)
    rel = flips[best]  # (F, 2, V) relative flips of the chosen labelling
    f_ix = np.arange(n_f)[:, None]
    x_best = x_c[f_ix[:, :, None], best[:, :, None], np.arange(2 * n_p)[None, None]]  # (F, 2, 2P, 3)
    glob, continuity = _global_flips(x_best, rel, seen, n_seen, half_p, swap_cost, sigma)
    absolute = rel ^ glob[:, :, None]  # (F, 2, V)
    decided = (
        seen
        & agrees
        & (n_seen >= 2)[:, None, :]
        & (margins >= min_margin)
        & (continuity >= swap_cost)[:, None, :]
    )  # (F, V, 2)
    swapped = absolute.transpose(0, 2, 1) & decided  # (F, V, 2)
    sizes = [k.shape[0] for k in kps]
    return LabelAgreement(
        upper=_per_view(swapped, 0, sizes),
        lower=_per_view(swapped, 1, sizes),
        decided_upper=_per_view(decided, 0, sizes),
        decided_lower=_per_view(decided, 1, sizes),
        margin_upper=_per_view(margins, 0, sizes),
        margin_lower=_per_view(margins, 1, sizes),
        cost=np.where(n_seen >= 2, best_cost, np.nan),
        n_views=n_seen.astype(np.int64),
        continuity=continuity,
    )


def _check_agreement_inputs(
    cams: tuple[CameraCalibration, ...],
    keypoints: list[npt.ArrayLike] | tuple[npt.ArrayLike, ...],
    visibility: list[npt.ArrayLike] | tuple[npt.ArrayLike, ...],
    valid: list[npt.ArrayLike | None] | tuple[npt.ArrayLike | None, ...] | None,
    mirror: npt.ArrayLike,
    lower: npt.ArrayLike,
    threshold_px: float,
    sigma: float,
) -> tuple[
    npt.NDArray[np.int64],
    npt.NDArray[np.bool_],
    list[FloatArray],
    list[FloatArray],
    list[npt.NDArray[np.bool_]],
]:
    """Checked inputs of :func:`resolve_label_agreement` as arrays.

    Returns mirror (J,) int64, lower (J,) bool, and per view its keypoints (F_v, J, 2), visibility
    (F_v, J) and valid frames (F_v,).

    Raises:
        SolverInputError: as :func:`resolve_label_agreement`.
    """
    n_v = len(cams)
    if not 2 <= n_v <= MAX_AGREEMENT_VIEWS or len(keypoints) != n_v or len(visibility) != n_v:
        raise SolverInputError(
            f"resolve_label_agreement needs 2 to {MAX_AGREEMENT_VIEWS} cameras with one keypoint and one "
            f"visibility array each; got {n_v} cameras, {len(keypoints)} and {len(visibility)} arrays"
        )
    if valid is not None and len(valid) != n_v:
        raise SolverInputError(f"valid needs one entry per camera ({n_v}), got {len(valid)}")
    if not (threshold_px > 0 and sigma > 0):
        raise SolverInputError(f"threshold_px and sigma must be positive, got {threshold_px} and {sigma}")
    mir = np.asarray(mirror, dtype=np.int64)
    low = np.asarray(lower, dtype=bool)
    n_j = mir.shape[0] if mir.ndim == 1 else -1
    if (
        low.shape != (n_j,)
        or np.any((mir < 0) | (mir >= max(n_j, 1)))
        or np.any(mir[mir] != np.arange(n_j))
        or np.any(low[mir] != low)
    ):
        raise SolverInputError(
            f"mirror must be a (J,) involution of landmark indices and lower a (J,) bool mask with each pair "
            f"in one half; got mirror {mir.shape}, lower {low.shape}"
        )
    kps = [np.asarray(k, dtype=np.float64) for k in keypoints]
    viss = [np.asarray(v, dtype=np.float64) for v in visibility]
    oks: list[npt.NDArray[np.bool_]] = []
    for i, (k, vi) in enumerate(zip(kps, viss, strict=True)):
        f_v = k.shape[0] if k.ndim == 3 else -1
        ok = np.ones(max(f_v, 0), dtype=bool)
        if valid is not None and valid[i] is not None:
            ok = np.asarray(valid[i], dtype=bool)
        if k.shape != (f_v, n_j, 2) or vi.shape != (f_v, n_j) or ok.shape != (f_v,):
            raise SolverInputError(
                f"view {i}: keypoints must be (F, {n_j}, 2), visibility (F, {n_j}) and valid (F,); got "
                f"{k.shape}, {vi.shape}, {ok.shape}"
            )
        oks.append(ok)
    return mir, low, kps, viss, oks


def _pair_observations(
    kps: list[FloatArray],
    viss: list[FloatArray],
    oks: list[npt.NDArray[np.bool_]],
    pts: npt.NDArray[np.int64],
    half_p: npt.NDArray[np.int64],
    n_f: int,
    min_visibility: float,
    min_pairs: int,
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_]]:
    """The pair landmarks' observations over the common frames.

    Returns:
        (F, V, 2P, 2) pixels and (F, V, 2P) weights (unusable observations: 0), and (F, V, 2) bool
        whether the view sees each half (``min_pairs`` pairs with both landmarks usable).
    """
    n_p = half_p.size
    uv = np.stack([k[:n_f][:, pts] for k in kps], axis=1)
    vis = np.stack([v[:n_f][:, pts] for v in viss], axis=1)
    usable = np.isfinite(vis) & (vis >= min_visibility) & np.isfinite(uv).all(axis=-1)
    usable &= np.stack([ok[:n_f] for ok in oks], axis=1)[..., None]
    vis = np.where(usable, vis, 0.0)
    uv = np.where(usable[..., None], uv, 0.0)
    pair_seen = usable[..., :n_p] & usable[..., n_p:]  # (F, V, P)
    seen = np.stack([pair_seen[..., half_p == h].sum(axis=-1) >= min_pairs for h in (0, 1)], axis=-1)
    return uv, vis, seen


def _labelling_costs(
    cams: tuple[CameraCalibration, ...],
    uv: FloatArray,
    vis: FloatArray,
    flips: npt.NDArray[np.bool_],
    h2: npt.NDArray[np.int64],
    min_visibility: float,
    threshold_px: float,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Triangulate the pair landmarks under every labelling and score each half.

    Args:
        cams: the V cameras.
        uv: (F, V, 2P, 2) pixels of the pair landmarks, left ones first.
        vis: (F, V, 2P) their weights (0: unusable).
        flips: (C, V) bool, each labelling's mirrored views.
        h2: (2P,) half of each point (0 upper, 1 lower).
        min_visibility: observations below this visibility are not used.
        threshold_px: robust scale of the reprojection error, pixels.

    Returns:
        e (F, C, 2P, V) reprojection errors, pixels (untriangulated: 4 threshold_px), w (F, C, 2P, V)
        weights, cost (F, C, 2) per half, and the (F, C, 2P, 3) triangulated points.
    """
    n_f, n_v, n_2p = vis.shape
    n_p, n_c = n_2p // 2, flips.shape[0]
    # both halves are scored at once: a point's triangulation depends on its own half's flips only
    swap_idx = np.concatenate([np.arange(n_p, 2 * n_p), np.arange(n_p)])  # mirror within pts
    sel = np.where(flips[:, :, None], swap_idx, np.arange(2 * n_p))  # (C, V, 2P) the point each slot reads
    v_ix = np.arange(n_v)[None, :, None]
    uv_c = uv[:, v_ix, sel]  # (F, C, V, 2P, 2)
    vis_c = vis[:, v_ix, sel]  # (F, C, V, 2P)
    tri = triangulate_robust(
        cams,
        uv_c.transpose(0, 1, 3, 2, 4).reshape(n_f * n_c, 2 * n_p, n_v, 2),
        vis_c.transpose(0, 1, 3, 2).reshape(n_f * n_c, 2 * n_p, n_v),
        min_visibility=min_visibility,
        threshold_px=threshold_px,
    )
    e = tri.reprojection_px.reshape(n_f, n_c, 2 * n_p, n_v)
    w = vis_c.transpose(0, 1, 3, 2)
    e = np.where(np.isfinite(e), e, 4.0 * threshold_px)
    rho = np.where(w > 0, w * np.log1p((e / threshold_px) ** 2), 0.0)  # (F, C, 2P, V)
    cost_c = np.stack([rho[:, :, h2 == h].sum(axis=(2, 3)) for h in (0, 1)], axis=-1)  # (F, C, 2)
    x_c = tri.points.reshape(n_f, n_c, 2 * n_p, 3)
    return e, w, cost_c, x_c


def _best_labellings(
    cost_c: FloatArray,
    e: FloatArray,
    w: FloatArray,
    seen: npt.NDArray[np.bool_],
    h2: npt.NDArray[np.int64],
    threshold_px: float,
) -> tuple[npt.NDArray[np.int64], FloatArray, FloatArray, npt.NDArray[np.bool_]]:
    """The cheapest labelling per frame and half, and each view's single-flip margin and agreement.

    Args:
        cost_c: (F, C, 2) cost of each labelling per half (:func:`_labelling_costs`).
        e: (F, C, 2P, V) reprojection errors, pixels.
        w: (F, C, 2P, V) weights.
        seen: (F, V, 2) bool, the view sees the half.
        h2: (2P,) half of each point.
        threshold_px: robust scale of the reprojection error, pixels.

    Returns:
        best (F, 2) labelling index, its cost (F, 2), the margins (F, V, 2) (the cost rise of flipping
        only that view; 0 where not seen), and (F, V, 2) bool whether the view agrees with the others
        (at least half its observations within 2 threshold_px): a view that disagrees even so (another
        person, unsynchronised footage) is not judged.
    """
    n_f, _, _, n_v = e.shape
    best = np.argmin(cost_c, axis=1)  # (F, 2)
    f_ix = np.arange(n_f)[:, None]
    best_cost = cost_c[f_ix, best, np.arange(2)[None]]
    full = np.arange(2**n_v)
    canon = np.where(full >> (n_v - 1), full ^ (2**n_v - 1), full)  # labelling -> representative, top bit 0
    margins = np.zeros((n_f, n_v, 2))
    for v in range(n_v):
        alt = canon[best ^ (1 << v)]  # (F, 2)
        margins[:, v] = cost_c[f_ix, alt, np.arange(2)[None]] - best_cost
    margins = np.where(seen, np.maximum(margins, 0.0), 0.0)
    e_best = e[f_ix[:, 0], best[:, 0]], e[f_ix[:, 0], best[:, 1]]  # 2 x (F, 2P, V)
    w_best = w[f_ix[:, 0], best[:, 0]], w[f_ix[:, 0], best[:, 1]]
    agrees = np.stack(
        [
            np.sum((w_best[h] > 0) & (e_best[h] < 2.0 * threshold_px) & (h2 == h)[None, :, None], axis=1)
            >= 0.5 * np.sum((w_best[h] > 0) & (h2 == h)[None, :, None], axis=1)
            for h in (0, 1)
        ],
        axis=-1,
    )  # (F, V, 2)
    return best, best_cost, margins, agrees


def _global_flips(
    x_best: FloatArray,
    rel: npt.NDArray[np.bool_],
    seen: npt.NDArray[np.bool_],
    n_seen: npt.NDArray[np.int64],
    half_p: npt.NDArray[np.int64],
    swap_cost: float,
    sigma: float,
) -> tuple[npt.NDArray[np.bool_], FloatArray]:
    """The global flip per frame and half: swap count plus 3D continuity of the left/right points.

    Args:
        x_best: (F, 2, 2P, 3) the best labelling's triangulated points per half (left ones first).
        rel: (F, 2, V) bool, the best labelling's relative flips.
        seen: (F, V, 2) bool, the view sees the half.
        n_seen: (F, 2) views seeing each half.
        half_p: (P,) each pair's half.
        swap_cost: path cost per swapped view and frame.
        sigma: expected 3D motion between consecutive frames, in median left-right distances.

    Returns:
        (F, 2) bool, the labelling is flipped as a whole; (F, 2) its min-marginal margin (0 where the
        half is seen by fewer than two views).
    """
    n_f, n_p = x_best.shape[0], half_p.size
    pair_ix = np.arange(n_p)
    sep = np.linalg.norm(x_best[:, half_p, pair_ix] - x_best[:, half_p, n_p + pair_ix], axis=-1)  # (F, P)
    finite_sep = sep[np.isfinite(sep)]
    scale = float(np.median(finite_sep)) if finite_sep.size else 1.0
    glob = np.zeros((n_f, 2), dtype=bool)
    continuity = np.zeros((n_f, 2))
    for h in (0, 1):
        frames = np.flatnonzero(n_seen[:, h] >= 2)
        if frames.size == 0:
            continue
        n_sw = np.sum(rel[frames, h] & seen[frames, :, h], axis=1)  # views swapped with g = 0
        n_in = np.sum(seen[frames, :, h], axis=1)
        unary = swap_cost * np.stack([n_sw, n_in - n_sw], axis=1).astype(np.float64)
        unary[:, 1] += 1e-6 * swap_cost  # exact ties keep the labelling of the last view
        ph = np.flatnonzero(half_p == h)
        lp, rp = x_best[frames, h][:, ph], x_best[frames, h][:, n_p + ph]  # (T, Ph, 3)
        gap = np.diff(frames).astype(np.float64)
        same = np.sum((lp[1:] - lp[:-1]) ** 2 + (rp[1:] - rp[:-1]) ** 2, axis=-1)
        cross = np.sum((lp[1:] - rp[:-1]) ** 2 + (rp[1:] - lp[:-1]) ** 2, axis=-1)
        both = np.isfinite(same) & np.isfinite(cross)
        norm = (scale * sigma * gap) ** 2
        same = np.sum(np.where(both, same, 0.0), axis=1) / norm
        cross = np.sum(np.where(both, cross, 0.0), axis=1) / norm
        pair = np.stack([np.stack([same, cross], axis=1), np.stack([cross, same], axis=1)], axis=1)
        state, marg = _path_min_marginals(unary, pair)
        glob[frames, h] = state == 1
        continuity[frames, h] = marg
    return glob, continuity


def _per_view(a: npt.NDArray[Any], h: int, sizes: list[int]) -> tuple[npt.NDArray[Any], ...]:
    """Per view v, ``a[:, v, h]`` (a (F, V, 2) over the common frames) padded with zeros to F_v frames."""
    out = [np.zeros(n, dtype=a.dtype) for n in sizes]
    for v, o in enumerate(out):
        o[: a.shape[0]] = a[:, v, h]
    return tuple(out)
