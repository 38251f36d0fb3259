"""The face region of a baked texture re-fused with sub-pixel registration and detail enhancement.

No bpy. Conventions as in :mod:`solvers.target.texture`. :func:`fuse_face` samples the face texels of
every observation as a UV patch, registers the patches to their fusion (ECC), fuses them again, blends
the result into the base texture and enhances it; an optional user-supplied ONNX model restores it.
It then keeps the candidate face (the plain bake, the unregistered or the registered fusion, the enhanced
one when asked for, the restored one with a model) that agrees best with observations it was not made
from (3-fold cross-validated SSIM against each held-out observation's own face patch): with no ground
truth at run time, the bake is replaced only by a face the footage itself says is better.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, Float32Array, FloatArray, UInt8Array
from ..body.raster import check_texture
from ..errors import ModelFileError, SolverInputError
from ..quality.ssim import ssim
from .texture import (
    FUSIONS,
    BakeSettings,
    Fusion,
    Observation,
    TextureResult,
    check_observations,
    fuse_samples,
    project_observation,
)
from .uv_layout import UVLayout

Motion = Literal["none", "translation", "euclidean", "affine"]
Enhance = Literal["none", "guided", "detail_enhance"]
#: The faces :func:`fuse_face` chooses from (``FaceResult.chosen``).
Candidate = Literal["bake", "unregistered", "fused", "enhanced", "restored"]

MOTIONS: dict[str, int] = {
    "none": -1,
    "translation": cv2.MOTION_TRANSLATION,
    "euclidean": cv2.MOTION_EUCLIDEAN,
    "affine": cv2.MOTION_AFFINE,
}
ENHANCERS: tuple[str, ...] = ("none", "guided", "detail_enhance")


def _gray(image: npt.NDArray[np.generic]) -> Float32Array:
    a = np.asarray(image, dtype=np.float32)
    if a.ndim == 3:
        a = a @ np.asarray([0.299, 0.587, 0.114], dtype=np.float32)
    return np.asarray(a, dtype=np.float32)


@dataclass(frozen=True)
class FaceSettings:
    """Options of :func:`fuse_face`.

    Attributes:
        motion: registration model per observation in UV space: "translation", "euclidean", "affine" or
            "none" (fusion without registration).
        iterations: register-then-fuse rounds; each registers to the previous round's fusion.
        fusion: per-texel fusion of the registered patches (one of ``texture.FUSIONS``). Once the
            patches are registered the mean is as sharp as the median and less noisy (measured on jittered,
            blurred close-ups: face SSIM 0.868 both, 0.906 vs 0.895 after enhancement), so it is the default.
        min_coverage: an observation must see this fraction of the face texels to be used.
        enhance: "guided" (guided-filter unsharp masking), "detail_enhance" (``cv2.detailEnhance``) or
            "none".
        enhance_amount: gain on the detail layer (guided): out = I + amount · (I − guidedFilter(I)).
        guided_radius: guided-filter radius, texels.
        guided_eps: guided-filter regularisation, for intensities in [0, 1].
        margin_px: covered texels around the face region that are registered with it and blended over.
        ecc_iterations: ECC iteration limit per observation.
        choose: keep the candidate that agrees best with the observations (see :func:`fuse_face`); False
            delivers the step's own result unconditionally (restored, else enhanced when offered, else
            fused), as before issue #15.
        folds: the observations that see the face are split into this many interleaved folds for the
            choice's cross-validation (each candidate is made from the other folds, judged on one).
        min_t: a fusion replaces the bake only when its gain over the bake, paired per held-out
            observation, is this many standard errors above zero (a one-sided t statistic).
    """

    motion: Motion = "translation"
    iterations: int = 2
    fusion: Fusion = "mean"
    min_coverage: float = 0.3
    enhance: Enhance = "guided"
    enhance_amount: float = 1.0
    guided_radius: int = 2
    guided_eps: float = 1e-3
    margin_px: int = 6
    ecc_iterations: int = 100
    choose: bool = True
    folds: int = 3
    min_t: float = 2.0

    def check(self) -> None:
        """Raise SolverInputError when a setting is out of range."""
        if self.motion not in MOTIONS:
            raise SolverInputError(f"motion must be one of {tuple(MOTIONS)}, got {self.motion!r}")
        if self.fusion not in FUSIONS:
            raise SolverInputError(f"fusion must be one of {FUSIONS}, got {self.fusion!r}")
        if self.enhance not in ENHANCERS:
            raise SolverInputError(f"enhance must be one of {ENHANCERS}, got {self.enhance!r}")
        if self.iterations < 1 or not 0.0 < self.min_coverage <= 1.0 or self.margin_px < 0:
            raise SolverInputError("iterations must be >= 1, min_coverage in (0, 1], margin_px >= 0")
        if self.folds < 2 or not self.min_t >= 0.0:
            raise SolverInputError(f"folds must be >= 2 and min_t >= 0, got {self.folds} and {self.min_t}")


@dataclass(frozen=True)
class FaceResult:
    """The face region re-fused; all images are the full texture with only the face region changed.

    Attributes:
        unregistered: (S, S, 3) uint8 RGB, face texels fused without registration.
        fused: (S, S, 3) uint8 RGB, face texels fused after sub-pixel registration ("fusion only").
        enhanced: (S, S, 3) uint8 RGB, ``fused`` plus edge-preserving detail enhancement.
        restored: (S, S, 3) uint8 RGB, ``enhanced`` passed through the user's ONNX model; None without one.
        region: (S, S) bool, the face region (``layout.face_mask``).
        patch_box: (row0, row1, col0, col1), the texel rectangle the face patch was cut from.
        warps: (O, 2, 3) float64, per observation, the affine warp that maps patch texel coordinates
            (x = column − col0, y = row − row0) of the fused face onto the observation's patch (ECC's
            convention: observation(W x) ≈ fused(x)); identity where unused.
        used: (O,) bool, observations that saw enough of the face.
        correlation: (O,) float64, ECC correlation after registration (NaN where not registered).
        chosen: the candidate delivered: "bake" (the base texture unchanged), "unregistered", "fused",
            "enhanced" (only when offered) or "restored" (only with a model).
        image: (S, S, 3) uint8 RGB, the chosen candidate's full texture (what the character wears).
        scores: per candidate, its agreement with the footage: the weighted mean over the held-out
            observations of the SSIM of the candidate made without their fold against their face patch
            ([−1, 1]; NaN when fewer than two observations could be scored).
        gain_t: per candidate but the bake, the t statistic of its per-observation gain over the bake's
            score (weighted mean over its standard error; NaN where not scored).
        timings: seconds per stage.
    """

    unregistered: UInt8Array
    fused: UInt8Array
    enhanced: UInt8Array
    restored: UInt8Array | None
    region: BoolArray
    patch_box: tuple[int, int, int, int]
    warps: FloatArray
    used: BoolArray
    correlation: FloatArray
    chosen: Candidate
    image: UInt8Array
    scores: Mapping[str, float] = field(default_factory=dict)
    gain_t: Mapping[str, float] = field(default_factory=dict)
    timings: Mapping[str, float] = field(default_factory=dict)


def enhance_detail(patch: npt.ArrayLike, *, settings: FaceSettings | None = None) -> UInt8Array:
    """Edge-preserving detail enhancement of an RGB patch.

    Args:
        patch: (h, w, 3) uint8 RGB.
        settings: the ``enhance`` method and its parameters; None for the defaults.

    Returns:
        (h, w, 3) uint8 RGB.
    """
    st = settings if settings is not None else FaceSettings()
    img = check_texture(patch, "patch")
    if st.enhance == "none":
        return img.copy()
    if st.enhance == "detail_enhance":
        return np.asarray(cv2.detailEnhance(img, sigma_s=10.0, sigma_r=0.15), dtype=np.uint8)
    f = img.astype(np.float32) / 255.0
    base = cv2.ximgproc.guidedFilter(f, f, st.guided_radius, st.guided_eps)
    out = f + st.enhance_amount * (f - np.asarray(base, dtype=np.float32))
    res: UInt8Array = np.clip(np.rint(out * 255.0), 0, 255).astype(np.uint8)
    return res


def restore_face_onnx(patch: npt.ArrayLike, model_path: str | Path) -> UInt8Array:
    """Run a user-supplied ONNX image-restoration model on a face patch.

    None is bundled and none is downloaded: this is a hook for a model the user provides (e.g. a face
    restoration network exported to ONNX).

    Model contract:
        * exactly one input, float32, NCHW (1, 3, H, W), RGB, values in [0, 1];
        * its first output float32 (1, 3, H, W), RGB, values in [0, 1] (clipped), the same H and W;
        * if the input's H and W are fixed numbers the patch is resized to them (area / cubic) and the
          output resized back; symbolic (dynamic) H and W take the patch as it is.

    Args:
        patch: (h, w, 3) uint8 RGB.
        model_path: path of the .onnx file.

    Returns:
        (h, w, 3) uint8 RGB, the restored patch.

    Raises:
        ModelFileError: the file is missing, onnxruntime is not installed, the model cannot be loaded, or
            it breaks the contract.
    """
    img = check_texture(patch, "face patch")
    path = Path(model_path)
    if not path.is_file():
        raise ModelFileError(f"face restoration model '{path}' not found; give the path of an .onnx file")
    try:
        ort = importlib.import_module("onnxruntime")
    except ImportError:
        raise ModelFileError(
            "onnxruntime is not installed; install it to use a face restoration model"
        ) from None
    try:
        sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    except Exception as err:  # onnxruntime raises its own, unexported exception types
        raise ModelFileError(f"cannot load face restoration model '{path}': {err}") from None
    inputs = sess.get_inputs()
    if len(inputs) != 1 or len(inputs[0].shape) != 4:
        raise ModelFileError(
            f"face restoration model '{path}' must take one (1, 3, H, W) input, got {len(inputs)}"
        )
    h, w = img.shape[:2]
    dims = inputs[0].shape
    fixed = isinstance(dims[2], int) and isinstance(dims[3], int)
    src = img
    if fixed:
        mh, mw = int(dims[2]), int(dims[3])
        interp = cv2.INTER_AREA if mh * mw < h * w else cv2.INTER_CUBIC
        src = np.asarray(cv2.resize(img, (mw, mh), interpolation=interp), dtype=np.uint8)
    x = (src.astype(np.float32) / 255.0).transpose(2, 0, 1)[None]
    try:
        y = np.asarray(sess.run(None, {inputs[0].name: x})[0], dtype=np.float32)
    except Exception as err:  # onnxruntime's errors are not exported
        raise ModelFileError(f"face restoration model '{path}' failed on a {w}x{h} patch: {err}") from None
    if y.ndim != 4 or y.shape[:2] != (1, 3) or y.shape[2:] != x.shape[2:]:
        raise ModelFileError(
            f"face restoration model '{path}' must return (1, 3, H, W) like its input {x.shape}, "
            f"got {y.shape}"
        )
    out = np.clip(y[0].transpose(1, 2, 0), 0.0, 1.0) * 255.0
    if fixed:
        out = np.asarray(cv2.resize(out, (w, h), interpolation=cv2.INTER_CUBIC), dtype=np.float32)
    res: UInt8Array = np.clip(np.rint(out), 0, 255).astype(np.uint8)
    return res


def check_face_model(model_path: str | Path) -> None:
    """Load a face restoration model and run it once on a grey patch: its contract, before any work.

    Args:
        model_path: the .onnx file (see :func:`restore_face_onnx` for the contract).

    Raises:
        ModelFileError: one line saying what is wrong (missing, not ONNX, wrong inputs or outputs).
    """
    try:
        restore_face_onnx(np.full((64, 64, 3), 128, np.uint8), model_path)
    except ModelFileError as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else "it does not load"
        raise ModelFileError(f"{first} (see the README's face restoration hook)") from None


def _register(
    template: Float32Array, moving: Float32Array, mask: npt.NDArray[np.uint8], st: FaceSettings
) -> tuple[FloatArray, float]:
    """ECC warp with moving(W(x)) ≈ template(x); identity and NaN when ECC fails."""
    if st.motion == "none":
        return np.eye(2, 3), float("nan")
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, st.ecc_iterations, 1e-5)
    try:
        cc, warp = cv2.findTransformECC(
            template, moving, np.eye(2, 3, dtype=np.float32), MOTIONS[st.motion], crit, mask, 1
        )
    except cv2.error:
        return np.eye(2, 3), float("nan")
    return np.asarray(warp, dtype=np.float64), float(cc)


def fuse_face(
    layout: UVLayout,
    observations: Sequence[Observation],
    base: TextureResult,
    *,
    bake_settings: BakeSettings | None = None,
    settings: FaceSettings | None = None,
    offer_enhanced: bool = False,
    restore_model_path: str | Path | None = None,
) -> FaceResult:
    """Re-fuse the face region of a baked texture, then keep the candidate the observations agree with.

    The face texels (``layout.face`` plus ``margin_px`` covered texels around them) are sampled from
    every observation as a UV patch with weights. Round 0 fuses them unregistered; each further round
    registers every observation's patch (grey levels, holes filled from the current estimate, the
    observation's weights as ECC input mask) to the current fused estimate with ``cv2.findTransformECC``
    and fuses the warped patches and weights again. The result is blended into ``base.image`` with a
    ramp over the margin, then enhanced (:func:`enhance_detail`) and, with a model path, restored
    (:func:`restore_face_onnx`).

    The choice (``settings.choose``): there is no ground truth at run time, so each candidate face is
    judged by the footage. The observations that see the face are split into ``folds`` interleaved folds
    (in a turnaround each fold spans the turn); for each fold, every candidate is made again from the
    other folds only (the bake's own rule for the bake: its ``fusion`` of the ``max_samples``
    best-weighted observations; registration and fusion for the fusions; the enhancement and the model
    applied to that) and its SSIM against each held-out observation's face patch is taken over the face
    region, weighted by the observation's sampling weights. A candidate's score is the mean over the
    held-out observations, weighted by their total face weight. A fusion (unregistered, registered, or
    enhanced when offered) replaces the bake only if its gain over the bake, paired per observation, has
    a t statistic of at least ``min_t``; of those, the best score wins. A restoration model stays the
    user's choice, but its face falls back to the bake when its score is below the bake's. With fewer
    than two observations to score, the bake is kept. Held out matters: judged against the very patches
    it averages, the mean fusion would win by construction, and leaving one observation out of a
    fusion whose registration saw it still favours the registered fusion (measured on bench-target).
    The choice's cost: ``folds`` more registrations on (folds − 1) / folds of the observations, and one
    model run per fold.

    Args:
        layout: the UV layout used for ``base`` (its face region must be non-empty).
        observations: the observations ``base`` was baked from (or any subset).
        base: the baked texture.
        bake_settings: visibility and weights for sampling, and the bake's rule (``max_samples``,
            ``fusion``) the bake is judged by; the settings ``base`` was baked with (None: the defaults).
            With ``align_iterations`` > 0 the bake is judged by its rule without the flow alignment.
        settings: registration, fusion, enhancement and choice options; None for the defaults.
        offer_enhanced: the enhanced face is a candidate (the user asked for it).
        restore_model_path: a user-supplied ONNX restoration model; None skips restoration.

    Returns:
        FaceResult, with ``chosen``, its ``image`` and the candidates' ``scores``.

    Raises:
        SolverInputError: empty face region, bad observations, or no observation sees the face.
        ModelFileError: the restoration model is missing or breaks its contract.
    """
    st = settings if settings is not None else FaceSettings()
    st.check()
    bst = bake_settings if bake_settings is not None else BakeSettings()
    bst.check()
    check_observations(observations)
    s = layout.size
    if base.image.shape != (s, s, 3):
        raise SolverInputError(f"base texture must be ({s}, {s}, 3) like the layout, got {base.image.shape}")
    region = layout.face_mask
    if not region.any():
        raise SolverInputError(
            "the layout has no face region: build it with head weights (makehuman_uv_layout)"
        )
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    patches, weights, used, work, box = _sample_patches(layout, observations, region, bst, st)
    timings["sample"] = time.perf_counter() - t0
    if not used.any():
        raise SolverInputError(
            f"no observation sees {st.min_coverage:.0%} of the face region; "
            "add frontal views or lower min_coverage"
        )
    t0 = time.perf_counter()
    r0, r1, c0, c1 = box
    work_patch = work[r0:r1, c0:c1]
    base_patch = base.image[r0:r1, c0:c1]
    fz = _register_and_fuse(patches, weights, used, work_patch, base_patch, bst, st)
    timings["register_and_fuse"] = time.perf_counter() - t0

    # Blend the patch over the base: 1 inside the face region, ramping to 0 across the margin.
    dist = cv2.distanceTransform((~region[r0:r1, c0:c1]).astype(np.uint8), cv2.DIST_L2, 3)
    alpha = np.clip(1.0 - np.asarray(dist, dtype=np.float32) / max(st.margin_px, 1), 0.0, 1.0) * work_patch

    t0 = time.perf_counter()
    enhanced_patch = _enhance(fz.estimate, st)
    timings["enhance"] = time.perf_counter() - t0

    def restore(patch: Float32Array) -> Float32Array:
        if restore_model_path is None:
            return patch
        return restore_face_onnx(np.clip(np.rint(patch), 0, 255).astype(np.uint8), restore_model_path).astype(
            np.float32
        )

    restored = None
    if restore_model_path is not None:
        t0 = time.perf_counter()
        restored = _paste(base.image, restore(enhanced_patch), alpha, box)
        timings["restore"] = time.perf_counter() - t0
    unregistered = _paste(base.image, fz.estimate0, alpha, box)
    fused = _paste(base.image, fz.estimate, alpha, box)
    enhanced = _paste(base.image, enhanced_patch, alpha, box)

    t0 = time.perf_counter()
    makers: dict[str, Callable[[Float32Array], Float32Array]] = {
        "enhanced": lambda fused_part: _enhance(fused_part, st),
    }
    if restore_model_path is not None:
        makers["restored"] = lambda fused_part: restore(_enhance(fused_part, st))
    if st.choose:
        scores, gain_t = _cross_validate(
            patches, weights, used, region[r0:r1, c0:c1], work_patch, base_patch, bst, st, makers
        )
    else:
        scores, gain_t = {}, {}
    timings["choose"] = time.perf_counter() - t0
    images: dict[str, UInt8Array] = {"bake": base.image, "unregistered": unregistered, "fused": fused,
                                     "enhanced": enhanced}  # fmt: skip
    if restored is not None:
        images["restored"] = restored
    chosen = _choose(scores, gain_t, st, offer_enhanced=offer_enhanced, restored=restored is not None)
    return FaceResult(
        unregistered=unregistered,
        fused=fused,
        enhanced=enhanced,
        restored=restored,
        region=region,
        patch_box=box,
        warps=fz.warps,
        used=used,
        correlation=fz.correlation,
        chosen=chosen,
        image=images[chosen].copy(),
        scores=scores,
        gain_t=gain_t,
        timings=timings,
    )


def _enhance(patch: Float32Array, st: FaceSettings) -> Float32Array:
    """:func:`enhance_detail` of a float patch (ph, pw, 3) 0..255, rounded to uint8 first; float32 out."""
    u8 = np.clip(np.rint(patch), 0, 255).astype(np.uint8)
    return enhance_detail(u8, settings=st).astype(np.float32)


def _choose(
    scores: Mapping[str, float],
    gain_t: Mapping[str, float],
    st: FaceSettings,
    *,
    offer_enhanced: bool,
    restored: bool,
) -> Candidate:
    """The candidate :func:`fuse_face` delivers (its docstring states the rule)."""
    if not st.choose:
        return "restored" if restored else "enhanced" if offer_enhanced else "fused"
    bake = scores.get("bake", float("nan"))
    if not np.isfinite(bake):  # nothing to judge by: keep the bake
        return "bake"
    if restored:
        return "restored" if scores["restored"] >= bake else "bake"
    chosen: Candidate = "bake"
    best = bake
    options: tuple[Candidate, ...] = ("unregistered", "fused", "enhanced") if offer_enhanced else (
        "unregistered", "fused")  # fmt: skip
    for name in options:
        if gain_t[name] >= st.min_t and scores[name] > best:
            chosen, best = name, scores[name]
    return chosen


def _sample_patches(
    layout: UVLayout,
    observations: Sequence[Observation],
    region: BoolArray,
    bst: BakeSettings,
    st: FaceSettings,
) -> tuple[list[Float32Array], list[Float32Array], BoolArray, BoolArray, tuple[int, int, int, int]]:
    """Each observation's face patch: colours (ph, pw, 3) float32 0..255 and weights (ph, pw) float32.

    The patch covers the face region dilated by ``margin_px``; only its covered texels are sampled.

    Returns:
        The patches, their weights, (n_obs,) bool the observations that see ``min_coverage`` of the
        region, the (S, S) bool sampled texels, and the patch box (r0, r1, c0, c1) in texels.
    """
    s = layout.size
    covered = layout.covered
    near = cv2.dilate(region.astype(np.uint8), np.ones((2 * st.margin_px + 1,) * 2, np.uint8)) > 0
    work = near & covered
    rows, cols_ = np.nonzero(near)
    r0, r1 = int(rows.min()), int(rows.max()) + 1
    c0, c1 = int(cols_.min()), int(cols_.max()) + 1
    ph, pw = r1 - r0, c1 - c0
    pos = np.full(s * s, -1, dtype=np.int64)
    pos[layout.texel] = np.arange(layout.texel.size)
    work_flat = np.flatnonzero(work.reshape(-1))
    sel = pos[work_flat]
    wr, wc = work_flat // s - r0, work_flat % s - c0
    region_sel = region.reshape(-1)[work_flat]

    patches: list[Float32Array] = []
    weights: list[Float32Array] = []
    used = np.zeros(len(observations), dtype=bool)
    for i, obs in enumerate(observations):
        smp = project_observation(layout, obs, settings=bst, texels=sel, index=i)
        p = np.zeros((ph, pw, 3), dtype=np.float32)
        w = np.zeros((ph, pw), dtype=np.float32)
        p[wr, wc] = smp.colour
        w[wr, wc] = smp.weight
        patches.append(p)
        weights.append(w)
        used[i] = np.mean(smp.weight[region_sel] > 0) >= st.min_coverage
    return patches, weights, used, work, (r0, r1, c0, c1)


@dataclass(frozen=True)
class _Fusion:
    """What :func:`_register_and_fuse` made; patches are (ph, pw, 3) float32 0..255, weights (ph, pw).

    Attributes:
        estimate0: the unregistered fusion of the used patches (the base where nothing was seen).
        estimate: the fusion after the last registration round (``estimate0`` without registration).
        warps: (O, 2, 3) float64 per observation (UV patch pixels, moving(W(x)) ≈ template(x);
            identity where unused).
        correlation: (O,) float64 ECC correlation (NaN where not registered).
    """

    estimate0: Float32Array
    estimate: Float32Array
    warps: FloatArray
    correlation: FloatArray


def _register_and_fuse(
    patches: list[Float32Array],
    weights: list[Float32Array],
    used: BoolArray,
    work_patch: BoolArray,
    base_patch: UInt8Array,
    bst: BakeSettings,
    st: FaceSettings,
) -> _Fusion:
    """The unregistered fusion of the used patches, then ``iterations`` rounds of ECC and fusion."""
    ph, pw = work_patch.shape
    idx = np.flatnonzero(used)

    def fuse(ps: list[Float32Array], ws: list[Float32Array]) -> Float32Array:
        c = np.stack([ps[j].reshape(-1, 3) for j in range(len(ps))])
        w = np.stack([ws[j].reshape(-1) for j in range(len(ws))])
        f = fuse_samples(c, w, method=st.fusion, trim=bst.trim, huber_scale=bst.huber_scale).reshape(
            ph, pw, 3
        )
        known = w.sum(axis=0).reshape(ph, pw) > 0
        basep = base_patch.astype(np.float32)
        return np.where(known[..., None], f, basep)

    reg_p = [patches[j] for j in idx]
    reg_w = [weights[j] for j in idx]
    estimate0 = fuse(reg_p, reg_w)
    estimate = estimate0
    warps = np.tile(np.eye(2, 3), (len(patches), 1, 1))
    corr = np.full(len(patches), np.nan)
    if st.motion != "none":
        for _ in range(st.iterations):
            template = _gray(estimate)
            reg_p, reg_w = [], []
            for j in idx:
                moving = np.where(weights[j][..., None] > 0, patches[j], estimate)
                mask = ((weights[j] > 0) & work_patch).astype(np.uint8)
                warp, cc = _register(template, _gray(moving), mask, st)
                warps[j], corr[j] = warp, cc
                flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
                m32 = warp.astype(np.float32)
                reg_p.append(np.asarray(cv2.warpAffine(moving, m32, (pw, ph), flags=flags), dtype=np.float32))
                wt = np.asarray(cv2.warpAffine(weights[j], m32, (pw, ph), flags=flags), dtype=np.float32)
                reg_w.append(wt * work_patch)
            estimate = fuse(reg_p, reg_w)
    return _Fusion(estimate0, estimate, warps, corr)


def _cross_validate(
    patches: list[Float32Array],
    weights: list[Float32Array],
    used: BoolArray,
    region_patch: BoolArray,
    work_patch: BoolArray,
    base_patch: UInt8Array,
    bst: BakeSettings,
    st: FaceSettings,
    makers: Mapping[str, Callable[[Float32Array], Float32Array]],
) -> tuple[dict[str, float], dict[str, float]]:
    """Cross-validated agreement of every candidate face with the observations (see :func:`fuse_face`).

    Args:
        patches: per observation (ph, pw, 3) float32 0..255, its face patch (all observations).
        weights: per observation (ph, pw) float32 [0, 1], its sampling weights.
        used: (O,) bool, observations that see enough of the face (fused, and held out in turn).
        region_patch: (ph, pw) bool, the face region within the patch (the scored texels).
        work_patch: (ph, pw) bool, the sampled texels (registered and fused).
        base_patch: (ph, pw, 3) uint8, the bake there.
        bst: the bake's rule (``max_samples``, ``fusion``, ``trim``, ``huber_scale``).
        st: the face fusion's rule and ``folds``.
        makers: further candidates made from a fold's registered fusion ("enhanced", "restored").

    Returns:
        Per candidate ("bake", "unregistered", "fused" and the makers') the weighted mean SSIM, and per
        candidate but the bake the t statistic of its paired gain over the bake; all NaN when fewer than
        two observations could be scored.
    """
    ph, pw = region_patch.shape
    n = ph * pw
    n_obs = len(patches)
    all_c = np.rint(np.stack([p.reshape(n, 3) for p in patches]))  # the bake fuses uint8 samples
    all_w = np.stack([w.reshape(n) for w in weights])
    basef = base_patch.astype(np.float32).reshape(n, 3)
    idx = np.flatnonzero(used)
    k_folds = min(st.folds, idx.size)
    fold = np.arange(n_obs) % max(k_folds, 1)  # unused observations (the bake's only): by index
    fold[idx] = np.arange(idx.size) % max(k_folds, 1)  # used ones interleaved, each fold spans the turn
    names = ["bake", "unregistered", "fused", *makers]
    rows: list[tuple[float, dict[str, float]]] = []
    pad = 8  # texels round the scored ones that SSIM's window (sigma 1.5) reaches
    for f in range(k_folds if k_folds >= 2 else 0):
        train = fold != f
        if not (used & train).any():
            continue
        fz = _register_and_fuse(patches, weights, used & train, work_patch, base_patch, bst, st)
        w_train = np.where(train[:, None], all_w, np.float32(0.0))
        top = np.argsort(-w_train, axis=0, kind="stable")[: min(bst.max_samples, int(train.sum()))]
        cols = np.arange(n)
        tw = w_train[top, cols]
        bake = fuse_samples(
            all_c[top, cols], tw, method=bst.fusion, trim=bst.trim, huber_scale=bst.huber_scale
        )
        cands = {
            "bake": np.where(tw.sum(axis=0)[:, None] > 0, bake, basef).reshape(ph, pw, 3),
            "unregistered": fz.estimate0,
            "fused": fz.estimate,
        }
        for name, make in makers.items():
            cands[name] = make(fz.estimate)
        seen = np.zeros((ph, pw), dtype=bool)
        for j in np.flatnonzero(used & train):
            seen |= weights[j] > 0
        for j in np.flatnonzero(used & ~train):
            m = weights[j] * (region_patch & seen)
            rr, cc = np.nonzero(m > 0)
            if rr.size < 16:
                continue
            y0, y1 = max(int(rr.min()) - pad, 0), min(int(rr.max()) + pad + 1, ph)
            x0, x1 = max(int(cc.min()) - pad, 0), min(int(cc.max()) + pad + 1, pw)
            mw = m[y0:y1, x0:x1]
            target = patches[j][y0:y1, x0:x1]
            rows.append((float(mw.sum()), {nm: ssim(cands[nm][y0:y1, x0:x1], target, mw) for nm in names}))
    nan = float("nan")
    if len(rows) < 2:
        return dict.fromkeys(names, nan), dict.fromkeys(names[1:], nan)
    w = np.array([r[0] for r in rows])
    w /= w.sum()
    table = {nm: np.array([r[1][nm] for r in rows]) for nm in names}
    scores = {nm: float((w * table[nm]).sum()) for nm in names}
    n_eff = 1.0 / float((w**2).sum())
    gain_t = {}
    for nm in names[1:]:
        d = table[nm] - table["bake"]
        mean = float((w * d).sum())
        se = float(np.sqrt((w * (d - mean) ** 2).sum() / max(n_eff - 1.0, 1.0)))
        gain_t[nm] = mean / se if se > 0 else (np.inf if mean > 0 else -np.inf if mean < 0 else 0.0)
    return scores, gain_t


def _paste(
    image: UInt8Array, patch: Float32Array, alpha: Float32Array, box: tuple[int, int, int, int]
) -> UInt8Array:
    """``image`` (S, S, 3) with ``patch`` (ph, pw, 3) blended into ``box`` by ``alpha`` (ph, pw)."""
    r0, r1, c0, c1 = box
    out = image.copy()
    cur = out[r0:r1, c0:c1].astype(np.float32)
    mixed = alpha[..., None] * patch + (1.0 - alpha[..., None]) * cur
    out[r0:r1, c0:c1] = np.clip(np.rint(mixed), 0, 255).astype(np.uint8)
    return out
