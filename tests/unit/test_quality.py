"""Quality-report metrics (issue #6 §4): consecutive-frame SSIM, missed detections, foot skate.

Known answers from synthetic inputs; SSIM against a slow straightforward reference (scipy.ndimage).
The one real-model test skips when the BlazePose ONNX models (``make models``) or onnxruntime are absent.
"""

from __future__ import annotations

import importlib.util
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import cv2
import numpy as np
import pytest

from solvers.errors import ModelFileError, SolverInputError
from solvers.quality.frames import missed_detections, ssim_consecutive
from solvers.quality.skate import FootSkate, foot_skate
from solvers.source.blazepose import NUM_LANDMARKS, Detection, LandmarkResult, Roi
from tests.helpers.images import reference_luma_ssim

ROOT = Path(__file__).resolve().parents[2]
RNG_SEED = 6


# --------------------------------------------------------------------------------------------------
# SSIM


def _textured(h: int = 48, w: int = 64, seed: int = RNG_SEED) -> np.ndarray:
    """(h, w, 3) uint8 BGR: smooth gradients plus noise, so SSIM has structure to compare."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.stack([xx * 3.0, yy * 4.0, (xx + yy) * 2.0], axis=-1) % 256
    return np.clip(base + rng.normal(0, 20, (h, w, 3)), 0, 255).astype(np.uint8)


def test_identical_frames_give_one() -> None:
    f = _textured()
    r = ssim_consecutive([f, f.copy(), f.copy()])
    assert r.n_frames == 3
    assert r.per_pair.shape == (2,)
    np.testing.assert_allclose(r.per_pair, 1.0, atol=1e-12)
    assert r.mean == pytest.approx(1.0, abs=1e-12)
    assert r.min == pytest.approx(1.0, abs=1e-12)
    assert r.size == (64, 48)


def test_known_change_matches_reference() -> None:
    a = _textured()
    b = a.copy()
    b[10:30, 20:50] = np.clip(b[10:30, 20:50].astype(int) + 40, 0, 255).astype(np.uint8)  # brighter patch
    b[:, :8] = 0  # a dark band at the border
    r = ssim_consecutive([a, b])
    ref = reference_luma_ssim(a, b)
    assert ref < 0.95
    assert r.per_pair[0] == pytest.approx(ref, abs=1e-6)


def test_gray_frames_match_reference() -> None:
    rng = np.random.default_rng(RNG_SEED)
    a = rng.integers(0, 256, (40, 30), dtype=np.uint8)
    b = np.clip(a.astype(int) + rng.integers(-30, 30, a.shape), 0, 255).astype(np.uint8)
    r = ssim_consecutive([a, b])
    assert r.per_pair[0] == pytest.approx(reference_luma_ssim(a, b), abs=1e-6)


def test_argmin_finds_an_inserted_cut_and_streams_from_a_generator() -> None:
    seen: list[int] = []

    def clip() -> Iterator[np.ndarray]:
        a, b = _textured(seed=1), _textured(seed=2)
        for i in range(8):
            seen.append(i)
            # frames 0..4 slowly brighten one scene, the cut is between frame 4 and frame 5
            yield np.clip(a.astype(int) + i, 0, 255).astype(np.uint8) if i < 5 else b

    r = ssim_consecutive(clip())
    assert seen == list(range(8))
    assert r.n_frames == 8
    assert r.per_pair.shape == (7,)
    assert r.argmin == 4
    assert r.min == r.per_pair[4] < 0.5
    assert np.all(np.delete(r.per_pair, 4) > 0.9)
    assert r.mean == pytest.approx(float(r.per_pair.mean()))


def test_max_side_downscales_before_comparing() -> None:
    a = _textured(96, 128)
    b = np.roll(a, 2, axis=1)
    r = ssim_consecutive([a, b], max_side=64)
    assert r.size == (64, 48)

    def small(img: np.ndarray) -> np.ndarray:
        y = 0.114 * img[..., 0] + 0.587 * img[..., 1] + 0.299 * img[..., 2]
        return np.asarray(cv2.resize(y.astype(np.float64), (64, 48), interpolation=cv2.INTER_AREA))

    assert r.per_pair[0] == pytest.approx(reference_luma_ssim(small(a), small(b)), abs=1e-6)
    # a max_side above the size changes nothing
    full = ssim_consecutive([a, b])
    assert ssim_consecutive([a, b], max_side=500).per_pair[0] == full.per_pair[0]


@pytest.mark.parametrize(
    ("frames", "kwargs", "match"),
    [
        ([], {}, "at least 2 frames, got 0"),
        ([np.zeros((8, 8, 3), np.uint8)], {}, "at least 2 frames, got 1"),
        ([np.zeros((8, 8, 3), np.uint8), np.zeros((8, 9, 3), np.uint8)], {}, "same size"),
        ([np.zeros((8, 8, 3), np.float32)] * 2, {}, "uint8"),
        ([np.zeros((8, 8, 4), np.uint8)] * 2, {}, r"\(H, W, 3\)"),
        ([np.zeros((16, 16), np.uint8)] * 2, {"max_side": 8}, "max_side must be an integer >= 11"),
        ([np.zeros((16, 16), np.uint8)] * 2, {"sigma": 0.0}, "sigma must be"),
    ],
)
def test_ssim_bad_inputs(frames: list[np.ndarray], kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(SolverInputError, match=match):
        ssim_consecutive(frames, **kwargs)


# --------------------------------------------------------------------------------------------------
# Missed detections


def _landmarks(visibility: np.ndarray, flag: float, roi: Roi) -> LandmarkResult:
    return LandmarkResult(
        keypoints=np.zeros((NUM_LANDMARKS, 3)),
        visibility=np.asarray(visibility, dtype=np.float64),
        presence=np.ones(NUM_LANDMARKS),
        flag=flag,
        world=np.zeros((NUM_LANDMARKS, 3)),
        next_roi=roi,
        roi=roi,
        mask_roi=np.zeros((256, 256), np.float32),
        T_image_from_roi=np.zeros((2, 3)),
    )


class FakePose:
    """Test double of BlazePose's per-image interface: a script of (detected, flag, visibility) per frame.

    The frame index is read from pixel (0, 0), so the double also checks that each call gets its frame.
    """

    def __init__(self, script: Sequence[tuple[bool, float, np.ndarray]]) -> None:
        self.script = script
        self.detect_calls: list[int] = []
        self.landmark_calls: list[int] = []

    def detect(self, image_bgr: Any) -> list[Detection]:
        i = int(np.asarray(image_bgr)[0, 0, 0])
        self.detect_calls.append(i)
        if not self.script[i][0]:
            return []
        kp = np.array([[32.0, 32.0], [32.0, 10.0], [0.0, 0.0], [0.0, 0.0]])
        return [Detection(np.array([10.0, 5.0, 54.0, 60.0]), kp, 0.9)]

    def landmarks(self, image_bgr: Any, roi: Roi) -> LandmarkResult:
        i = int(np.asarray(image_bgr)[0, 0, 0])
        self.landmark_calls.append(i)
        assert roi.side > 0
        _, flag, vis = self.script[i]
        return _landmarks(vis, flag, roi)


def _vis(n_low: int) -> np.ndarray:
    """(33,) visibilities with exactly n_low below 0.5 (one of them exactly at 0.5 counts as visible)."""
    v = np.full(NUM_LANDMARKS, 0.9)
    v[:n_low] = 0.1
    v[NUM_LANDMARKS - 1] = 0.5 if n_low < NUM_LANDMARKS else 0.1
    return v


SCRIPT = (
    (True, 0.99, _vis(0)),  # everyone visible: 0 missing
    (False, 0.0, _vis(0)),  # no detection: 33 missing
    (True, 0.95, _vis(5)),  # 5 missing
    (True, 0.30, _vis(0)),  # detected but the presence flag is low: no person, 33 missing
    (True, 0.80, _vis(12)),  # 12 missing
)


def _frames(n: int) -> list[np.ndarray]:
    out = []
    for i in range(n):
        f = np.full((64, 64, 3), 127, np.uint8)
        f[0, 0, 0] = i
        out.append(f)
    return out


def test_missed_detections_counts_exactly() -> None:
    model = FakePose(SCRIPT)
    fractions: list[float] = []
    r = missed_detections(_frames(5), model, progress=fractions.append)
    assert r is not None
    assert model.detect_calls == [0, 1, 2, 3, 4]
    assert model.landmark_calls == [0, 2, 3, 4]  # never on a frame without a detection
    np.testing.assert_array_equal(r.per_frame_missing, [0, 33, 5, 33, 12])
    assert r.per_frame_missing.dtype == np.int64
    np.testing.assert_array_equal(r.person_found, [True, False, True, False, True])
    assert r.n_frames == 5
    assert r.frames_without_person == 2
    assert r.no_person_rate == pytest.approx(2 / 5)
    assert r.mean_missing_keypoints == pytest.approx(83 / 5)
    assert r.missed_detection_rate == pytest.approx(83 / (5 * 33))
    assert fractions == pytest.approx([0.2, 0.4, 0.6, 0.8, 1.0])


def test_missed_detections_thresholds() -> None:
    model = FakePose(SCRIPT)
    r = missed_detections(_frames(5), model, visibility_threshold=0.95, presence_threshold=0.25)
    assert r is not None
    # every landmark is below 0.95; frame 3's flag 0.30 now passes
    np.testing.assert_array_equal(r.per_frame_missing, [33, 33, 33, 33, 33])
    assert r.frames_without_person == 1
    assert r.missed_detection_rate == pytest.approx(1.0)


def test_missed_detections_streams_and_cancels() -> None:
    cancelled = threading.Event()
    fractions: list[float] = []

    def gen() -> Iterator[np.ndarray]:
        for i, f in enumerate(_frames(5)):
            if i == 3:
                cancelled.set()
            yield f

    r = missed_detections(gen(), FakePose(SCRIPT), total=5, progress=fractions.append)
    assert r is not None and r.n_frames == 5
    assert fractions == pytest.approx([0.2, 0.4, 0.6, 0.8, 1.0])
    cancelled.clear()  # the generator sets it again before yielding frame 3
    model = FakePose(SCRIPT)
    assert missed_detections(gen(), model, cancelled=cancelled) is None
    assert model.detect_calls == [0, 1, 2]


@pytest.mark.parametrize(
    ("frames", "kwargs", "match"),
    [
        ([], {}, "at least 1 frame"),
        ([np.zeros((8, 8), np.uint8)], {}, r"frame 0: .*\(H, W, 3\) uint8 BGR"),
        (_frames(1), {"visibility_threshold": 1.5}, r"visibility_threshold must be in \[0, 1\]"),
        (_frames(1), {"presence_threshold": -0.1}, r"presence_threshold must be in \[0, 1\]"),
        (iter(_frames(1)), {"progress": print}, "pass total=F"),
        (_frames(1), {"total": 0}, "total must be a positive number"),
    ],
)
def test_missed_detections_bad_inputs(frames: Any, kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(SolverInputError, match=match):
        missed_detections(frames, FakePose(SCRIPT), **kwargs)


def _real_model() -> Any:
    if importlib.util.find_spec("onnxruntime") is None:
        pytest.skip("onnxruntime is not installed: run 'make venv'")
    from solvers.source.blazepose import BlazePose

    try:
        return BlazePose.from_models("full")
    except ModelFileError as err:
        pytest.skip(f"BlazePose ONNX models absent (run 'make models'): {err}")


def test_blank_grey_frame_has_no_person_with_the_real_model() -> None:
    model = _real_model()
    grey = np.full((360, 640, 3), 128, np.uint8)
    r = missed_detections([grey, grey], model)
    assert r is not None
    assert r.frames_without_person == 2
    np.testing.assert_array_equal(r.per_frame_missing, [33, 33])
    assert r.missed_detection_rate == 1.0


# --------------------------------------------------------------------------------------------------
# Foot skate


def test_sliding_foot_gives_its_speed() -> None:
    """A joint sliding 3 mm/frame in the floor plane while in contact: 3.0 mm per frame."""
    f = 20
    pos = np.zeros((f, 3, 3))
    d = np.array([0.6, 0.0, 0.8]) * 0.003  # 3 mm per frame along a diagonal of the x-z floor plane
    pos[:, 0] = np.arange(f)[:, None] * d
    pos[:, 0, 1] = 0.05 * np.sin(np.arange(f))  # vertical motion is not skate
    pos[:, 1] = np.arange(f)[:, None] * np.array([0.05, 0.0, 0.0])  # fast, but never in contact
    pos[:, 2, 0] = np.where(np.arange(f) < 10, 0.0, 1.0)  # jumps 1 m between two contacts
    contact = np.zeros((f, 3), bool)
    contact[2:12, 0] = True  # 10 frames: 9 samples
    contact[0:10, 2] = True  # planted, 9 samples of 0
    contact[10:20, 2] = True  # frame 9 and 10 both in contact: the 1 m jump counts
    r = foot_skate(pos, contact, up_axis="y")
    assert r.n_samples == 9 + 19
    assert r.mean_mm_per_frame == pytest.approx((9 * 3.0 + 1000.0) / 28)
    assert r.max_mm_per_frame == pytest.approx(1000.0)
    contact[:, 2] = False
    r = foot_skate(pos, contact)
    assert (r.n_samples, r.mean_mm_per_frame, r.max_mm_per_frame) == (
        9,
        pytest.approx(3.0),
        pytest.approx(3.0),
    )


def test_foot_skate_up_axis_z() -> None:
    f = 5
    pos = np.zeros((f, 1, 3))
    pos[:, 0, 2] = np.arange(f) * 0.01  # moving up in Blender's Z: not horizontal
    pos[:, 0, 1] = np.arange(f) * 0.002  # 2 mm/frame along Y: horizontal when Z is up
    contact = np.ones((f, 1), bool)
    assert foot_skate(pos, contact, up_axis="z").mean_mm_per_frame == pytest.approx(2.0)
    assert foot_skate(pos, contact, up_axis="y").mean_mm_per_frame == pytest.approx(10.0)


def test_foot_skate_no_contact_is_zero() -> None:
    pos = np.random.default_rng(RNG_SEED).normal(size=(6, 2, 3))
    contact = np.zeros((6, 2), bool)
    contact[3, 1] = True  # a single frame: no pair
    assert foot_skate(pos, contact) == FootSkate(0.0, 0.0, 0)


@pytest.mark.parametrize(
    ("pos", "contact", "kwargs", "match"),
    [
        (np.zeros((4, 2)), np.zeros((4, 2), bool), {}, r"positions must have shape \(F, J, 3\)"),
        (np.zeros((4, 2, 3)), np.zeros((4, 3), bool), {}, r"contact must have shape \(F, J\) = \(4, 2\)"),
        (np.zeros((4, 2, 3)), np.zeros((4, 2)), {}, "contact must be a bool array"),
        (np.full((4, 2, 3), np.nan), np.zeros((4, 2), bool), {}, "NaN or inf"),
        (np.zeros((4, 2, 3)), np.zeros((4, 2), bool), {"up_axis": "x"}, "use 'y'"),
    ],
)
def test_foot_skate_bad_inputs(
    pos: np.ndarray, contact: np.ndarray, kwargs: dict[str, Any], match: str
) -> None:
    with pytest.raises(SolverInputError, match=match):
        foot_skate(pos, contact, **kwargs)


def test_foot_skate_matches_the_former_bench_retarget_code() -> None:
    """Same numbers as the inline loop bench_retarget.py had (floor intervals, x/z, mean mm per frame)."""
    rng = np.random.default_rng(RNG_SEED)
    joints = np.cumsum(rng.normal(0, 0.004, (120, 24, 3)), axis=0)
    intervals = [(7, 0, 20), (7, 30, 55), (8, 3, 3), (10, 12, 40), (11, 60, 119), (10, 70, 71)]
    constraints = [SimpleNamespace(kind="floor", joint=j, start=s, end=e) for j, s, e in intervals]
    constraints.append(SimpleNamespace(kind="fixed", joint=20, start=0, end=50))
    skate = []
    for c in constraints:  # the former inline code, verbatim
        if c.kind != "floor" or c.end <= c.start:
            continue
        p = joints[c.start : c.end + 1, c.joint][:, [0, 2]]
        skate.append(np.linalg.norm(np.diff(p, axis=0), axis=1))
    expected = 1000.0 * float(np.mean(np.concatenate(skate)))
    floor = np.zeros((120, 24), bool)
    for c in constraints:
        if c.kind == "floor":
            floor[c.start : c.end + 1, c.joint] = True
    r = foot_skate(joints, floor, up_axis="y")
    assert r.mean_mm_per_frame == pytest.approx(expected, rel=1e-12)
    assert r.n_samples == sum(len(s) for s in skate)
