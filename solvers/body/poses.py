"""Built-in pose sequences (for the demo and tests).

No bpy. Poses are SMPL axis-angle (F, 24, 3) in radians, each joint in its parent's frame; root
translations are (F, 3) metres in body space (Y up, facing +Z, left +X).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..arrays import FloatArray
from ..errors import SolverInputError
from .skeleton import N_JOINTS, joint_index


@dataclass(frozen=True)
class Motion:
    """A pose sequence.

    Attributes:
        pose: (F, 24, 3) float64, radians, SMPL axis-angle per joint.
        trans: (F, 3) float64, metres, body-space root translation.
        fps: frames per second.
    """

    pose: FloatArray
    trans: FloatArray
    fps: float

    @property
    def n_frames(self) -> int:
        """Number of frames F."""
        return int(self.pose.shape[0])


def demo_motion(n_frames: int = 48, fps: float = 24.0) -> Motion:
    """A short greeting: arms come down from the T-pose, the right hand waves, the knees bend once.

    Args:
        n_frames: F >= 2.
        fps: frames per second.

    Returns:
        Motion of F frames; the root drops with the knee bend so the feet stay near the floor.
    """
    if n_frames < 2:
        raise SolverInputError(f"a motion needs at least 2 frames, got {n_frames}")
    t = np.linspace(0.0, 1.0, n_frames)
    ease = 0.5 - 0.5 * np.cos(np.pi * np.clip(t * 2.0, 0.0, 1.0))  # 0 -> 1 over the first half
    bend = np.sin(np.pi * t) ** 2  # 0 -> 1 -> 0
    wave = np.sin(2.0 * np.pi * 3.0 * t)
    pose = np.zeros((n_frames, N_JOINTS, 3))

    def z(name: str, v: FloatArray) -> None:
        pose[:, joint_index(name), 2] += v

    def x(name: str, v: FloatArray) -> None:
        pose[:, joint_index(name), 0] += v

    z("left_shoulder", -1.2 * ease)  # left arm (+X) swings down
    z("right_shoulder", 1.0 * ease - 2.2 * ease)  # right arm rises above the shoulder
    z("right_elbow", -0.9 * ease + 0.35 * wave * ease)  # forearm up, waving
    z("left_elbow", -0.2 * ease)
    for side in ("left", "right"):
        x(f"{side}_hip", -0.7 * bend)
        x(f"{side}_knee", 1.3 * bend)
        x(f"{side}_ankle", -0.6 * bend)
    x("spine1", 0.15 * bend)
    x("neck", 0.1 * wave * (1.0 - ease) + 0.1 * bend)
    trans = np.zeros((n_frames, 3))
    trans[:, 1] = -0.12 * bend
    trans[:, 2] = -0.03 * bend
    return Motion(pose=pose, trans=trans, fps=float(fps))


def relaxed_pose() -> FloatArray:
    """A natural standing pose: arms hanging 20° out from the sides, elbows bent 15°, the rest at θ = 0.

    The centre of the source fit's pose prior and its starting pose (θ = 0 is the T-pose, arms out at
    shoulder height: never a plausible guess for a limb the detector does not see).

    Returns:
        (24, 3) float64, radians, SMPL axis-angle per joint.
    """
    pose = np.zeros((N_JOINTS, 3))
    pose[joint_index("left_shoulder"), 2] = -np.radians(70.0)  # left arm (+X) down
    pose[joint_index("right_shoulder"), 2] = np.radians(70.0)
    pose[joint_index("left_elbow"), 1] = -np.radians(15.0)  # forearms forward (the hinges of RANGE_LIMITS)
    pose[joint_index("right_elbow"), 1] = np.radians(15.0)
    return pose
