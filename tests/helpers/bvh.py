"""BVH files of our SMPL-24 skeleton, written from a known motion (the answer a reader must give back)."""

from pathlib import Path

import numpy as np


def write_smpl_bvh(path, rest, pose, trans, *, names=None, units_per_m=100.0, fps=30.0):
    """A BVH of the SMPL-24 skeleton (Euler ZXY channels), in centimetres by default.

    Args:
        path: the file to write.
        rest: (24, 3) metres, body space: rest joint positions.
        pose: (F, 24, 3) axis-angle, radians: local joint rotations.
        trans: (F, 3) metres, body space: root translation.
        names: 24 joint names for the file; None for ``JOINT_NAMES``.
        units_per_m: file units per metre.
        fps: frames per second.

    Returns:
        (F, 24, 3) metres, body space: the joints the file describes (forward kinematics of the motion).
    """
    from scipy.spatial.transform import Rotation

    from solvers.body.kinematics import forward_kinematics
    from solvers.body.skeleton import JOINT_NAMES, PARENTS
    from solvers.io import bvh

    fk = forward_kinematics(PARENTS, rest, pose, trans)
    local = Rotation.from_rotvec(pose.reshape(-1, 3)).as_euler("ZXY", degrees=True).reshape(len(pose), 24, 3)
    offsets = units_per_m * (rest - np.where(PARENTS[:, None] >= 0, rest[np.maximum(PARENTS, 0)], 0.0))
    channels = [("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")] + [
        ("Zrotation", "Xrotation", "Yrotation")
    ] * 23
    values = np.concatenate([units_per_m * fk.joints[:, 0], local.reshape(len(pose), -1)], axis=1)
    leaf = ~np.isin(np.arange(24), PARENTS)
    ends = np.full((24, 3), np.nan)
    ends[leaf] = [0.0, 5.0, 0.0]
    clip = bvh.BvhClip(
        names=tuple(names or JOINT_NAMES),
        parents=PARENTS.copy(),
        offsets=offsets,
        channels=tuple(channels),
        channel_start=np.array([0, *range(6, 6 + 3 * 23, 3)]),
        values=values,
        frame_time=1.0 / fps,
        end_sites=ends,
    )
    Path(path).write_text(bvh.format_bvh(clip, precision=8))
    return fk.joints


def step_motion(rest, n=8):
    """A small step with the arms down, the root moving 0.3 m along +X.

    Args:
        rest: (24, 3) metres, body space: rest joint positions (the root starts at ``rest[0]``).
        n: frame count.

    Returns:
        pose (n, 24, 3) axis-angle radians, trans (n, 3) metres (root translation from the rest).
    """
    from solvers.body.skeleton import JOINT_NAMES

    pose = np.zeros((n, 24, 3))
    s = np.sin(np.linspace(0.0, np.pi, n))
    pose[:, JOINT_NAMES.index("left_shoulder"), 2] = -1.2
    pose[:, JOINT_NAMES.index("right_shoulder"), 2] = 1.2
    pose[:, JOINT_NAMES.index("left_hip"), 0] = -0.3 * s
    pose[:, JOINT_NAMES.index("left_knee"), 0] = 0.4 * s
    trans = np.zeros((n, 3))
    trans[:, 0] = np.linspace(0.0, 0.3, n)
    return pose, trans


def write_step_bvh(path, rest, n=8, fps=30.0):
    """A short SMPL-named BVH (centimetres) of :func:`step_motion` on the ``rest`` skeleton."""
    pose, trans = step_motion(rest, n)
    write_smpl_bvh(path, rest, pose, trans, fps=fps)
