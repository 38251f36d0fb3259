"""Vectorised forward kinematics and linear blend skinning for F frames at once.

No bpy. Body space: metres, Y up (SMPL's canonical frame). A pose is, per frame, one axis-angle vector
per joint (radians, in the parent joint's frame, SMPL convention) plus a root translation (metres,
body space) that moves the whole body, as SMPL's ``trans``.

At the rest pose every joint frame has identity rotation and sits at its rest joint position, so the
rest transforms are pure translations ``T(J_rest)``. This is what lets SMPL axis-angle go straight into
Blender's ``pose_bone.rotation_quaternion`` when every bone points +Y with roll 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
from scipy.spatial.transform import Rotation

from ..arrays import FloatArray
from ..errors import SolverInputError
from .skeleton import check_parents


def rotvec_to_matrix(rotvec: npt.ArrayLike) -> FloatArray:
    """Convert axis-angle vectors to rotation matrices.

    Args:
        rotvec: (..., 3) float, axis times angle in radians.

    Returns:
        (..., 3, 3) float64 rotation matrices.
    """
    r = np.asarray(rotvec, dtype=np.float64)
    if r.shape[-1] != 3:
        raise SolverInputError(f"axis-angle arrays need a last axis of 3, got shape {r.shape}")
    flat = np.asarray(Rotation.from_rotvec(r.reshape(-1, 3)).as_matrix(), dtype=np.float64)
    return flat.reshape(*r.shape[:-1], 3, 3)


def rotvec_to_quaternion(rotvec: npt.ArrayLike) -> FloatArray:
    """Convert axis-angle vectors to unit quaternions in Blender's (w, x, y, z) order.

    Consecutive quaternions along axis -2 (frames, for (F, J, 3) input) are sign-aligned so that
    Blender's per-channel interpolation between keys takes the short way.

    Args:
        rotvec: (..., 3) float, radians; for (F, J, 3) input F is frames.

    Returns:
        (..., 4) float64 quaternions (w, x, y, z), w >= 0 at the first frame.
    """
    r = np.asarray(rotvec, dtype=np.float64)
    q = np.asarray(Rotation.from_rotvec(r.reshape(-1, 3)).as_quat(scalar_first=True), dtype=np.float64)
    q = q.reshape(*r.shape[:-1], 4)
    if q.ndim >= 3 and q.shape[-3] > 1:
        # Flip each frame's quaternion into the hemisphere of the previous frame's.
        dots = np.sum(q[..., 1:, :, :] * q[..., :-1, :, :], axis=-1)
        flips = np.cumprod(np.where(dots < 0.0, -1.0, 1.0), axis=-2)
        q[..., 1:, :, :] *= flips[..., None]
    return q


def quaternion_to_rotvec(quat: npt.ArrayLike) -> FloatArray:
    """Convert (w, x, y, z) quaternions to axis-angle vectors.

    Args:
        quat: (..., 4) float, (w, x, y, z), need not be normalised.

    Returns:
        (..., 3) float64 axis-angle, radians, angle in [0, pi].
    """
    q = np.asarray(quat, dtype=np.float64)
    if q.shape[-1] != 4:
        raise SolverInputError(f"quaternion arrays need a last axis of 4, got shape {q.shape}")
    flat = np.asarray(Rotation.from_quat(q.reshape(-1, 4), scalar_first=True).as_rotvec(), dtype=np.float64)
    return flat.reshape(*q.shape[:-1], 3)


@dataclass(frozen=True)
class FKResult:
    """Forward-kinematics output for F frames and J joints.

    Attributes:
        rotations: (F, J, 3, 3) float64, body-from-joint rotation of each joint frame.
        joints: (F, J, 3) float64, metres, body space: world position of each joint.
        skinning: (F, J, 3, 4) float64, the LBS transform ``G_j · T(-J_rest_j)`` of each joint
            (rotation block, then translation column), mapping rest-pose points to posed points.
    """

    rotations: FloatArray
    joints: FloatArray
    skinning: FloatArray


def _as_pose(
    pose: npt.ArrayLike, trans: npt.ArrayLike | None, n_joints: int
) -> tuple[FloatArray, FloatArray]:
    p = np.asarray(pose, dtype=np.float64)
    if p.ndim == 2:
        p = p[None]
    if p.ndim != 3 or p.shape[1:] != (n_joints, 3):
        raise SolverInputError(f"pose must have shape (F, {n_joints}, 3) or ({n_joints}, 3), got {p.shape}")
    if trans is None:
        t = np.zeros((p.shape[0], 3))
    else:
        t = np.asarray(trans, dtype=np.float64)
        if t.ndim == 1:
            t = t[None]
        if t.shape != (p.shape[0], 3):
            raise SolverInputError(f"root translation must have shape ({p.shape[0]}, 3), got {t.shape}")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(t))):
        raise SolverInputError("pose and root translation must be finite (found NaN or inf)")
    return p, t


def forward_kinematics(
    parents: npt.ArrayLike,
    rest_joints: npt.ArrayLike,
    pose: npt.ArrayLike,
    trans: npt.ArrayLike | None = None,
) -> FKResult:
    """Pose a skeleton for F frames at once.

    ``G_0 = T(trans + J_0) R_0`` and ``G_j = G_parent(j) T(J_j - J_parent(j)) R_j``.

    Args:
        parents: (J,) int, parent table with each parent before its child, root at 0.
        rest_joints: (J, 3) float, metres, body space: joint positions at the rest pose.
        pose: (F, J, 3) or (J, 3) float, radians: axis-angle of each joint in its parent's frame.
        trans: (F, 3) or (3,) float, metres, body space: root translation; None for zero.

    Returns:
        FKResult with F frames.
    """
    par = check_parents(parents)
    rest = np.asarray(rest_joints, dtype=np.float64)
    n = par.size
    if rest.shape != (n, 3):
        raise SolverInputError(f"rest joints must have shape ({n}, 3), got {rest.shape}")
    p, t = _as_pose(pose, trans, n)
    local = rotvec_to_matrix(p)  # (F, J, 3, 3)
    offsets = rest - np.where(par[:, None] >= 0, rest[np.maximum(par, 0)], 0.0)
    rot = np.empty_like(local)
    pos = np.empty(p.shape)
    rot[:, 0] = local[:, 0]
    pos[:, 0] = rest[0] + t
    for j in range(1, n):
        k = par[j]
        rot[:, j] = rot[:, k] @ local[:, j]
        pos[:, j] = pos[:, k] + rot[:, k] @ offsets[j]
    skin = np.empty((p.shape[0], n, 3, 4))
    skin[..., :3] = rot
    skin[..., 3] = pos - np.einsum("fjab,jb->fja", rot, rest)
    return FKResult(rotations=rot, joints=pos, skinning=skin)


def skinning_matrix(indices: npt.ArrayLike, weights: npt.ArrayLike, n_joints: int) -> sp.csr_matrix:
    """Build the sparse (V, J) weight matrix from per-vertex influence lists.

    Args:
        indices: (V, K) int, joint index of each influence.
        weights: (V, K) float, weight of each influence (0 for unused slots); rows should sum to 1.
        n_joints: J.

    Returns:
        (V, J) float64 CSR matrix.
    """
    idx = np.asarray(indices, dtype=np.int64)
    w = np.asarray(weights, dtype=np.float64)
    if idx.shape != w.shape or idx.ndim != 2:
        raise SolverInputError(f"skin indices {idx.shape} and weights {w.shape} must be equal (V, K) arrays")
    rows = np.repeat(np.arange(idx.shape[0]), idx.shape[1])
    out = sp.csr_matrix((w.ravel(), (rows, idx.ravel())), shape=(idx.shape[0], n_joints))
    out.eliminate_zeros()
    return out


def _weights_coo(weights: Any) -> sp.coo_matrix:
    """Sparse (V, J) COO copy of sparse or array-like weights."""
    return sp.coo_matrix(weights if sp.issparse(weights) else np.asarray(weights, dtype=np.float64))


def linear_blend_skinning(
    rest_vertices: npt.ArrayLike,
    weights: sp.csr_matrix | npt.ArrayLike,
    skinning: npt.ArrayLike,
    *,
    offsets: npt.ArrayLike | None = None,
    chunk: int = 32,
) -> FloatArray:
    """Deform rest vertices by blended joint transforms: ``v' = Σ_j w_vj A_j (v + offset_v)``.

    Computed as one sparse product per block of frames, ``(V, 4J) @ (4J, 3f)``, whose left factor
    holds each influence's weight times the homogeneous rest vertex: about as many multiply-adds as
    there are influences (4 per vertex here), not joints (24).

    Args:
        rest_vertices: (V, 3) float, metres, body space, rest pose.
        weights: (V, J) sparse or dense float, rows sum to 1.
        skinning: (F, J, 3, 4) float, per-frame LBS transforms (:attr:`FKResult.skinning`).
        offsets: (F, V, 3) float, metres, optional per-frame rest-space corrective offsets (SMPL's pose
            blend shapes), added before skinning.
        chunk: frames per block; bounds memory at about ``chunk * V * 3`` doubles.

    Returns:
        (F, V, 3) float64, metres, body space, posed vertices.
    """
    v = np.asarray(rest_vertices, dtype=np.float64)
    a = np.asarray(skinning, dtype=np.float64)
    if a.ndim != 4 or a.shape[2:] != (3, 4):
        raise SolverInputError(f"skinning transforms must have shape (F, J, 3, 4), got {a.shape}")
    w = _weights_coo(weights)
    n_verts = v.shape[0]
    if w.shape != (n_verts, a.shape[1]):
        raise SolverInputError(f"weights must have shape ({n_verts}, {a.shape[1]}), got {w.shape}")
    n_frames, n_joints = a.shape[:2]
    off = None if offsets is None else np.asarray(offsets, dtype=np.float64)
    if off is not None and off.shape != (n_frames, n_verts, 3):
        raise SolverInputError(f"offsets must have shape ({n_frames}, {n_verts}, 3), got {off.shape}")
    # S[v, 4j + c] = w_vj * (v_x, v_y, v_z, 1)[c]
    homog = np.concatenate([v, np.ones((n_verts, 1))], axis=1)
    s_mat = sp.csr_matrix(
        (
            (w.data[:, None] * homog[w.row]).ravel(),
            (np.repeat(w.row, 4), (w.col[:, None] * 4 + np.arange(4)).ravel()),
        ),
        shape=(n_verts, 4 * n_joints),
    )
    # Offsets only need the blended rotation: Σ_j w_vj R_j off_v, with S_rot[v, 3j + c] = w_vj off_v[c].
    out = np.empty((n_frames, n_verts, 3))
    for s in range(0, n_frames, chunk):
        e = min(s + chunk, n_frames)
        # (4J, 3f): row 4j + c, column 3f' + r holds A[f', j, r, c].
        z = a[s:e].transpose(1, 3, 0, 2).reshape(4 * n_joints, 3 * (e - s))
        out[s:e] = (s_mat @ z).reshape(n_verts, e - s, 3).transpose(1, 0, 2)
        if off is not None:
            rot = a[s:e, :, :, :3]  # (f, J, 3, 3)
            for k, f in enumerate(range(s, e)):
                vals = (w.data[:, None] * off[f][w.row]).ravel()
                cols = (w.col[:, None] * 3 + np.arange(3)).ravel()
                s_rot = sp.csr_matrix((vals, (np.repeat(w.row, 3), cols)), shape=(n_verts, 3 * n_joints))
                out[f] += s_rot @ rot[k].transpose(0, 2, 1).reshape(3 * n_joints, 3)
    return out
