"""De-light a baked texture: divide out the target footage's low-frequency shading (issue #15).

No bpy; numpy and OpenCV. The bake is the target person under the target footage's light, and the
render lights the character again with the source's light: shaded twice, shoulders and the top of the
head too bright, the underside too dark. :func:`delight_texture` estimates the footage's shading on the
fitted body from the texture itself and divides it out.

The model, per covered texel i of body part p(i) with rest-pose surface normal n_i (body space, Y up):
``log Y_i = a_p + c1 · n_y + c2 · n_y²``: a constant albedo per part (shirt, trousers, skin, hair differ)
times one shading term of the normal's vertical component, shared by all parts. Only the vertical part
of the light can be told from albedo this way: the person turns in the footage (or is seen from several
views), so light from one side lands on every side of the body over the fused frames, while "from
above" stays above. The fit is robust (iteratively reweighted least squares, Huber weights on the log
residuals) and on the observed texels only. The correction is normalised to a median of 1 over the
observed texels (the grade of the render sets the exposure, not this), clipped to ``max_gain`` either
way, and left out (identity) when the shading explains less than ``min_explained`` of the variance the
parts leave.

Texture: (S, S, 3) uint8 sRGB-encoded RGB, row 0 at the top (V = 1), as ``solvers.target.texture``
bakes it; luminance from linear Rec.709.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

from ..arrays import Float32Array, FloatArray, UInt8Array
from ..body.body_model import RestBody
from ..body.skeleton import JOINT_NAMES
from ..errors import SolverInputError
from ..plate.lighting import LUMA, linear_to_srgb, srgb_to_linear
from .uv_layout import UVLayout

#: Body parts that may wear a different albedo: SMPL-24 joint -> part.
PART_OF_JOINT = {
    "pelvis": "hips", "left_hip": "thighs", "right_hip": "thighs", "spine1": "torso", "left_knee": "shins",
    "right_knee": "shins", "spine2": "torso", "left_ankle": "feet", "right_ankle": "feet", "spine3": "torso",
    "left_foot": "feet", "right_foot": "feet", "neck": "neck", "left_collar": "torso",
    "right_collar": "torso",
    "head": "head", "left_shoulder": "upper_arms", "right_shoulder": "upper_arms", "left_elbow": "forearms",
    "right_elbow": "forearms", "left_wrist": "hands", "right_wrist": "hands", "left_hand": "hands",
    "right_hand": "hands",
}  # fmt: skip
PARTS = tuple(dict.fromkeys(PART_OF_JOINT.values()))
#: A shading whose log range over the body is below this (3 %) is not worth dividing out.
MIN_AMPLITUDE = 0.03


@dataclass(frozen=True)
class DelightSettings:
    """Options of :func:`delight_texture`.

    Attributes:
        max_gain: the correction stays within ``[1 / max_gain, max_gain]``.
        min_explained: the least share of the within-part log-luminance variance the shading must explain.
        huber: Huber threshold of the robust fit, in log luminance (0.2 ≈ ±22 %).
        iterations: reweighting rounds.
    """

    max_gain: float = 1.6
    min_explained: float = 0.03
    huber: float = 0.2
    iterations: int = 8

    def check(self) -> None:
        """Raise SolverInputError when a setting is out of range."""
        if not (
            self.max_gain >= 1.0
            and 0.0 <= self.min_explained < 1.0
            and self.huber > 0
            and self.iterations >= 1
        ):
            raise SolverInputError(
                f"need max_gain >= 1, 0 <= min_explained < 1, huber > 0, iterations >= 1: {self}"
            )


@dataclass(frozen=True)
class DelightResult:
    """The de-lit texture and its shading estimate.

    Attributes:
        image: (S, S, 3) uint8 RGB, the texture with the shading divided out (the input where not applied).
        shading: (S, S) float32, the divided-out shading factor (1 outside the covered texels or when not
            applied).
        coefficients: (c1, c2) of the shading model (log luminance per n_y and n_y²).
        explained: share of the within-part log-luminance variance of the observed texels the shading
            explains.
        applied: the correction was applied (``explained >= min_explained`` and the shading's range over
            the body at least ``MIN_AMPLITUDE`` in log luminance).
        gain_range: (min, max) of the correction over the covered texels.
    """

    image: UInt8Array
    shading: Float32Array
    coefficients: tuple[float, float]
    explained: float
    applied: bool
    gain_range: tuple[float, float]


def vertex_normals(vertices: npt.ArrayLike, triangles: npt.ArrayLike) -> FloatArray:
    """(V, 3) float64 unit area-weighted vertex normals of a mesh: (V, 3) vertices, (T, 3) triangles."""
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64)
    face = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    out = np.zeros_like(v)
    for k in range(3):
        np.add.at(out, t[:, k], face)
    norm = np.linalg.norm(out, axis=1, keepdims=True)
    result: FloatArray = out / np.maximum(norm, 1e-12)
    return result


def texel_parts_and_normals(
    layout: UVLayout, rest: RestBody, weights: sp.spmatrix
) -> tuple[npt.NDArray[np.int64], FloatArray]:
    """Per covered texel its body part (index into :data:`PARTS`) and rest-pose unit normal, body space.

    Args:
        layout: the UV layout the texture was baked on.
        rest: the shaped rest body (vertices (V, 3) metres, body space, Y up).
        weights: (V, 24) skinning weights (SMPL-24 joint order).

    Returns:
        ((N,) int64 part per covered texel, (N, 3) float64 unit normal).
    """
    if rest.vertices.shape[0] != layout.n_vertices:
        raise SolverInputError(
            f"the rest body has {rest.vertices.shape[0]} vertices, the layout {layout.n_vertices}"
        )
    vn = vertex_normals(rest.vertices, layout.triangles)
    tri = layout.triangles[layout.texel_triangle]  # (N, 3)
    bary = layout.texel_barycentric.astype(np.float64)
    n = np.einsum("nk,nkd->nd", bary, vn[tri])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    w = sp.csr_matrix(weights)
    t = layout.triangles
    tri_weights = (w[t[:, 0]] + w[t[:, 1]] + w[t[:, 2]]).toarray()
    joint_part = np.array([PARTS.index(PART_OF_JOINT[j]) for j in JOINT_NAMES])
    part_of_triangle = joint_part[np.argmax(tri_weights, axis=1)]
    return part_of_triangle[layout.texel_triangle].astype(np.int64), n


def delight_texture(
    image: npt.ArrayLike,
    observed: npt.ArrayLike,
    layout: UVLayout,
    rest: RestBody,
    weights: sp.spmatrix,
    settings: DelightSettings | None = None,
) -> DelightResult:
    """Divide the footage's low-frequency (vertical) shading out of a baked texture.

    Args:
        image: (S, S, 3) uint8 RGB texture (``TextureResult.image``).
        observed: (S, S) bool, texels some frame saw (``TextureResult.observed``): the fit's data.
        layout: its UV layout.
        rest: the shaped rest body the texture was baked on.
        weights: (V, 24) skinning weights of the body model.
        settings: options; None for the defaults.

    Returns:
        The :class:`DelightResult`.

    Raises:
        SolverInputError: shapes that do not match the layout.
    """
    st = settings or DelightSettings()
    st.check()
    img = np.asarray(image)
    obs = np.asarray(observed, dtype=bool)
    s = layout.size
    if img.shape != (s, s, 3) or img.dtype != np.uint8 or obs.shape != (s, s):
        raise SolverInputError(
            f"need a ({s}, {s}, 3) uint8 texture and ({s}, {s}) observed mask, got {img.shape}, {obs.shape}"
        )
    part, normal = texel_parts_and_normals(layout, rest, weights)
    srgb = img.reshape(-1, 3)[layout.texel].astype(np.float64) / 255.0
    linear = srgb_to_linear(srgb)
    y = linear @ LUMA
    seen = obs.reshape(-1)[layout.texel] & (y > 1e-4)
    ny = normal[:, 1]
    identity = DelightResult(img.copy(), np.ones((s, s), np.float32), (0.0, 0.0), 0.0, False, (1.0, 1.0))
    if seen.sum() < 100:
        return identity
    logy = np.log(y[seen])
    onehot = np.zeros((int(seen.sum()), len(PARTS)))
    onehot[np.arange(onehot.shape[0]), part[seen]] = 1.0
    used = onehot.sum(axis=0) > 0
    design = np.column_stack([onehot[:, used], ny[seen], ny[seen] ** 2])
    wts = np.ones(design.shape[0])
    coef = np.zeros(design.shape[1])
    for _ in range(st.iterations):
        sw = np.sqrt(wts)
        coef, *_ = np.linalg.lstsq(design * sw[:, None], logy * sw, rcond=None)
        r = np.abs(logy - design @ coef)
        wts = np.where(r <= st.huber, 1.0, st.huber / np.maximum(r, 1e-12))
    base = onehot[:, used] @ coef[: int(used.sum())]
    within = logy - base + (design[:, -2:] @ coef[-2:])  # the part means removed, the shading left in
    resid = logy - design @ coef
    var_within = float(np.average((within - np.average(within, weights=wts)) ** 2, weights=wts))
    explained = 1.0 - float(np.average(resid**2, weights=wts)) / max(var_within, 1e-12)
    c1, c2 = float(coef[-2]), float(coef[-1])
    amplitude = float(np.ptp(c1 * ny[seen] + c2 * ny[seen] ** 2))
    if explained < st.min_explained or amplitude < MIN_AMPLITUDE:
        return DelightResult(img.copy(), np.ones((s, s), np.float32), (c1, c2), explained, False, (1.0, 1.0))
    log_shading = c1 * ny + c2 * ny**2
    log_shading -= np.median(log_shading[seen])
    lim = np.log(st.max_gain)
    log_shading = np.clip(log_shading, -lim, lim)
    gain = np.exp(-log_shading)
    out_lin = np.clip(linear * gain[:, None], 0.0, 1.0)
    out_srgb = linear_to_srgb(out_lin)
    out = img.reshape(-1, 3).copy()
    out[layout.texel] = np.clip(np.rint(out_srgb * 255.0), 0, 255).astype(np.uint8)
    shading = np.ones(s * s, np.float32)
    shading[layout.texel] = np.exp(log_shading).astype(np.float32)
    return DelightResult(
        out.reshape(s, s, 3), shading.reshape(s, s), (c1, c2), explained, True,
        (float(gain.min()), float(gain.max())),
    )  # fmt: skip
