"""Overlapping windows of a clip and the stitcher that cross-fades them.

No bpy. A clip of F frames is solved in windows of n frames that start every ``n − m`` frames, so
consecutive windows share m frames (:func:`window_starts`). :func:`stitch` (or, window by window,
:func:`blend_window`) joins per-window arrays into clip arrays: outside the overlaps each frame comes from
its window; in an overlap of m frames the new window's weight at its q-th frame is
``w = (q + 1) / (m + 1)`` ("linear") or ``3w² − 2w³`` of it ("smoothstep": no velocity kink at either end
of the overlap). Arrays are blended linearly, or as unit quaternions (sign-aligned, normalised back to
axis-angle vectors) for axis-angle rotations.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from ..arrays import FloatArray

Crossfade = Literal["smoothstep", "linear"]


def window_starts(n_frames: int, window: int, overlap: int) -> tuple[int, ...]:
    """First frames of the windows covering a clip.

    Windows of ``window`` frames start every ``window - overlap`` frames; the last one ends at the clip's
    end and may be shorter, but always has at least one frame beyond its overlap.

    Args:
        n_frames: F.
        window: n, frames per window (clipped to F).
        overlap: m, frames shared by consecutive windows, ``2 m < n``.
    """
    n = min(window, n_frames)
    step = n - overlap
    starts = [0]
    while starts[-1] + n < n_frames:
        starts.append(starts[-1] + step)
    return tuple(starts)


def crossfade_weights(m: int, profile: Crossfade) -> FloatArray:
    """(m,) float64 weights of the new window across an overlap of m frames, rising in (0, 1)."""
    w: FloatArray = np.arange(1, m + 1) / (m + 1)
    if profile == "smoothstep":
        w = w * w * (3.0 - 2.0 * w)
    return w


def _blend_rotvec(old: FloatArray, new: FloatArray, w: FloatArray) -> FloatArray:
    """(m, J, 3) axis-angle rotations blended as sign-aligned quaternions with (m, 1, 1) weights."""
    m, n_rot = old.shape[:2]
    q_old = Rotation.from_rotvec(old.reshape(-1, 3)).as_quat().reshape(m, n_rot, 4)
    q_new = Rotation.from_rotvec(new.reshape(-1, 3)).as_quat().reshape(m, n_rot, 4)
    q_new *= np.sign(np.sum(q_old * q_new, axis=-1, keepdims=True) + 1e-12)
    q = (1 - w) * q_old + w * q_new
    out: FloatArray = Rotation.from_quat(q.reshape(-1, 4)).as_rotvec().reshape(m, n_rot, 3)
    return out


def blend_window(
    buffer: FloatArray,
    start: int,
    prev_stop: int,
    new: FloatArray,
    profile: Crossfade,
    *,
    rotations: bool = False,
) -> None:
    """Write one window's array into the clip buffer, cross-fading the ``prev_stop - start`` overlap.

    Args:
        buffer: (F, ...) float64 clip array, filled up to ``prev_stop`` (written in place).
        start: the window's first clip frame.
        prev_stop: one past the previous window's last frame (``start`` or less: no overlap).
        new: (n, ...) float64 the window's array.
        profile: the weight profile (module docstring).
        rotations: ``new`` is (n, J, 3) axis-angle vectors, blended as quaternions.
    """
    m = max(prev_stop - start, 0)
    w = crossfade_weights(m, profile).reshape((m,) + (1,) * (new.ndim - 1))
    stop = start + new.shape[0]
    o = slice(start, start + m)
    if m and rotations:
        buffer[o] = _blend_rotvec(buffer[o], new[:m], w)
    else:
        buffer[o] = (1.0 - w) * buffer[o] + w * new[:m]
    buffer[start + m : stop] = new[m:]


def stitch(
    windows: Sequence[tuple[int, Sequence[FloatArray]]],
    n_frames: int,
    profile: Crossfade,
    rotations: Sequence[bool] = (),
) -> list[FloatArray]:
    """Join windows (in clip order) into clip arrays with :func:`blend_window`.

    Args:
        windows: per window its first clip frame and its arrays, each (n, ...) float64 (the same arrays,
            in the same order, for every window).
        n_frames: F.
        profile: the weight profile.
        rotations: per array, whether it holds (n, J, 3) axis-angle vectors (default: none).

    Returns:
        One (F, ...) float64 array per window array; frames no window covers are 0.
    """
    if not windows:
        return []
    first = windows[0][1]
    rot = tuple(rotations) or (False,) * len(first)
    out = [np.zeros((n_frames, *a.shape[1:])) for a in first]
    prev_stop = 0
    for start, arrays in windows:
        for buf, arr, is_rot in zip(out, arrays, rot, strict=True):
            blend_window(buf, start, prev_stop, arr, profile, rotations=is_rot)
        prev_stop = start + arrays[0].shape[0]
    return out
