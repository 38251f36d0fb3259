"""solvers.io.video: decoding into the footage cache, bad input, rotation, frame rate, intrinsics (no bpy)."""

import math
import os
import struct
import time
from pathlib import Path

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from solvers.errors import FootageError, SolverInputError  # noqa: E402
from solvers.io import video  # noqa: E402
from tests.helpers.clips import write_clip  # noqa: E402


def _tkhd_matrix_offset(data):
    """Byte offset of the display matrix in the first track header (``moov/trak/tkhd``) of an MP4."""

    def find(start, end):
        i = start
        while i + 8 <= end:
            size, typ = struct.unpack(">I4s", data[i : i + 8])
            if typ == b"tkhd":
                version = data[i + 8]
                return i + 8 + 4 + (32 if version == 1 else 20) + 8 + 8
            if typ in (b"moov", b"trak"):
                r = find(i + 8, i + size)
                if r is not None:
                    return r
            i += max(size, 8)
        return None

    return find(0, len(data))


def write_rotated_clip(path, rotation, **kw):
    """An mp4v clip whose track header says 'display rotated by ``rotation`` degrees clockwise'.

    This is how phones store portrait video (landscape frames plus a display matrix); FFmpeg reads the
    matrix from ``tkhd``, so patching it there gives a real rotated file without an encoder that
    writes rotation metadata.
    """
    write_clip(path, **kw)
    data = bytearray(Path(path).read_bytes())
    off = _tkhd_matrix_offset(data)
    c, s = round(math.cos(math.radians(rotation))), round(math.sin(math.radians(rotation)))
    one = 1 << 16
    data[off : off + 36] = struct.pack(">9i", c * one, s * one, 0, -s * one, c * one, 0, 0, 0, 1 << 30)
    Path(path).write_bytes(data)
    return Path(path)


@pytest.fixture()
def cache(tmp_path):
    return tmp_path / "cache"


def _frame(info, i):
    return cv2.imread(str(info.frame_path(i)))


@pytest.mark.parametrize(("name", "fourcc"), [("clip.mp4", "mp4v"), ("clip.avi", "MJPG")])
def test_decode_counts_frames_and_reports_rate_and_size(tmp_path, cache, name, fourcc):
    src = write_clip(tmp_path / name, n=12, size=(160, 96), fps=25.0, fourcc=fourcc)
    info = video.import_footage(src, cache_root=cache)
    assert (info.n_frames, info.width, info.height) == (12, 160, 96)
    assert info.fps == pytest.approx(25.0)
    assert info.duration == pytest.approx(12 / 25.0)
    assert (info.rotation, info.vfr, info.warnings, info.cached) == (0, False, (), False)
    assert info.path == src.absolute()
    assert info.frames_dir.parent == cache
    assert info.frames_dir.name.startswith(info.hash) and len(info.hash) == 64
    assert info.first_frame == info.frames_dir / "frame_000001.jpg"
    files = sorted(p.name for p in info.frames_dir.glob("frame_*.jpg"))
    assert files == [f"frame_{i:06d}.jpg" for i in range(1, 13)]
    for i in (1, 7, 12):  # frame order and content survive (grey level 20 * (i - 1))
        img = _frame(info, i)
        assert img.shape == (96, 160, 3)
        assert abs(float(img[60:, 60:].mean()) - 20 * (i - 1)) < 6
    assert not list(cache.glob(".part-*"))


def test_cache_is_keyed_by_content_and_reused_without_decoding(tmp_path, cache, monkeypatch):
    src = write_clip(tmp_path / "a.mp4", n=10)
    first = video.import_footage(src, cache_root=cache)
    mtimes = {p: p.stat().st_mtime_ns for p in first.frames_dir.iterdir()}

    def no_decode(*_a, **_k):
        raise AssertionError("a cached import must not decode")

    monkeypatch.setattr(video, "_open_capture", no_decode)
    t0 = time.perf_counter()
    again = video.import_footage(src, cache_root=cache)
    elapsed = time.perf_counter() - t0
    assert again.cached and again.frames_dir == first.frames_dir and again.hash == first.hash
    assert (again.n_frames, again.width, again.height, again.fps) == (
        10,
        first.width,
        first.height,
        first.fps,
    )
    assert {p: p.stat().st_mtime_ns for p in again.frames_dir.iterdir()} == mtimes
    assert elapsed < 1.0, elapsed
    # Same bytes under another name and folder: same cache entry.
    moved = tmp_path / "elsewhere" / "renamed copy.mp4"
    moved.parent.mkdir()
    moved.write_bytes(src.read_bytes())
    other = video.import_footage(moved, cache_root=cache)
    assert other.cached and other.frames_dir == first.frames_dir and other.path == moved.absolute()
    assert len([p for p in cache.iterdir()]) == 1


def test_other_decode_options_get_their_own_cache_folder(tmp_path, cache):
    src = write_clip(tmp_path / "a.mp4", n=4)
    a = video.import_footage(src, cache_root=cache)
    b = video.import_footage(src, cache_root=cache, options=video.DecodeOptions(jpeg_quality=80))
    assert a.hash == b.hash and a.frames_dir != b.frames_dir and not b.cached


@pytest.mark.parametrize("name", ["clip é ü.mp4", "dir with space/日本語 clip.avi"])
def test_paths_with_spaces_and_non_ascii(tmp_path, name):
    src = tmp_path / name
    src.parent.mkdir(parents=True, exist_ok=True)
    write_clip(src, n=5, fourcc="MJPG" if name.endswith(".avi") else "mp4v")
    cache = tmp_path / "cache dir ñ"  # the cache may be under a non-ASCII home folder too
    info = video.import_footage(src, cache_root=cache)
    assert info.n_frames == 5 and _frame(info, 5) is not None


def test_non_ascii_path_falls_back_to_a_link_inside_the_cache(tmp_path, cache, monkeypatch):
    """Where OpenCV cannot open non-ASCII paths (Windows builds), the file is opened through a link."""
    src = write_clip(tmp_path / "clïp.mp4", n=4)
    real = cv2.VideoCapture
    opened = []

    def ascii_only(path, *args):
        opened.append(path)
        return real(path if path.isascii() else str(tmp_path / "missing.mp4"), *args)

    monkeypatch.setattr(cv2, "VideoCapture", ascii_only)
    info = video.import_footage(src, cache_root=cache)
    assert info.n_frames == 4
    assert len(opened) == 2 and opened[1].isascii() and opened[1].startswith(str(cache))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cache", "clïp.mp4"]  # nothing written elsewhere
    assert not list(cache.glob(".part-*"))


def test_portrait_clip_keeps_its_size(tmp_path, cache):
    info = video.import_footage(write_clip(tmp_path / "p.mp4", n=4, size=(360, 640)), cache_root=cache)
    assert (info.width, info.height, info.rotation) == (360, 640, 0)
    assert _frame(info, 1).shape == (640, 360, 3)


@pytest.mark.parametrize(
    ("rotation", "size", "corner"),
    [(90, (96, 160), (0, -1)), (180, (160, 96), (-1, -1)), (270, (96, 160), (-1, 0))],
)
def test_rotation_metadata_is_applied(tmp_path, cache, rotation, size, corner):
    """A phone clip (landscape frames + display matrix) comes out upright, with the rotated size."""
    src = write_rotated_clip(tmp_path / f"r{rotation}.mp4", rotation, n=4, size=(160, 96))
    probe = cv2.VideoCapture(str(src))
    assert probe.get(cv2.CAP_PROP_ORIENTATION_META) == rotation  # the fixture really carries metadata
    probe.release()
    info = video.import_footage(src, cache_root=cache)
    assert (info.width, info.height, info.rotation) == (*size, rotation)
    img = _frame(info, 1)
    assert img.shape == (size[1], size[0], 3)
    # The white square (top-left of the stored frame) is where a player shows it.
    r, c = corner
    rows = slice(0, 16) if r == 0 else slice(-16, None)
    cols = slice(0, 16) if c == 0 else slice(-16, None)
    assert img[rows, cols].mean() > 200
    assert img[:16, :16].mean() < 100 or (r, c) == (0, 0)


def test_rotate_frame_turns_clockwise():
    f = np.arange(6, dtype=np.uint8).reshape(2, 3, 1)  # [[0 1 2] [3 4 5]]
    np.testing.assert_array_equal(video.rotate_frame(f, 90)[..., 0], [[3, 0], [4, 1], [5, 2]])
    np.testing.assert_array_equal(video.rotate_frame(f, 180)[..., 0], [[5, 4, 3], [2, 1, 0]])
    np.testing.assert_array_equal(video.rotate_frame(f, 270)[..., 0], [[2, 5], [1, 4], [0, 3]])
    assert video.rotate_frame(f, 0) is f
    with pytest.raises(SolverInputError):
        video.rotate_frame(f, 45)
    assert [video.rotation_from_meta(d) for d in (0, 90, -90, 180, 270, 359.6, float("nan"))] == [
        0,
        90,
        270,
        180,
        270,
        0,
        0,
    ]
    assert video.rotated_size(160, 96, 90) == (96, 160) and video.rotated_size(160, 96, 180) == (160, 96)


def _one_line_error(path, cache):
    with pytest.raises(FootageError) as exc:
        video.import_footage(path, cache_root=cache)
    msg = str(exc.value)
    assert "\n" not in msg and len(msg) < 200, msg
    if cache.exists():
        assert not list(cache.iterdir()), "a failed import must leave the cache clean"
    return msg


def test_missing_file(tmp_path, cache):
    assert "not found" in _one_line_error(tmp_path / "nope.mp4", cache)


def test_folder_and_empty_path(tmp_path, cache):
    assert "folder" in _one_line_error(tmp_path, cache)
    assert "no video file" in _one_line_error("", cache)


def test_zero_length_file(tmp_path, cache):
    p = tmp_path / "empty.mp4"
    p.touch()
    assert "empty (0 bytes)" in _one_line_error(p, cache)


def test_garbage_bytes(tmp_path, cache):
    p = tmp_path / "garbage.mp4"
    p.write_bytes(np.random.default_rng(0).integers(0, 256, 20000, dtype=np.uint8).tobytes())
    assert "cannot read 'garbage.mp4' as a video" in _one_line_error(p, cache)


def test_text_file_with_video_extension(tmp_path, cache):
    p = tmp_path / "notes.avi"
    p.write_text("hello\n" * 100)
    assert "as a video" in _one_line_error(p, cache)


def test_one_frame_video(tmp_path, cache):
    p = write_clip(tmp_path / "still.mp4", n=1)
    assert "need at least 2 frames" in _one_line_error(p, cache)


def test_cancel_leaves_no_cache(tmp_path, cache):
    job = video.FootageImport(write_clip(tmp_path / "a.mp4", n=30), cache_root=cache)
    steps = job.steps()
    for step in steps:
        if step.phase == "decode" and step.done == 5:
            break
    assert list(cache.glob(".part-*")), "decoding writes into a temporary folder"
    job.cancel()
    assert list(cache.iterdir()) == []
    with pytest.raises(SolverInputError):
        _ = job.result


def test_progress_is_monotonic_and_ends_at_one(tmp_path, cache):
    job = video.FootageImport(write_clip(tmp_path / "a.mp4", n=8), cache_root=cache)
    fr = [s.fraction for s in job.steps()]
    assert fr == sorted(fr) and fr[-1] == 1.0 and all(0 <= f <= 1 for f in fr)
    assert job.result.n_frames == 8


def test_default_cache_is_under_the_user_cache_and_nothing_else_is_written(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    src = write_clip(tmp_path / "a.mp4", n=3)
    info = video.import_footage(src)
    assert info.frames_dir.parent == tmp_path / "xdg" / "doasido" / "footage"
    assert sorted(os.listdir(tmp_path)) == ["a.mp4", "xdg"]


def test_stale_part_folders_are_removed(tmp_path, cache):
    stale = cache / ".part-deadbeef-x"
    stale.mkdir(parents=True)
    old = time.time() - 2 * 3600
    os.utime(stale, (old, old))
    video.import_footage(write_clip(tmp_path / "a.mp4", n=3), cache_root=cache)
    assert not stale.exists()


# ------------------------------------------------------------------------------------ frame rate
def test_constant_rate_uses_the_header_snapped_to_ntsc():
    ts = np.arange(50) * 1000 / 29.97
    r = video.choose_frame_rate(29.97, np.round(ts))  # millisecond-rounded timestamps jitter by 3 %
    assert r.fps == pytest.approx(30000 / 1001) and not r.vfr and r.warnings == ()


def test_variable_rate_is_detected_and_the_mean_rate_used():
    rng = np.random.default_rng(1)
    dt = rng.choice([1000 / 60, 1000 / 30, 1000 / 20], size=99)
    ts = np.concatenate([[0.0], np.cumsum(dt)])
    r = video.choose_frame_rate(30.0, ts)
    assert r.vfr and len(r.warnings) == 1 and "variable frame rate" in r.warnings[0]
    assert r.fps == pytest.approx(99 * 1000 / ts[-1], abs=1e-3)
    assert f"{r.fps:.3f} fps" in r.warnings[0]


def test_rate_without_header_or_timestamps():
    assert video.choose_frame_rate(0.0, np.arange(10) * 40.0).fps == pytest.approx(25.0)
    r = video.choose_frame_rate(float("nan"), np.zeros(10))
    assert r.fps == 30.0 and r.warnings
    assert video.choose_frame_rate(24.0, np.zeros(10)).fps == 24.0


def test_header_disagreeing_with_timestamps_warns():
    r = video.choose_frame_rate(60.0, np.arange(20) * 40.0)
    assert r.fps == pytest.approx(25.0) and not r.vfr and "60.000" in r.warnings[0]


def test_blender_fps():
    assert video.blender_fps(30000 / 1001) == (30, pytest.approx(1.001))
    assert video.blender_fps(25.0) == (25, 1.0)
    fps, base = video.blender_fps(12.5)
    assert fps / base == pytest.approx(12.5)
    with pytest.raises(SolverInputError):
        video.blender_fps(0.0)


# ------------------------------------------------------------------------------------ intrinsics
def test_K_from_focal_default_and_portrait():
    k = video.K_from_focal(1920, 1080)
    f = 28.0 / 36.0 * 1920
    np.testing.assert_allclose(k, [[f, 0, 960], [0, f, 540], [0, 0, 1]])
    assert math.degrees(2 * math.atan(960 / k[0, 0])) == pytest.approx(65.47, abs=0.01)
    kp = video.K_from_focal(1080, 1920, focal_mm=35.0)
    assert kp[0, 0] == kp[1, 1] == pytest.approx(35.0 / 36.0 * 1920)
    assert tuple(kp[:2, 2]) == (540, 960)
    with pytest.raises(SolverInputError):
        video.K_from_focal(0, 10)
    with pytest.raises(SolverInputError):
        video.K_from_focal(10, 10, focal_mm=-1)


def test_blender_camera_settings_match_the_aspect():
    land = video.blender_camera_settings(1920, 1080)
    assert (land.lens, land.sensor_width, land.sensor_fit, land.shift_x, land.shift_y) == (
        28.0,
        36.0,
        "HORIZONTAL",
        0.0,
        0.0,
    )
    assert video.blender_camera_settings(1080, 1920, 50.0).sensor_fit == "VERTICAL"


def test_is_video_path():
    assert video.is_video_path("a/B.MP4") and video.is_video_path("x.mov")
    assert not video.is_video_path("x.png")
