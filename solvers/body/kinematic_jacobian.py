"""Exact derivatives of forward kinematics: points attached to joints, and joint orientations.

No bpy. Body space: metres. The pose parameters of one frame are ordered
``x = (trans (3), ω_0 (3), ω_1 (3), …, ω_{J-1} (3))``, D = 3 + 3J, each ω an axis-angle vector in the
parent joint's frame (see kinematics.py).

With ``exp(ω + dω) ≈ [J_l(ω) dω]_× exp(ω)`` (J_l the left Jacobian of SO(3)), a change of ω_a turns
everything below joint a about the world axis ``u = R_world_from_parent(a) J_l(ω_a) dω``, so a point p
carried by a descendant of a moves by ``u × (p - p_a)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray
from ..errors import SolverInputError
from .kinematics import FKResult
from .skeleton import check_parents


def skew(v: npt.ArrayLike) -> FloatArray:
    """Cross-product matrices: ``skew(v) @ w == cross(v, w)``.

    Args:
        v: (..., 3) float.

    Returns:
        (..., 3, 3) float64.
    """
    a = np.asarray(v, dtype=np.float64)
    out = np.zeros((*a.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -a[..., 2], a[..., 1]
    out[..., 1, 0], out[..., 1, 2] = a[..., 2], -a[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -a[..., 1], a[..., 0]
    return out


def so3_left_jacobian(rotvec: npt.ArrayLike) -> FloatArray:
    """Left Jacobian of SO(3), ``J_l(ω) = I + (1 - cos θ)/θ² [ω]_× + (θ - sin θ)/θ³ [ω]_×²``.

    Args:
        rotvec: (..., 3) float, axis-angle, radians.

    Returns:
        (..., 3, 3) float64; series expansions below θ = 1e-4.
    """
    w = np.asarray(rotvec, dtype=np.float64)
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    small = th < 1e-4
    th_safe = np.where(small, 1.0, th)
    a = np.where(small, 0.5 - th**2 / 24.0, (1.0 - np.cos(th_safe)) / th_safe**2)
    b = np.where(small, 1.0 / 6.0 - th**2 / 120.0, (th_safe - np.sin(th_safe)) / th_safe**3)
    k = skew(w)
    out: FloatArray = np.eye(3) + a * k + b * (k @ k)
    return out


@dataclass(frozen=True)
class AttachedPoints:
    """Points carried rigidly by joints (joint centres, or mesh landmarks like the nose tip).

    Attributes:
        joints: (P,) int64, the joint carrying each point.
        offsets: (P, 3) float64, metres, body space: point minus its joint's position at the rest pose.
        names: (P,) names, for messages.
    """

    joints: npt.NDArray[np.int64]
    offsets: FloatArray
    names: tuple[str, ...]

    @staticmethod
    def joint_centres(joint_ids: npt.ArrayLike, names: tuple[str, ...]) -> AttachedPoints:
        """Points at the joint centres themselves (zero offsets)."""
        ids = np.asarray(joint_ids, dtype=np.int64)
        return AttachedPoints(joints=ids, offsets=np.zeros((ids.size, 3)), names=names)


def ancestors(parents: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """(J, J) bool, ``[j, a]`` true when a is j or one of its ancestors."""
    par = check_parents(parents)
    n = par.size
    out = np.eye(n, dtype=bool)
    for j in range(1, n):
        out[j] |= out[par[j]]
    return out


def attached_positions(fk: FKResult, points: AttachedPoints) -> FloatArray:
    """World positions of attached points.

    Args:
        fk: forward kinematics of F frames.
        points: P attached points.

    Returns:
        (F, P, 3) float64, metres, body space.
    """
    rot = fk.rotations[:, points.joints]  # (F, P, 3, 3)
    out: FloatArray = fk.joints[:, points.joints] + np.einsum("fpab,pb->fpa", rot, points.offsets)
    return out


def point_jacobian(
    parents: npt.ArrayLike, pose: npt.ArrayLike, fk: FKResult, points: AttachedPoints
) -> FloatArray:
    """Exact Jacobian of attached-point positions with respect to each frame's pose parameters.

    Args:
        parents: (J,) int parent table.
        pose: (F, J, 3) float, radians, the pose ``fk`` was computed from.
        fk: forward kinematics of that pose.
        points: P attached points.

    Returns:
        (F, P, 3, 3 + 3J) float64: ``d position / d (trans, ω_0, …, ω_{J-1})``; metres per metre for the
        translation columns, metres per radian for the rotation columns.
    """
    par = check_parents(parents)
    p = np.asarray(pose, dtype=np.float64).reshape(fk.rotations.shape[0], -1, 3)
    n_frames, n_joints = p.shape[:2]
    if n_joints != par.size:
        raise SolverInputError(f"pose has {n_joints} joints, the parent table {par.size}")
    # World axes of each joint's three rotation parameters: U_a = R_world_from_parent(a) J_l(ω_a).
    parent_rot = np.concatenate(
        [np.broadcast_to(np.eye(3), (n_frames, 1, 3, 3)), fk.rotations[:, par[1:]]], axis=1
    )
    axes = parent_rot @ so3_left_jacobian(p)  # (F, J, 3, 3)
    pos = attached_positions(fk, points)  # (F, P, 3)
    # Only the (point, ancestor) pairs are nonzero: compute those, scatter into the zero Jacobian.
    pp, aa = np.nonzero(ancestors(par)[points.joints])  # (N,) each
    u = axes[:, aa]  # (F, N, 3 xyz, 3 i)
    d = pos[:, pp] - fk.joints[:, aa]  # (F, N, 3) lever
    cr = np.empty_like(u)  # u_i × d, as (F, N, xyz, i)
    cr[:, :, 0] = u[:, :, 1] * d[:, :, 2, None] - u[:, :, 2] * d[:, :, 1, None]
    cr[:, :, 1] = u[:, :, 2] * d[:, :, 0, None] - u[:, :, 0] * d[:, :, 2, None]
    cr[:, :, 2] = u[:, :, 0] * d[:, :, 1, None] - u[:, :, 1] * d[:, :, 0, None]
    n_p = points.joints.size
    out = np.zeros((n_frames, n_p, 3, 3 + 3 * n_joints))
    out[..., :3] = np.eye(3)
    rot = out[..., 3:].reshape(n_frames, n_p, 3, n_joints, 3)  # a view: (F, P, xyz, J, i)
    rot[:, pp, :, aa, :] = cr.transpose(1, 0, 2, 3)
    return out


def orientation_jacobian(parents: npt.ArrayLike, pose: npt.ArrayLike, fk: FKResult, joint: int) -> FloatArray:
    """Jacobian of one joint's world rotation matrix, for orientation residuals ``vec(R_world - R_target)``.

    Args:
        parents: (J,) int parent table.
        pose: (F, J, 3) float radians.
        fk: forward kinematics of that pose.
        joint: the joint whose orientation is differentiated.

    Returns:
        (F, 9, 3 + 3J) float64: d vec(R_world_from_joint) (row-major) / d (trans, ω_0, …).
    """
    par = check_parents(parents)
    p = np.asarray(pose, dtype=np.float64).reshape(fk.rotations.shape[0], -1, 3)
    n_frames, n_joints = p.shape[:2]
    parent_rot = np.concatenate(
        [np.broadcast_to(np.eye(3), (n_frames, 1, 3, 3)), fk.rotations[:, par[1:]]], axis=1
    )
    axes = parent_rot @ so3_left_jacobian(p)  # (F, J, 3, 3), column i = world axis of ω_a,i
    rot = fk.rotations[:, joint]  # (F, 3, 3)
    mask = ancestors(par)[joint]
    out = np.zeros((n_frames, 9, 3 + 3 * n_joints))
    for a in np.flatnonzero(mask):
        for i in range(3):
            d = skew(axes[:, a, :, i]) @ rot  # dR = [u]_× R
            out[:, :, 3 + 3 * a + i] = d.reshape(n_frames, 9)
    return out
