"""Positional constraints of the space-time retarget (paper §3.4, eq. 5), checked when made.

No bpy. Body space: metres, Y up (SMPL's canonical frame); joints are SMPL joint indices or names
(:data:`solvers.body.skeleton.JOINT_NAMES`); frames are clip frame indices, inclusive intervals.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from ..body.skeleton import JOINT_NAMES, N_JOINTS, joint_index
from ..errors import SolverInputError

ConstraintKind = Literal["fixed", "moving", "floor"]
_KINDS: tuple[str, ...] = ("fixed", "moving", "floor")


@dataclass(frozen=True, eq=False)
class Constraint:
    """A positional constraint on one target joint over an interval of frames (eq. 5).

    Kinds:
        * ``"fixed"``: the joint stays at one body-space point (e.g. a hand on a box); ``position`` (3,).
        * ``"moving"``: the joint follows a path (e.g. a keyed empty); ``position`` (end - start + 1, 3).
        * ``"floor"``: a planted foot. The joint stays at one spot ``(x, y, z)`` with
          ``y = floor_height + height``; ``position`` is the spot's (x, z) (2,) or None for the mean over
          the interval of the *scaled source* joint (the source motion scaled by s about the source pelvis
          at frame 0, at floor level; :func:`.spacetime.scaled_source_joints`).

    Heights are measured from the *foot-joint level*, not the mesh sole: the rest skeleton has no sole, so
    the floor is where the lowest foot joint (ankles, feet) is when standing.

    Attributes:
        kind: one of "fixed", "moving", "floor".
        joint: SMPL joint index (a joint name is accepted and converted).
        start: first constrained frame, clip index (inclusive).
        end: last constrained frame, clip index (inclusive).
        weight: w_c > 0, multiplies α2 W_R[joint]. The default 100 meets hand and foot constraints within a
            few millimetres on walking and reaching motions (W_R is 1/9 at the hands, 1/5 at the feet).
        position: see the kinds; metres, body space. Stored as a read-only float64 array.
        floor_height: "floor" only: body-space y of the foot-joint level, metres; None for the scaled
            source's lowest foot-joint y over the whole clip.
        height: "floor" only: the joint's height above the foot-joint level, metres; None for its target
            rest height above the target's lowest rest foot joint (0 for that joint, about 6 cm for an
            ankle above the foot joint).
    """

    kind: ConstraintKind
    joint: int | str
    start: int
    end: int
    weight: float = 100.0
    position: npt.ArrayLike | None = field(default=None, compare=False)
    floor_height: float | None = None
    height: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise SolverInputError(f"unknown constraint kind {self.kind!r}; available: {', '.join(_KINDS)}")
        j = self.joint
        if isinstance(j, str):
            j = joint_index(j)
        elif isinstance(j, int | np.integer) and not isinstance(j, bool):
            if not 0 <= int(j) < N_JOINTS:
                raise SolverInputError(f"constraint joint {j} is not an SMPL joint index (0-{N_JOINTS - 1})")
        else:
            raise SolverInputError(f"constraint joint must be an index or a joint name, got {j!r}")
        object.__setattr__(self, "joint", int(j))
        if not (isinstance(self.start, int | np.integer) and isinstance(self.end, int | np.integer)):
            raise SolverInputError(f"constraint frames must be integers, got {self.start!r}-{self.end!r}")
        object.__setattr__(self, "start", int(self.start))
        object.__setattr__(self, "end", int(self.end))
        if self.start < 0 or self.end < self.start:
            raise SolverInputError(
                f"constraint frames {self.start}-{self.end} must satisfy 0 <= start <= end (inclusive)"
            )
        for name in ("weight", "floor_height", "height"):
            v = getattr(self, name)
            if v is not None:
                try:
                    object.__setattr__(self, name, float(v))
                except (TypeError, ValueError):
                    raise SolverInputError(f"constraint {name} must be a number, got {v!r}") from None
        if not (np.isfinite(self.weight) and self.weight > 0.0):
            raise SolverInputError(f"constraint weight must be a finite number > 0, got {self.weight}")
        n = self.end - self.start + 1
        expect = {"fixed": (3,), "moving": (n, 3), "floor": (2,)}[self.kind]
        if self.position is None:
            if self.kind != "floor":
                raise SolverInputError(f"a '{self.kind}' constraint needs a position of shape {expect}")
        else:
            p = np.array(self.position, dtype=np.float64)
            if p.shape != expect:
                what = "(x, z) spot" if self.kind == "floor" else "position"
                raise SolverInputError(
                    f"'{self.kind}' constraint on frames {self.start}-{self.end} needs a {what} of shape "
                    f"{expect}, got {p.shape}"
                )
            if not np.all(np.isfinite(p)):
                raise SolverInputError("constraint positions must be finite (found NaN or inf)")
            p.setflags(write=False)
            object.__setattr__(self, "position", p)
        for name in ("floor_height", "height"):
            v = getattr(self, name)
            if v is not None:
                if self.kind != "floor":
                    raise SolverInputError(f"'{name}' applies to 'floor' constraints only, not '{self.kind}'")
                if not np.isfinite(v):
                    raise SolverInputError(f"constraint {name} must be finite, got {v}")

    @property
    def joint_id(self) -> int:
        """The joint index (``joint`` after validation)."""
        return int(self.joint)

    @property
    def n_frames(self) -> int:
        """Number of constrained frames."""
        return self.end - self.start + 1

    def describe(self) -> str:
        """Short label for messages, e.g. ``floor on left_foot, frames 0-44``."""
        return f"{self.kind} on {JOINT_NAMES[self.joint_id]}, frames {self.start}-{self.end}"
