"""Video pose pass with a fake "red blob" BlazePose, and on real footage with the real models.

The real-footage tests run when ``data/models/*.onnx`` and ``../shared/data`` exist and skip otherwise.
"""

import logging
import math
import time
from pathlib import Path

import numpy as np
import pytest

from solvers.errors import TrackingError
from solvers.source import blazepose as bp
from solvers.source.pose_video import (
    PoseTrack,
    PoseVideoJob,
    PoseVideoOptions,
    load_pose_track,
    read_video,
)
from solvers.source.tracking import Pin

log = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parents[2]
SHARED = REPO_ROOT.parent / "shared" / "data" / "video"

RNG = np.random.default_rng(3)
TEMPLATE = RNG.uniform(-0.4, 0.4, size=(33, 2)) * np.array([0.5, 1.0])  # blob-height units
TEMPLATE[23], TEMPLATE[24] = (-0.1, 0.0), (0.1, 0.0)


def _blob(mask):
    ys, xs = np.nonzero(mask)
    if xs.size < 30:
        return None
    return 0.5 * (xs.min() + xs.max()), 0.5 * (ys.min() + ys.max()), float(ys.max() - ys.min() + 1)


class FakeLandmarks:
    """Finds the red blob in the crop: 33 landmarks spread over it, hip centre at its centre."""

    def run(self, output_names, feed):
        crop = feed["input_1"][0]
        red = (crop[..., 0] > 0.5) & (crop[..., 1] < 0.5)
        found = _blob(red)
        lm = np.zeros((39, 5))
        world = np.zeros((39, 3))
        if found is None:
            flag = 0.0
        else:
            cx, cy, height = found
            lm[:33, :2] = np.array([cx, cy]) + TEMPLATE * height
            lm[33, :2] = (cx, cy)
            lm[34, :2] = (cx, cy - 0.5 * height)
            lm[:, 3:5] = 3.0
            world[:33, :2] = TEMPLATE * 1.7
            flag = 1.0
        mask = np.where(red, 20.0, -20.0).astype(np.float32)[None, :, :, None]
        heat = np.full((1, 64, 64, 39), -20.0, dtype=np.float32)
        return [lm.reshape(1, 195), np.array([[flag]]), mask, heat, world.reshape(1, 117)]


class FakeDetector:
    """Finds the red blob in the letterbox and encodes it at the nearest stride-8 anchor."""

    def __init__(self):
        self.anchors = bp.generate_anchors() * 224

    def run(self, output_names, feed):
        img = feed["input_1"][0]
        found = _blob((img[..., 0] > 0.0) & (img[..., 1] < 0.0))
        boxes = np.zeros((1, 2254, 12), dtype=np.float32)
        scores = np.full((1, 2254, 1), -10.0, dtype=np.float32)
        if found is not None:
            cx, cy, height = found
            i = int(np.argmin(np.hypot(*(self.anchors[:1568] - (cx, cy)).T)))
            a = self.anchors[i]
            boxes[0, i] = [cx - a[0], cy - a[1], height / 2, height / 2, cx - a[0], cy - a[1],
                           cx - a[0], cy - 0.5 * height - a[1], 0, 0, 0, 0]  # fmt: skip
            scores[0, i, 0] = 5.0
        return [boxes, scores]


def fake_model():
    return bp.BlazePose(FakeDetector(), FakeLandmarks())


def clip(n=24, gap=(), *, w=320, h=240, x0=80.0, speed=4.0):
    """A red 30x90 "person" walking right on a grey background; absent in the ``gap`` frames."""
    frames, centres = [], []
    for t in range(n):
        f = np.full((h, w, 3), 90, dtype=np.uint8)
        x, y = x0 + speed * t, 120.0
        if t not in gap:
            f[int(y - 45) : int(y + 45), int(x - 15) : int(x + 15)] = (0, 0, 255)
        frames.append(f)
        centres.append((x, y))
    return frames, np.array(centres)


def test_fake_clip_is_followed_with_all_outputs():
    frames, centres = clip()
    job = PoseVideoJob(iter(frames), fake_model(), fps=30.0, cache_key="k1")
    steps = list(job.steps())
    assert {s.phase for s in steps} <= {"scan", "backward", "forward"}
    assert steps[-1].frames_read == 24
    tr = job.result()
    assert tr.n_frames == 24 and tr.image_size == (320, 240) and tr.fps == 30.0
    assert tr.keypoints_2d.shape == (24, 33, 2) and tr.visibility.shape == (24, 33)
    assert tr.world.shape == (24, 33, 3) and tr.roi.shape == (24, 5) and tr.presence.shape == (24,)
    assert tr.masks.dtype == np.uint8 and tr.masks.shape == (24, 240, 320)  # mask_max_side 480 > 320
    assert not tr.lost.any() and (tr.tracked | tr.detected).all() and tr.tracked.sum() >= 18
    np.testing.assert_allclose(tr.hip_centre, centres, atol=2.5)
    np.testing.assert_allclose(tr.visibility, 1 / (1 + math.exp(-3.0)))
    assert tr.masks[5, 120, int(centres[5, 0])] == 255 and tr.masks[5, 10, 10] == 0
    assert tr.timings.landmark_calls.sum() >= 24
    assert "ms/frame" in tr.timings.summary()


def test_lost_frames_are_interpolated_and_flagged():
    frames, centres = clip(30, gap=range(12, 16))
    tr = PoseVideoJob(frames, fake_model(), fps=25.0).run()
    assert np.flatnonzero(tr.lost).tolist() == list(range(12, 16))
    assert np.flatnonzero(tr.interpolated).tolist() == list(range(12, 16))
    assert (tr.presence[12:16] == 0).all() and (tr.masks[12:16] == 0).all()
    np.testing.assert_allclose(tr.hip_centre[12:16], centres[12:16], atol=3.0)  # linear motion


def test_nobody_raises_tracking_error():
    frames, _ = clip(5, gap=range(5))
    with pytest.raises(TrackingError, match="no person found in any of 5 frames"):
        PoseVideoJob(frames, fake_model(), fps=30.0, options=PoseVideoOptions(grid="never")).run()


def test_pin_far_from_the_person_raises():
    frames, _ = clip(6)
    with pytest.raises(TrackingError, match="no person found at the pinned point"):
        PoseVideoJob(frames, fake_model(), fps=30.0, pin=Pin(2, point=(300.0, 20.0))).run()


def test_pinned_person_starts_the_track_at_the_pin():
    frames, centres = clip(20)
    job = PoseVideoJob(iter(frames), fake_model(), fps=30.0, pin=Pin(10, point=tuple(centres[10])))
    for _ in job.steps():
        pass
    tr = job.result()
    assert job.target is not None and job.target.frame == 10
    np.testing.assert_allclose(tr.hip_centre, centres, atol=2.5)


def test_pin_by_box():
    frames, centres = clip(12)
    x, y = centres[5]
    tr = PoseVideoJob(frames, fake_model(), fps=30.0, pin=Pin(5, box=(x - 20, y - 50, x + 20, y + 50))).run()
    np.testing.assert_allclose(tr.hip_centre, centres, atol=2.5)


def test_save_load_roundtrip_and_stale_key(tmp_path):
    frames, _ = clip(8)
    tr = PoseVideoJob(frames, fake_model(), fps=30.0, cache_key="footage-abc|full").run()
    path = tr.save(tmp_path / "pose.npz")
    back = load_pose_track(path, "footage-abc|full")
    assert isinstance(back, PoseTrack)
    _tracks_equal(back, tr)
    assert back.image_size == tr.image_size and back.fps == tr.fps and back.mask_scale == tr.mask_scale
    np.testing.assert_array_equal(back.timings.landmark_ms, tr.timings.landmark_ms)
    assert load_pose_track(path, "another-key") is None
    assert load_pose_track(tmp_path / "missing.npz", "footage-abc|full") is None
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    assert load_pose_track(tmp_path / "junk.npz", "footage-abc|full") is None
    assert list(tmp_path.glob("*.part")) == []


# ---------------------------------------------------------------------------------------------------
# Real models on real footage (optional)


def _models_present():
    from solvers.errors import ModelFileError
    from solvers.source.pose_models import model_path

    try:
        for name in ("pose_detection", "pose_landmark_full"):
            model_path(name)
    except ModelFileError:
        return False
    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        return False
    return True


needs_models = pytest.mark.skipif(
    not _models_present(),
    reason="BlazePose ONNX models absent: run 'make models' to convert them (data/models/)",
)


def _real_clip(rel):
    path = SHARED / rel
    if not path.is_file():
        pytest.skip(f"optional real footage {path} absent (../shared/data is not part of a fresh clone)")
    return path


@pytest.fixture(scope="module")
def real_model():
    return bp.BlazePose.from_models("full", threads=2)


def _run(path, model):
    t = time.perf_counter()
    tr = PoseVideoJob(read_video(path), model, fps=30.0).run()
    wall = time.perf_counter() - t
    log.info("%s: %s; wall %.1f s", path.name, tr.timings.summary(), wall)
    print(
        f"\n{path.name}: {tr.timings.summary()}; wall {wall:.1f} s ({1000 * wall / tr.n_frames:.0f} ms/frame)"
    )
    return tr


@needs_models
@pytest.mark.slow
def test_pose2sim_cam01_stays_on_the_main_person(real_model):
    """1080x1920 portrait, one person stepping; a second, smaller person stands in the background."""
    tr = _run(_real_clip("pose2sim_single_person/cam01.mp4"), real_model)
    assert tr.n_frames == 100 and tr.image_size == (1080, 1920)
    assert not tr.lost.any()
    assert tr.visibility.mean() > 0.8
    hip = tr.hip_centre
    # the main person fills most of the frame height; the background person is far smaller, top-left
    assert (tr.roi[:, 2] > 0.3 * 1920).all()
    assert (hip[:, 0] > 250).all() and (hip[:, 1] > 500).all()
    assert (np.linalg.norm(np.diff(hip, axis=0), axis=1) < 0.05 * 1080).all()


@needs_models
@pytest.mark.slow
def test_sports2d_follows_the_backlit_man_not_the_flare_or_the_woman(real_model):
    """1768x994: the man stands on a box (sun flare behind), flips off it; a woman walks in front."""
    path = _real_clip("sports2d/demo.mp4")
    tr = _run(path, real_model)
    assert tr.n_frames == 230 and tr.image_size == (1768, 994)
    w, h = tr.image_size
    hip = tr.hip_centre
    # on the box for the first 100 frames: around (0.36 W, 0.27 H); the flare is at about (0.56 W, 0.24 H)
    assert (np.abs(hip[:100, 0] / w - 0.36) < 0.05).all() and (np.abs(hip[:100, 1] / h - 0.27) < 0.1).all()
    assert not tr.lost[:100].any()
    # continuity through frame 200, interpolated frames included
    jumps = np.linalg.norm(np.diff(hip[:201], axis=0), axis=1) / w
    assert jumps.max() < 0.15
    # frame 150: the detector alone returns the woman; the track is the man, far from her
    frames = read_video(path, max_frames=151)
    for _ in range(150):
        next(frames)
    f150 = next(frames)
    det = real_model.detect(f150)[0]
    woman = real_model.landmarks(f150, bp.detection_roi(det))
    woman_hip = 0.5 * (woman.keypoints[23, :2] + woman.keypoints[24, :2])
    assert np.linalg.norm(hip[150] - woman_hip) > 0.15 * w
    assert not tr.lost[150]
    # after landing the man is on the grass right of the box; the woman has walked out at the left
    assert hip[200, 0] > 0.5 * w and not tr.lost[200]


def test_prefetch_keeps_order_errors_and_stops_early():
    import threading
    import time as _time

    from solvers.source.pose_video import prefetch

    frames = [np.full((2, 2, 3), i, np.uint8) for i in range(10)]
    assert [int(f[0, 0, 0]) for f in prefetch(iter(frames), depth=2)] == list(range(10))

    def broken():
        yield frames[0]
        raise ValueError("bad frame 2")

    with pytest.raises(ValueError, match="bad frame 2"):
        list(prefetch(broken()))
    gen = prefetch(iter(frames * 100), depth=2)
    next(gen)
    gen.close()
    _time.sleep(0.3)
    assert not [t for t in threading.enumerate() if t.name == "doasido-prefetch"]


# ---------------------------------------------------------------------------------------------------
# The faster pass (regression for #17): the same track, less work


def _tracks_equal(a, b):
    for name in (
        "keypoints_2d",
        "visibility",
        "presence",
        "world",
        "masks",
        "roi",
        "detected",
        "tracked",
        "lost",
    ):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


class CountingLandmarks(FakeLandmarks):
    def __init__(self):
        self.crops = []

    def run(self, output_names, feed):
        self.crops.append(feed["input_1"].copy())
        return super().run(output_names, feed)


def test_frame_work_runs_each_roi_once_and_hands_its_timings_over_once():
    from solvers.source.pose_frame import FrameWork
    from solvers.source.tracking import Source

    frames, centres = clip(1)
    lms = CountingLandmarks()
    work = FrameWork(bp.BlazePose(FakeDetector(), lms), frames[0], 1.0)
    roi = bp.Roi(float(centres[0, 0]), float(centres[0, 1]), 200.0, 0.0)
    first = work.landmarks(roi)
    assert work.landmarks(bp.Roi(roi.cx, roi.cy, roi.side, roi.rotation)) is first  # an equal ROI
    c1 = work.candidate(roi, Source.TRACKED)
    assert work.candidate(roi, Source.TRACKED) is c1
    c2 = work.candidate(roi, Source.DETECTED)  # another source: its own candidate, no new model run
    assert c2 is not c1 and c2.source is Source.DETECTED
    np.testing.assert_array_equal(c2.keypoints, c1.keypoints)
    assert len(lms.crops) == 1
    work.landmarks(bp.Roi(roi.cx + 1.0, roi.cy, roi.side, roi.rotation))
    assert len(lms.crops) == 2
    det_ms, lm_ms, _, calls = work.take_timings()
    assert calls == 2 and lm_ms > 0.0 and det_ms == 0.0
    assert work.take_timings() == (0.0, 0.0, 0.0, 0)


def test_prepared_frames_give_the_same_track_as_raw_frames():
    from solvers.pipeline.pose_pass import run_pose_pass
    from solvers.source.pose_frame import frame_hsv
    from solvers.source.pose_video import prepare_frame, read_ahead

    frames, _ = clip(30, gap=range(12, 16), w=640, h=360)  # mask_scale 0.75: a real downscale
    raw = PoseVideoJob(iter(frames), fake_model(), fps=30.0).run()
    ahead = PoseVideoJob(read_ahead(iter(frames), depth=3), fake_model(), fps=30.0).run()
    passed = run_pose_pass(iter(frames), fake_model(), 30.0)
    _tracks_equal(raw, ahead)
    _tracks_equal(raw, passed)
    assert raw.mask_scale == 0.75 and raw.masks.shape == (30, 270, 480)
    np.testing.assert_array_equal(raw.timings.landmark_calls, passed.timings.landmark_calls)
    p = prepare_frame(frames[3])
    assert p.mask_scale == 0.75 and p.image is not None
    np.testing.assert_array_equal(p.hsv_small, frame_hsv(frames[3], 0.75))
    # prepared for another mask size: the job makes its own
    other = [prepare_frame(f, mask_max_side=320) for f in frames]
    _tracks_equal(raw, PoseVideoJob(iter(other), fake_model(), fps=30.0).run())


def test_read_ahead_reraises_a_bad_frame_and_stops_early():
    import threading
    import time as _time

    from solvers.errors import SolverInputError
    from solvers.source.pose_video import read_ahead

    frames, _ = clip(3)
    bad = [frames[0], frames[1].astype(np.float32)]
    with pytest.raises(SolverInputError, match="uint8 BGR"):
        PoseVideoJob(read_ahead(iter(bad)), fake_model(), fps=30.0).run()
    gen = read_ahead(iter(frames * 100), depth=2)
    next(gen)
    gen.close()
    _time.sleep(0.3)
    assert not [t for t in threading.enumerate() if t.name == "doasido-prefetch"]


def test_the_start_up_scan_work_is_reused_by_the_tracking_pass(monkeypatch):
    """Pinned at frame 0: the forward pass through the buffered scan frames meets the scan's ROIs again."""
    import hashlib

    from solvers.source import pose_frame

    runs = []
    crop = pose_frame.crop_roi

    def recorded(image, roi):
        runs.append((hashlib.sha1(np.ascontiguousarray(image).tobytes()).hexdigest(), roi))
        return crop(image, roi)

    monkeypatch.setattr(pose_frame, "crop_roi", recorded)
    frames, centres = clip(20)
    tr = PoseVideoJob(iter(frames), fake_model(), fps=30.0, pin=Pin(0, point=tuple(centres[0]))).run()
    assert int(tr.timings.landmark_calls.sum()) == len(runs)
    assert len(set(runs)) == len(runs)  # no (frame, ROI) went through the landmark model twice
    np.testing.assert_allclose(tr.hip_centre, centres, atol=2.5)


@needs_models
@pytest.mark.slow
def test_pose2sim_cam01_same_track_with_one_thread_read_ahead_and_two_threads(real_model):
    """Regression for #17: the faster pass (1 thread, no spinning, read-ahead, memo) changes no number."""
    from solvers.pipeline.pose_pass import run_pose_pass

    path = _real_clip("pose2sim_single_person/cam01.mp4")
    fast = run_pose_pass(read_video(path, max_frames=40), bp.BlazePose.from_models("full"), 30.0)
    plain = PoseVideoJob(read_video(path, max_frames=40), real_model, fps=30.0).run()  # 2 threads
    _tracks_equal(fast, plain)


def test_pose_track_from_the_footage_cache_then_from_the_pose_cache(monkeypatch, tmp_path):
    import threading

    import cv2

    from solvers.io.video import frame_name
    from solvers.pipeline import pose_pass
    from solvers.pipeline.jobs import read_frames

    frames, centres = clip(16)
    for i, f in enumerate(frames):
        cv2.imwrite(str(tmp_path / frame_name(i + 1)), f, [cv2.IMWRITE_JPEG_QUALITY, 95])
    monkeypatch.setattr(pose_pass, "cache_dir", lambda: tmp_path / "cache")
    monkeypatch.setattr(pose_pass, "pose_cache_key", lambda h, m, p=None: f"{h}:{m}:test")
    monkeypatch.setattr(pose_pass.BlazePose, "from_models", staticmethod(lambda variant: fake_model()))
    seen = []
    tr = pose_pass.pose_track(tmp_path, 16, "abc", 30.0, progress=seen.append)
    assert tr is not None and seen[-1] == 1.0
    _tracks_equal(tr, PoseVideoJob(read_frames(tmp_path, 16), fake_model(), fps=30.0).run())
    np.testing.assert_allclose(tr.hip_centre, centres, atol=3.0)
    assert len(list((tmp_path / "cache" / "pose").glob("*.npz"))) == 1
    monkeypatch.setattr(pose_pass, "run_pose_pass", lambda *a, **k: pytest.fail("not read from the cache"))
    _tracks_equal(pose_pass.pose_track(tmp_path, 16, "abc", 30.0), tr)
    monkeypatch.undo()
    monkeypatch.setattr(pose_pass, "cache_dir", lambda: tmp_path / "cache2")
    monkeypatch.setattr(pose_pass, "pose_cache_key", lambda h, m, p=None: "k")
    monkeypatch.setattr(pose_pass.BlazePose, "from_models", staticmethod(lambda variant: fake_model()))
    stop = threading.Event()
    assert (
        pose_pass.pose_track(tmp_path, 16, "abc", 30.0, progress=lambda f: stop.set(), cancelled=stop) is None
    )
    assert not list((tmp_path / "cache2").glob("**/*.npz"))


def test_box_factor_known_answers():
    from solvers.source.pose_frame import box_factor

    assert box_factor((1080, 1920), 0.25) == 4  # Pose2Sim at the default mask_max_side 480
    assert box_factor((960, 540), 0.5) == 2
    assert box_factor((320, 240), 1.0) == 1
    assert box_factor((1768, 994), 480 / 1768) is None  # Sports2D: 3x box, then bilinear
    assert box_factor((1000, 563), 0.48) is None
    assert box_factor((640, 360), 0.75) is None


@pytest.mark.parametrize(("w", "h", "scale"), [(1080, 1920, 0.25), (960, 540, 0.5), (320, 240, 1.0)])
def test_window_descriptors_equal_the_whole_frame_ones(w, h, scale):
    """Regression for #17: the descriptor from its window alone is the whole HSV frame's, bit for bit."""
    from solvers.source.pose_frame import FrameWork, frame_hsv, hsv_descriptor, mask_size

    rng = np.random.default_rng(w)
    frame = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    frame[h // 3 :, : w // 2] //= 3  # some structure, not only noise
    work = FrameWork(fake_model(), frame, scale)
    assert work.hsv_small is None  # made per window
    full = frame_hsv(frame, scale)
    mw, mh = mask_size((w, h), scale)
    assert full.shape == (mh, mw, 3)
    n_some = 0
    for _ in range(60):
        mask = (rng.random((mh, mw)) < rng.uniform(0.2, 1.0)).astype(np.uint8) * 255
        x0, y0 = rng.uniform(-20, mw), rng.uniform(-20, mh)
        box = np.array([x0, y0, x0 + rng.uniform(0, mw), y0 + rng.uniform(0, mh)])
        want = hsv_descriptor(full, mask, box)
        got = work.descriptor(mask, box)
        if want is None:
            assert got is None
        else:
            n_some += 1
            np.testing.assert_array_equal(got, want)
    assert n_some > 20


def test_window_and_whole_frame_hsv_give_the_same_track():
    from solvers.source.pose_frame import frame_hsv
    from solvers.source.pose_video import PreparedFrame

    frames, centres = clip(20, w=960, h=540, x0=200.0)  # mask scale 0.5: the window path
    windows = PoseVideoJob(iter(frames), fake_model(), fps=30.0).run()
    whole = [PreparedFrame(f, 0.5, frame_hsv(f, 0.5)) for f in frames]
    _tracks_equal(windows, PoseVideoJob(iter(whole), fake_model(), fps=30.0).run())
    np.testing.assert_allclose(windows.hip_centre, centres, atol=2.5)
