"""Limb agreement (issue #13 point 1): known answers on synthetic keypoints, and the output pose pass.

The pose pass runs on the fake "red blob" BlazePose of ``test_pose_video.py``; no model files needed.
"""

import math
import threading
from typing import Any

import numpy as np
import pytest
from test_pose_video import clip, fake_model

from solvers.errors import SolverInputError
from solvers.quality.frames import missed_detections
from solvers.quality.limbs import LIMB_NAMES, LimbAgreement, limb_agreement, output_pose_pass, rescale_pixels
from solvers.source import blazepose as bp
from solvers.source.pose_video import PoseVideoJob
from solvers.source.tracking import Pin

F = 10
FOREARM_L = LIMB_NAMES.index("left_forearm")
REPORT_KEYS = {
    "visible_median_deg", "occluded_median_deg", "frames_with_limb_over_45deg", "per_limb_median_deg",
    "frames_compared",
}  # fmt: skip

#: A standing person, image pixels; left and right limbs point in clearly different directions.
TEMPLATE = np.zeros((33, 2))
TEMPLATE[:11] = (100.0, 60.0)  # the face
TEMPLATE[[11, 12]] = (115.0, 100.0), (85.0, 100.0)  # shoulders (the person's left is image right)
TEMPLATE[[13, 14]] = (130.0, 140.0), (75.0, 145.0)  # elbows
TEMPLATE[[15, 16]] = (150.0, 180.0), (55.0, 185.0)  # wrists: left forearm (20, 40), right (-20, 40)
TEMPLATE[[17, 19, 21]] = (152.0, 190.0)
TEMPLATE[[18, 20, 22]] = (53.0, 195.0)
TEMPLATE[[23, 24]] = (110.0, 200.0), (90.0, 200.0)  # hips
TEMPLATE[[25, 26]] = (125.0, 260.0), (80.0, 262.0)  # knees
TEMPLATE[[27, 28]] = (120.0, 320.0), (70.0, 322.0)  # ankles
TEMPLATE[[29, 31]] = (125.0, 330.0)
TEMPLATE[[30, 32]] = (65.0, 332.0)
#: Each landmark's mirror twin: left and right exchanged (the face and centre points kept).
LR_SWAP = np.array([0, 4, 5, 6, 1, 2, 3, 8, 7, 10, 9, *[i + d for i in range(11, 33, 2) for d in (1, 0)]])


def _motion(n: int = F, seed: int = 0) -> np.ndarray:
    """(n, 33, 2) the template turned (up to ±40°) and moved, differently in each frame."""
    rng = np.random.default_rng(seed)
    out = np.empty((n, 33, 2))
    for f in range(n):
        a = math.radians(rng.uniform(-40.0, 40.0))
        r = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        out[f] = (TEMPLATE - TEMPLATE[23]) @ r.T + rng.uniform(100.0, 400.0, size=2)
    return out


def _turn_left_wrist(kp: np.ndarray, frames: Any, deg: float) -> np.ndarray:
    """A copy with the left wrist turned about the left elbow by ``deg`` (image y down: + is clockwise).

    Turning the left forearm (20, 40) by +90° gives (-40, 20)... which is nearer the right forearm
    (-20, 40): a tie between the straight and the swapped reading. So these tests turn it by -deg,
    away from its twin, where the swap cannot help.
    """
    out = kp.copy()
    a = math.radians(-deg)
    r = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    out[frames, 15] = (kp[frames, 15] - kp[frames, 13]) @ r.T + kp[frames, 13]
    return out


def _run(src: np.ndarray, out: np.ndarray, **kw: Any) -> LimbAgreement:
    vis = kw.pop("vis", np.full(src.shape[:2], 0.9))
    s_found = kw.pop("source_found", np.ones(src.shape[0], bool))
    o_found = kw.pop("output_found", np.ones(src.shape[0], bool))
    return limb_agreement(src, vis, s_found, out, o_found, **kw)


def test_identical_tracks_agree_exactly() -> None:
    src = _motion()
    r = _run(src, src.copy())
    assert r.frames_compared == F and r.compared.all()
    assert r.angle_deg.shape == (F, 8) and r.occluded.shape == (F, 8) and r.swapped.shape == (F, 4)
    np.testing.assert_allclose(r.angle_deg, 0.0, atol=1e-6)
    assert r.visible_median_deg == pytest.approx(0.0, abs=1e-6)
    assert math.isnan(r.occluded_median_deg)  # every limb visible: no occluded sample
    assert r.frames_with_limb_over_45deg == 0.0
    assert list(r.per_limb_median_deg) == list(LIMB_NAMES)
    assert not r.swapped.any()
    rep = r.as_report()
    assert set(rep) == REPORT_KEYS and rep["occluded_median_deg"] is None and rep["frames_compared"] == F


def test_a_bigger_person_elsewhere_in_the_same_pose_agrees() -> None:
    src = _motion()
    out = 1.7 * src + (250.0, -40.0)  # directions only: size and place do not count
    np.testing.assert_allclose(_run(src, out).angle_deg, 0.0, atol=1e-6)


def test_a_stretched_render_agrees_once_rescaled() -> None:
    """The source footage 1768x994 rendered at 1280x720 (the demo): per-axis scales 0.7240, 0.7243."""
    src = _motion() * (4.0, 1.5)  # spread over the 1768x994 picture
    out_px = rescale_pixels(src, (1768, 994), (1280, 720))
    np.testing.assert_allclose(
        rescale_pixels([[10.0, 20.0]], (100, 50), (200, 200)), [[20.0, 80.0]]
    )  # known answer
    np.testing.assert_allclose(
        _run(src, rescale_pixels(out_px, (1280, 720), (1768, 994))).angle_deg, 0.0, atol=1e-9
    )
    squeezed = _run(src, rescale_pixels(src, (1768, 994), (1768, 497)))  # not rescaled: the angles change
    assert np.nanmax(squeezed.angle_deg) > 5.0


@pytest.mark.parametrize(("k", "median"), [(3, 0.0), (7, 90.0)])
def test_one_forearm_turned_90deg_in_k_of_f_frames(k: int, median: float) -> None:
    src = _motion()
    frames = np.arange(F)[np.random.default_rng(k).permutation(F)[:k]]
    r = _run(src, _turn_left_wrist(src, frames, 90.0))
    assert r.frames_with_limb_over_45deg == pytest.approx(k / F)
    np.testing.assert_allclose(r.angle_deg[frames, FOREARM_L], 90.0, atol=1e-6)
    others = np.ones((F, 8), bool)
    others[frames, FOREARM_L] = False
    np.testing.assert_allclose(r.angle_deg[others], 0.0, atol=1e-6)
    assert r.per_limb_median_deg["left_forearm"] == pytest.approx(median, abs=1e-6)
    assert r.per_limb_median_deg["right_forearm"] == pytest.approx(0.0, abs=1e-6)
    assert not r.swapped.any()
    assert r.visible_median_deg == pytest.approx(0.0, abs=1e-6)  # k of 8 F samples are off


def test_the_45deg_count_is_strictly_over() -> None:
    src = _motion()
    assert _run(src, _turn_left_wrist(src, [0, 1], 44.9)).frames_with_limb_over_45deg == 0.0
    r = _run(src, _turn_left_wrist(src, [0, 1], 45.1))
    assert r.frames_with_limb_over_45deg == pytest.approx(2 / F)


def test_a_left_right_swap_in_the_output_is_not_counted() -> None:
    src = _motion()
    r = _run(src, src[:, LR_SWAP])
    np.testing.assert_allclose(r.angle_deg, 0.0, atol=1e-6)
    assert r.swapped.all() and r.frames_with_limb_over_45deg == 0.0
    # Decided per frame and limb type: arms swapped in frames 2 and 5 only, the legs never.
    out = src.copy()
    arms = [11, 12, 13, 14, 15, 16]
    for f in (2, 5):
        out[f, arms] = src[f, [12, 11, 14, 13, 16, 15]]
    r = _run(src, out)
    np.testing.assert_allclose(r.angle_deg, 0.0, atol=1e-6)
    expect = np.zeros((F, 4), bool)
    expect[[2, 5], :2] = True
    np.testing.assert_array_equal(r.swapped, expect)


def test_a_swapped_output_with_a_turned_forearm_keeps_the_forearm_off() -> None:
    src = _motion()
    r = _run(src, _turn_left_wrist(src, slice(None), 90.0)[:, LR_SWAP])
    assert r.swapped.all()
    np.testing.assert_allclose(r.angle_deg[:, FOREARM_L], 90.0, atol=1e-6)


def test_occluded_limbs_are_split_by_the_source_visibility() -> None:
    src = _motion()
    vis = np.full((F, 33), 0.9)
    vis[:, 15] = 0.2  # the left wrist hidden: the left forearm is occluded, its upper arm is not
    vis[:, 27] = 0.5  # exactly at the threshold: visible
    r = _run(src, _turn_left_wrist(src, slice(None), 90.0), vis=vis)
    expect = np.zeros((F, 8), bool)
    expect[:, FOREARM_L] = True
    np.testing.assert_array_equal(r.occluded, expect)
    assert r.occluded_median_deg == pytest.approx(90.0)
    assert r.visible_median_deg == pytest.approx(0.0, abs=1e-6)
    assert r.frames_with_limb_over_45deg == 1.0  # occluded limbs count there too
    everything = _run(src, src.copy(), vis=vis, visibility_threshold=0.95)
    assert everything.occluded.all() and math.isnan(everything.visible_median_deg)
    assert everything.as_report()["visible_median_deg"] is None


def test_frames_without_a_person_are_not_compared() -> None:
    src = _motion()
    out = _turn_left_wrist(src, range(5), 90.0)  # off in frames 0-4
    out[[0, 1]] = np.nan  # nobody found in the output there
    o_found = np.ones(F, bool)
    o_found[[0, 1]] = False
    s_found = np.ones(F, bool)
    s_found[2] = False  # the source person lost
    r = _run(src, out, output_found=o_found, source_found=s_found)
    assert r.frames_compared == 7
    np.testing.assert_array_equal(r.compared, o_found & s_found)
    assert np.isnan(r.angle_deg[[0, 1, 2]]).all()
    assert r.frames_with_limb_over_45deg == pytest.approx(2 / 7)  # frames 3 and 4 of the 7
    nobody = _run(src, out, output_found=np.zeros(F, bool))
    assert nobody.frames_compared == 0 and np.isnan(nobody.angle_deg).all()
    assert nobody.as_report() == {
        "visible_median_deg": None, "occluded_median_deg": None, "frames_with_limb_over_45deg": None,
        "per_limb_median_deg": dict.fromkeys(LIMB_NAMES), "frames_compared": 0,
    }  # fmt: skip


def test_report_rounds_degrees_and_fractions() -> None:
    src = _motion(3)
    r = _run(src, _turn_left_wrist(src, [0], 61.23456))
    rep = r.as_report()
    assert rep["per_limb_median_deg"]["left_forearm"] == 0.0
    assert rep["frames_with_limb_over_45deg"] == 0.3333
    one = _run(src, _turn_left_wrist(src, slice(None), 61.23456)).as_report()
    assert one["per_limb_median_deg"]["left_forearm"] == 61.23
    assert all(isinstance(v, float) for v in one["per_limb_median_deg"].values())


def _bad(**change: Any) -> dict[str, Any]:
    src = _motion(4)
    args: dict[str, Any] = {
        "source_keypoints": src, "source_visibility": np.full((4, 33), 0.9),
        "source_found": np.ones(4, bool), "output_keypoints": src.copy(), "output_found": np.ones(4, bool),
    }  # fmt: skip
    args.update(change)
    return args


def _nan_in_frame_1() -> np.ndarray:
    kp = _motion(4)
    kp[1, 15] = np.nan
    return kp


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"source_keypoints": np.zeros((4, 33, 3))}, r"source_keypoints must have shape \(F, 33, 2\)"),
        ({"source_keypoints": np.zeros((4, 17, 2))}, r"source_keypoints must have shape \(F, 33, 2\)"),
        ({"source_keypoints": np.zeros((0, 33, 2))}, "with F >= 1"),
        ({"source_keypoints": "keypoints"}, "numeric array"),
        ({"source_visibility": np.full((4, 32), 0.9)}, r"source_visibility must have shape \(F, 33\)"),
        ({"source_visibility": np.full((4, 33), 1.5)}, r"source_visibility must lie in \[0, 1\]"),
        ({"source_found": np.ones(4, int)}, "source_found must be an .* bool array"),
        ({"output_found": np.ones(3, bool)}, r"output_found must be an \(F,\) = \(4,\) bool array"),
        (
            {"output_keypoints": np.zeros((5, 33, 2))},
            "output_keypoints has 5 frames but source_keypoints has 4",
        ),
        ({"output_keypoints": _nan_in_frame_1()}, "output_keypoints is NaN or inf in frame 1"),
        ({"visibility_threshold": 2.0}, r"visibility_threshold must be in \[0, 1\]"),
    ],
)
def test_bad_inputs_are_one_line_fixable_errors(change: dict[str, Any], match: str) -> None:
    args = _bad(**change)
    with pytest.raises(SolverInputError, match=match) as err:
        limb_agreement(**args)
    assert "\n" not in str(err.value)


def test_nan_where_the_output_has_nobody_is_fine() -> None:
    out = _nan_in_frame_1()
    found = np.array([True, False, True, True])
    assert limb_agreement(**_bad(output_keypoints=out, output_found=found)).frames_compared == 3


@pytest.mark.parametrize(
    ("points", "sizes", "match"),
    [
        (np.zeros((3, 3)), ((10, 10), (20, 20)), r"shape \(\.\.\., 2\)"),
        (np.zeros((3, 2)), ((0, 10), (20, 20)), "from_size must be"),
        (np.zeros((3, 2)), ((10, 10), (20,)), "to_size must be"),
    ],
)
def test_rescale_pixels_bad_inputs(points: np.ndarray, sizes: Any, match: str) -> None:
    with pytest.raises(SolverInputError, match=match):
        rescale_pixels(points, *sizes)


# ------------------------------------------------------------------------------------- output pose pass
class _Counting:
    """A session that counts its runs."""

    def __init__(self, session: Any) -> None:
        self.session, self.calls = session, 0

    def run(self, output_names: Any, feed: Any) -> Any:
        self.calls += 1
        return self.session.run(output_names, feed)


def _counting_model() -> bp.BlazePose:
    m = fake_model()
    return bp.BlazePose(_Counting(m.detector), _Counting(m.landmark))


def _box(centre: np.ndarray) -> tuple[float, float, float, float]:
    x, y = (float(v) for v in centre)
    return (x - 20.0, y - 50.0, x + 20.0, y + 50.0)


def test_one_pass_gives_the_missed_detections_and_the_pinned_track() -> None:
    frames, centres = clip(20, gap=(8,))
    model = _counting_model()
    pin = Pin(0, box=_box(centres[0]))
    fractions: list[float] = []
    r = output_pose_pass(frames, model, pin, fps=30.0, progress=fractions.append)
    assert r is not None and r.note == "" and r.start == 0
    alone = missed_detections(frames, fake_model())
    assert alone is not None
    np.testing.assert_array_equal(r.missed.per_frame_missing, alone.per_frame_missing)
    np.testing.assert_array_equal(r.missed.person_found, alone.person_found)
    assert r.missed.frames_without_person == 1
    tracked = PoseVideoJob(frames, fake_model(), fps=30.0, pin=pin).run()
    np.testing.assert_array_equal(r.found, ~tracked.lost)
    np.testing.assert_allclose(r.keypoints[r.found], tracked.keypoints_2d[r.found])
    assert r.found.sum() == 19 and not r.found[8]
    # One pass: every frame's detector run is made once; the tracker's repeats were answered.
    assert model.detector.calls == r.detector_runs == 20
    assert model.landmark.calls == r.landmark_runs and r.reused_runs > 0
    assert fractions == pytest.approx([(i + 1) / 20 for i in range(20)])
    # The output is the source: the limbs agree wherever both were found.
    la = limb_agreement(tracked.keypoints_2d, tracked.visibility, ~tracked.lost, r.keypoints, r.found)
    assert la.frames_compared == 19
    np.testing.assert_allclose(la.angle_deg[la.compared], 0.0, atol=1e-9)


def test_the_track_starts_at_the_pin_frame() -> None:
    frames, centres = clip(12)
    r = output_pose_pass(iter(frames), fake_model(), Pin(4, box=_box(centres[4])), fps=30.0)
    assert r is not None and r.start == 4 and r.missed.n_frames == 12
    assert not r.found[:4].any() and r.found[4:].all()
    assert np.isnan(r.keypoints[:4]).all() and (r.visibility[:4] == 0).all()
    np.testing.assert_allclose(0.5 * (r.keypoints[4:, 23] + r.keypoints[4:, 24]), centres[4:], atol=2.5)


def test_nobody_at_the_pin_still_counts_every_frame() -> None:
    frames, _ = clip(6)
    r = output_pose_pass(frames, fake_model(), Pin(1, point=(300.0, 20.0)), fps=30.0)
    assert r is not None and r.missed.n_frames == 6 and r.missed.frames_without_person == 0
    assert not r.found.any() and r.note == "no person found at the pinned point 300,20 in frame 2"
    past = output_pose_pass(frames, fake_model(), Pin(9, point=(100.0, 120.0)), fps=30.0)
    assert past is not None and not past.found.any() and "past the clip's 6 frames" in past.note


def test_output_pose_pass_cancels_and_refuses_bad_input() -> None:
    frames, centres = clip(6)
    cancelled = threading.Event()
    cancelled.set()
    assert (
        output_pose_pass(frames, fake_model(), Pin(0, box=_box(centres[0])), fps=30.0, cancelled=cancelled)
        is None
    )
    with pytest.raises(SolverInputError, match=r"pin must be a solvers\.source\.tracking\.Pin"):
        output_pose_pass(frames, fake_model(), (0, 100.0, 120.0), fps=30.0)  # type: ignore[arg-type]
    with pytest.raises(SolverInputError, match="fps must be a positive"):
        output_pose_pass(frames, fake_model(), Pin(0, box=_box(centres[0])), fps=0.0)
    with pytest.raises(SolverInputError, match="at least 1 frame"):
        output_pose_pass([], fake_model(), Pin(0, box=_box(centres[0])), fps=30.0)
