"""The body-model interface shared by the MakeHuman body and a user-supplied SMPL file.

No bpy. Body space: metres, Y up, the body faces +Z, the character's left is +X. A model maps a shape
vector β (its own parameterisation, see ``shape_names``) to a rest body at θ = 0, a T-pose, and poses
it with 24 SMPL axis-angle vectors plus a root translation.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

from ..arrays import FloatArray, IntArray
from ..errors import SolverInputError
from .kinematics import forward_kinematics, linear_blend_skinning, rotvec_to_matrix
from .skeleton import JOINT_NAMES, N_JOINTS, PARENTS


@dataclass(frozen=True)
class RestBody:
    """A shaped body at the rest pose (θ = 0, T-pose).

    Attributes:
        shape: (S,) float64, the shape vector this body was made from (model-specific meaning).
        vertices: (V, 3) float64, metres, body space, rest-pose vertices.
        joints: (24, 3) float64, metres, body space, rest joint positions (SMPL order).
    """

    shape: FloatArray
    vertices: FloatArray
    joints: FloatArray

    @property
    def standing_height(self) -> float:
        """Vertical extent of the rest mesh (top of head to sole), metres."""
        return float(np.ptp(self.vertices[:, 1]))

    @property
    def floor_offset(self) -> float:
        """Body-space y of the lowest rest vertex (the soles), metres; usually negative."""
        return float(self.vertices[:, 1].min())


def with_offsets(rest: RestBody, offsets: npt.ArrayLike | None) -> RestBody:
    """The rest body with per-vertex offsets added; ``rest`` itself for None.

    Args:
        rest: the shaped rest body.
        offsets: (V, 3) float, metres, body space (``TargetFit.offsets``), or None.
    """
    if offsets is None:
        return rest
    return replace(rest, vertices=rest.vertices + np.asarray(offsets, dtype=np.float64))


@dataclass(frozen=True)
class PosedBody:
    """A body posed for F frames.

    Attributes:
        vertices: (F, V, 3) float64, metres, body space.
        joints: (F, 24, 3) float64, metres, body space, joint positions (SMPL order).
        rotations: (F, 24, 3, 3) float64, body-from-joint rotations.
    """

    vertices: FloatArray
    joints: FloatArray
    rotations: FloatArray


class BodyModel(ABC):
    """A skinned SMPL-24 body: shape space, rest mesh, skinning weights and triangles."""

    #: Human-readable model name.
    name: str = "body"
    #: Names of the entries of the shape vector.
    shape_names: tuple[str, ...] = ()
    joint_names: tuple[str, ...] = JOINT_NAMES
    parents: IntArray = PARENTS
    #: True when :meth:`pose_offsets` returns pose-dependent corrective offsets.
    has_pose_correctives: bool = False

    @property
    @abstractmethod
    def faces(self) -> npt.NDArray[np.int32]:
        """(T, 3) int32 triangle vertex indices, counter-clockwise seen from outside."""

    @property
    @abstractmethod
    def weights(self) -> sp.csr_matrix:
        """(V, 24) float64 sparse skinning weights, rows summing to 1."""

    @property
    @abstractmethod
    def shape_default(self) -> FloatArray:
        """(S,) float64 default shape vector."""

    @property
    @abstractmethod
    def shape_bounds(self) -> FloatArray:
        """(S, 2) float64 lower and upper bound of each shape entry."""

    @abstractmethod
    def rest(self, shape: npt.ArrayLike | None = None) -> RestBody:
        """Shape the body at the rest pose.

        Args:
            shape: (S,) float, the shape vector; None for :attr:`shape_default`.
        """

    def pose_offsets(self, rest: RestBody, rotations: FloatArray) -> FloatArray | None:
        """Per-frame rest-space corrective offsets (SMPL pose blend shapes); None when the model has none.

        Args:
            rest: the shaped rest body.
            rotations: (F, 24, 3, 3) float64, each joint's rotation in its parent's frame.

        Returns:
            (F, V, 3) float64 metres, or None.
        """
        return None

    def check_shape(self, shape: npt.ArrayLike | None) -> FloatArray:
        """Return the shape as a float64 vector within bounds.

        Raises:
            SolverInputError: wrong length or a value outside the bounds; the message gives the range.
        """
        if shape is None:
            return self.shape_default.copy()
        s = np.asarray(shape, dtype=np.float64).reshape(-1)
        b = self.shape_bounds
        if s.shape != (b.shape[0],):
            raise SolverInputError(
                f"{self.name} shape needs {b.shape[0]} values ({', '.join(self.shape_names)}), got {s.size}"
            )
        bad = np.flatnonzero(~np.isfinite(s) | (s < b[:, 0] - 1e-9) | (s > b[:, 1] + 1e-9))
        if bad.size:
            i = int(bad[0])
            raise SolverInputError(
                f"{self.name} shape '{self.shape_names[i]}' = {s[i]:g} is outside [{b[i, 0]:g}, {b[i, 1]:g}]"
            )
        return np.clip(s, b[:, 0], b[:, 1])

    def pose(self, rest: RestBody, pose: npt.ArrayLike, trans: npt.ArrayLike | None = None) -> PosedBody:
        """Pose a shaped body for F frames (FK, then linear blend skinning).

        Args:
            rest: the shaped rest body (from :meth:`rest`).
            pose: (F, 24, 3) or (24, 3) float, radians, SMPL axis-angle per joint in its parent's frame.
            trans: (F, 3) or (3,) float, metres, body space root translation; None for zero.

        Returns:
            PosedBody with F frames.
        """
        fk = forward_kinematics(self.parents, rest.joints, pose, trans)
        p = np.asarray(pose, dtype=np.float64).reshape(-1, N_JOINTS, 3)
        offsets = self.pose_offsets(rest, rotvec_to_matrix(p)) if self.has_pose_correctives else None
        verts = linear_blend_skinning(rest.vertices, self.weights, fk.skinning, offsets=offsets)
        return PosedBody(vertices=verts, joints=fk.joints, rotations=fk.rotations)
