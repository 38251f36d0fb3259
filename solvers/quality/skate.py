"""Foot skate: how far the joints that should be planted on the floor slide, per frame.

No bpy; numpy. Joint positions: metres, in a frame whose up axis is ``"y"`` (SMPL body frame, the
default, as in :mod:`solvers.retarget.contacts`) or ``"z"`` (Blender world); the other two axes are
horizontal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..errors import SolverInputError
from ..retarget.contacts import UpAxis

_UP_INDEX = {"y": 1, "z": 2}


@dataclass(frozen=True)
class FootSkate:
    """Horizontal motion of joints while they are in floor contact.

    Attributes:
        mean_mm_per_frame: mean horizontal displacement per frame over all samples, millimetres per
            frame; 0.0 when there is no sample.
        max_mm_per_frame: largest such displacement, mm per frame; 0.0 when there is no sample.
        n_samples: number of (joint, frame pair) samples.
    """

    mean_mm_per_frame: float
    max_mm_per_frame: float
    n_samples: int


def foot_skate(positions: npt.ArrayLike, contact: npt.ArrayLike, *, up_axis: UpAxis = "y") -> FootSkate:
    """Foot skate: how far floor-constrained joints slide horizontally per frame during contact.

    One sample per joint j and frame pair (f, f+1) with ``contact[f, j]`` and ``contact[f + 1, j]``
    both True: the length of the joint's displacement from f to f+1 projected on the floor plane (the
    two axes other than ``up_axis``; x and z for ``"y"``). So a contact of n frames gives n − 1 samples
    and a single-frame contact none. The result is the mean (and max) over all samples of all joints,
    in millimetres per frame (``bench/bench_retarget.py``'s ``foot_skate_mm_per_frame``).

    Args:
        positions: (F, J, 3) float, joint positions, metres, in a frame with up axis ``up_axis``.
        contact: (F, J) bool, True where the joint is planted on the floor.
        up_axis: ``"y"`` (SMPL body frame, the default) or ``"z"`` (Blender world).

    Returns:
        Mean and max mm per frame, and the number of samples.

    Raises:
        SolverInputError: bad shapes, mismatched frames or joints, NaN or inf positions, unknown axis.
    """
    if up_axis not in _UP_INDEX:
        raise SolverInputError(f"up axis {up_axis!r} is not valid; use 'y' (SMPL body) or 'z' (Blender)")
    p = np.asarray(positions, dtype=np.float64)
    c = np.asarray(contact)
    if p.ndim != 3 or p.shape[2] != 3 or p.shape[0] == 0:
        raise SolverInputError(f"positions must have shape (F, J, 3) with F >= 1, got {p.shape}")
    if c.shape != p.shape[:2]:
        raise SolverInputError(
            f"contact must have shape (F, J) = {p.shape[:2]} like positions, got {c.shape}"
        )
    if c.dtype != np.bool_:
        raise SolverInputError(f"contact must be a bool array, got dtype {c.dtype}")
    if not np.all(np.isfinite(p)):
        raise SolverInputError("positions contain NaN or inf: fill the gaps first, e.g. by interpolation")
    up = _UP_INDEX[up_axis]
    horizontal = [a for a in range(3) if a != up]
    step = np.linalg.norm(np.diff(p[:, :, horizontal], axis=0), axis=-1)  # (F-1, J) metres per frame
    samples = step[c[1:] & c[:-1]]
    if samples.size == 0:
        return FootSkate(0.0, 0.0, 0)
    return FootSkate(
        mean_mm_per_frame=1000.0 * float(np.mean(samples)),
        max_mm_per_frame=1000.0 * float(np.max(samples)),
        n_samples=int(samples.size),
    )
