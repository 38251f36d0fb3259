"""The MakeHuman hm08 body as an SMPL-24 body model.

No bpy. Body space: metres, Y up, facing +Z, left +X (SMPL's canonical frame).

Shape vector β (doasido's, six MakeHuman macro parameters, each in [0, 1], defaults 0.5):

====  ===========  ==============================================================
 i    name         meaning (MakeHuman 1.x semantics)
====  ===========  ==============================================================
 0    gender       0 female … 1 male
 1    age          0 = 1 year, 0.1875 = 10, 0.5 = 25, 1 = 90 years (piecewise linear)
 2    muscle       0 minimum, 0.5 average, 1 maximum muscle tone
 3    weight       0 minimum, 0.5 average, 1 maximum body mass
 4    height       0 shortest, 0.5 average for the other macros, 1 tallest
 5    proportions  0 uncommon, 0.5 regular, 1 ideal proportions
====  ===========  ==============================================================

Race (African/Asian/Caucasian) is a fixed mix, 1/3 each by default, as in MakeHuman's defaults.

The macro rule is MakeHuman 1.x's (``apps/human.py``): each macro splits into piecewise-linear
components (e.g. weight w: minweight = max(0, 1 - 2w), maxweight = max(0, 2w - 1), average the rest) and
each target's weight is the product of its components. Unlike MPFB2's ``macro.json`` reading, there are
no ±0.01 margins, rounding or 0.01 cut-off, so the mesh is a continuous function of β (no silent
reverts in the gaps between parts) and the height solve is exact. At the defaults both rules agree.

The template is MakeHuman's A-pose. :meth:`MakeHumanBody.rest` re-poses it once by linear blend skinning
into a T-pose (arms along ±X, legs vertical in the frontal plane, feet flat) and takes that as θ = 0,
so SMPL pose data applies directly.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import product

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation

from ..arrays import FloatArray
from ..errors import SolverInputError
from .assets import MakeHumanAssets, load_assets
from .body_model import BodyModel, RestBody
from .kinematics import forward_kinematics, linear_blend_skinning, skinning_matrix
from .skeleton import N_JOINTS, PARENTS, joint_index

SHAPE_NAMES: tuple[str, ...] = ("gender", "age", "muscle", "weight", "height", "proportions")
SHAPE_DEFAULT: tuple[float, ...] = (0.5, 0.5, 0.5, 0.5, 0.5, 0.5)
RACES: tuple[str, ...] = ("african", "asian", "caucasian")

_GENDERS = ("female", "male")
_AGES = ("baby", "child", "young", "old")
_MUSCLES = ("minmuscle", "averagemuscle", "maxmuscle")
_WEIGHTS = ("minweight", "averageweight", "maxweight")
_HEIGHTS = ("minheight", "maxheight")
_PROPORTIONS = ("uncommonproportions", "idealproportions")


def _age_components(a: float) -> dict[str, float]:
    if a < 0.5:
        young = max(0.0, (a - 0.1875) / (0.5 - 0.1875))
        return {
            "baby": max(0.0, 1.0 - a / 0.1875),
            "child": max(0.0, min(1.0, a / 0.1875) - young),
            "young": young,
            "old": 0.0,
        }
    old = (a - 0.5) / 0.5
    return {"baby": 0.0, "child": 0.0, "young": 1.0 - old, "old": old}


def _three(v: float, names: tuple[str, str, str]) -> dict[str, float]:
    lo, hi = max(0.0, 1.0 - 2.0 * v), max(0.0, 2.0 * v - 1.0)
    return {names[0]: lo, names[1]: 1.0 - lo - hi, names[2]: hi}


def _two(v: float, names: tuple[str, str]) -> dict[str, float]:
    return {names[0]: max(0.0, 1.0 - 2.0 * v), names[1]: max(0.0, 2.0 * v - 1.0)}


def macro_target_weights(
    shape: npt.ArrayLike, race: npt.ArrayLike = (1 / 3, 1 / 3, 1 / 3)
) -> dict[str, float]:
    """Weights of the macro targets for a shape vector (MakeHuman 1.x rule).

    Args:
        shape: (6,) float in [0, 1]: gender, age, muscle, weight, height, proportions.
        race: (3,) float >= 0, African/Asian/Caucasian mix; normalised to sum 1.

    Returns:
        target name (relative to ``targets/macrodetails``, no extension) -> weight, for weights > 0.
    """
    g, a, m, w, h, p = (float(x) for x in np.asarray(shape, dtype=np.float64).reshape(6))
    r = np.asarray(race, dtype=np.float64).reshape(3)
    if np.any(r < 0) or r.sum() <= 0:
        raise SolverInputError("race mix must be three non-negative values with a positive sum")
    r = r / r.sum()
    gender = {"female": 1.0 - g, "male": g}
    age = _age_components(a)
    muscle = _three(m, _MUSCLES)
    weight = _three(w, _WEIGHTS)
    height = _two(h, _HEIGHTS)
    prop = _two(p, _PROPORTIONS)
    out: dict[str, float] = {}
    for ri, rn in enumerate(RACES):
        for gn, an in product(_GENDERS, _AGES):
            out[f"{rn}-{gn}-{an}"] = r[ri] * gender[gn] * age[an]
    for gn, an, mn, wn in product(_GENDERS, _AGES, _MUSCLES, _WEIGHTS):
        base = gender[gn] * age[an] * muscle[mn] * weight[wn]
        if base <= 0.0:
            continue
        stem = f"{gn}-{an}-{mn}-{wn}"
        out[f"universal-{stem}"] = base
        for hn in _HEIGHTS:
            out[f"height/{stem}-{hn}"] = base * height[hn]
        if an != "baby":  # MakeHuman has no baby proportions targets
            for pn in _PROPORTIONS:
                out[f"proportions/{stem}-{pn}"] = base * prop[pn]
    return {k: v for k, v in out.items() if v > 0.0}


def _rotation_between(a: FloatArray, b: FloatArray) -> FloatArray:
    """Smallest rotation (3, 3) taking direction a onto direction b."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    if s < 1e-12:
        return np.eye(3)
    k = axis / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    out: FloatArray = np.eye(3) + s * kx + (1 - c) * (kx @ kx)
    return out


def a_to_t_pose(joints_a: npt.ArrayLike) -> FloatArray:
    """Local rotations that take MakeHuman's A-pose to doasido's T-pose rest.

    Arms: each upper arm, forearm and hand is turned the shortest way onto the body's ±X axis (the
    collars stay). Legs: thighs and shins lose their sideways (X) lean, keeping their forward lean;
    the ankles undo the accumulated rotation so the feet keep their A-pose orientation (flat soles).

    Args:
        joints_a: (24, 3) float, metres, body space: A-pose joint positions (SMPL order).

    Returns:
        (24, 3) float64 axis-angle, radians, each joint in its parent's frame (zeros where unchanged).
    """
    j = np.asarray(joints_a, dtype=np.float64)
    local = np.repeat(np.eye(3)[None], N_JOINTS, axis=0)

    def world(idx: int) -> FloatArray:
        r = np.eye(3)
        while idx >= 0:
            r = local[idx] @ r
            idx = int(PARENTS[idx])
        return r

    def turn(idx: int, child: int, target: FloatArray | None) -> None:
        r_world = world(idx)
        d = r_world @ (j[child] - j[idx])
        goal = np.array([0.0, d[1], d[2]]) if target is None else target
        local[idx] = world(int(PARENTS[idx])).T @ _rotation_between(d, goal) @ r_world

    for side, sign in (("left", 1.0), ("right", -1.0)):
        along_x = np.array([sign, 0.0, 0.0])
        for a_name, b_name in (("shoulder", "elbow"), ("elbow", "wrist"), ("wrist", "hand")):
            turn(joint_index(f"{side}_{a_name}"), joint_index(f"{side}_{b_name}"), along_x)
        for a_name, b_name in (("hip", "knee"), ("knee", "ankle")):
            turn(joint_index(f"{side}_{a_name}"), joint_index(f"{side}_{b_name}"), None)
        ankle = joint_index(f"{side}_ankle")
        local[ankle] = world(int(PARENTS[ankle])).T
    return np.asarray(Rotation.from_matrix(local).as_rotvec(), dtype=np.float64)


@dataclass(frozen=True)
class HeightSolution:
    """Result of :meth:`MakeHumanBody.solve_height`.

    Attributes:
        shape: (6,) float64, the input shape with its height entry solved.
        height_m: standing height reached, metres.
        error_m: reached minus requested height, metres.
        evaluations: shape evaluations used.
    """

    shape: FloatArray
    height_m: float
    error_m: float
    evaluations: int


class MakeHumanBody(BodyModel):
    """MakeHuman hm08 (CC0) with macro shape parameters, folded to the SMPL-24 skeleton.

    Args:
        assets: converted assets; None loads the default asset file.
        race: (3,) African/Asian/Caucasian mix, normalised; default 1/3 each.
    """

    name = "MakeHuman"
    shape_names = SHAPE_NAMES

    def __init__(self, assets: MakeHumanAssets | None = None, race: npt.ArrayLike = (1 / 3, 1 / 3, 1 / 3)):
        self.assets = assets if assets is not None else load_assets()
        self.race = np.asarray(race, dtype=np.float64)
        a = self.assets
        self._target_row = a.target_index()
        nb = a.n_body
        q = a.quads
        self._faces: npt.NDArray[np.int32] = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]]).astype(
            np.int32
        )
        self._weights = skinning_matrix(a.skin_indices, a.skin_weights, N_JOINTS)
        self._body = slice(0, nb)

    # ------------------------------------------------------------------ interface
    @property
    def faces(self) -> npt.NDArray[np.int32]:
        """(26756, 3) int32 triangles (each quad split along its 0-2 diagonal)."""
        return self._faces

    @property
    def quads(self) -> npt.NDArray[np.int32]:
        """(13378, 4) int32 quads of the body, as MakeHuman models them."""
        return self.assets.quads

    @property
    def quad_uvs(self) -> npt.NDArray[np.float32]:
        """(13378, 4, 2) float32 UV of each quad corner (MakeHuman's standard layout)."""
        return self.assets.uvs[self.assets.quad_uv_ids]

    @property
    def weights(self) -> sp.csr_matrix:
        """(13380, 24) sparse skinning weights, at most 4 influences per vertex."""
        return self._weights

    @property
    def shape_default(self) -> FloatArray:
        """(6,) all 0.5: MakeHuman's default human."""
        return np.asarray(SHAPE_DEFAULT, dtype=np.float64)

    @property
    def shape_bounds(self) -> FloatArray:
        """(6, 2) each macro in [0, 1]."""
        return np.tile([0.0, 1.0], (len(SHAPE_NAMES), 1))

    # ------------------------------------------------------------------ shape
    def a_pose(self, shape: npt.ArrayLike | None = None) -> tuple[FloatArray, FloatArray]:
        """The shaped template in MakeHuman's A-pose.

        Args:
            shape: (6,) β; None for the default.

        Returns:
            vertices (K, 3) float64 metres body space (body first, then joint cubes), and joints
            (24, 3) float64 metres.
        """
        s = self.check_shape(shape)
        tw = macro_target_weights(s, self.race)
        rows = [self._target_row[n] for n in tw if n in self._target_row]
        w = np.asarray([tw[n] for n in tw if n in self._target_row], dtype=np.float32)
        verts = self.assets.base_vertices.copy()
        if rows:
            verts += np.tensordot(w, self.assets.targets[rows], axes=(0, 0))
        return verts, self.assets.joint_regressor @ verts

    def rest(self, shape: npt.ArrayLike | None = None) -> RestBody:
        """Shape the body and re-pose it to the T-pose rest (θ = 0).

        Args:
            shape: (6,) β; None for the default.
        """
        s = self.check_shape(shape)
        verts_a, joints_a = self.a_pose(s)
        fk = forward_kinematics(PARENTS, joints_a, a_to_t_pose(joints_a)[None])
        body = linear_blend_skinning(verts_a[self._body], self._weights, fk.skinning)[0]
        return RestBody(shape=s, vertices=body, joints=fk.joints[0])

    def solve_height(
        self, height_m: float, shape: npt.ArrayLike | None = None, *, tol_m: float = 1e-4
    ) -> HeightSolution:
        """Solve the height macro so the rest body stands ``height_m`` tall (top of head to sole).

        Args:
            height_m: requested standing height, metres.
            shape: (6,) β whose other entries are kept; None for the default.
            tol_m: tolerance on the height, metres.

        Raises:
            SolverInputError: the height is not reachable with the other macros; gives the range.
        """
        s = self.check_shape(shape)
        i = SHAPE_NAMES.index("height")
        count = 0

        def f(x: float) -> float:
            nonlocal count
            count += 1
            t = s.copy()
            t[i] = x
            return self.rest(t).standing_height - height_m

        if not np.isfinite(height_m) or height_m <= 0:
            raise SolverInputError(f"height must be a positive number of metres, got {height_m}")
        lo, hi = f(0.0), f(1.0)
        if lo > 0 or hi < 0:
            others = ", ".join(f"{n} {s[k]:.2f}" for k, n in enumerate(SHAPE_NAMES) if k != i)
            raise SolverInputError(
                f"height {height_m:.3f} m is outside the range this body reaches, "
                f"{lo + height_m:.3f}–{hi + height_m:.3f} m ({others}); change gender/age or the height"
            )
        x = float(brentq(f, 0.0, 1.0, xtol=tol_m / 10.0, rtol=1e-12))
        out = s.copy()
        out[i] = x
        reached = self.rest(out).standing_height
        return HeightSolution(shape=out, height_m=reached, error_m=reached - height_m, evaluations=count + 1)
