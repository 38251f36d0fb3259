"""BVH motion capture: parse, forward kinematics, and retargeting onto the SMPL-24 skeleton.

No bpy. Conventions:

- A BVH file is read as is: its own axes (often Y up, but not always), its own units (CMU units,
  centimetres, metres …) and its rest pose (all rotation channels zero; the OFFSETs; often not a T-pose).
- Rotation channels are intrinsic Euler angles in degrees, composed in the order listed:
  ``CHANNELS 3 Zrotation Xrotation Yrotation`` means ``R_parent_from_joint = Rz · Rx · Ry``.
- Position channels, where a joint has them (the root, usually), hold the joint's full translation in its
  parent's frame and replace its OFFSET, as Blender's BVH importer and exporter read and write them.
- The output of :func:`retarget` is body space (metres, Y up, facing +Z, left +X) and SMPL axis-angle per
  joint in its parent's frame, as everywhere in doasido (θ = 0 is the T-pose).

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

from ..body.kinematics import FloatArray, forward_kinematics
from ..body.poses import Motion
from ..body.skeleton import JOINT_NAMES, N_JOINTS, PARENTS
from ..errors import SolverInputError

IntArray = npt.NDArray[np.int64]

#: CMU units to metres (2.54 / 45, the CMU FAQ: the thigh of subject 131 is 7.29 units = 0.41 m).
CMU_UNIT_M = 2.54 / 45.0
#: Highest rate a motion may be resampled to: beyond it only memory grows (480 fps: 4x mocap at 120).
MAX_RESAMPLE_FPS = 480.0

_POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
_ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
_ALL_CHANNELS = _POSITION_CHANNELS + _ROTATION_CHANNELS


class BvhFormatError(SolverInputError):
    """A BVH file is truncated, malformed, or its numbers do not match its channel layout."""


@dataclass(frozen=True)
class BvhClip:
    """A parsed BVH file, in the file's own axes and units.

    Attributes:
        names: J joint names, in file order (each parent before its children).
        parents: (J,) int64, parent index per joint, -1 for the root(s).
        offsets: (J, 3) float64, file units, each joint's rest position in its parent's frame.
        channels: per joint, its channel names in file order, e.g. ("Zrotation", "Xrotation", "Yrotation").
        channel_start: (J,) int64, column of each joint's first channel in ``values``.
        values: (F, C) float64, per-frame channel values (positions in file units, angles in degrees).
        frame_time: seconds per frame.
        end_sites: (J, 3) float64, file units, End Site offset of each joint in its frame; NaN where the joint
            has none.
    """

    names: tuple[str, ...]
    parents: IntArray
    offsets: FloatArray
    channels: tuple[tuple[str, ...], ...]
    channel_start: IntArray
    values: FloatArray
    frame_time: float
    end_sites: FloatArray

    @property
    def n_frames(self) -> int:
        """Number of frames F."""
        return int(self.values.shape[0])

    @property
    def n_joints(self) -> int:
        """Number of joints J (End Sites not counted)."""
        return len(self.names)

    @property
    def fps(self) -> float:
        """Frames per second, ``1 / frame_time``, snapped to a whole number within 0.01 %.

        Files round Frame Time (CMU: .0083333 for 120 fps, Blender: 0.033333 for 30 fps).
        """
        rate = 1.0 / self.frame_time
        whole = round(rate)
        return float(whole) if whole > 0 and abs(rate - whole) <= 1e-4 * rate else rate

    def index(self, name: str) -> int:
        """Index of a joint by name.

        Raises:
            SolverInputError: no such joint; the message lists the joints of the file.
        """
        try:
            return self.names.index(name)
        except ValueError:
            raise SolverInputError(
                f"BVH has no joint '{name}'; its joints: {', '.join(self.names)}"
            ) from None


# ------------------------------------------------------------------------------------------ parse
def _fail(source: str, line: int, what: str) -> BvhFormatError:
    return BvhFormatError(f"{source}, line {line}: {what}")


def parse_bvh(text: str, *, source: str = "BVH") -> BvhClip:
    """Parse BVH text (HIERARCHY with ROOT/JOINT/End Site, OFFSET, CHANNELS; MOTION with Frames, Frame Time).

    Args:
        text: the whole file.
        source: name used in error messages (the file name).

    Returns:
        BvhClip.

    Raises:
        BvhFormatError: truncated or malformed text; the message names the line and what was expected.
    """
    lines = text.splitlines()
    names: list[str] = []
    parents: list[int] = []
    offsets: list[tuple[float, float, float]] = []
    channels: list[tuple[str, ...]] = []
    ends: dict[int, tuple[float, float, float]] = {}
    stack: list[int] = []  # joint index per open brace; -2 for an End Site block
    pending: int | None = None  # joint (or -2) whose "{" comes next
    i = 0
    seen_hierarchy = False
    motion_line = -1
    while i < len(lines):
        toks = lines[i].split()
        i += 1
        if not toks:
            continue
        key = toks[0]
        if not seen_hierarchy:
            if key != "HIERARCHY":
                raise _fail(source, i, f"expected HIERARCHY, found '{key[:30]}' (is this a BVH file?)")
            seen_hierarchy = True
            continue
        if key in ("ROOT", "JOINT"):
            rest = [t for t in toks[1:] if t != "{"]
            if not rest:
                raise _fail(source, i, f"{key} without a name")
            if key == "JOINT" and not stack:
                raise _fail(source, i, "JOINT outside any ROOT block")
            if stack and stack[-1] < 0:
                raise _fail(source, i, f"{key} inside an End Site block")
            name = " ".join(rest)
            parents.append(stack[-1] if stack else -1)
            names.append(name)
            offsets.append((math.nan, math.nan, math.nan))
            channels.append(())
            pending = len(names) - 1
            if "{" in toks:
                stack.append(pending)
                pending = None
        elif key == "End":
            if not stack or stack[-1] < 0:
                raise _fail(source, i, "End Site outside a joint")
            pending = -2 - stack[-1]  # encodes the owning joint
            if "{" in toks:
                stack.append(pending)
                pending = None
        elif key == "{":
            if pending is None:
                raise _fail(source, i, "'{' without a ROOT, JOINT or End Site before it")
            stack.append(pending)
            pending = None
        elif key == "}":
            if not stack:
                raise _fail(source, i, "unbalanced '}'")
            stack.pop()
        elif key == "OFFSET":
            if not stack:
                raise _fail(source, i, "OFFSET outside a joint")
            try:
                xyz = tuple(float(t) for t in toks[1:4])
            except ValueError:
                raise _fail(source, i, f"OFFSET needs 3 numbers, got '{' '.join(toks[1:])}'") from None
            if len(xyz) != 3 or len(toks) != 4:
                raise _fail(source, i, f"OFFSET needs 3 numbers, got {len(toks) - 1}")
            if stack[-1] >= 0:
                offsets[stack[-1]] = (xyz[0], xyz[1], xyz[2])
            else:
                ends[-2 - stack[-1]] = (xyz[0], xyz[1], xyz[2])
        elif key == "CHANNELS":
            if not stack or stack[-1] < 0:
                raise _fail(source, i, "CHANNELS outside a joint")
            try:
                n = int(toks[1])
            except (IndexError, ValueError):
                raise _fail(source, i, "CHANNELS needs a count, then the channel names") from None
            chans = tuple(toks[2:])
            if len(chans) != n:
                raise _fail(
                    source, i, f"CHANNELS says {n} channels but names {len(chans)}: {' '.join(chans)}"
                )
            bad = [c for c in chans if c not in _ALL_CHANNELS]
            if bad or len(set(chans)) != len(chans):
                raise _fail(
                    source,
                    i,
                    f"bad channel names {' '.join(chans)}; valid: {', '.join(_ALL_CHANNELS)}, once each",
                )
            channels[stack[-1]] = chans
        elif key == "MOTION":
            if stack or pending is not None:
                raise _fail(
                    source, i, "MOTION before the HIERARCHY's braces are closed (truncated hierarchy?)"
                )
            motion_line = i
            break
        else:
            raise _fail(source, i, f"unexpected '{key[:30]}' in the HIERARCHY")
    if not seen_hierarchy:
        raise BvhFormatError(f"{source}: empty file (expected HIERARCHY)")
    if motion_line < 0:
        raise BvhFormatError(f"{source}: truncated: no MOTION section after the HIERARCHY")
    if not names:
        raise BvhFormatError(f"{source}: the HIERARCHY has no ROOT joint")
    for j, off in enumerate(offsets):
        if math.isnan(off[0]):
            raise BvhFormatError(f"{source}: joint '{names[j]}' has no OFFSET")

    def header(label: str) -> str:
        nonlocal i
        while i < len(lines) and not lines[i].strip():
            i += 1
        if i >= len(lines) or not lines[i].strip().startswith(label):
            found = lines[i].strip()[:30] if i < len(lines) else "end of file"
            raise _fail(source, i + 1, f"expected '{label}', found '{found}' (truncated?)")
        value = lines[i].strip()[len(label) :].strip()
        i += 1
        return value

    try:
        n_frames = int(header("Frames:"))
    except ValueError:
        raise _fail(source, i, "Frames: needs a whole number") from None
    try:
        frame_time = float(header("Frame Time:"))
    except ValueError:
        raise _fail(source, i, "Frame Time: needs a number of seconds") from None
    if n_frames < 1:
        raise _fail(source, i - 1, f"the clip has {n_frames} frames; need at least 1")
    if not (frame_time > 0.0 and math.isfinite(frame_time)):
        raise _fail(source, i, f"Frame Time must be positive seconds, got {frame_time}")
    starts = np.cumsum([0] + [len(c) for c in channels])
    n_ch = int(starts[-1])
    rows = [ln.split() for ln in lines[i:] if ln.strip()]
    if len(rows) < n_frames:
        raise BvhFormatError(f"{source}: truncated: Frames: {n_frames} but only {len(rows)} frame lines")
    if len(rows) > n_frames:
        raise BvhFormatError(f"{source}: Frames: {n_frames} but {len(rows)} frame lines follow")
    for k, r in enumerate(rows):
        if len(r) != n_ch:
            raise _fail(
                source,
                i + 1 + k,
                f"frame {k} has {len(r)} values but the CHANNELS of the HIERARCHY add up to {n_ch}",
            )
    try:
        values = np.array(rows, dtype=np.float64).reshape(n_frames, n_ch)
    except ValueError:
        raise BvhFormatError(f"{source}: a frame line holds something that is not a number") from None
    if not np.all(np.isfinite(values)):
        raise BvhFormatError(f"{source}: the MOTION data holds NaN or inf")
    end_sites = np.full((len(names), 3), np.nan)
    for j, e in ends.items():
        end_sites[j] = e
    return BvhClip(
        names=tuple(names),
        parents=np.asarray(parents, dtype=np.int64),
        offsets=np.asarray(offsets, dtype=np.float64),
        channels=tuple(channels),
        channel_start=np.asarray(starts[:-1], dtype=np.int64),
        values=values,
        frame_time=float(frame_time),
        end_sites=end_sites,
    )


def read_bvh(path: str | Path) -> BvhClip:
    """Read and parse a BVH file.

    Raises:
        BvhFormatError: the file is missing, unreadable or malformed.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except OSError as err:
        raise BvhFormatError(f"cannot read BVH file {p}: {err.strerror or err}") from None
    return parse_bvh(text, source=p.name)


def format_bvh(clip: BvhClip, *, precision: int = 6) -> str:
    """Write a clip back as BVH text (tabs, one frame per line).

    Args:
        clip: the clip.
        precision: decimals of every number.

    Returns:
        the BVH text.
    """
    out = ["HIERARCHY"]
    children: dict[int, list[int]] = {}
    for j, p in enumerate(clip.parents.tolist()):
        children.setdefault(p, []).append(j)
    f = f"{{:.{precision}f}}"
    written: list[int] = []  # joints in file (depth-first) order: the frame columns follow it

    def node(j: int, depth: int) -> None:
        ind = "\t" * depth
        written.append(j)
        out.append(f"{ind}{'ROOT' if clip.parents[j] < 0 else 'JOINT'} {clip.names[j]}")
        out.append(f"{ind}{{")
        out.append(f"{ind}\tOFFSET " + " ".join(f.format(x) for x in clip.offsets[j]))
        out.append(f"{ind}\tCHANNELS {len(clip.channels[j])} {' '.join(clip.channels[j])}".rstrip())
        for c in children.get(j, []):
            node(c, depth + 1)
        if not np.isnan(clip.end_sites[j, 0]):
            out.extend([f"{ind}\tEnd Site", f"{ind}\t{{"])
            out.append(f"{ind}\t\tOFFSET " + " ".join(f.format(x) for x in clip.end_sites[j]))
            out.append(f"{ind}\t}}")
        out.append(f"{ind}}}")

    for r in children.get(-1, []):
        node(r, 0)
    cols = [np.arange(clip.channel_start[j], clip.channel_start[j] + len(clip.channels[j])) for j in written]
    values = clip.values[:, np.concatenate(cols)] if cols else clip.values
    out += ["MOTION", f"Frames: {clip.n_frames}", f"Frame Time: {clip.frame_time:.9f}"]
    out += [" ".join(f.format(x) for x in row) for row in values]
    return "\n".join(out) + "\n"


# -------------------------------------------------------------------------------------------- FK
@dataclass(frozen=True)
class BvhPose:
    """Posed BVH joints, in the file's axes and units.

    Attributes:
        rotations: (F, J, 3, 3) float64, file-from-joint rotation of each joint frame.
        positions: (F, J, 3) float64, file units and axes, each joint's position.
        end_positions: (F, J, 3) float64, position of each joint's End Site; NaN where it has none.
    """

    rotations: FloatArray
    positions: FloatArray
    end_positions: FloatArray


def _local_rotations(clip: BvhClip, values: FloatArray) -> FloatArray:
    n_frames = values.shape[0]
    out = np.broadcast_to(np.eye(3), (n_frames, clip.n_joints, 3, 3)).copy()
    for j, chans in enumerate(clip.channels):
        rot = [(c[0], int(clip.channel_start[j]) + k) for k, c in enumerate(chans) if c in _ROTATION_CHANNELS]
        if not rot:
            continue
        seq = "".join(a for a, _ in rot)
        cols = [k for _, k in rot]
        out[:, j] = Rotation.from_euler(seq, values[:, cols], degrees=True).as_matrix()
    return out


def _local_translations(clip: BvhClip, values: FloatArray) -> FloatArray:
    n_frames = values.shape[0]
    out = np.broadcast_to(clip.offsets, (n_frames, clip.n_joints, 3)).copy()
    for j, chans in enumerate(clip.channels):
        for k, c in enumerate(chans):
            if c in _POSITION_CHANNELS:  # positions replace the OFFSET (Blender's reading)
                out[:, j, _POSITION_CHANNELS.index(c)] = values[:, int(clip.channel_start[j]) + k]
    return out


def bvh_forward_kinematics(clip: BvhClip, frames: npt.ArrayLike | None = None) -> BvhPose:
    """Pose the BVH skeleton from its channels.

    Args:
        clip: the clip.
        frames: (F,) int frame indices (0-based); None for every frame.

    Returns:
        BvhPose in the file's axes and units.
    """
    values = clip.values if frames is None else clip.values[np.asarray(frames, dtype=np.int64)]
    local = _local_rotations(clip, values)
    trans = _local_translations(clip, values)
    rot = np.empty_like(local)
    pos = np.empty(trans.shape)
    for j in range(clip.n_joints):
        p = int(clip.parents[j])
        if p < 0:
            rot[:, j] = local[:, j]
            pos[:, j] = trans[:, j]
        else:
            rot[:, j] = rot[:, p] @ local[:, j]
            pos[:, j] = pos[:, p] + (rot[:, p] @ trans[:, j, :, None])[..., 0]
    ends = pos + (rot @ np.nan_to_num(clip.end_sites)[None, :, :, None])[..., 0]
    ends[:, np.isnan(clip.end_sites[:, 0])] = np.nan
    return BvhPose(rotations=rot, positions=pos, end_positions=ends)


def rest_positions(clip: BvhClip) -> tuple[FloatArray, FloatArray]:
    """Rest pose (every channel zero, OFFSETs) joint and End Site positions.

    Returns:
        ((J, 3) joints, (J, 3) End Sites with NaN where a joint has none), file units and axes.
    """
    pos = np.zeros((clip.n_joints, 3))
    for j in range(clip.n_joints):
        p = int(clip.parents[j])
        pos[j] = clip.offsets[j] + (pos[p] if p >= 0 else 0.0)
    return pos, pos + clip.end_sites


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


#: Built-in BVH naming schemes: SMPL joint name → BVH joint name (namespace prefixes such as ``mixamorig:``
#: are ignored when matching). The table that maps the most SMPL joints of a file is used.
NAME_TABLES: dict[str, dict[str, str]] = {
    # CMU, cgspeed's MotionBuilder-friendly conversion (rig.cmu_mb); LHipJoint and Neck1 stay unmapped.
    "cmu_motionbuilder": _sided(
        {
            "pelvis": "Hips",
            "{s}_hip": "{S}UpLeg",
            "{s}_knee": "{S}Leg",
            "{s}_ankle": "{S}Foot",
            "{s}_foot": "{S}ToeBase",
            "spine1": "LowerBack",
            "spine2": "Spine",
            "spine3": "Spine1",
            "neck": "Neck",
            "head": "Head",
            "{s}_collar": "{S}Shoulder",
            "{s}_shoulder": "{S}Arm",
            "{s}_elbow": "{S}ForeArm",
            "{s}_wrist": "{S}Hand",
            "{s}_hand": "{S}HandFinger1",
        }
    ),
    # CMU, cgspeed's 3ds-Max-friendly conversion (e.g. 131_01); LHipJoint, Neck and lhand stay unmapped.
    "cmu_3dsmax": _sided(
        {
            "pelvis": "Hips",
            "{s}_hip": "{S}Hip",
            "{s}_knee": "{S}Knee",
            "{s}_ankle": "{S}Ankle",
            "{s}_foot": "{S}Toe",
            "spine1": "lowerback",
            "spine2": "Chest",
            "spine3": "Chest2",
            "neck": "lowerneck",
            "head": "Head",
            "{s}_collar": "{S}Collar",
            "{s}_shoulder": "{S}Shoulder",
            "{s}_elbow": "{S}Elbow",
            "{s}_wrist": "{S}Wrist",
            "{s}_hand": "{c}Fingers",
        }
    ),
    # Mixamo (``mixamorig:`` prefix) and other Maya HumanIK-style rigs.
    "mixamo": _sided(
        {
            "pelvis": "Hips",
            "{s}_hip": "{S}UpLeg",
            "{s}_knee": "{S}Leg",
            "{s}_ankle": "{S}Foot",
            "{s}_foot": "{S}ToeBase",
            "spine1": "Spine",
            "spine2": "Spine1",
            "spine3": "Spine2",
            "neck": "Neck",
            "head": "Head",
            "{s}_collar": "{S}Shoulder",
            "{s}_shoulder": "{S}Arm",
            "{s}_elbow": "{S}ForeArm",
            "{s}_wrist": "{S}Hand",
            "{s}_hand": "{S}HandMiddle1",
        }
    ),
    # The common Biovision-style names.
    "common": _sided(
        {
            "pelvis": "Hips",
            "{s}_hip": "{S}Hip",
            "{s}_knee": "{S}Knee",
            "{s}_ankle": "{S}Ankle",
            "{s}_foot": "{S}Toe",
            "spine1": "Chest",
            "spine2": "Chest2",
            "spine3": "Chest3",
            "neck": "Neck",
            "head": "Head",
            "{s}_collar": "{S}Collar",
            "{s}_shoulder": "{S}Shoulder",
            "{s}_elbow": "{S}Elbow",
            "{s}_wrist": "{S}Wrist",
            "{s}_hand": "{S}Fingers",
        }
    ),
    # SMPL's own names (e.g. a BVH written from an SMPL skeleton).
    "smpl": {n: n for n in JOINT_NAMES},
}

#: SMPL joints a BVH must map; the others (spine, neck, collars, feet, hands) default to their parent.
REQUIRED_JOINTS: tuple[str, ...] = (
    "pelvis",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
)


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
    end_of = np.full(clip.n_joints, -1, dtype=np.int64)
    end_of[has_end] = clip.n_joints + np.arange(int(has_end.sum()))
    rest_all = np.concatenate([rest_j, rest_e[has_end]])
    bparents = np.concatenate([clip.parents, np.nonzero(has_end)[0]])
    kids = _children_table(bparents)

    # Axes and units.
    c_mat = _axes(rest_j, bidx) if R_body_from_bvh is None else np.asarray(R_body_from_bvh, dtype=np.float64)
    if c_mat.shape != (3, 3) or not np.allclose(c_mat @ c_mat.T, np.eye(3), atol=1e-6):
        raise SolverInputError("R_body_from_bvh must be a 3x3 rotation matrix")
    heights = rest_all @ c_mat[1]
    height_units = float(np.ptp(heights))
    if height_units <= 0.0:
        raise SolverInputError("the BVH rest skeleton has no height: all its joints are at one level")
    if scale is None:
        s, unit = next((m, u) for top, m, u in UNIT_RANGES if height_units < top)
    else:
        if not (scale > 0.0 and math.isfinite(scale)):
            raise SolverInputError(f"scale must be a positive number of metres per unit, got {scale}")
        s, unit = float(scale), "given"
    rest_body = s * rest_all @ c_mat.T  # (Jb', 3) metres, body axes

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

    eps = 1e-6 * height_units * s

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

    # Rest alignment R_align_j (our rest frame → the BVH rest frame), parents first.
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

    # Per frame: BVH globals in body axes, then ours.
    pose_b = bvh_forward_kinematics(clip)
    rot_b = c_mat @ pose_b.rotations @ c_mat.T  # C G Cᵀ
    pos_b = s * pose_b.positions @ c_mat.T
    ends_b = s * pose_b.end_positions[:, has_end] @ c_mat.T
    pos_all = np.concatenate([pos_b, ends_b], axis=1)
    n_frames = clip.n_frames
    glob = np.empty((n_frames, N_JOINTS, 3, 3))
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
    local = glob.copy()
    local[:, 1:] = np.swapaxes(glob[:, PARENTS[1:]], -1, -2) @ glob[:, 1:]
    pose = np.asarray(Rotation.from_matrix(local.reshape(-1, 3, 3)).as_rotvec(), dtype=np.float64)
    pose = pose.reshape(n_frames, N_JOINTS, 3)

    # Root path.
    if root_scale is None:

        def leg(pts: FloatArray, hip: int, knee: int, ankle: int) -> float:
            return float(np.linalg.norm(pts[knee] - pts[hip]) + np.linalg.norm(pts[ankle] - pts[knee]))

        ours, theirs = 0.0, 0.0
        for side in ("left", "right"):
            h, k, a = (JOINT_NAMES.index(f"{side}_{n}") for n in ("hip", "knee", "ankle"))
            ours += leg(rest_ours, h, k, a)
            theirs += leg(rest_body, int(bidx[h]), int(bidx[k]), int(bidx[a]))
        rs = ours / theirs if theirs > 0.0 else 1.0
    else:
        if not (root_scale > 0.0 and math.isfinite(root_scale)):
            raise SolverInputError(f"root scale must be a positive number, got {root_scale}")
        rs = float(root_scale)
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
