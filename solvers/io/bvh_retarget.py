"""Retargeting BVH motion onto our SMPL-24 skeleton: joint names, rest alignment, root path, resampling.

No bpy. The clip is read by :mod:`solvers.io.bvh` in its own axes and units. The output of
:func:`retarget` is body space (metres, Y up, facing +Z, left +X) and SMPL axis-angle per joint in its
parent's frame, as everywhere in doasido (θ = 0 is the T-pose).

Retargeting matches bone directions, not joint positions, so skeletons of other proportions and other rest
poses (A-pose, arms down, rotated bones) give the same motion. Once per clip a rest alignment
``R_align_j`` (our rest frame → the BVH rest frame of the mapped joint) is fitted from the rest bone
directions; per frame ``R_body_from_ours_j(t) = R_body_from_bvh_j(t) · R_align_j``, a final swing makes a
single-child bone point exactly at its posed BVH child, and ``local_j = R_parentᵀ · R_j``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from ..arrays import BoolArray, FloatArray, IntArray
from ..body.kinematics import forward_kinematics
from ..body.poses import Motion
from ..body.skeleton import JOINT_NAMES, N_JOINTS, PARENTS
from ..errors import SolverInputError
from .bvh import BvhClip, bvh_forward_kinematics, read_bvh, rest_positions

#: CMU units to metres (2.54 / 45, the CMU FAQ: the thigh of subject 131 is 7.29 units = 0.41 m).
CMU_UNIT_M = 2.54 / 45.0
#: Highest rate a motion may be resampled to: beyond it only memory grows (480 fps: 4x mocap at 120).
MAX_RESAMPLE_FPS = 480.0


# ------------------------------------------------------------------------------------ name tables
def _sided(pattern: dict[str, str]) -> dict[str, str]:
    """Expand ``{"{s}_hip": "{S}UpLeg"}`` to both sides: s = left/right, S = Left/Right, c = L/R, lc = l/r."""
    out: dict[str, str] = {}
    for k, v in pattern.items():
        if "{s}" in k:
            for s, side, c in (("left", "Left", "L"), ("right", "Right", "R")):
                out[k.format(s=s)] = v.format(S=side, c=c, lc=c.lower())
        else:
            out[k] = v
    return out


#: Limb names shared by rigs in the Maya HumanIK style (MotionBuilder, Mixamo): legs and arms.
_HUMANIK_LIMBS = {
    "{s}_hip": "{S}UpLeg",
    "{s}_knee": "{S}Leg",
    "{s}_ankle": "{S}Foot",
    "{s}_foot": "{S}ToeBase",
    "{s}_collar": "{S}Shoulder",
    "{s}_shoulder": "{S}Arm",
    "{s}_elbow": "{S}ForeArm",
    "{s}_wrist": "{S}Hand",
}
#: Limb names shared by rigs in the Biovision style (3ds Max's CMU conversion, the common names).
_BIOVISION_LIMBS = {
    "{s}_hip": "{S}Hip",
    "{s}_knee": "{S}Knee",
    "{s}_ankle": "{S}Ankle",
    "{s}_foot": "{S}Toe",
    "{s}_collar": "{S}Collar",
    "{s}_shoulder": "{S}Shoulder",
    "{s}_elbow": "{S}Elbow",
    "{s}_wrist": "{S}Wrist",
}

#: Built-in BVH naming schemes: SMPL joint name → BVH joint name (namespace prefixes such as ``mixamorig:``
#: are ignored when matching). The table that maps the most SMPL joints of a file is used.
NAME_TABLES: dict[str, dict[str, str]] = {
    # CMU, cgspeed's MotionBuilder-friendly conversion (rig.cmu_mb); LHipJoint and Neck1 stay unmapped.
    "cmu_motionbuilder": _sided(
        {
            **_HUMANIK_LIMBS,
            "pelvis": "Hips",
            "spine1": "LowerBack",
            "spine2": "Spine",
            "spine3": "Spine1",
            "neck": "Neck",
            "head": "Head",
            "{s}_hand": "{S}HandFinger1",
        }
    ),
    # CMU, cgspeed's 3ds-Max-friendly conversion (e.g. 131_01); LHipJoint, Neck and lhand stay unmapped.
    "cmu_3dsmax": _sided(
        {
            **_BIOVISION_LIMBS,
            "pelvis": "Hips",
            "spine1": "lowerback",
            "spine2": "Chest",
            "spine3": "Chest2",
            "neck": "lowerneck",
            "head": "Head",
            "{s}_hand": "{c}Fingers",
        }
    ),
    # Mixamo (``mixamorig:`` prefix) and other Maya HumanIK-style rigs.
    "mixamo": _sided(
        {
            **_HUMANIK_LIMBS,
            "pelvis": "Hips",
            "spine1": "Spine",
            "spine2": "Spine1",
            "spine3": "Spine2",
            "neck": "Neck",
            "head": "Head",
            "{s}_hand": "{S}HandMiddle1",
        }
    ),
    # The common Biovision-style names.
    "common": _sided(
        {
            **_BIOVISION_LIMBS,
            "pelvis": "Hips",
            "spine1": "Chest",
            "spine2": "Chest2",
            "spine3": "Chest3",
            "neck": "Neck",
            "head": "Head",
            "{s}_hand": "{S}Fingers",
        }
    ),
    # SMPL's own names (e.g. a BVH written from an SMPL skeleton).
    "smpl": {n: n for n in JOINT_NAMES},
}

#: SMPL joints a BVH may leave unmapped: they default to their parent.
_OPTIONAL_JOINTS = frozenset(
    {"spine1", "spine2", "spine3", "neck", "left_collar", "right_collar"}
    | {"left_foot", "right_foot", "left_hand", "right_hand"}
)
#: SMPL joints a BVH must map, in SMPL order; the others (spine, neck, collars, feet, hands) default to
#: their parent.
REQUIRED_JOINTS: tuple[str, ...] = tuple(n for n in JOINT_NAMES if n not in _OPTIONAL_JOINTS)


def _bare(name: str) -> str:
    """A joint name without its namespace prefix (``mixamorig:Hips`` → ``Hips``)."""
    return name.rsplit(":", 1)[-1].strip()


@dataclass(frozen=True)
class JointMapping:
    """Which BVH joint drives each SMPL joint.

    Attributes:
        table: name of the built-in table used ("user" if only a user map was given).
        bvh_index: (24,) int64, BVH joint index per SMPL joint, -1 where unmapped.
        names: SMPL joint name → BVH joint name, mapped joints only.
    """

    table: str
    bvh_index: IntArray
    names: dict[str, str] = field(default_factory=dict)


def parse_joint_map(text_or_path: str | Path) -> dict[str, str | None]:
    """Read a user joint map ``{"smpl_joint": "bvh_joint"}`` from JSON text or a JSON file.

    A ``null`` value unmaps an SMPL joint that a built-in table would map.

    Raises:
        SolverInputError: unreadable file, bad JSON, or not an object of strings.
    """
    s = str(text_or_path).strip()
    if not s.startswith("{"):
        try:
            s = Path(s).read_text(encoding="utf-8")
        except OSError as err:
            raise SolverInputError(
                f"joint map '{text_or_path}' is neither JSON text nor a readable file: {err.strerror or err}"
            ) from None
    try:
        data = json.loads(s)
    except json.JSONDecodeError as err:
        raise SolverInputError(f"joint map is not valid JSON: {err.msg} at character {err.pos}") from None
    if not isinstance(data, dict) or not all(
        isinstance(k, str) and (v is None or isinstance(v, str)) for k, v in data.items()
    ):
        raise SolverInputError('joint map must be a JSON object {"smpl_joint": "bvh_joint", ...}')
    return data


def map_joints(clip: BvhClip, joint_map: dict[str, str | None] | None = None) -> JointMapping:
    """Choose the name table that maps most SMPL joints, then apply a user map on top.

    Args:
        clip: the clip.
        joint_map: SMPL joint name → BVH joint name (exact, with any prefix), or None to unmap; overrides the
            detected table.

    Returns:
        JointMapping.

    Raises:
        SolverInputError: a user-map key is not an SMPL joint or a value is not a BVH joint, a required
            joint is unmapped (the message lists them and the file's joints), or two SMPL joints share a BVH
            joint.
    """
    bare: dict[str, int] = {}
    for j, n in enumerate(clip.names):
        bare.setdefault(_bare(n), j)
    best, best_hits = "", -1
    for tname, names_of in NAME_TABLES.items():
        hits = sum(1 for v in names_of.values() if v in bare)
        if hits > best_hits:
            best, best_hits = tname, hits
    idx = np.full(N_JOINTS, -1, dtype=np.int64)
    for k, smpl in enumerate(JOINT_NAMES):
        v = NAME_TABLES[best].get(smpl)
        if v is not None and v in bare:
            idx[k] = bare[v]
    table = best
    if joint_map:
        table = f"{best}+user" if best_hits > 0 else "user"
        for smpl, b in joint_map.items():
            if smpl not in JOINT_NAMES:
                raise SolverInputError(
                    f"joint map key '{smpl}' is not an SMPL joint; valid: {', '.join(JOINT_NAMES)}"
                )
            if b is None or b == "":
                idx[JOINT_NAMES.index(smpl)] = -1
                continue
            j = clip.names.index(b) if b in clip.names else bare.get(b, -1)
            if j < 0:
                raise SolverInputError(
                    f"joint map value '{b}' (for {smpl}) is not a joint of the BVH; its joints: "
                    f"{', '.join(clip.names)}"
                )
            idx[JOINT_NAMES.index(smpl)] = j
    missing = [n for n in REQUIRED_JOINTS if idx[JOINT_NAMES.index(n)] < 0]
    if missing:
        raise SolverInputError(
            f"BVH joints unmapped for {', '.join(missing)} (best name table '{best}' matched "
            f'{max(best_hits, 0)}/24); pass a joint map JSON {{"{missing[0]}": "<BVH joint>"}}; '
            f"the BVH's joints: {', '.join(clip.names)}"
        )
    used = idx[idx >= 0]
    if used.size != np.unique(used).size:
        dup = [clip.names[j] for j in np.unique(used) if np.sum(used == j) > 1]
        raise SolverInputError(f"BVH joint(s) {', '.join(dup)} mapped to more than one SMPL joint")
    names = {JOINT_NAMES[k]: clip.names[int(idx[k])] for k in range(N_JOINTS) if idx[k] >= 0}
    return JointMapping(table=table, bvh_index=idx, names=names)


# ------------------------------------------------------------------------------------ rotations
def _unit(v: FloatArray) -> FloatArray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.asarray(v / np.where(n > 0.0, n, 1.0), dtype=np.float64)


def swing(a: npt.ArrayLike, b: npt.ArrayLike) -> FloatArray:
    """Smallest rotations taking unit directions ``a`` onto unit directions ``b``.

    Args:
        a: (..., 3) float, unit vectors.
        b: (..., 3) float, unit vectors.

    Returns:
        (..., 3, 3) float64 rotation matrices R with ``R a = b`` (a half turn about an axis ⊥ a where
        b = −a).
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=-1)
    c = np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)
    angle = np.arctan2(s, c)
    # Antiparallel: any axis ⊥ a.
    other = np.where(np.abs(a[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    perp = _unit(np.cross(a, other))
    axis = np.where((s > 1e-12)[..., None], axis / np.maximum(s, 1e-300)[..., None], perp)
    rv = axis * angle[..., None]
    flat = Rotation.from_rotvec(rv.reshape(-1, 3)).as_matrix()
    return np.asarray(flat, dtype=np.float64).reshape(*a.shape[:-1], 3, 3)


def _fit_rotation(u: FloatArray, v: FloatArray) -> FloatArray:
    """Rotation R minimising Σ |R u_k − v_k|² (Kabsch), for (K, 3) unit directions, K >= 2."""
    h = u.T @ v
    uu, _s, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ uu.T))
    return np.asarray(vt.T @ np.diag([1.0, 1.0, d]) @ uu.T, dtype=np.float64)


# ------------------------------------------------------------------------------------- retarget
#: Unit detection from the BVH rest skeleton's height (lowest to highest point, End Sites included):
#: (upper bound of the height in file units, metres per unit, unit name), tried in order.
UNIT_RANGES: tuple[tuple[float, float, str], ...] = (
    (4.0, 1.0, "m"),
    (10.0, 0.3048, "ft"),
    (45.0, CMU_UNIT_M, "CMU units"),
    (100.0, 0.0254, "in"),
    (400.0, 0.01, "cm"),
    (math.inf, 0.001, "mm"),
)


@dataclass(frozen=True)
class BvhRetarget:
    """A BVH clip retargeted onto an SMPL-24 skeleton.

    Attributes:
        motion: the Motion (pose (F, 24, 3) axis-angle, trans (F, 3) metres body space, fps).
        mapping: which BVH joint drives each SMPL joint.
        scale: metres per BVH unit used.
        unit: name of the detected unit ("m", "cm", "CMU units" …; "given" when ``scale`` was passed).
        R_body_from_bvh: (3, 3) float64, rotation from the file's axes to body space (Y up, facing +Z).
        root_scale: factor applied to the root path (our leg length / the BVH's, or as given).
        bvh_height_m: rest height of the BVH skeleton, lowest to highest point, metres.
        ground_shift_m: body-space y added to the root path by ``ground="feet"`` (0 for "origin").
    """

    motion: Motion
    mapping: JointMapping
    scale: float
    unit: str
    R_body_from_bvh: FloatArray
    root_scale: float
    bvh_height_m: float
    ground_shift_m: float


def _axes(rest: FloatArray, idx: IntArray) -> FloatArray:
    """Signed-permutation rotation taking the BVH rest skeleton's up/left/forward onto body +Y/+X/+Z."""

    def at(name: str) -> FloatArray:
        return np.asarray(rest[int(idx[JOINT_NAMES.index(name)])], dtype=np.float64)

    up = at("head") - 0.5 * (at("left_ankle") + at("right_ankle"))
    left = at("left_hip") - at("right_hip")
    if np.linalg.norm(left) < 1e-9 * max(1.0, float(np.linalg.norm(up))):
        left = at("left_shoulder") - at("right_shoulder")
    k = int(np.argmax(np.abs(up)))
    e_up = np.zeros(3)
    e_up[k] = np.sign(up[k]) or 1.0
    lt = np.abs(left)
    lt[k] = -1.0
    m = int(np.argmax(lt))
    if lt[m] <= 0.0:
        raise SolverInputError("cannot tell the BVH's left from its right: its left and right hips coincide")
    e_left = np.zeros(3)
    e_left[m] = np.sign(left[m])
    e_fwd = np.cross(e_left, e_up)
    return np.stack([e_left, e_up, e_fwd])  # rows: body X, Y, Z in file axes


def _children_table(parents: IntArray) -> dict[int, list[int]]:
    kids: dict[int, list[int]] = {}
    for j, p in enumerate(parents.tolist()):
        kids.setdefault(int(p), []).append(j)
    return kids


def retarget(
    clip: BvhClip,
    rest_joints: npt.ArrayLike,
    *,
    joint_map: dict[str, str | None] | None = None,
    scale: float | None = None,
    R_body_from_bvh: npt.ArrayLike | None = None,  # noqa: N803
    root_scale: float | None = None,
    ground: Literal["feet", "origin"] = "feet",
    fps: float | None = None,
) -> BvhRetarget:
    """Retarget a BVH clip onto our SMPL-24 skeleton.

    Args:
        clip: the parsed clip.
        rest_joints: (24, 3) float, metres, body space: the target skeleton's rest (T-pose) joints.
        joint_map: SMPL joint → BVH joint overrides (see :func:`map_joints`); None to auto-detect only.
        scale: metres per file unit; None detects the unit from the rest skeleton's height (see
            :data:`UNIT_RANGES`: CMU units ×0.056444, cm ×0.01 …).
        R_body_from_bvh: (3, 3) rotation from file axes to body space; None detects it from the rest skeleton
            (head above the ankles is up, left hip is +X).
        root_scale: factor on the root path (the BVH pelvis position in metres); None uses our leg length
            over the BVH's, so steps and pelvis height fit the target's legs.
        ground: "feet" lifts the root path so the lowest ankle/foot joint of the clip is at our rest foot
            height; "origin" keeps the BVH origin at the body-space origin.
        fps: resample to this rate (slerp); None keeps the clip's rate.

    Returns:
        BvhRetarget. ``motion.trans`` is SMPL's trans: FK puts the pelvis at ``rest_joints[0] + trans``, so
        ``trans = root_scale · scale · R_body_from_bvh · p_root(t) + (0, ground_shift, 0) − rest_joints[0]``.

    Raises:
        SolverInputError: bad rest joints, unmapped required joints, or a joint map that crosses chains.
    """
    rest_ours = np.asarray(rest_joints, dtype=np.float64)
    if rest_ours.shape != (N_JOINTS, 3) or not np.all(np.isfinite(rest_ours)):
        raise SolverInputError(f"rest joints must be a finite (24, 3) array, got shape {rest_ours.shape}")
    if ground not in ("feet", "origin"):
        raise SolverInputError(f"ground must be 'feet' or 'origin', got '{ground}'")
    mapping = map_joints(clip, joint_map)
    bidx = mapping.bvh_index
    rest_j, rest_e = rest_positions(clip)

    # Pseudo-joints for End Sites, so that chains can end in them.
    has_end = ~np.isnan(clip.end_sites[:, 0])
    rest_all = np.concatenate([rest_j, rest_e[has_end]])
    bparents = np.concatenate([clip.parents, np.nonzero(has_end)[0]])

    # Axes and units.
    c_mat = _axes(rest_j, bidx) if R_body_from_bvh is None else np.asarray(R_body_from_bvh, dtype=np.float64)
    if c_mat.shape != (3, 3) or not np.allclose(c_mat @ c_mat.T, np.eye(3), atol=1e-6):
        raise SolverInputError("R_body_from_bvh must be a 3x3 rotation matrix")
    s, unit, height_units = _unit_scale(rest_all @ c_mat[1], scale)
    rest_body = s * rest_all @ c_mat.T  # (Jb', 3) metres, body axes
    eps = 1e-6 * height_units * s

    align, pairs = _rest_alignment(clip, bidx, bparents, rest_body, rest_ours, eps)
    glob, pos_b = _posed_globals(clip, bidx, c_mat, s, has_end, align, pairs, eps)
    n_frames = clip.n_frames
    local = glob.copy()
    local[:, 1:] = np.swapaxes(glob[:, PARENTS[1:]], -1, -2) @ glob[:, 1:]
    pose = np.asarray(Rotation.from_matrix(local.reshape(-1, 3, 3)).as_rotvec(), dtype=np.float64)
    pose = pose.reshape(n_frames, N_JOINTS, 3)

    # Root path.
    rs = _root_scale(rest_ours, rest_body, bidx, root_scale)
    root_pos = rs * pos_b[:, int(bidx[0])]
    trans = root_pos - rest_ours[0]
    shift = 0.0
    if ground == "feet":
        feet = [JOINT_NAMES.index(n) for n in ("left_ankle", "right_ankle", "left_foot", "right_foot")]
        fk = forward_kinematics(PARENTS, rest_ours, pose, trans)
        shift = float(rest_ours[feet, 1].min() - fk.joints[:, feet, 1].min())
        trans[:, 1] += shift
    motion = Motion(pose=pose, trans=trans, fps=clip.fps)
    if fps is not None:
        motion = resample(motion, fps)
    return BvhRetarget(
        motion=motion,
        mapping=mapping,
        scale=s,
        unit=unit,
        R_body_from_bvh=c_mat,
        root_scale=rs,
        bvh_height_m=height_units * s,
        ground_shift_m=shift,
    )


def _unit_scale(heights: FloatArray, scale: float | None) -> tuple[float, str, float]:
    """(metres per unit, unit name, rest height in file units) of the rest points' heights (Jb',).

    Raises:
        SolverInputError: the rest skeleton is flat, or ``scale`` is not a positive number.
    """
    height_units = float(np.ptp(heights))
    if height_units <= 0.0:
        raise SolverInputError("the BVH rest skeleton has no height: all its joints are at one level")
    if scale is None:
        s, unit = next((m, u) for top, m, u in UNIT_RANGES if height_units < top)
    else:
        if not (scale > 0.0 and math.isfinite(scale)):
            raise SolverInputError(f"scale must be a positive number of metres per unit, got {scale}")
        s, unit = float(scale), "given"
    return s, unit, height_units


def _rest_alignment(
    clip: BvhClip,
    bidx: IntArray,
    bparents: IntArray,
    rest_body: FloatArray,
    rest_ours: FloatArray,
    eps: float,
) -> tuple[FloatArray, list[list[tuple[int, int, FloatArray]]]]:
    """The rest alignment R_align_j (our rest frame → the BVH rest frame) of each SMPL joint, parents first.

    Args:
        clip: the clip (its joint names, for messages).
        bidx: (24,) int64, the BVH joint of each SMPL joint, -1 where unmapped.
        bparents: (Jb',) int64, the parent of each BVH point: the joints, then one pseudo-joint per End Site.
        rest_body: (Jb', 3) float64, metres, body axes: the BVH rest points.
        rest_ours: (24, 3) float64, metres, body space: our rest joints.
        eps: metres; two BVH points nearer than this coincide.

    Returns:
        (24, 3, 3) float64 alignments; and per SMPL joint, the one (SMPL child, BVH point, our rest unit
        direction to it) its per-frame swing aims at, or an empty list (not a single-child chain).

    Raises:
        SolverInputError: a joint map that crosses chains.
    """
    kids = _children_table(bparents)
    # Subtree sizes, to follow the main branch through coincident joints.
    size = np.ones(len(bparents), dtype=np.int64)
    for j in range(len(bparents) - 1, 0, -1):
        if bparents[j] >= 0:
            size[bparents[j]] += size[j]

    def is_below(a: int, b: int) -> bool:
        while b >= 0:
            if b == a:
                return True
            b = int(bparents[b])
        return False

    def effective(bj: int, bc: int) -> int:
        """The point that gives the direction bj → bc: bc, or the first point below it not at bj."""
        node = bc
        while np.linalg.norm(rest_body[node] - rest_body[bj]) < eps:
            ch = kids.get(node, [])
            if not ch:
                return -1
            node = max(ch, key=lambda k: int(size[k]))
        return node

    # For each SMPL joint: its nearest mapped SMPL descendants (through unmapped ones).
    sk_kids = _children_table(PARENTS)

    def targets(j: int) -> list[int]:
        out: list[int] = []
        for c in sk_kids.get(j, []):
            out += [c] if bidx[c] >= 0 else targets(c)
        return out

    align = np.broadcast_to(np.eye(3), (N_JOINTS, 3, 3)).copy()
    pairs: list[list[tuple[int, int, FloatArray]]] = [[] for _ in range(N_JOINTS)]  # (target, bvh point, u)
    for j in range(N_JOINTS):
        bj = int(bidx[j])
        parent_align = align[PARENTS[j]] if j > 0 else np.eye(3)
        if bj < 0:
            align[j] = parent_align
            continue
        us, vs = [], []
        for c in targets(j):
            bc = int(bidx[c])
            if not is_below(bj, bc):
                raise SolverInputError(
                    f"joint map: '{clip.names[bc]}' ({JOINT_NAMES[c]}) is not below '{clip.names[bj]}' "
                    f"({JOINT_NAMES[j]}) in the BVH hierarchy"
                )
            e = effective(bj, bc)
            u = rest_ours[c] - rest_ours[j]
            if e < 0 or np.linalg.norm(u) < 1e-9:
                continue
            us.append(_unit(u))
            vs.append(_unit(rest_body[e] - rest_body[bj]))
            pairs[j].append((c, e, us[-1]))
        if len(us) >= 2 and np.linalg.matrix_rank(np.stack(us), tol=1e-6) >= 2:
            align[j] = _fit_rotation(np.stack(us), np.stack(vs))
        elif us:
            align[j] = swing(parent_align @ us[0], vs[0]) @ parent_align
        else:
            align[j] = parent_align
        if len(pairs[j]) != 1:
            pairs[j] = []  # the per-frame swing is for single-child chains only
    return align, pairs


def _posed_globals(
    clip: BvhClip,
    bidx: IntArray,
    c_mat: FloatArray,
    s: float,
    has_end: BoolArray,
    align: FloatArray,
    pairs: list[list[tuple[int, int, FloatArray]]],
    eps: float,
) -> tuple[FloatArray, FloatArray]:
    """Per frame: BVH globals in body axes, then ours (see :func:`_rest_alignment` for ``align``, ``pairs``).

    Args:
        clip: the clip.
        bidx: (24,) int64, the BVH joint of each SMPL joint, -1 where unmapped.
        c_mat: (3, 3) float64, R_body_from_bvh.
        s: metres per file unit.
        has_end: (J,) bool, the BVH joints with an End Site.
        align: (24, 3, 3) float64, the rest alignments.
        pairs: per SMPL joint, the (SMPL child, BVH point, our rest unit direction) of its swing, or [].
        eps: metres; a posed bone shorter than this gets no swing.

    Returns:
        (F, 24, 3, 3) float64 global rotations of our joints, body axes; and (F, J, 3) float64 BVH joint
        positions, metres, body axes.
    """
    pose_b = bvh_forward_kinematics(clip)
    rot_b = c_mat @ pose_b.rotations @ c_mat.T  # C G Cᵀ
    pos_b = s * pose_b.positions @ c_mat.T
    ends_b = s * pose_b.end_positions[:, has_end] @ c_mat.T
    pos_all = np.concatenate([pos_b, ends_b], axis=1)
    glob = np.empty((clip.n_frames, N_JOINTS, 3, 3))
    for j in range(N_JOINTS):
        bj = int(bidx[j])
        if bj < 0:
            glob[:, j] = glob[:, PARENTS[j]] if j > 0 else np.eye(3)
            continue
        g = rot_b[:, bj] @ align[j]
        if pairs[j]:
            _c, e, u = pairs[j][0]
            v = pos_all[:, e] - pos_all[:, bj]
            ok = np.linalg.norm(v, axis=-1) > eps
            if np.any(ok):
                fix = swing(_unit(g[ok] @ u), _unit(v[ok]))
                g[ok] = fix @ g[ok]
        glob[:, j] = g
    return glob, pos_b


def _root_scale(
    rest_ours: FloatArray, rest_body: FloatArray, bidx: IntArray, root_scale: float | None
) -> float:
    """The factor on the root path: ``root_scale``, or our leg length over the BVH's (rest, metres).

    Raises:
        SolverInputError: ``root_scale`` is not a positive number.
    """
    if root_scale is not None:
        if not (root_scale > 0.0 and math.isfinite(root_scale)):
            raise SolverInputError(f"root scale must be a positive number, got {root_scale}")
        return float(root_scale)

    def leg(pts: FloatArray, hip: int, knee: int, ankle: int) -> float:
        return float(np.linalg.norm(pts[knee] - pts[hip]) + np.linalg.norm(pts[ankle] - pts[knee]))

    ours, theirs = 0.0, 0.0
    for side in ("left", "right"):
        h, k, a = (JOINT_NAMES.index(f"{side}_{n}") for n in ("hip", "knee", "ankle"))
        ours += leg(rest_ours, h, k, a)
        theirs += leg(rest_body, int(bidx[h]), int(bidx[k]), int(bidx[a]))
    return ours / theirs if theirs > 0.0 else 1.0


def resample(motion: Motion, fps: float) -> Motion:
    """Resample a motion to another frame rate: slerp per joint, linear root translation.

    The first frame is kept; the last new frame is the last one at or before the clip's end.

    Args:
        motion: the Motion.
        fps: target frames per second (> 0).

    Returns:
        Motion at ``fps``.
    """
    if not (0.0 < fps <= MAX_RESAMPLE_FPS):  # NaN fails too
        raise SolverInputError(
            f"target rate {fps:g} fps: use a rate above 0 and at most {MAX_RESAMPLE_FPS:g} fps (e.g. 30)"
        )
    n = motion.n_frames
    if n < 2 or abs(fps - motion.fps) < 1e-9:
        return Motion(pose=motion.pose.copy(), trans=motion.trans.copy(), fps=float(fps))
    duration = (n - 1) / motion.fps
    t = np.arange(math.floor(duration * fps * (1.0 + 1e-6)) + 1) / fps * motion.fps  # in source frames
    i0 = np.minimum(np.floor(t).astype(np.int64), n - 2)
    w = (t - i0)[:, None]
    trans = (1.0 - w) * motion.trans[i0] + w * motion.trans[i0 + 1]
    q = np.asarray(Rotation.from_rotvec(motion.pose.reshape(-1, 3)).as_quat(), dtype=np.float64)
    q = q.reshape(n, N_JOINTS, 4)
    q0, q1 = q[i0], q[i0 + 1]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0.0, -q1, q1)
    dot = np.abs(dot)
    omega = np.arccos(np.clip(dot, -1.0, 1.0))
    so = np.sin(omega)
    ww = np.broadcast_to(w[:, None, :], dot.shape)
    small = so < 1e-9
    a = np.where(small, 1.0 - ww, np.sin((1.0 - ww) * omega) / np.where(small, 1.0, so))
    b = np.where(small, ww, np.sin(ww * omega) / np.where(small, 1.0, so))
    qi = a * q0 + b * q1
    pose = np.asarray(Rotation.from_quat(qi.reshape(-1, 4)).as_rotvec(), dtype=np.float64)
    return Motion(pose=pose.reshape(len(t), N_JOINTS, 3), trans=trans, fps=float(fps))


def load_motion(
    path: str | Path,
    rest_joints: npt.ArrayLike,
    *,
    joint_map: dict[str, str | None] | str | Path | None = None,
    fps: float | None = None,
    scale: float | None = None,
) -> BvhRetarget:
    """Read a BVH file and retarget it (the import path of the add-on and the batch command).

    Args:
        path: the .bvh file.
        rest_joints: (24, 3) float, metres, body space, the target's rest joints.
        joint_map: a dict, JSON text, or a JSON file path (see :func:`parse_joint_map`); None to auto-detect.
        fps: resample to this rate; None keeps the file's.
        scale: metres per file unit; None detects it.

    Returns:
        BvhRetarget with ``ground="feet"`` and the leg-length root scale.
    """
    jm = joint_map if joint_map is None or isinstance(joint_map, dict) else parse_joint_map(joint_map)
    return retarget(read_bvh(path), rest_joints, joint_map=jm, fps=fps, scale=scale)
