"""Synthetic skeletons and calibrated camera rigs with known geometry."""

import numpy as np


def random_skeleton(rng):
    """(24, 3) metres: an SMPL-24 rest skeleton, each joint 0.15 m (per axis, normal) from its parent."""
    from solvers.body.skeleton import PARENTS

    rest = np.zeros((24, 3))
    for j in range(1, 24):
        rest[j] = rest[PARENTS[j]] + rng.normal(0.0, 0.15, 3)
    return rest


def look_at(centre, target):
    """(3, 3) R_cam_from_world (OpenCV: z forward, y down) for a camera at centre looking at target, Z up."""
    z = target - centre
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def camera_rig(n=4, radius_mm=3500.0, height_mm=1800.0):
    """``n`` 1088 x 1920 cameras round the origin, world millimetres, with lens distortion.

    Camera i stands at angle 2 pi i / n + 0.3, ``radius_mm`` out and ``height_mm`` + 100 i up, looking
    at (0, 0, 900); its intrinsics differ a little from the others'.

    Returns:
        A tuple of ``CameraCalibration``, named cam01, cam02, ...
    """
    from solvers.target import multiview as mv

    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n + 0.3
        c = np.array([radius_mm * np.cos(a), radius_mm * np.sin(a), height_mm + 100 * i])
        r = look_at(c, np.array([0.0, 0.0, 900.0]))
        k = np.array([[1680.0 + 5 * i, 0.0, 540.0 - i], [0.0, 1680.0, 960.0 + i], [0.0, 0.0, 1.0]])
        dist = np.array([-0.04, 0.12, 6e-4, 7e-4, 0.0])
        cams.append(mv.CameraCalibration(f"cam{i + 1:02d}", (1088, 1920), k, dist, r, -r @ c))
    return tuple(cams)
