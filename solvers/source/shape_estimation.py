"""One body shape β^s for a whole clip, from the tracked person's 3D landmarks (paper §3.2).

No bpy. BlazePose's world landmarks are metric (metres, hip-centred) per frame, so the median length of
each limb segment over the confidently seen frames is a measurement of the person's proportions. The
MakeHuman macros that change them (height, gender, proportions) are fitted to those lengths; the others
(age, muscle, weight) keep the defaults they were given, since joint centres hardly see them.

A monocular clip fixes the size only through the pose network's metric guess: a tall person far away and a
short one nearby project alike. An entered height is better when known (the Estimate Motion operator's
Actor Height); this estimate is for when it is not. Build Target takes its height from the same estimate
for views that cannot measure the size (:attr:`solvers.target.data.TargetSettings.world_height`): the
network reads the metric size from a fixed-size crop of the person, so it does not change with the
person's size in the image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares

from ..arrays import FloatArray
from ..body.makehuman import SHAPE_NAMES, MakeHumanBody
from ..body.skeleton import joint_index
from ..errors import TrackingError

#: Segments measured: (name, BlazePose landmark pairs (left, right), SMPL joint pairs (left, right)).
SEGMENTS: tuple[tuple[str, tuple[tuple[int, int], ...], tuple[tuple[str, str], ...]], ...] = (
    ("thigh", ((23, 25), (24, 26)), (("left_hip", "left_knee"), ("right_hip", "right_knee"))),
    ("shank", ((25, 27), (26, 28)), (("left_knee", "left_ankle"), ("right_knee", "right_ankle"))),
    ("upper_arm", ((11, 13), (12, 14)), (("left_shoulder", "left_elbow"), ("right_shoulder", "right_elbow"))),
    ("forearm", ((13, 15), (14, 16)), (("left_elbow", "left_wrist"), ("right_elbow", "right_wrist"))),
)

#: Macros fitted (the others are kept as given).
FITTED: tuple[str, ...] = ("height", "gender", "proportions")


@dataclass(frozen=True)
class ShapeEstimate:
    """A clip's body shape.

    Attributes:
        shape: (6,) float64 β, MakeHuman macros in [0, 1] (order of ``SHAPE_NAMES``).
        height_m: standing height of that body, metres.
        measured_m: segment name -> median measured length, metres (left and right pooled).
        model_m: segment name -> the fitted body's length, metres.
        frames_used: frames in which at least one segment was measured.
    """

    shape: FloatArray
    height_m: float
    measured_m: dict[str, float]
    model_m: dict[str, float]
    frames_used: int


def measure_segments(
    world: npt.ArrayLike,
    visibility: npt.ArrayLike,
    valid: npt.ArrayLike | None = None,
    min_visibility: float = 0.7,
) -> tuple[dict[str, float], int]:
    """Median length of each segment over the frames where both its ends are seen well.

    Args:
        world: (F, 33, 3) float, metres, BlazePose world landmarks.
        visibility: (F, 33) float in [0, 1].
        valid: (F,) bool frames where the person was tracked (None: all).
        min_visibility: both ends must be at least this visible.

    Returns:
        (segment name -> metres, for the segments seen in at least 5 samples; frames used).
    """
    w = np.asarray(world, dtype=np.float64)
    vis = np.asarray(visibility, dtype=np.float64)
    ok_frames = np.ones(w.shape[0], dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    out: dict[str, float] = {}
    used = np.zeros(w.shape[0], dtype=bool)
    for name, pairs, _ in SEGMENTS:
        samples = []
        for a, b in pairs:
            seen = ok_frames & (vis[:, a] >= min_visibility) & (vis[:, b] >= min_visibility)
            samples.append(np.linalg.norm(w[seen, b] - w[seen, a], axis=-1))
            used |= seen
        s = np.concatenate(samples)
        if s.size >= 5:
            out[name] = float(np.median(s))
    return out, int(used.sum())


def _model_lengths(model: MakeHumanBody, shape: FloatArray) -> dict[str, float]:
    j = model.rest(shape).joints
    out = {}
    for name, _, pairs in SEGMENTS:
        out[name] = float(np.mean([np.linalg.norm(j[joint_index(b)] - j[joint_index(a)]) for a, b in pairs]))
    return out


def estimate_shape(
    model: MakeHumanBody,
    world: npt.ArrayLike,
    visibility: npt.ArrayLike,
    valid: npt.ArrayLike | None = None,
    *,
    shape0: npt.ArrayLike | None = None,
    prior_weight: float = 0.05,
) -> ShapeEstimate:
    """Fit height, gender and proportions to the clip's median segment lengths.

    Minimises ``Σ_s (log L_s(β) − log L̂_s)² + prior_weight Σ_m (β_m − β0_m)²`` over the fitted macros
    within [0, 1] (scipy's bounded trust region; each evaluation builds the rest body).

    Args:
        model: the MakeHuman body.
        world: (F, 33, 3) metres, BlazePose world landmarks.
        visibility: (F, 33) in [0, 1].
        valid: (F,) bool tracked frames (None: all).
        shape0: (6,) β to start from and keep for the macros not fitted (None: the defaults).
        prior_weight: pull of the fitted macros towards ``shape0`` (keeps gender/proportions near the start
            when the lengths cannot tell them apart).

    Returns:
        ShapeEstimate.

    Raises:
        TrackingError: fewer than two segments were seen well enough to measure.
    """
    measured, n_used = measure_segments(world, visibility, valid)
    if len(measured) < 2:
        raise TrackingError(
            f"only {len(measured)} limb segment(s) seen clearly enough to measure the body: "
            "enter the actor's height instead"
        )
    base = model.check_shape(shape0 if shape0 is not None else model.shape_default)
    idx = [SHAPE_NAMES.index(n) for n in FITTED]
    names = sorted(measured)
    target = np.log([measured[n] for n in names])
    sp = np.sqrt(prior_weight)

    def shape_of(x: FloatArray) -> FloatArray:
        s = base.copy()
        s[idx] = x
        return s

    def residual(x: FloatArray) -> FloatArray:
        lengths = _model_lengths(model, shape_of(x))
        r = np.log([lengths[n] for n in names]) - target
        return np.concatenate([r, sp * (x - base[idx])])

    sol = least_squares(residual, base[idx], bounds=(0.0, 1.0), diff_step=1e-3, xtol=1e-6)
    shape = shape_of(np.clip(sol.x, 0.0, 1.0))
    return ShapeEstimate(
        shape=shape,
        height_m=float(model.rest(shape).standing_height),
        measured_m=measured,
        model_m=_model_lengths(model, shape),
        frames_used=n_used,
    )
