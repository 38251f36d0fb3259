"""Support levels: the horizontal surfaces a person stands on (a floor, a box, a step).

No bpy; numpy and scipy. Units: metres, seconds, frames; positions in the frame chosen by ``up``
(see :mod:`solvers.retarget.contacts`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray
from ..errors import SolverInputError
from .contacts import UpAxis, check_fps, check_points, check_up


@dataclass(frozen=True)
class SupportLevel:
    """A horizontal surface the person stands on for part of the clip.

    Attributes:
        height: the surface's up coordinate, metres (median of the soles' heights while standing on it).
        frames: (F,) bool, the frames assigned to this surface (nearest level to the soles' height).
        lo: (2,) float64 metres, the lower corner of the feet's footprint on it (the two horizontal
            axes in input order, e.g. (x, y) for ``up="z"``) over its standing frames.
        hi: (2,) float64 metres, the upper corner.
        standing_frames: frames on this surface where the feet were slow (the evidence for it).
    """

    height: float
    frames: npt.NDArray[np.bool_]
    lo: FloatArray
    hi: FloatArray
    standing_frames: int


def support_levels(
    points: npt.ArrayLike,
    fps: float,
    *,
    up: UpAxis = "y",
    sole_offsets: npt.ArrayLike | None = None,
    speed_mps: float = 1.0,
    smooth_frames: float = 2.0,
    split_m: float = 0.3,
    min_fraction: float = 0.1,
    min_s: float = 0.3,
) -> tuple[SupportLevel, ...]:
    """The surfaces a person stands on, from foot trajectories (a man on a box who jumps to the ground: 2).

    Per frame the soles' height is ``min_k (height_k - sole_offsets_k)`` on the trajectory smoothed by
    a Gaussian of ``smooth_frames`` (which tames monocular depth noise). Surfaces are clusters of those
    heights: runs of dense bins (``split_m / 3`` high, at least 3 frames and 2 % of the clip each; gaps
    of up to ``split_m`` bridged) of their histogram, so the frames of a jump between two surfaces, a
    frame or two per bin, join neither; a cluster needs ``min_fraction`` of the frames and ``min_s``
    seconds. Its height is the median over its standing frames (the lowest foot point slower than
    ``speed_mps``; all its frames when fewer than 5 stand); the lowest surface takes at most the 5th
    percentile of its frames, so the person never sinks through the ground. Every frame is then
    assigned to the surface nearest its soles' height.

    Args:
        points: (F, K, 3) float, metres, the foot joints (e.g.
            :data:`solvers.retarget.contacts.FOOT_JOINTS`), input frame.
        fps: frames per second.
        up: the up axis.
        sole_offsets: (K,) metres, each point's height above the sole when standing (ankle ~0.08 m);
            None for zeros.
        speed_mps: horizontal speed under which the lowest point counts as standing, m/s.
        smooth_frames: Gaussian sigma of the trajectory smoothing, frames (0: none).
        split_m: height gap that separates two surfaces, metres.
        min_fraction: smallest share of the standing frames a surface needs.
        min_s: smallest standing time on a surface, seconds.

    Returns:
        The levels, lowest first (at least one).

    Raises:
        SolverInputError: bad shapes or values.
    """
    from scipy.ndimage import gaussian_filter1d

    p = check_points(points)
    fps = check_fps(fps)
    a = check_up(up)
    n, k = p.shape[0], p.shape[1]
    off = np.zeros(k) if sole_offsets is None else np.asarray(sole_offsets, dtype=np.float64).reshape(-1)
    if off.shape != (k,) or not np.all(np.isfinite(off)):
        raise SolverInputError(f"sole_offsets needs {k} finite values, got {off.shape}")
    if not (speed_mps > 0 and split_m > 0 and 0 < min_fraction <= 1 and min_s >= 0 and smooth_frames >= 0):
        raise SolverInputError("support_levels needs speed_mps > 0, split_m > 0, 0 < min_fraction <= 1")
    ps = gaussian_filter1d(p, smooth_frames, axis=0, mode="nearest") if smooth_frames > 0 and n > 2 else p
    soles = ps[:, :, a] - off  # (F, K)
    low = np.argmin(soles, axis=1)
    height = soles[np.arange(n), low]
    horiz = [i for i in range(3) if i != a]
    lowest = ps[np.arange(n), low][:, horiz]  # (F, 2)
    speed = np.zeros(n)
    if n > 1:
        v = np.linalg.norm(np.diff(ps[:, :, horiz], axis=0), axis=2).min(axis=1) * fps
        speed[1:] = v
        speed[0] = v[0]
    standing = speed < speed_mps
    # Density clustering on a height histogram: a jump crosses each bin in a frame or two, a surface
    # holds many frames per bin. Runs of dense bins (gaps under split_m bridged) are the surfaces.
    bin_m = split_m / 3.0
    b = np.floor((height - height.min()) / bin_m).astype(np.int64)
    counts = np.bincount(b)
    dense = np.flatnonzero(counts >= max(3.0, 0.02 * n))
    groups = []
    if dense.size:
        for r in np.split(dense, np.flatnonzero(np.diff(dense) > 3) + 1):
            g = np.flatnonzero((b >= r[0]) & (b <= r[-1]))
            if g.size >= max(min_fraction * n, min_s * fps, 1):
                groups.append(g)
    if not groups:
        groups = [np.arange(n)]
    groups.sort(key=lambda g: float(np.median(height[g])))
    levels_h = []
    for i, g in enumerate(groups):  # ascending heights
        on = g[standing[g]]
        h = float(np.median(height[on] if on.size >= 5 else height[g]))
        if i == 0:  # nothing of the person may sink through the lowest surface (the ground)
            h = min(h, float(np.percentile(height[g], 5.0)))
        levels_h.append(h)
    lv = np.array(levels_h)
    assign = np.argmin(np.abs(height[:, None] - lv[None, :]), axis=1)
    out = []
    for i, h in enumerate(lv):
        frames = assign == i
        on = frames & standing
        pts = lowest[on] if on.any() else lowest[frames] if frames.any() else lowest
        out.append(SupportLevel(float(h), frames, pts.min(axis=0), pts.max(axis=0), int(on.sum())))
    return tuple(out)
