"""The SMPL 24-joint skeleton: names, parent table and joint groups.

No bpy. Joint indices and names are SMPL's, so SMPL-format pose data (24 axis-angle vectors, one per
joint, each in its parent's frame) maps onto doasido bodies without conversion.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from .errors import SolverInputError

#: SMPL joint names, index = SMPL joint id.
JOINT_NAMES: tuple[str, ...] = (
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hand",
    "right_hand",
)

#: Parent of each joint, -1 for the root. Every parent index is smaller than its child's.
PARENTS: npt.NDArray[np.int64] = np.array(
    [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21], dtype=np.int64
)

N_JOINTS = 24

#: The five end effectors of the smoothing step (paper eq. 3): hands, feet, head.
END_EFFECTORS: tuple[str, ...] = ("left_hand", "right_hand", "left_foot", "right_foot", "head")

#: Left/right joint pairs (left id, right id).
MIRROR_PAIRS: tuple[tuple[int, int], ...] = tuple(
    (i, JOINT_NAMES.index("right_" + n[5:])) for i, n in enumerate(JOINT_NAMES) if n.startswith("left_")
)


#: Hinge limits, radians, on the axis-angle components (x, y, z) of a joint in its parent's frame at the
#: T-pose rest: knees flex about +x (the shin swings back), the left elbow about -y and the right about +y
#: (the forearm swings forward). Checked against the CMU 131 clips retargeted onto our body: 1st-99th
#: percentiles knee x -0.12…2.08, left elbow y -1.71…-0.56, right elbow y 0.42…2.22. Other joints: none.
HINGE_LIMITS: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    "left_knee": ((-0.2, 2.8), (-0.6, 0.6), (-0.6, 0.6)),
    "right_knee": ((-0.2, 2.8), (-0.6, 0.6), (-0.6, 0.6)),
    "left_elbow": ((-1.8, 1.8), (-2.8, 0.2), (-1.2, 1.2)),
    "right_elbow": ((-1.8, 1.8), (-0.2, 2.8), (-1.2, 1.2)),
}


def pose_bounds() -> npt.NDArray[np.float64]:
    """(24, 3, 2) float64 lower/upper bound of each axis-angle component (±inf where unlimited)."""
    out = np.empty((N_JOINTS, 3, 2))
    out[..., 0], out[..., 1] = -np.inf, np.inf
    for name, limits in HINGE_LIMITS.items():
        out[JOINT_NAMES.index(name)] = np.asarray(limits)
    return out


def joint_index(name: str) -> int:
    """Return the SMPL index of a joint name.

    Raises:
        SolverInputError: the name is not an SMPL joint; the message lists the valid names.
    """
    try:
        return JOINT_NAMES.index(name)
    except ValueError:
        raise SolverInputError(f"unknown joint '{name}'; available: {', '.join(JOINT_NAMES)}") from None


def check_parents(parents: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """Validate a parent table for the vectorised forward kinematics.

    Args:
        parents: (J,) int, parent index per joint, -1 (or any negative value) for the single root at 0.

    Returns:
        (J,) int64 copy with the root's entry set to -1.

    Raises:
        SolverInputError: the root is not joint 0 or some parent is not before its child.
    """
    p = np.asarray(parents, dtype=np.int64).copy()
    if p.ndim != 1 or p.size == 0:
        raise SolverInputError(f"parent table must be a non-empty 1-D array, got shape {p.shape}")
    p[0] = -1
    idx = np.arange(p.size)
    if np.any(p[1:] < 0) or np.any(p[1:] >= idx[1:]):
        raise SolverInputError("parent table must have its root at 0 and each parent before its child")
    return p
