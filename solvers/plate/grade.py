"""The character's grade: exposure and contrast from the source actor, colour from the target (issue #15).

No bpy; numpy and scipy. The source actor stood in exactly the light the character must stand in, so
the actor's median luminance per body region (torso, legs) is the reference for the character's
rendered luminance, and the spread of the actor's luminance there (P80 − P20 of L*) for the contrast
of the character's lighting, while the colours (chroma) come from the target person's own footage.
:func:`fit_grade` finds, from the pixels of a few probe renders (:class:`GradeProbe`, each pixel lit
once by the plate estimate's sun alone and once by its world alone), the character's lights and the
ASC-CDL grade of its layer in the compositor (``doasido_addon/render/nodes.py``) that bring the
rendered character there. Five parameters:

* the sun's and the world's strengths (an exposure and a sun/ambient balance, within ``BALANCE_RANGE``
  of the plate estimate's and pulled weakly towards it): a backlit actor in shade gets a soft,
  mostly ambient light, one in the sun a hard one;
* a power (contrast of the tone, kept in ``POWER_RANGE`` and held at 1 unless both regions have a
  reference);
* two luminance-neutral channel slopes (red and blue against green, each in ``CHANNEL_RANGE``: a white
  balance shared by the regions).

The residuals are the graded probe's median L* per region against the actor's (log ratio, in units
of ``LSTAR_SCALE``), its L* spread against the actor's (``SPREAD_SCALE``), its median a*, b* against the
target's (ΔE units), a smooth count of its blown pixels above the allowed share, and weak priors.
Medians and percentiles of samples are not smooth in the parameters, so the Jacobian is by finite
differences on a coarse step (``scipy.optimize.least_squares``, bounded).

The fit is of the exact compositor formula (Blender 5.0's Color Balance node, "Offset/Power/Slope
(ASC-CDL)", verified on bpy 5.0.1: slope and power are Base × Color, offset Base + Color):
``out = max(in · slope + offset, 0) ** power`` per channel, in scene-linear light, straight
(un-premultiplied) alpha. The offset keeps the plate's black lift (``LightingEstimate.black_rgb``):
``offset = black ** (1 / power)``, so black maps to it.

Colours: pixels are **linear** Rec.709 RGB (Blender's scene-linear, sRGB primaries), straight alpha,
float in 0..1 (values above 1 are highlights); CIELAB (D65) of the sRGB-encoded, clipped values, as
``solvers.quality.appearance`` measures footage. Region names: ``solvers.quality.appearance.REGIONS``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares

from ..arrays import FloatArray
from ..errors import SolverInputError
from ..quality.appearance import linear_to_lab
from .lighting import LUMA, srgb_to_linear

REGIONS = ("torso", "legs")
#: The character's contrast change the grade may make (power on linear light).
POWER_RANGE = (0.6, 1.6)
#: Exposure gain range (linear).
GAIN_RANGE = (1.0 / 16.0, 16.0)
#: Per-channel colour slope range relative to luminance.
CHANNEL_RANGE = (0.5, 2.0)
#: The L* error that counts as much as ΔE 1 of chroma: 2 % of the actor's L* (the goal allows 10 %), in
#: log ratio (a region twice too bright costs what one half as bright does).
LSTAR_SCALE = 0.02
#: Pixels per region the fit measures (every k-th of the probe's).
MAX_FIT_SAMPLES = 4000
#: The L* spread error (P80 − P20) that counts as much as ΔE 1 of chroma.
SPREAD_SCALE = 2.0
#: The sun/ambient balance may move this many times either way from the plate estimate's.
BALANCE_RANGE = 30.0
#: Prior widths: the balance (log) and the power stay near the plate estimate's and 1 unless the data say.
BALANCE_PRIOR, POWER_PRIOR = 3.0, 0.5
#: The blown share (above the allowed one) that counts as much as ΔE 1; the default allowed share.
BLOWN_SCALE, DEFAULT_BLOWN_ALLOWED = 0.002, 0.002
#: Linear values at or above which an sRGB-encoded 8-bit channel reads 250 (blown), (250/255 encoded).
BLOWN_LINEAR = float(srgb_to_linear(250 / 255))
#: A tone curve after the grade: (K,) increasing linear inputs and (K,) outputs.
ToneCurve = tuple[FloatArray, FloatArray]


@dataclass(frozen=True)
class GradeProbe:
    """The rendered character's pixels, from probe renders (any number of frames pooled), in two lights.

    Each array is (N, 3) float64 linear RGB, straight alpha, of the same N pixels twice: lit by the sun
    alone (``*_sun``) and by the world (ambient) alone (``*_ambient``), both at the plate estimate's
    strengths. Light transport is linear in the lights' strengths, so ``f_s · sun + f_a · ambient`` is the
    character under the sun scaled by ``f_s`` and the world by ``f_a``.

    Attributes:
        torso_sun, torso_ambient: the torso's pixels (N may be 0).
        legs_sun, legs_ambient: the legs' pixels.
        person_sun, person_ambient: all of the character's opaque pixels (for the blown share).
    """

    torso_sun: FloatArray
    torso_ambient: FloatArray
    legs_sun: FloatArray
    legs_ambient: FloatArray
    person_sun: FloatArray
    person_ambient: FloatArray

    @staticmethod
    def one_light(
        torso: npt.ArrayLike, legs: npt.ArrayLike, person: npt.ArrayLike | None = None
    ) -> GradeProbe:
        """A probe with all pixels in the sun term (the ambient zero): the lights' balance cannot change."""
        t, lg = np.asarray(torso, dtype=np.float64), np.asarray(legs, dtype=np.float64)
        pr = np.concatenate([t, lg]) if person is None else np.asarray(person, dtype=np.float64)
        return GradeProbe(t, np.zeros_like(t), lg, np.zeros_like(lg), pr, np.zeros_like(pr))


@dataclass(frozen=True)
class CharacterGrade:
    """An ASC-CDL grade of the character's layer and what it is predicted to give.

    Attributes:
        slope_rgb: (3,) float64 per-channel slope.
        offset_rgb: (3,) float64 per-channel offset (the black lift through the power).
        power: the power on all channels (contrast; 1 = none).
        sun_scale: the factor on the plate estimate's sun strength for the character's render.
        ambient_scale: the factor on the plate estimate's world (ambient) strength.
        predicted_lab: region -> (L*, a*, b*) medians of the graded probe pixels (None: no pixel).
        luminance_ratio: region -> predicted median L* / the source actor's (None: not measured).
        chroma_delta: region -> predicted a*b* distance to the target footage's median (None: no target).
        blown_share: predicted share of the probe pixels with a channel at 250 or more after the grade.
        notes: what limited the fit (a clamped power, gain or colour slope; a region not measured).
    """

    slope_rgb: FloatArray
    offset_rgb: FloatArray
    power: float
    sun_scale: float = 1.0
    ambient_scale: float = 1.0
    predicted_lab: Mapping[str, tuple[float, float, float] | None] = field(default_factory=dict)
    luminance_ratio: Mapping[str, float | None] = field(default_factory=dict)
    chroma_delta: Mapping[str, float | None] = field(default_factory=dict)
    blown_share: float | None = None
    notes: tuple[str, ...] = ()

    def as_record(self) -> dict[str, object]:
        """JSON-ready (the render's cache and report)."""
        return {
            "slope_rgb": [round(float(v), 6) for v in self.slope_rgb],
            "offset_rgb": [round(float(v), 6) for v in self.offset_rgb],
            "power": round(float(self.power), 6),
            "sun_scale": round(float(self.sun_scale), 6),
            "ambient_scale": round(float(self.ambient_scale), 6),
            "predicted_lab": {
                r: None if v is None else [round(x, 2) for x in v] for r, v in self.predicted_lab.items()
            },
            "luminance_ratio": {
                r: None if v is None else round(v, 4) for r, v in self.luminance_ratio.items()
            },
            "chroma_delta": {r: None if v is None else round(v, 3) for r, v in self.chroma_delta.items()},
            "blown_share": None if self.blown_share is None else round(self.blown_share, 5),
            "notes": list(self.notes),
        }

    @staticmethod
    def from_record(rec: Mapping[str, object]) -> CharacterGrade:
        """The grade stored by :meth:`as_record`."""

        def vec(name: str) -> FloatArray:
            v = rec[name]
            if not isinstance(v, list) or len(v) != 3:
                raise SolverInputError(f"grade record's {name} must be 3 numbers, got {v!r}")
            return np.array([float(x) for x in v])

        power = rec["power"]
        if not isinstance(power, int | float):
            raise SolverInputError(f"grade record's power must be a number, got {power!r}")
        notes = rec.get("notes", [])
        kept = tuple(str(n) for n in notes) if isinstance(notes, list) else ()
        scales = []
        for k in ("sun_scale", "ambient_scale"):
            v = rec.get(k, 1.0)
            if not isinstance(v, int | float) or v < 0:
                raise SolverInputError(f"grade record's {k} must be a number >= 0, got {v!r}")
            scales.append(float(v))
        return CharacterGrade(
            vec("slope_rgb"), vec("offset_rgb"), float(power), scales[0], scales[1], notes=kept
        )


def identity_grade(black_rgb: npt.ArrayLike | None = None) -> CharacterGrade:
    """The plain black lift (slope ``1 − b``, offset ``b``, power 1): no exposure, contrast or colour."""
    b = np.zeros(3) if black_rgb is None else np.clip(np.asarray(black_rgb, dtype=np.float64), 0.0, 0.5)
    return CharacterGrade(1.0 - b, b.copy(), 1.0)


def apply_grade(
    linear_rgb: npt.ArrayLike, grade: CharacterGrade, tone: ToneCurve | None = None
) -> FloatArray:
    """The compositor's ASC-CDL on (..., 3) linear RGB: ``max(in · slope + offset, 0) ** power``, then tone.

    ``tone``: the roll-off curve after the grade, (xs, ys) increasing samples (linear light), applied per
    channel by linear interpolation and held flat beyond the last sample; None for none.
    """
    x = np.asarray(linear_rgb, dtype=np.float64)
    out: FloatArray = np.maximum(x * grade.slope_rgb + grade.offset_rgb, 0.0) ** grade.power
    if tone is not None:
        out = np.interp(out, tone[0], tone[1])
    return out


def _median_lab(px: FloatArray) -> tuple[float, float, float] | None:
    if px.shape[0] == 0:
        return None
    m = np.median(linear_to_lab(px), axis=0)
    return float(m[0]), float(m[1]), float(m[2])


def _check_probe(probe: GradeProbe) -> dict[str, FloatArray]:
    out = {}
    for r in (*REGIONS, "person"):
        sun = np.asarray(getattr(probe, f"{r}_sun"), dtype=np.float64)
        amb = np.asarray(getattr(probe, f"{r}_ambient"), dtype=np.float64)
        if sun.ndim != 2 or sun.shape[1] != 3 or sun.shape != amb.shape or not np.all(np.isfinite(sun + amb)):
            raise SolverInputError(
                f"the probe's {r} pixels must be two (N, 3) finite linear RGB arrays, got {sun.shape} and "
                f"{amb.shape}"
            )
        out[f"{r}_sun"], out[f"{r}_ambient"] = sun, amb
    return out


def _spread(lstar: FloatArray) -> float:
    p20, p80 = np.percentile(lstar, [20.0, 80.0])
    return float(p80 - p20)


def fit_grade(
    probe: GradeProbe,
    source_lstar: Mapping[str, float | None],
    target_lab: Mapping[str, Sequence[float] | None] | None,
    black_rgb: npt.ArrayLike | None = None,
    *,
    source_spread: Mapping[str, float | None] | None = None,
    blown_allowed: float = DEFAULT_BLOWN_ALLOWED,
    tone: ToneCurve | None = None,
) -> CharacterGrade:
    """The character's lights and grade from its probe pixels, the source actor and the target's colour.

    Args:
        probe: the rendered (ungraded) character's pixels per region, in the sun and in the ambient light.
        source_lstar: region -> the source actor's median L* there (None or missing: not measured).
        target_lab: region -> the target footage's median (L*, a*, b*) there, or None (no target footage:
            the render's own colours are kept).
        black_rgb: (3,) linear black lift of the plate (``LightingEstimate.black_rgb``), or None.
        source_spread: region -> the actor's L* spread there (P80 − P20, ``RegionAppearance.lstar_spread``):
            the contrast the light gives it; None to leave the lights' balance at the plate estimate's.
        blown_allowed: the share of the character's pixels that may be blown (a channel at 250 or more).
        tone: the compositor's roll-off curve after the grade (see :func:`apply_grade`), or None.

    Returns:
        The grade and its predicted figures on the probe pixels.

    Raises:
        SolverInputError: bad probe pixels or references.
    """
    px = _check_probe(probe)
    b = np.zeros(3) if black_rgb is None else np.clip(np.asarray(black_rgb, dtype=np.float64), 0.0, 0.5)
    seen = [r for r in REGIONS if px[f"{r}_sun"].shape[0] > 0]
    refs = {r: source_lstar.get(r) for r in seen}
    lum_regions = [r for r in seen if refs[r] is not None and 0.0 < float(refs[r] or 0.0) < 100.0]
    tgt = {} if target_lab is None else {r: target_lab.get(r) for r in seen if target_lab.get(r) is not None}
    given = {} if source_spread is None else {r: source_spread.get(r) for r in lum_regions}
    spreads: dict[str, float] = {r: float(v) for r, v in given.items() if v is not None and v > 0}
    has_ambient = any(float(np.abs(px[f"{r}_ambient"]).sum()) > 0 for r in seen)
    free_balance = bool(spreads) and has_ambient
    notes: list[str] = [f"the character's {r} was not seen in the probes" for r in REGIONS if r not in seen]
    notes += [f"no source actor {r} to match its luminance" for r in seen if r not in lum_regions]
    stride = {k: max(1, v.shape[0] // MAX_FIT_SAMPLES) for k, v in px.items()}
    samples = {k: v[:: stride[k]] for k, v in px.items()}
    free = {"power": len(lum_regions) == 2}

    def unpack(x: FloatArray) -> CharacterGrade:
        power = min(max(float(x[1]), POWER_RANGE[0]), POWER_RANGE[1]) if free["power"] else 1.0
        w = np.array([math.exp(x[2]), 0.0, math.exp(x[3])])
        w[1] = (1.0 - LUMA[0] * w[0] - LUMA[2] * w[2]) / LUMA[1]
        sun = math.exp(x[0])
        ambient = math.exp(x[0] + x[4]) if free_balance else sun
        return CharacterGrade(w * (1.0 - b), b ** (1.0 / power), power, sun, ambient)

    def lit(grade: CharacterGrade, name: str) -> FloatArray:
        mix = grade.sun_scale * samples[f"{name}_sun"] + grade.ambient_scale * samples[f"{name}_ambient"]
        return apply_grade(mix, grade, tone)

    def residuals(x: FloatArray) -> FloatArray:
        grade = unpack(x)
        res = [x[2] / 2.0, x[3] / 2.0, (grade.power - 1.0) / POWER_PRIOR, x[4] / BALANCE_PRIOR]
        for r in seen:
            lab = linear_to_lab(lit(grade, r))
            if lab.shape[0] == 0:
                continue
            m = np.median(lab, axis=0)
            if r in lum_regions:
                res.append(math.log(max(float(m[0]), 1e-3) / float(refs[r] or 1.0)) / LSTAR_SCALE)
            if r in spreads:
                res.append((_spread(lab[:, 0]) - spreads[r]) / SPREAD_SCALE)
            t = tgt.get(r)
            if t is not None:
                res += [m[1] - float(t[1]), m[2] - float(t[2])]
        person = lit(grade, "person")
        if person.shape[0]:  # a smooth count of the blown pixels above the allowed share
            soft = float(np.mean(1.0 / (1.0 + np.exp(-(person.max(axis=1) - BLOWN_LINEAR) / 0.02))))
            res.append(max(0.0, soft - blown_allowed) / BLOWN_SCALE)
        return np.array(res)

    lo_w, hi_w = (math.log(v) for v in CHANNEL_RANGE)
    lower = [math.log(GAIN_RANGE[0]), POWER_RANGE[0], lo_w, lo_w, -math.log(BALANCE_RANGE)]
    upper = [math.log(GAIN_RANGE[1]), POWER_RANGE[1], hi_w, hi_w, math.log(BALANCE_RANGE)]
    x0 = np.array([0.0, 1.0, 0.0, 0.0, 0.0])

    def solve() -> tuple[FloatArray, float]:
        # Medians of samples are not smooth in the grade: finite differences on a coarse (1 %) step.
        scale = [0.5, 0.2, 0.2, 0.2, 0.5]
        fit = least_squares(residuals, x0, bounds=(lower, upper), diff_step=1e-2, x_scale=scale)
        return np.asarray(fit.x, dtype=np.float64), float(fit.cost)

    x, cost = solve() if lum_regions or tgt else (x0, 0.0)
    if free["power"]:  # from a bad start the contrast can stall the fit: the exposure alone, if better
        free["power"] = False
        flat, flat_cost = solve()
        if flat_cost < cost:
            x = flat
            notes.append("the fit with a contrast change ended worse than without: exposure only")
        else:
            free["power"] = True
    free_power = free["power"]
    grade = unpack(x)
    if free_power and (x[1] <= POWER_RANGE[0] + 1e-3 or x[1] >= POWER_RANGE[1] - 1e-3):
        bound = POWER_RANGE[0] if x[1] < 1.0 else POWER_RANGE[1]
        grade = CharacterGrade(
            grade.slope_rgb, b ** (1.0 / bound), bound, grade.sun_scale, grade.ambient_scale
        )
        notes.append(f"the contrast change was limited to a power of {grade.power:.2g}")
    if np.any(np.abs(x[2:4]) >= hi_w - 1e-3):
        notes.append("the colour change was limited to ×0.5–2 per channel")
    if free_balance and abs(x[4]) >= math.log(BALANCE_RANGE) - 1e-3:
        notes.append(f"the sun/ambient balance was limited to ×{BALANCE_RANGE:g} of the plate estimate's")
    return _predict(grade, px, source_lstar, tgt, notes, tone)


def _predict(
    grade: CharacterGrade,
    px: dict[str, FloatArray],
    source_lstar: Mapping[str, float | None],
    tgt: Mapping[str, Sequence[float] | None],
    notes: list[str],
    tone: ToneCurve | None,
) -> CharacterGrade:
    lab, ratio, chroma = {}, {}, {}
    for r in REGIONS:
        graded = apply_grade(
            grade.sun_scale * px[f"{r}_sun"] + grade.ambient_scale * px[f"{r}_ambient"], grade, tone
        )
        m = _median_lab(graded)
        lab[r] = m
        src = source_lstar.get(r)
        ratio[r] = m[0] / float(src) if m is not None and src else None
        t = tgt.get(r)
        chroma[r] = (
            math.hypot(m[1] - float(t[1]), m[2] - float(t[2])) if m is not None and t is not None else None
        )
    person = apply_grade(
        grade.sun_scale * px["person_sun"] + grade.ambient_scale * px["person_ambient"], grade, tone
    )
    blown = float(np.mean(np.any(person >= BLOWN_LINEAR, axis=1))) if person.shape[0] else None
    return CharacterGrade(
        grade.slope_rgb, grade.offset_rgb, grade.power, grade.sun_scale, grade.ambient_scale, lab, ratio,
        chroma, blown, tuple(notes),
    )  # fmt: skip
