"""Import Source Video: scene rate/range/resolution, Source Camera, background frame mapping, bad input."""

from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytest.importorskip("cv2")

from tests.helpers.clips import write_clip  # noqa: E402
from tests.helpers.ui import MODAL_START, Recorder, fake_panel  # noqa: E402


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch):
    """Decoded footage goes to a per-test cache, never the user's."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    return tmp_path / "xdg" / "doasido" / "footage"


def _import(path, **kw):
    return bpy.ops.doasido.import_source_video(filepath=str(path), **kw)


def _project_k(k, cam_ob, p_world):
    """Pixel (u, v) of a world point through K (OpenCV camera frame: x right, y down, z forward)."""
    p_local = np.array(cam_ob.matrix_world.inverted()) @ np.append(p_world, 1.0)
    p_cv = np.array([p_local[0], -p_local[1], -p_local[2]])
    uvw = k @ p_cv
    return uvw[:2] / uvw[2]


def _project_blender(scene, cam_ob, p_world):
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    ndc = world_to_camera_view(scene, cam_ob, Vector(p_world))
    return np.array([ndc.x * scene.render.resolution_x, (1.0 - ndc.y) * scene.render.resolution_y])


def _check_camera_matches_k(scene, cam_ob, width, height, focal_mm):
    from doasido.solvers.io.video import K_from_focal

    k = K_from_focal(width, height, focal_mm)
    rng = np.random.default_rng(0)
    for _ in range(5):
        p = np.array(cam_ob.matrix_world.translation) + np.array([0.0, 4.0, 0.0]) + rng.uniform(-1, 1, 3)
        np.testing.assert_allclose(_project_blender(scene, cam_ob, p), _project_k(k, cam_ob, p), atol=1e-3)


def test_import_sets_up_scene_camera_background_and_clip(doasido, tmp_path, private_cache, capfd):
    src = write_clip(tmp_path / "clip é ü.mp4", n=24, size=(160, 96), fps=25.0)
    assert _import(src) == {"FINISHED"}
    assert "Imported 24 frames 160×96 at 25 fps in" in capfd.readouterr().out
    scn = bpy.context.scene
    r = scn.render
    assert (r.fps, r.fps_base) == (25, 1.0)
    assert (scn.frame_start, scn.frame_end) == (1, 24)
    assert (r.resolution_x, r.resolution_y, r.resolution_percentage) == (160, 96, 100)

    cam_ob = scn.camera
    assert cam_ob is not None and cam_ob.name == "Source Camera" and cam_ob.type == "CAMERA"
    cam = cam_ob.data
    assert cam.lens == pytest.approx(28.0) and cam.sensor_width == pytest.approx(36.0)
    assert cam.sensor_fit == "HORIZONTAL" and (cam.shift_x, cam.shift_y) == (0.0, 0.0)
    _check_camera_matches_k(scn, cam_ob, 160, 96, 28.0)

    assert cam.show_background_images and len(cam.background_images) == 1
    bg = cam.background_images[0]
    assert (bg.source, bg.display_depth, bg.frame_method) == ("IMAGE", "BACK", "FIT")
    img = bg.image
    assert img.source == "SEQUENCE"
    frames_dir = next(private_cache.iterdir())
    assert Path(bpy.path.abspath(img.filepath)) == frames_dir / "frame_000001.jpg"
    iu = bg.image_user
    assert (iu.frame_start, iu.frame_duration, iu.frame_offset) == (1, 24, 0)
    assert iu.use_auto_refresh and not iu.use_cyclic

    assert len(bpy.data.movieclips) == 1
    clip = bpy.data.movieclips[0]
    assert scn.active_clip == clip and clip.source == "SEQUENCE"
    assert clip.frame_duration == 24 and tuple(clip.size) == (160, 96)
    assert (clip.frame_start, clip.frame_offset) == (1, 0)

    d = scn.doasido
    assert d.source_path == str(src) and len(d.source_hash) == 64 and d.source_camera == cam_ob
    assert (d.source_frames, d.source_width, d.source_height) == (24, 160, 96)
    assert d.source_fps == pytest.approx(25.0) and d.source_focal_mm == pytest.approx(28.0)
    assert d.source_frames_dir == str(frames_dir) and d.source_status == ""


def test_focal_length_property_changes_the_lens(doasido, tmp_path):
    assert _import(write_clip(tmp_path / "a.mp4", n=4), focal_length=35.0) == {"FINISHED"}
    scn = bpy.context.scene
    assert scn.camera.data.lens == pytest.approx(35.0) and scn.doasido.source_focal_mm == pytest.approx(35.0)
    scn.doasido.source_focal_mm = 50.0
    assert scn.camera.data.lens == pytest.approx(50.0)
    _check_camera_matches_k(scn, scn.camera, 160, 96, 50.0)


def test_portrait_and_ntsc_rate(doasido, tmp_path):
    assert _import(write_clip(tmp_path / "p.mp4", n=6, size=(96, 160), fps=30000 / 1001)) == {"FINISHED"}
    scn = bpy.context.scene
    assert (scn.render.fps, scn.render.fps_base) == (30, pytest.approx(1.001))
    assert (scn.render.resolution_x, scn.render.resolution_y) == (96, 160)
    assert scn.camera.data.sensor_fit == "VERTICAL"
    _check_camera_matches_k(scn, scn.camera, 96, 160, 28.0)


def test_reimport_is_cached_and_reuses_the_camera(doasido, tmp_path, capfd):
    src = write_clip(tmp_path / "a.mp4", n=8)
    assert _import(src) == {"FINISHED"}
    cam_ob = bpy.context.scene.camera
    cam_ob.location = (1.0, -3.0, 2.0)  # the user moved it
    capfd.readouterr()
    assert _import(src, focal_length=40.0) == {"FINISHED"}
    assert "(cached)" in capfd.readouterr().out
    scn = bpy.context.scene
    assert scn.camera == cam_ob and tuple(cam_ob.location) == (1.0, -3.0, 2.0)
    assert cam_ob.data.lens == pytest.approx(40.0) and len(cam_ob.data.background_images) == 1
    assert len(bpy.data.cameras) == 1 and len(bpy.data.objects) == 1
    assert len(bpy.data.images) == 1 and len(bpy.data.movieclips) == 1


def _snapshot():
    scn = bpy.context.scene
    r = scn.render
    return (
        len(bpy.data.objects),
        len(bpy.data.cameras),
        len(bpy.data.images),
        len(bpy.data.movieclips),
        r.fps,
        r.fps_base,
        r.resolution_x,
        r.resolution_y,
        scn.frame_start,
        scn.frame_end,
        scn.camera,
        scn.doasido.source_path,
    )


def _bad(tmp_path, kind):
    p = tmp_path / f"{kind}.mp4"
    if kind == "empty":
        p.touch()
    elif kind == "garbage":
        p.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    elif kind == "one_frame":
        write_clip(p, n=1)
    return p


@pytest.mark.parametrize(
    ("kind", "message"),
    [
        ("missing", "video file not found"),
        ("empty", "is empty (0 bytes)"),
        ("garbage", "as a video"),
        ("one_frame", "need at least 2 frames"),
    ],
)
def test_bad_input_is_one_line_and_leaves_scene_unchanged(doasido, tmp_path, private_cache, kind, message):
    before = _snapshot()
    with pytest.raises(RuntimeError) as exc:
        _import(_bad(tmp_path, kind))
    msg = str(exc.value).strip()
    assert message in msg and "\n" not in msg, msg
    assert _snapshot() == before
    assert not private_cache.exists() or not list(private_cache.iterdir())


def test_failure_during_scene_setup_removes_what_was_built(doasido, tmp_path, monkeypatch):
    from doasido.doasido_addon.scene import footage
    from doasido.solvers.errors import FootageError

    def broken(*_a, **_k):
        raise FootageError("simulated failure")

    monkeypatch.setattr(footage, "_add_background", broken)
    before = _snapshot()
    with pytest.raises(RuntimeError, match="simulated failure"):
        _import(write_clip(tmp_path / "a.mp4", n=4))
    assert _snapshot() == before


class _FakeContext:
    def __init__(self):
        self.window = "window"
        self.window_manager = Recorder()
        self.workspace = None
        self.scene = bpy.context.scene


class _Event:
    def __init__(self, type_, timer=None):
        self.type, self.timer = type_, timer


def _modal_operator(monkeypatch, filepath):
    """The operator's own methods on a stand-in instance, with the UI (timers, window) faked.

    Modal operators never tick in the bpy module (no event loop), so this drives ``modal()`` by hand.
    """
    from doasido.doasido_addon import modal_job
    from doasido.operators import import_video

    op_cls = import_video.DOASIDO_OT_import_source_video
    monkeypatch.setattr(modal_job, "interactive", lambda _ctx: True)
    names = ("execute", "modal", "cancel", "_end_modal", "_finish")
    fake_cls = type("FakeOp", (), {n: op_cls.__dict__[n] for n in names})
    op = fake_cls()
    op.filepath, op.focal_length, op.reports = str(filepath), 28.0, []
    op.report = lambda kind, msg: op.reports.append((next(iter(kind)), msg))
    return op


def test_modal_import_runs_on_timer_ticks(doasido, tmp_path, monkeypatch):
    op = _modal_operator(monkeypatch, write_clip(tmp_path / "a.mp4", n=20))
    ctx = _FakeContext()
    assert op.execute(ctx) == {"RUNNING_MODAL"}
    assert ctx.window_manager.names() == MODAL_START
    assert op.modal(ctx, _Event("MOUSEMOVE")) == {"PASS_THROUGH"}
    result = {"RUNNING_MODAL"}
    for _ in range(1000):
        result = op.modal(ctx, _Event("TIMER", "timer"))
        if result != {"RUNNING_MODAL"}:
            break
    assert result == {"FINISHED"}, op.reports
    assert ("event_timer_remove", "timer") in ctx.window_manager.calls
    assert ctx.window_manager.calls[-1] == ("progress_end",)
    assert bpy.context.scene.frame_end == 20 and bpy.context.scene.camera.name == "Source Camera"
    assert op.reports[-1][0] == "INFO" and op.reports[-1][1].startswith("Imported 20 frames")


def test_modal_import_esc_cancels_and_leaves_cache_clean(doasido, tmp_path, monkeypatch, private_cache):
    from doasido.operators import import_video

    monkeypatch.setattr(import_video, "_TICK_BUDGET_S", 0.0)  # one step per tick
    op = _modal_operator(monkeypatch, write_clip(tmp_path / "a.mp4", n=20))
    ctx = _FakeContext()
    before = _snapshot()
    assert op.execute(ctx) == {"RUNNING_MODAL"}
    for _ in range(5):
        assert op.modal(ctx, _Event("TIMER", "timer")) == {"RUNNING_MODAL"}
    assert list(private_cache.glob(".part-*")), "decoding had started"
    assert op.modal(ctx, _Event("ESC")) == {"CANCELLED"}
    assert op.reports[-1][0] == "WARNING" and "cancelled" in op.reports[-1][1]
    assert list(private_cache.iterdir()) == [] and _snapshot() == before
    assert ctx.window_manager.calls[-1] == ("progress_end",)


def test_source_panel_draws_the_footage_numbers(doasido, tmp_path):
    """Panels never draw headless; call draw() on a stand-in layout to check it runs and what it shows."""
    from doasido.doasido_addon.panels import DOASIDO_PT_source

    log, props = [], []
    panel = fake_panel(log, props)
    DOASIDO_PT_source.draw(panel, bpy.context)
    assert log == [("operator", "doasido.import_source_video")]
    assert _import(write_clip(tmp_path / "a.mp4", n=10, fps=25.0)) == {"FINISHED"}
    log.clear()
    DOASIDO_PT_source.draw(panel, bpy.context)
    texts = [c[1] for c in log if c[0] == "label"]
    assert texts == ["a.mp4", "160×96, 10 frames", "25 fps, 0.40 s"]
    assert ("prop", "source_focal_mm") in log and (bpy.context.scene.doasido, "source_focal_mm") in props
