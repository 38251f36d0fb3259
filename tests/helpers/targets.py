"""Synthetic target footage: what BlazePose and the person masks would give for a known posed body."""

import numpy as np


def render_target_view(
    model,
    rest,
    pose,
    trans,
    k,
    image_size,
    mask_scale,
    *,
    rng,
    noise_px,
    T_cam_from_world=None,  # noqa: N803
    world_noise_m=None,
):
    """A ``TargetView`` of the posed body: its projected landmarks (+ noise) and rendered masks.

    Args:
        model: the MakeHuman body.
        rest: ``model.rest(shape)``.
        pose: (F, 24, 3) axis-angle, radians.
        trans: (F, 3) metres, body space (the body space is the world).
        k: (3, 3) pixel intrinsics of the image.
        image_size: (W, H) pixels.
        mask_scale: mask pixels per image pixel; the masks are ``round(W * s) x round(H * s)``.
        rng: the noise's generator: keypoint noise is drawn first, then the world landmarks' noise.
        noise_px: keypoint noise, pixels (normal, per coordinate).
        T_cam_from_world: (4, 4) the camera's pose; None for an uncalibrated camera looking along the
            body's -Z (``R_CAM_FROM_BODY``, no translation), and then the view has no extrinsics.
        world_noise_m: when given, the view carries BlazePose-like world landmarks (camera axes, hips
            centred) with this much noise, metres; None for no world landmarks.
    """
    from solvers.body.camera import R_CAM_FROM_BODY, project
    from solvers.body.kinematic_jacobian import attached_positions
    from solvers.body.kinematics import forward_kinematics
    from solvers.body.landmarks import makehuman_correspondence
    from solvers.body.skeleton import PARENTS
    from solvers.target import data as tdata
    from solvers.target import silhouette as tsil

    n = pose.shape[0]
    fk = forward_kinematics(PARENTS, rest.joints, pose, trans)
    landmarks = attached_positions(fk, makehuman_correspondence(model, rest).points)  # (F, 33, 3) body
    verts = model.pose(rest, pose, trans).vertices
    if T_cam_from_world is None:
        r, t = R_CAM_FROM_BODY, np.zeros(3)
    else:
        r, t = T_cam_from_world[:3, :3], T_cam_from_world[:3, 3]
    q = landmarks @ r.T + t
    keypoints = project(k, q) + rng.normal(0.0, noise_px, (n, 33, 2))
    k_mask = np.diag([mask_scale, mask_scale, 1.0]) @ k
    mask_size = (round(image_size[0] * mask_scale), round(image_size[1] * mask_scale))
    masks = np.stack([tsil.render_silhouette(v @ r.T + t, model.faces, k_mask, mask_size) for v in verts])
    world = None
    if world_noise_m is not None:
        hips = 0.5 * (q[:, 23:24] + q[:, 24:25])
        world = q - hips + rng.normal(0.0, world_noise_m, q.shape)
    return tdata.TargetView(
        k_matrix=k,
        T_cam_from_world=T_cam_from_world,
        keypoints=keypoints,
        visibility=np.ones((n, 33)),
        masks=masks,
        mask_scale=mask_scale,
        image_size=image_size,
        valid=np.ones(n, dtype=bool),
        world=world,
    )
