"""BVH motion capture files: parse, write back, and forward kinematics in the file's own axes and units.

No bpy. Conventions:

- A BVH file is read as is: its own axes (often Y up, but not always), its own units (CMU units,
  centimetres, metres …) and its rest pose (all rotation channels zero; the OFFSETs; often not a T-pose).
- Rotation channels are intrinsic Euler angles in degrees, composed in the order listed:
  ``CHANNELS 3 Zrotation Xrotation Yrotation`` means ``R_parent_from_joint = Rz · Rx · Ry``.
- Position channels, where a joint has them (the root, usually), hold the joint's full translation in its
  parent's frame and replace its OFFSET, as Blender's BVH importer and exporter read and write them.

Retargeting a clip onto our SMPL-24 skeleton is :mod:`solvers.io.bvh_retarget`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from ..arrays import FloatArray, IntArray
from ..errors import SolverInputError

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
    h, i = _parse_hierarchy(lines, source)
    n_frames, frame_time, i = _motion_header(lines, i, source)
    starts = np.cumsum([0] + [len(c) for c in h.channels])
    values = _motion_values(lines, i, source, n_frames, int(starts[-1]))
    end_sites = np.full((len(h.names), 3), np.nan)
    for j, e in h.ends.items():
        end_sites[j] = e
    return BvhClip(
        names=tuple(h.names),
        parents=np.asarray(h.parents, dtype=np.int64),
        offsets=np.asarray(h.offsets, dtype=np.float64),
        channels=tuple(h.channels),
        channel_start=np.asarray(starts[:-1], dtype=np.int64),
        values=values,
        frame_time=float(frame_time),
        end_sites=end_sites,
    )


@dataclass
class _Hierarchy:
    """The joints of a BVH HIERARCHY as read, in file order (see :class:`BvhClip`)."""

    names: list[str] = field(default_factory=list)
    parents: list[int] = field(default_factory=list)
    offsets: list[tuple[float, float, float]] = field(default_factory=list)
    channels: list[tuple[str, ...]] = field(default_factory=list)
    ends: dict[int, tuple[float, float, float]] = field(default_factory=dict)  # End Site offset per joint


def _parse_hierarchy(lines: list[str], source: str) -> tuple[_Hierarchy, int]:
    """The HIERARCHY section, and the index of the line after MOTION.

    Raises:
        BvhFormatError: a malformed or truncated hierarchy, or no MOTION after it.
    """
    h = _Hierarchy()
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
            h.parents.append(stack[-1] if stack else -1)
            h.names.append(" ".join(rest))
            h.offsets.append((math.nan, math.nan, math.nan))
            h.channels.append(())
            pending = len(h.names) - 1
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
            xyz = _offset(toks, source, i)
            if stack[-1] >= 0:
                h.offsets[stack[-1]] = xyz
            else:
                h.ends[-2 - stack[-1]] = xyz
        elif key == "CHANNELS":
            if not stack or stack[-1] < 0:
                raise _fail(source, i, "CHANNELS outside a joint")
            h.channels[stack[-1]] = _channel_names(toks, source, i)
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
    if not h.names:
        raise BvhFormatError(f"{source}: the HIERARCHY has no ROOT joint")
    for j, off in enumerate(h.offsets):
        if math.isnan(off[0]):
            raise BvhFormatError(f"{source}: joint '{h.names[j]}' has no OFFSET")
    return h, i


def _offset(toks: list[str], source: str, i: int) -> tuple[float, float, float]:
    """The three numbers of the OFFSET line ``i`` (1-based), split into ``toks``."""
    try:
        xyz = tuple(float(t) for t in toks[1:4])
    except ValueError:
        raise _fail(source, i, f"OFFSET needs 3 numbers, got '{' '.join(toks[1:])}'") from None
    if len(xyz) != 3 or len(toks) != 4:
        raise _fail(source, i, f"OFFSET needs 3 numbers, got {len(toks) - 1}")
    return (xyz[0], xyz[1], xyz[2])


def _channel_names(toks: list[str], source: str, i: int) -> tuple[str, ...]:
    """The channel names of the CHANNELS line ``i`` (1-based), split into ``toks``, checked."""
    try:
        n = int(toks[1])
    except (IndexError, ValueError):
        raise _fail(source, i, "CHANNELS needs a count, then the channel names") from None
    chans = tuple(toks[2:])
    if len(chans) != n:
        raise _fail(source, i, f"CHANNELS says {n} channels but names {len(chans)}: {' '.join(chans)}")
    bad = [c for c in chans if c not in _ALL_CHANNELS]
    if bad or len(set(chans)) != len(chans):
        raise _fail(
            source,
            i,
            f"bad channel names {' '.join(chans)}; valid: {', '.join(_ALL_CHANNELS)}, once each",
        )
    return chans


def _motion_header(lines: list[str], i: int, source: str) -> tuple[int, float, int]:
    """(frames, seconds per frame, index of the first frame line) of the MOTION header from line ``i``."""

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
    return n_frames, frame_time, i


def _motion_values(lines: list[str], i: int, source: str, n_frames: int, n_ch: int) -> FloatArray:
    """(F, C) float64 channel values of the frame lines from line ``i`` on, checked against the layout."""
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
    return values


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
