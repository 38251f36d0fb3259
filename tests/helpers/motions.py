"""A synthetic source clip: a known motion of the MakeHuman body seen by a known camera (no bpy)."""

import numpy as np

from solvers.body.camera import R_CAM_FROM_BODY, intrinsics, project
from solvers.body.kinematic_jacobian import attached_positions
from solvers.body.kinematics import forward_kinematics
from solvers.body.landmarks import makehuman_correspondence
from solvers.body.poses import demo_motion
from solvers.body.skeleton import PARENTS
from solvers.source.motion_estimation import Observations

#: SMPL-24 leg joints (hips, knees, ankles, feet) held at rest in the synthetic clip.
LEGS = [1, 2, 4, 5, 7, 8, 10, 11]
#: The synthetic camera: 960 x 540 pixels, focal length 900 px (33.75 mm on a 36 mm sensor).
WIDTH, HEIGHT, FOCAL_PX = 960, 540, 900.0


def synthetic_clip(makehuman, n_frames=24, noise_px=1.0, seed=0):
    """The demo motion's upper body on planted feet, 4.5 m in front of a camera 0.3 m below the pelvis.

    Returns:
        (rest, corr, k, obs, fk, pose, trans): the rest body, its landmark correspondence, the (3, 3) K
        (pixels), the BlazePose-like observations (keypoints with ``noise_px`` of noise, world landmarks
        0.92 x the true size with 1 cm of noise), the true forward kinematics, pose (F, 24, 3) radians and
        trans (F, 3) metres in the camera-aligned fit frame.
    """
    rng = np.random.default_rng(seed)
    rest = makehuman.rest()
    corr = makehuman_correspondence(makehuman, rest)
    pose = demo_motion(n_frames).pose.copy()
    pose[:, LEGS] = 0.0
    pose[:, 3] = 0.0
    pose[:, 0] = [0.0, 0.5, 0.0]  # turned 29° from the camera
    trans = np.tile([0.2, 0.3, -4.5], (n_frames, 1))
    fk = forward_kinematics(PARENTS, rest.joints, pose, trans)
    cam = attached_positions(fk, corr.points) @ R_CAM_FROM_BODY.T
    k = intrinsics(WIDTH, HEIGHT, FOCAL_PX)
    kp = project(k, cam) + rng.normal(0, noise_px, (*cam.shape[:2], 2))
    hips = 0.5 * (cam[:, 23] + cam[:, 24])
    world = 0.92 * (cam - hips[:, None]) + rng.normal(0, 0.01, cam.shape)  # BlazePose-like: small, noisy
    obs = Observations(keypoints=kp, visibility=np.full(cam.shape[:2], 0.95), world=world,
                       valid=np.ones(n_frames, bool), fps=24.0)  # fmt: skip
    return rest, corr, k, obs, fk, pose, trans
