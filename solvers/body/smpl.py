"""A user-supplied SMPL model file (``.npz``) behind doasido's body-model interface.

No bpy. Body space: metres, Y up (SMPL's canonical frame). The SMPL model is under its own licence and
is never bundled: a user who has it points doasido at their converted ``.npz`` with the keys
``v_template (V, 3)``, ``shapedirs (V, 3, S)``, ``posedirs (V, 3, 207)``, ``J_regressor (24, V)`` (dense),
``weights (V, 24)``, ``kintree_table (2, 24)`` and ``f (T, 3)``. It is read with ``allow_pickle=False``.

Model: ``v_shaped = v_template + shapedirs · β``, ``J = J_regressor · v_shaped``, pose offsets
``posedirs · vec(R_1..23 - I)`` added in rest space, then linear blend skinning.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

from ..arrays import FloatArray
from ..errors import ModelFileError
from ..io.npz import read_npz
from .body_model import BodyModel, RestBody
from .skeleton import N_JOINTS, PARENTS

SMPL_KEYS = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table", "f")


class SmplBody(BodyModel):
    """SMPL from a user's ``.npz`` file.

    Args:
        path: the ``.npz`` file.
        n_betas: number of shape coefficients to use (default: all in the file).

    Raises:
        ModelFileError: the file is missing, pickled, lacks a key, or has inconsistent shapes.
    """

    name = "SMPL"
    has_pose_correctives = True

    def __init__(self, path: str | os.PathLike[str], n_betas: int | None = None):
        p = Path(path)
        if not p.is_file():
            raise ModelFileError(f"SMPL file {p} not found: give the path of your own SMPL .npz")
        try:
            d = read_npz(
                p,
                SMPL_KEYS,
                lambda missing: (
                    f"{p.name} is not an SMPL .npz: missing {', '.join(missing)} "
                    f"(needs {', '.join(SMPL_KEYS)})"
                ),
                only_required=True,
            )
        except (OSError, ValueError, EOFError) as err:
            raise ModelFileError(
                f"cannot read {p.name} as a plain .npz ({err}); "
                "convert pickled or sparse arrays to dense first"
            ) from err
        v = d["v_template"].astype(np.float64)
        n = v.shape[0]
        expect = {
            "v_template": (n, 3),
            "posedirs": (n, 3, 9 * (N_JOINTS - 1)),
            "J_regressor": (N_JOINTS, n),
            "weights": (n, N_JOINTS),
            "kintree_table": (2, N_JOINTS),
        }
        for key, shape in expect.items():
            if d[key].shape != shape:
                raise ModelFileError(f"{p.name}: '{key}' has shape {d[key].shape}, expected {shape}")
        if d["shapedirs"].ndim != 3 or d["shapedirs"].shape[:2] != (n, 3):
            raise ModelFileError(
                f"{p.name}: 'shapedirs' has shape {d['shapedirs'].shape}, expected ({n}, 3, S)"
            )
        if d["f"].ndim != 2 or d["f"].shape[1] != 3 or d["f"].min() < 0 or d["f"].max() >= n:
            raise ModelFileError(f"{p.name}: 'f' must be (T, 3) vertex indices below {n}")
        parents = d["kintree_table"][0].astype(np.int64)
        parents[0] = -1
        if not np.array_equal(parents, PARENTS):
            raise ModelFileError(f"{p.name}: kintree_table is not SMPL's 24-joint tree")
        s_all = d["shapedirs"].shape[2]
        s = s_all if n_betas is None else int(n_betas)
        if not 0 < s <= s_all:
            raise ModelFileError(f"n_betas must be in 1..{s_all} for {p.name}, got {n_betas}")
        self.path = p
        self.v_template = v
        self.shapedirs = d["shapedirs"][:, :, :s].astype(np.float64)
        self.posedirs = d["posedirs"].reshape(n * 3, -1).astype(np.float64)
        self.j_regressor = d["J_regressor"].astype(np.float64)
        self._weights = sp.csr_matrix(d["weights"].astype(np.float64))
        self._faces = d["f"].astype(np.int32)
        self.shape_names = tuple(f"beta_{i}" for i in range(s))

    @property
    def faces(self) -> npt.NDArray[np.int32]:
        """(T, 3) int32 triangles from the file's ``f``."""
        return self._faces

    @property
    def weights(self) -> sp.csr_matrix:
        """(V, 24) sparse skinning weights from the file."""
        return self._weights

    @property
    def shape_default(self) -> FloatArray:
        """(S,) zeros: the mean shape."""
        return np.zeros(len(self.shape_names))

    @property
    def shape_bounds(self) -> FloatArray:
        """(S, 2) ±5 standard deviations."""
        return np.tile([-5.0, 5.0], (len(self.shape_names), 1))

    def rest(self, shape: npt.ArrayLike | None = None) -> RestBody:
        """Shape SMPL at its T-pose rest.

        Args:
            shape: (S,) betas; None for zeros.
        """
        b = self.check_shape(shape)
        verts = self.v_template + self.shapedirs @ b
        return RestBody(shape=b, vertices=verts, joints=self.j_regressor @ verts)

    def pose_offsets(self, rest: RestBody, rotations: FloatArray) -> FloatArray | None:
        """SMPL pose blend shapes.

        Args:
            rest: the shaped rest body.
            rotations: (F, 24, 3, 3) float64 local joint rotations.

        Returns:
            (F, V, 3) float64 metres, rest-space offsets.
        """
        feat = (rotations[:, 1:] - np.eye(3)).reshape(rotations.shape[0], -1)
        return (feat @ self.posedirs.T).reshape(rotations.shape[0], -1, 3)
