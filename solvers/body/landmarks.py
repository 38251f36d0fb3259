"""BlazePose's 33 landmarks on a doasido body: which body point each keypoint observes.

No bpy. Body space: metres, Y up, facing +Z, left +X. Each BlazePose landmark is matched to a point
carried rigidly by one SMPL joint: a joint centre (shoulders, elbows, knees…) or a *virtual joint* on
the MakeHuman mesh (nose tip, eyes, ears, heels, toe tips), found once on the shaped rest body.
Landmarks with no good counterpart (mouth corners, eye corners, pinky and thumb) get weight 0.

BlazePose order: 0 nose, 1-3 left eye inner/centre/outer, 4-6 right eye, 7/8 ears (left/right), 9/10
mouth, 11/12 shoulders, 13/14 elbows, 15/16 wrists, 17/18 pinky, 19/20 index, 21/22 thumb, 23/24 hips,
25/26 knees, 27/28 ankles, 29/30 heels, 31/32 foot index. "Left" is the person's left.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray
from .body_model import RestBody
from .kinematic_jacobian import AttachedPoints
from .makehuman import MakeHumanBody
from .skeleton import joint_index

N_LANDMARKS = 33
LANDMARK_NAMES: tuple[str, ...] = (
    "nose",
    "left_eye_inner",
    "left_eye",
    "left_eye_outer",
    "right_eye_inner",
    "right_eye",
    "right_eye_outer",
    "left_ear",
    "right_ear",
    "mouth_left",
    "mouth_right",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_pinky",
    "right_pinky",
    "left_index",
    "right_index",
    "left_thumb",
    "right_thumb",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
    "left_heel",
    "right_heel",
    "left_foot_index",
    "right_foot_index",
)

#: Landmark -> SMPL joint whose centre it observes.
_JOINT_CENTRES: dict[str, str] = {
    f"{s}_{n}": f"{s}_{m}"
    for s in ("left", "right")
    for n, m in (
        ("shoulder", "shoulder"),
        ("elbow", "elbow"),
        ("wrist", "wrist"),
        ("index", "hand"),
        ("hip", "hip"),
        ("knee", "knee"),
        ("ankle", "ankle"),
    )
}

#: How much each landmark is trusted as an observation of its body point (0 = unused).
_TRUST: dict[str, float] = {
    "nose": 0.6,
    "left_eye": 0.5,
    "right_eye": 0.5,
    "left_ear": 0.5,
    "right_ear": 0.5,
    "left_index": 0.3,
    "right_index": 0.3,
    "left_hip": 0.7,
    "right_hip": 0.7,
    "left_heel": 0.8,
    "right_heel": 0.8,
    "left_foot_index": 0.8,
    "right_foot_index": 0.8,
}

#: Landmark pairs whose 3D direction (from BlazePose's world landmarks) constrains the pose.
DIRECTION_PAIRS: tuple[tuple[str, str], ...] = (
    *((f"{s}_shoulder", f"{s}_elbow") for s in ("left", "right")),
    *((f"{s}_elbow", f"{s}_wrist") for s in ("left", "right")),
    *((f"{s}_hip", f"{s}_knee") for s in ("left", "right")),
    *((f"{s}_knee", f"{s}_ankle") for s in ("left", "right")),
    *((f"{s}_heel", f"{s}_foot_index") for s in ("left", "right")),
    *((f"{s}_hip", f"{s}_shoulder") for s in ("left", "right")),
    ("right_hip", "left_hip"),
    ("right_shoulder", "left_shoulder"),
    ("right_ear", "left_ear"),
    ("left_ear", "nose"),
)


@dataclass(frozen=True)
class Correspondence:
    """BlazePose landmarks matched to body points.

    Attributes:
        points: 33 attached points, index = BlazePose landmark.
        trust: (33,) float64 in [0, 1], per-landmark observation weight (0 = not used).
        pairs: (B, 2) int64 landmark index pairs for the 3D direction term.
    """

    points: AttachedPoints
    trust: FloatArray
    pairs: npt.NDArray[np.int64]


def makehuman_correspondence(model: MakeHumanBody, rest: RestBody) -> Correspondence:
    """Place the 33 BlazePose landmarks on a shaped MakeHuman body.

    Virtual joints: eyes and toe tips are MakeHuman joint cubes (eye centres, second-toe tips); the
    nose tip, ears and heels are extreme mesh vertices of the head and feet. Head and feet keep their
    A-pose orientation in the T-pose rest, so offsets measured on the A-pose template hold.

    Args:
        model: the MakeHuman body.
        rest: its shaped rest body (θ = 0).

    Returns:
        Correspondence for that shape.
    """
    verts_a, joints_a = model.a_pose(rest.shape)
    a = model.assets
    w = model.weights.toarray()
    v = rest.vertices
    joints = np.zeros(N_LANDMARKS, dtype=np.int64)
    offsets = np.zeros((N_LANDMARKS, 3))
    trust = np.zeros(N_LANDMARKS)

    def put(name: str, joint: str, point: FloatArray | None, t: float = 1.0) -> None:
        i = LANDMARK_NAMES.index(name)
        j = joint_index(joint)
        joints[i] = j
        offsets[i] = 0.0 if point is None else point - rest.joints[j]
        trust[i] = _TRUST.get(name, t)

    for lm, jn in _JOINT_CENTRES.items():
        put(lm, jn, None)
    head = joint_index("head")
    on_head = w[:, head] > 0.95
    nose = v[on_head][np.argmax(v[on_head][:, 2])]
    put("nose", "head", nose)
    for side, sign in (("left", 1.0), ("right", -1.0)):
        c = a.cube_names.index(f"joint-{side[0]}-eye")
        eye_a = verts_a[a.cube_vertices[c]].mean(axis=0)
        # The head joint does not move in the A->T re-pose: shift by the joint's displacement only.
        eye = eye_a + (rest.joints[head] - joints_a[head])
        put(f"{side}_eye", "head", eye)
        band = on_head & (np.abs(v[:, 1] - eye[1]) < 0.03)
        ear = v[band][np.argmax(sign * v[band][:, 0])]
        put(f"{side}_ear", "head", ear)
        ankle, foot = joint_index(f"{side}_ankle"), joint_index(f"{side}_foot")
        t = a.cube_names.index(f"joint-{side[0]}-toe-2-4")
        toe = verts_a[a.cube_vertices[t]].mean(axis=0) + (rest.joints[foot] - joints_a[foot])
        put(f"{side}_foot_index", f"{side}_foot", toe)
        on_foot = (w[:, ankle] + w[:, foot] > 0.9) & (np.sign(v[:, 0]) == sign)
        sole = on_foot & (v[:, 1] < v[on_foot, 1].min() + 0.03)
        heel = v[sole][np.argmin(v[sole][:, 2])]
        put(f"{side}_heel", f"{side}_ankle", heel)
    pairs = np.array([[LANDMARK_NAMES.index(p), LANDMARK_NAMES.index(q)] for p, q in DIRECTION_PAIRS])
    return Correspondence(
        points=AttachedPoints(joints=joints, offsets=offsets, names=LANDMARK_NAMES), trust=trust, pairs=pairs
    )
