"""The SMPL 24-joint skeleton: names, parent table and joint groups.

No bpy. Joint indices and names are SMPL's, so SMPL-format pose data (24 axis-angle vectors, one per
joint, each in its parent's frame) maps onto doasido bodies without conversion.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from ..errors import SolverInputError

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


#: Wider anatomical ranges, radians, for the other joints (same convention: axis-angle components in the
#: parent's frame at the T-pose rest; x is the lateral axis — spine flexion forward is +x, hip flexion -x —,
#: y the vertical/twist axis, z the forward axis — left hip abduction +z, right -z). Set generously around
#: published ranges of motion and checked to contain the 0.5th-99.5th percentiles of the CMU 131 clips
#: retargeted onto our body (e.g. hips x -1.86…0.01, ankles x -0.94…0.41, wrists z -1.17…1.31, the
#: collars' CMU rest offset z ±0.6). Pelvis and shoulders stay free (the shoulder's range does not fit
#: a box on axis-angle).
RANGE_LIMITS: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    **{n: ((-0.9, 1.1), (-0.7, 0.7), (-0.6, 0.6)) for n in ("spine1", "spine2", "spine3")},
    "neck": ((-0.9, 0.9), (-1.0, 1.0), (-0.7, 0.7)),
    "head": ((-0.8, 0.8), (-1.0, 1.0), (-0.6, 0.6)),
    "left_hip": ((-2.5, 0.7), (-1.0, 1.0), (-0.8, 1.4)),
    "right_hip": ((-2.5, 0.7), (-1.0, 1.0), (-1.4, 0.8)),
    **{f"{s}_ankle": ((-1.1, 0.9), (-1.2, 1.2), (-0.6, 0.6)) for s in ("left", "right")},
    **{f"{s}_foot": ((-1.0, 1.0), (-0.4, 0.4), (-0.4, 0.4)) for s in ("left", "right")},
    "left_collar": ((-0.5, 0.5), (-0.7, 0.7), (-0.4, 0.9)),
    "right_collar": ((-0.5, 0.5), (-0.7, 0.7), (-0.9, 0.4)),
    **{f"{s}_wrist": ((-1.5, 1.5), (-1.6, 1.6), (-1.6, 1.6)) for s in ("left", "right")},
    **{f"{s}_hand": ((-0.7, 0.7), (-0.7, 0.7), (-0.7, 0.7)) for s in ("left", "right")},
}


def pose_bounds(*, hinges_only: bool = False) -> npt.NDArray[np.float64]:
    """(24, 3, 2) float64 lower/upper bound of each axis-angle component (±inf where unlimited).

    Args:
        hinges_only: only the knee and elbow hinges (:data:`HINGE_LIMITS`); otherwise also
            :data:`RANGE_LIMITS` (pelvis and shoulders stay free).
    """
    out = np.empty((N_JOINTS, 3, 2))
    out[..., 0], out[..., 1] = -np.inf, np.inf
    tables = (HINGE_LIMITS,) if hinges_only else (HINGE_LIMITS, RANGE_LIMITS)
    for table in tables:
        for name, limits in table.items():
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
