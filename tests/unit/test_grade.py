"""The character's grade (#15): the source actor's luminance and the target's colour, on synthetic probes."""

import numpy as np
import pytest

from solvers.errors import SolverInputError
from solvers.plate.grade import (
    POWER_RANGE,
    CharacterGrade,
    GradeProbe,
    apply_grade,
    fit_grade,
    identity_grade,
)
from solvers.quality.appearance import lab_to_linear, linear_to_lab


def _region(rng, lab, n=4000, spread=0.15):
    """(n, 3) linear RGB pixels around the colour ``lab`` (shading: a log-normal brightness spread)."""
    base = lab_to_linear(np.asarray(lab, dtype=np.float64))
    return np.clip(base * np.exp(rng.normal(0.0, spread, (n, 1))), 0.0, None)


def test_lab_conversions_known_values_and_round_trip():
    np.testing.assert_allclose(linear_to_lab([1.0, 1.0, 1.0]), [100.0, 0.0, 0.0], atol=1e-6)
    grey = ((119 / 255 + 0.055) / 1.055) ** 2.4  # sRGB 119: L* 50.03 by the CIE formulas
    assert linear_to_lab([grey] * 3)[0] == pytest.approx(50.034, abs=1e-3)
    np.testing.assert_allclose(linear_to_lab([1.0, 0.0, 0.0]), [53.24, 80.09, 67.20], atol=0.01)
    rng = np.random.default_rng(0)
    lab = np.column_stack([rng.uniform(10, 90, 50), rng.uniform(-30, 30, 50), rng.uniform(-30, 30, 50)])
    lin = lab_to_linear(lab)
    ok = np.all((lin >= 0) & (lin <= 1), axis=1)
    np.testing.assert_allclose(linear_to_lab(lin[ok]), lab[ok], atol=1e-6)


def test_apply_grade_is_blenders_asc_cdl():
    g = CharacterGrade(np.array([1.8, 1.2, 1.5]), np.array([0.03, 0.01, 0.02]), 1.3)
    x = np.array([[0.0, 0.1, 0.5], [0.2, 0.0, 1.0]])
    want = np.maximum(x * [1.8, 1.2, 1.5] + [0.03, 0.01, 0.02], 0.0) ** 1.3
    np.testing.assert_allclose(apply_grade(x, g), want, rtol=1e-12)
    ident = identity_grade([0.01, 0.02, 0.0])
    np.testing.assert_allclose(apply_grade([[0.0] * 3, [1.0] * 3], ident), [[0.01, 0.02, 0.0], [1.0] * 3])


def test_the_fit_meets_the_actor_luminance_and_the_target_chroma():
    rng = np.random.default_rng(1)
    target = {"torso": (40.0, 25.0, 12.0), "legs": (30.0, -3.0, -14.0)}  # a maroon shirt, blue-grey trousers
    # The render: the target's colours under a sun too strong and too yellow, with a flatter contrast.
    cast = np.array([1.3, 1.0, 0.6])
    torso, legs = (_region(rng, target[r]) * cast for r in ("torso", "legs"))
    probe = GradeProbe.one_light(2.0 * torso**0.8, 2.0 * legs**0.8)
    # The actor in the shot's light: the target's colours 1.4 x brighter. Brighter, the same chromaticity
    # has a larger a*, b*: the grade trades a little luminance (the goal allows 10 %) for the target's a*b*.
    source = {r: float(linear_to_lab(lab_to_linear(target[r]) * 1.4)[0]) for r in target}
    g = fit_grade(probe, source, target)
    assert POWER_RANGE[0] < g.power < POWER_RANGE[1]
    for r in ("torso", "legs"):
        assert g.luminance_ratio[r] == pytest.approx(1.0, abs=0.02), (r, g.luminance_ratio)
    assert max(g.chroma_delta.values()) < 0.5 and g.notes == ()
    assert 1.0 < g.power < 1.3  # most of the render's flatter contrast (0.8) undone
    # The prediction is the graded probe's own medians.
    lab = np.median(linear_to_lab(apply_grade(g.sun_scale * probe.torso_sun, g)), axis=0)
    np.testing.assert_allclose(g.predicted_lab["torso"], lab, atol=1e-9)
    lifted = fit_grade(probe, source, target, black_rgb=[0.004, 0.004, 0.005])
    np.testing.assert_allclose(apply_grade(np.zeros(3), lifted), [0.004, 0.004, 0.005], rtol=1e-9)
    assert max(abs(v - 1.0) for v in lifted.luminance_ratio.values()) < 0.03


def test_one_region_colour_is_matched_exactly():
    rng = np.random.default_rng(2)
    probe = GradeProbe.one_light(_region(rng, (60.0, 0.0, 20.0)), np.zeros((0, 3)))
    g = fit_grade(probe, {"torso": 50.0}, {"torso": (50.0, 10.0, 5.0)})
    assert g.luminance_ratio["torso"] == pytest.approx(1.0, abs=0.005)
    assert g.chroma_delta["torso"] < 0.5 and g.power == 1.0
    assert g.luminance_ratio["legs"] is None and g.predicted_lab["legs"] is None
    assert g.notes == ("the character's legs was not seen in the probes",)


def test_a_reversed_contrast_is_limited_and_said():
    rng = np.random.default_rng(3)
    probe = GradeProbe.one_light(_region(rng, (70.0, 0.0, 0.0)), _region(rng, (30.0, 0.0, 0.0)))
    g = fit_grade(probe, {"torso": 40.0, "legs": 60.0}, None)  # the actor's legs brighter than the torso
    assert g.power == POWER_RANGE[0] and any("contrast change was limited" in n for n in g.notes)
    assert g.chroma_delta == {"torso": None, "legs": None}


def test_no_source_reference_keeps_the_exposure_and_the_record_round_trips():
    rng = np.random.default_rng(4)
    probe = GradeProbe.one_light(_region(rng, (50.0, 0.0, 0.0)), _region(rng, (40.0, 0.0, 0.0)))
    g = fit_grade(probe, {}, None, black_rgb=[0.01, 0.01, 0.01])
    np.testing.assert_allclose(g.slope_rgb, 0.99)
    np.testing.assert_allclose(g.offset_rgb, 0.01)
    assert g.power == 1.0 and len(g.notes) == 2
    back = CharacterGrade.from_record(g.as_record())
    np.testing.assert_allclose(back.slope_rgb, g.slope_rgb, atol=1e-6)
    assert back.power == g.power and back.notes == g.notes


def test_bad_probe_pixels_are_refused():
    with pytest.raises(SolverInputError, match=r"torso pixels must be two \(N, 3\)"):
        fit_grade(GradeProbe(*(np.zeros((4, 2)),) * 2, *(np.zeros((0, 3)),) * 4), {}, None)
    with pytest.raises(SolverInputError, match="power must be a number"):
        CharacterGrade.from_record({"slope_rgb": [1, 1, 1], "offset_rgb": [0, 0, 0], "power": "x"})


def test_the_lights_balance_follows_the_actors_contrast():
    """A soft-lit actor (small L* spread) gets a mostly ambient light; a hard-lit one a strong sun."""
    rng = np.random.default_rng(5)
    n = 3000
    albedo = {"torso": lab_to_linear((60.0, 10.0, 15.0)), "legs": lab_to_linear((30.0, 0.0, -5.0))}
    # Sun-lit pixels vary with the surface's angle to the sun (0..1.6); the world lights all about evenly.
    cos = {r: rng.uniform(0.0, 1.0, (n, 1)) for r in albedo}
    sun = {r: albedo[r] * 1.6 * cos[r] for r in albedo}
    amb = {r: albedo[r] * 0.4 * np.ones((n, 1)) for r in albedo}
    person_sun, person_amb = np.concatenate(list(sun.values())), np.concatenate(list(amb.values()))
    probe = GradeProbe(sun["torso"], amb["torso"], sun["legs"], amb["legs"], person_sun, person_amb)

    def actor(sun_w, amb_w):
        """The actor's medians and spreads when lit by ``sun_w`` x the sun and ``amb_w`` x the world."""
        out = {}
        for r in albedo:
            lab = linear_to_lab(sun_w * sun[r] + amb_w * amb[r])
            out[r] = (
                float(np.median(lab[:, 0])),
                float(np.percentile(lab[:, 0], 80) - np.percentile(lab[:, 0], 20)),
            )
        return out

    for sun_w, amb_w in ((0.1, 2.0), (1.5, 0.5)):
        ref = actor(sun_w, amb_w)
        g = fit_grade(
            probe, {r: v[0] for r, v in ref.items()}, None, source_spread={r: v[1] for r, v in ref.items()}
        )
        assert g.sun_scale / g.ambient_scale == pytest.approx(sun_w / amb_w, rel=0.35), (sun_w, amb_w, g)
        for r in albedo:
            assert g.luminance_ratio[r] == pytest.approx(1.0, abs=0.03)


def test_the_prediction_goes_through_the_tone_curve():
    """Regression for #15: the grade's predicted figures are those of the compositor's whole branch."""
    rng = np.random.default_rng(6)
    probe = GradeProbe.one_light(rng.uniform(0.0, 3.0, (1000, 3)), rng.uniform(0.0, 3.0, (1000, 3)))
    tone = (np.linspace(0.0, 4.0, 101), np.minimum(np.linspace(0.0, 4.0, 101), 0.9))
    g = fit_grade(probe, {"torso": 50.0, "legs": 40.0}, None, tone=tone)
    assert g.blown_share == 0.0  # the curve holds everything under 0.9 < sRGB 250
    lab = np.median(linear_to_lab(apply_grade(g.sun_scale * probe.torso_sun, g, tone)), axis=0)
    np.testing.assert_allclose(g.predicted_lab["torso"], lab, atol=1e-9)
