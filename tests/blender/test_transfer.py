"""The end-to-end transfer (issue #6 §3) on synthetic footage: MP4 + report.json, caches, bad input, Run All.

The footage is rendered here (no ../shared): a dressed MakeHuman body performing the built-in demo
motion (the source) and a textured A-pose turnaround (the target), with bench/bench_motion.py's Cycles
clip renderer, tiny and once per session. Caches go to the session's temporary XDG_CACHE_HOME
(conftest.py), never the user's.
"""

import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import CLIP_SIZE as SIZE  # the session clips (conftest.py's ``clips`` fixture)
from conftest import SOURCE_FRAMES

from tests.helpers.batch import batch_env, one_error_line, run_batch
from tests.helpers.clips import read_frames, write_grey_clip
from tests.helpers.images import reference_luma_ssim
from tests.helpers.ui import Recorder, fake_panel

bpy = pytest.importorskip("bpy")

OUT_FRAMES, OUT_HEIGHT = 6, 120
#: report.json keys every transfer writes (the contract of issue #6 §3).
REPORT_KEYS = (
    "command", "source", "targets", "out", "report", "frames", "fps", "resolution", "settings", "timings_s",
    "render_s_per_frame", "stages", "ssim_consecutive_mean", "ssim_consecutive_min", "missed_detection_rate",
    "limb_agreement", "appearance", "lpips", "constraint_residuals", "contact_residual_mean_mm",
    "foot_skate_mm_per_frame", "coverage", "source_motion", "target", "retarget", "plate", "render",
    "warnings",
)  # fmt: skip


def _settings(tf, **kw):
    base = {"render_height": OUT_HEIGHT, "samples": 1, "denoise": False, "frames": OUT_FRAMES,
            "quality": True, "texture_size": 512}  # fmt: skip
    return tf.TransferSettings(**{**base, **kw})


def _check_limb_agreement(report, n_frames):
    """The report's limb agreement (#13.1): its five keys, None or a number in range, all 8 limbs."""
    from doasido.solvers.quality.limbs import LIMB_NAMES

    la = report["limb_agreement"]
    assert set(la) == {"visible_median_deg", "occluded_median_deg", "frames_with_limb_over_45deg",
                       "per_limb_median_deg", "frames_compared"}  # fmt: skip
    assert isinstance(la["frames_compared"], int) and 0 <= la["frames_compared"] <= n_frames
    assert list(la["per_limb_median_deg"]) == list(LIMB_NAMES)
    for v in [la["visible_median_deg"], la["occluded_median_deg"], *la["per_limb_median_deg"].values()]:
        assert v is None or (isinstance(v, float) and 0.0 <= v <= 180.0), la
    over = la["frames_with_limb_over_45deg"]
    assert (over is None) == (la["frames_compared"] == 0) and (over is None or 0.0 <= over <= 1.0), la
    if la["frames_compared"]:
        assert la["visible_median_deg"] is not None or la["occluded_median_deg"] is not None, la


def _check_appearance(report):
    """The report's appearance (#15): its figures are the ratios and distances of its own measurements."""
    import math

    look = report["appearance"]
    assert {
        "luminance_ratio_vs_source_actor",
        "chroma_delta_vs_target",
        "blown_share",
        "blown_share_target",
    } <= set(look)
    for r in ("torso", "legs"):
        out, src, tgt = (look[k][r]["median_lab"] for k in ("output", "source_actor", "target"))
        ratio, chroma = look["luminance_ratio_vs_source_actor"][r], look["chroma_delta_vs_target"][r]
        if out is None or src is None:
            assert ratio is None
        else:
            assert ratio == pytest.approx(out[0] / src[0], abs=2e-3)
        if out is not None and tgt is not None:
            assert chroma == pytest.approx(math.hypot(out[1] - tgt[1], out[2] - tgt[2]), abs=0.02)
    grade = report["render"]["grade"]
    assert len(grade["slope_rgb"]) == 3 and 0.6 <= grade["power"] <= 1.6


@pytest.mark.slow
def _check_report_page(report, out, job, ssim_pairs):
    """The report to look at (#16): r.html and r_overlay.mp4 beside r.json, the per-frame numbers plotted."""
    from doasido.solvers.pipeline.report_page import FIGURES

    page = report["report_page"]
    assert page["html"] == str((out / "r.html").resolve())
    assert page["overlay"] == str((out / "r_overlay.mp4").resolve())
    assert page["figures"] == [fig_id for fig_id, *_ in FIGURES]
    text = (out / "r.html").read_text(encoding="utf-8")
    for fig_id in page["figures"]:
        assert f'id="{fig_id}"' in text and text.count(f'id="{fig_id}"') == 1
    assert 'src="r_overlay.mp4"' in text
    pf = report["per_frame"]
    assert pf["scene_frames"] == list(range(1, OUT_FRAMES + 1))
    assert pf["ssim_consecutive"] == pytest.approx(ssim_pairs, abs=2e-5)
    assert np.mean(pf["missing_keypoints"]) == pytest.approx(report["mean_missing_keypoints"], abs=1e-3)
    assert pf["output_found"] == [bool(v) for v in job.state.output_poses.found]
    assert set(pf["joint_height_m"]) >= {"left_ankle", "right_ankle"}
    for series in pf["joint_height_m"].values():
        assert len(series["solved"]) == len(series["naive"]) == OUT_FRAMES
    # Every output frame is in the overlay, its right part the output frame with the skeleton drawn on it.
    overlay = read_frames(out / "r_overlay.mp4")
    frames = read_frames(out / "x.mp4")
    assert len(overlay) == OUT_FRAMES == page["overlay_frames"]
    w, h = report["resolution"]
    assert overlay[0].shape == (h, page["overlay_size"][0], 3) and page["overlay_size"][1] == h
    for a, b in zip(overlay, frames, strict=True):
        diff = np.abs(a[:, -w:].astype(float) - b.astype(float))
        assert np.median(diff) < 4.0, np.median(diff)  # the same picture, lines and words aside
    assert len(page["thumbnail_frames"]) == min(6, OUT_FRAMES)
    # The real page in a real browser (tests/unit/test_report_page_browser.py has the details).
    from tests.helpers import chromium

    if chromium.skip_reason() is None:
        shown = chromium.open_page(out / "r.html")
        assert shown.errors == (), shown.errors
        assert [f.id for f in shown.figures][: len(page["figures"])] == page["figures"]
        assert len(shown.figures) == len(page["figures"]) + len(page["thumbnail_frames"])
        assert all(f.loaded and not chromium.region_is_blank(shown.screenshot, f.box) for f in shown.figures)


def test_transfer_end_to_end_then_from_the_caches(doasido, clips, tmp_path, _cache_root):
    from doasido.doasido_addon.transfer import job as tf
    from doasido.solvers.pipeline.report import LPIPS_UNAVAILABLE

    assert tf.transfer_cache_dir().is_relative_to(_cache_root)  # never the user's cache
    source, target = clips
    out = tmp_path / "out é"
    outputs = tf.TransferOutputs(mp4=out / "x.mp4", report=out / "r.json", blend=out / "x.blend")
    job = tf.TransferJob(source, [target], _settings(tf), outputs)
    report = job.run_blocking(bpy.context)

    frames = read_frames(out / "x.mp4")
    w, h = report["resolution"]
    assert (w, h) == (160, OUT_HEIGHT)  # 4:3 source, even sizes
    assert len(frames) == OUT_FRAMES == report["frames"]
    assert frames[0].shape == (h, w, 3)
    assert (out / "x.blend").stat().st_size > 100_000
    on_disk = json.loads((out / "r.json").read_text())
    assert on_disk["frames"] == report["frames"] and on_disk["out"] == str((out / "x.mp4").resolve())
    assert [k for k in REPORT_KEYS if k not in on_disk] == []
    assert set(on_disk["timings_s"]) == {*tf.STAGES, "report", "total"}
    assert all(v >= 0 for v in on_disk["timings_s"].values())
    # Known answers: the SSIM is the rendered frames' (the reference SSIM of consecutive frames' luma), below
    # 1 as the body moves; the missed-detection rate is the mean missing keypoints over BlazePose's 33.
    import cv2

    pngs = [cv2.imread(str(p)) for p in job.state.frame_pngs]
    assert len(pngs) == OUT_FRAMES and pngs[0].shape == (h, w, 3)
    ref = [reference_luma_ssim(a, b) for a, b in itertools.pairwise(pngs)]
    assert on_disk["ssim_consecutive_mean"] == pytest.approx(np.mean(ref), abs=2e-5)
    assert on_disk["ssim_consecutive_min"] == pytest.approx(min(ref), abs=2e-5) and min(ref) < 1.0
    missing = on_disk["mean_missing_keypoints"]
    assert on_disk["missed_detection_rate"] == pytest.approx(missing / 33, abs=3e-5)
    assert 33 * on_disk["frames_without_person"] <= missing * OUT_FRAMES + 0.01  # a frame without: 33 missing
    _check_limb_agreement(on_disk, OUT_FRAMES)
    _check_appearance(on_disk)
    _check_report_page(on_disk, out, job, ref)
    assert on_disk["lpips"] == LPIPS_UNAVAILABLE
    assert isinstance(on_disk["constraint_residuals"], list)
    for r in on_disk["constraint_residuals"]:
        assert {"name", "joint", "kind", "frames", "mean_mm", "max_mm"} <= set(r)
    assert np.isfinite(on_disk["foot_skate_mm_per_frame"]) and on_disk["foot_skate_mm_per_frame"] >= 0
    assert 0.5 <= on_disk["coverage"] <= 1.0  # the synthetic person is tracked in most frames
    assert {s["state"] for s in on_disk["stages"].values()} <= {"done", "cached"}
    assert on_disk["render"]["frames_rendered"] == OUT_FRAMES
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary files left
    box, first = on_disk["source_motion"]["person_box"], on_disk["source_motion"]["person_box_frame"]
    assert first >= 1 and 0 <= box[0] < box[2] <= SIZE[0] and 0 <= box[1] < box[3] <= SIZE[1]  # who (#12.9)
    _check_self_contained(out / "x.blend", source, tmp_path / "moved")
    stamp = (out / "x.mp4").stat().st_mtime_ns

    # Again, on a fresh scene: everything expensive comes from the caches, the outputs are replaced.
    bpy.ops.wm.read_factory_settings(use_empty=True)
    again = tf.TransferJob(source, [target], _settings(tf), tf.TransferOutputs(
        mp4=out / "x.mp4", report=out / "r.json", overwrite=True))  # fmt: skip
    report2 = again.run_blocking(bpy.context)
    states = {name: again.status[name].state for name in tf.STAGES}
    for name in ("import", "estimate", "target", "plate", "render"):
        assert states[name] == "cached", states
    assert report2["render"]["frames_from_cache"] == report2["frames"] == OUT_FRAMES
    assert report2["render"]["frames_rendered"] == 0
    assert (out / "x.mp4").stat().st_mtime_ns != stamp
    assert len(read_frames(out / "x.mp4")) == OUT_FRAMES
    rows = tf.stage_rows(again)
    assert [r[0] for r in rows] == [tf.STAGE_LABELS[n] for n in tf.STAGES]


@pytest.mark.slow
def test_a_smaller_render_builds_the_plate_at_its_size(doasido, clips, tmp_path):
    """Regression for #12 point 10: the 320x240 source rendered 120 rows high gets a 160x120 plate.

    Frames, masks and files at the render's size (not the footage's), and the compositor shows the
    plate pixel for pixel: away from the body and its shadow, the output frame is the plate frame.
    """
    import cv2
    from doasido.doasido_addon.transfer import job as tf

    source, target = clips
    png = tmp_path / "png"
    job = tf.TransferJob(source, [target], _settings(tf), tf.TransferOutputs(png_dir=png))
    report = job.run_blocking(bpy.context)
    assert report["resolution"] == [160, OUT_HEIGHT]
    _check_limb_agreement(report, OUT_FRAMES)  # the limbs of a 160x120 output against the 320x240 source
    from doasido.operators.run_all import store_result

    summary = store_result(bpy.context.scene, job, replaced=False)  # what Run All does when the job ends
    res = bpy.context.scene.doasido.transfer_result
    assert res.limb_frames == report["limb_agreement"]["frames_compared"]
    if res.limb_frames > 0:
        assert f"{100 * res.limb_over_45_rate:.1f}% of frames with a limb" in summary
    folder = Path(report["plate"]["cache"])
    files = sorted(folder.glob("frame_*.jpg"))
    assert len(files) == SOURCE_FRAMES
    assert {cv2.imread(str(p)).shape for p in files} == {(OUT_HEIGHT, 160, 3)}
    manifest = json.loads((folder / "plate.json").read_text())
    assert (manifest["width"], manifest["height"], manifest["footage_size"]) == (160, OUT_HEIGHT, list(SIZE))
    assert report["plate"]["size"] == [160, OUT_HEIGHT]
    plate_node = bpy.context.scene.compositing_node_group.nodes["Plate"]
    assert tuple(plate_node.image.size) == (160, OUT_HEIGHT)
    for f in (1, OUT_FRAMES):
        out = cv2.imread(str(png / f"frame_{f:04d}.png")).astype(int)
        diff = np.abs(out - cv2.imread(str(files[f - 1]))).max(axis=2)
        assert np.median(diff) <= 1 and (diff <= 3).mean() > 0.6, (f, np.median(diff), (diff <= 3).mean())


_LIST_FILES = """
import bpy, json, sys
bpy.ops.wm.open_mainfile(filepath=sys.argv[-1])
files = [(i.name, i.source, bpy.path.abspath(i.filepath)) for i in bpy.data.images if i.filepath]
files += [(c.name, "CLIP", bpy.path.abspath(c.filepath)) for c in bpy.data.movieclips]
print("FILES" + json.dumps(files))
"""


def _check_self_contained(blend, source, moved):
    """Regression for #12.8: the .blend pointed into the cache.

    Moved, with the cache gone, it still opens with its footage (the source video, by absolute path),
    its plate frames and its texture (beside it).
    """
    import shutil

    moved.mkdir()
    for p in blend.parent.iterdir():
        if p.name.startswith(blend.stem):
            (shutil.copytree if p.is_dir() else shutil.copy2)(p, moved / p.name)
    env = batch_env(moved / "no cache")
    r = subprocess.run([sys.executable, "-c", _LIST_FILES, str(moved / blend.name)], capture_output=True,
                       text=True, timeout=300, env=env)  # fmt: skip
    assert r.returncode == 0, r.stderr
    files = json.loads(r.stdout[r.stdout.index("FILES") + 5 :].splitlines()[0])
    by_kind = {}
    for name, kind, path in files:
        assert Path(path).is_file(), (name, path)
        by_kind.setdefault(kind, []).append(Path(path))
    assert Path(source).resolve() in by_kind["MOVIE"] and Path(source).resolve() in by_kind["CLIP"]
    (plate,) = by_kind["SEQUENCE"]
    assert plate.parent == moved / f"{blend.stem}_plate" and len(list(plate.parent.iterdir())) >= 6
    assert moved / f"{blend.stem}_texture.png" in by_kind["FILE"]


# ----------------------------------------------------------------------------------------- bad input
@pytest.fixture()
def two_clips(tmp_path):
    """Two tiny, different grey clips (only their existence matters before any work)."""
    return write_grey_clip(tmp_path / "source.avi"), write_grey_clip(tmp_path / "target.avi", n=5)


def test_an_existing_output_is_refused_before_any_work(doasido, two_clips, tmp_path):
    from doasido.doasido_addon.transfer import job as tf
    from doasido.solvers.errors import OutputError

    source, target = two_clips
    mp4 = tmp_path / "result.mp4"
    mp4.write_bytes(b"the artist's earlier render")
    with pytest.raises(OutputError, match="--overwrite"):
        tf.TransferJob(source, [target], outputs=tf.TransferOutputs(mp4=mp4, report=tmp_path / "r.json"))
    assert mp4.read_bytes() == b"the artist's earlier render"
    assert not (tmp_path / "r.json").exists()
    assert len(bpy.data.objects) == 0


@pytest.mark.parametrize("existing", ["r.html", "r_overlay.mp4"])
def test_an_existing_report_page_is_refused_before_any_work(doasido, two_clips, tmp_path, existing):
    from doasido.doasido_addon.transfer import job as tf
    from doasido.solvers.errors import OutputError

    source, target = two_clips
    (tmp_path / existing).write_bytes(b"an earlier report")
    outputs = tf.TransferOutputs(mp4=tmp_path / "x.mp4", report=tmp_path / "r.json")
    with pytest.raises(OutputError, match=f"{existing} exists: pass --overwrite"):
        tf.TransferJob(source, [target], outputs=outputs)
    assert (tmp_path / existing).read_bytes() == b"an earlier report"
    # Without the quality report no page is written, so an old one does not stop the run.
    tf.TransferJob(source, [target], tf.TransferSettings(quality=False), outputs=outputs)
    with pytest.raises(OutputError, match="is the report's overlay video"):
        tf.TransferJob(source, [target], outputs=tf.TransferOutputs(
            mp4=tmp_path / "q_overlay.mp4", report=tmp_path / "q.json"))  # fmt: skip


def test_a_report_page_that_cannot_be_drawn_is_a_warning(doasido, clips, tmp_path, monkeypatch):
    """The page fails to draw: the transfer still ends with its video and report.json, and says why."""
    from doasido.doasido_addon.transfer import job as tf
    from doasido.solvers.pipeline import report_page

    def broken(*_args, **_kw):
        raise RuntimeError("no fonts on this machine")

    monkeypatch.setattr(report_page, "write_report_page", broken)
    source, target = clips
    outputs = tf.TransferOutputs(mp4=tmp_path / "x.mp4", report=tmp_path / "r.json")
    report = tf.TransferJob(source, [target], _settings(tf), outputs).run_blocking(bpy.context)
    on_disk = json.loads((tmp_path / "r.json").read_text())
    assert on_disk == report and len(read_frames(tmp_path / "x.mp4")) == OUT_FRAMES
    assert (
        "the report page could not be drawn (no fonts on this machine); report.json is complete"
        in (on_disk["warnings"])
    )
    assert on_disk["report_page"]["error"] == "no fonts on this machine"
    assert not (tmp_path / "r.html").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # nothing half-written
    # --no-quality: no page and no overlay; the ones of the run before are removed with --overwrite.
    monkeypatch.undo()
    (tmp_path / "r.html").write_text("an earlier page")
    outputs = tf.TransferOutputs(mp4=tmp_path / "x.mp4", report=tmp_path / "r.json", overwrite=True)
    report = tf.TransferJob(source, [target], _settings(tf, quality=False), outputs).run_blocking(bpy.context)
    assert "report_page" not in report and "report" not in report["timings_s"]
    assert not (tmp_path / "r.html").exists() and not (tmp_path / "r_overlay.mp4").exists()


def test_a_read_only_output_folder_is_refused(doasido, two_clips, tmp_path):
    from doasido.doasido_addon.transfer import job as tf
    from doasido.solvers.errors import OutputError

    source, target = two_clips
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        folder = locked
        if os.access(locked, os.W_OK):  # root ignores the mode: use a read-only file system instead
            folder = Path("/proc/sys")
            if not folder.is_dir() or os.access(folder, os.W_OK):
                pytest.skip("running as root and no read-only folder to write into")
        with pytest.raises(OutputError, match="cannot write into"):
            tf.TransferJob(source, [target], outputs=tf.TransferOutputs(mp4=folder / "sub" / "x.mp4"))
    finally:
        locked.chmod(0o755)
    assert list(locked.iterdir()) == []


def test_a_source_that_is_no_video_is_a_one_line_error(doasido, two_clips, tmp_path):
    from doasido.doasido_addon.transfer import job as tf
    from doasido.solvers.errors import DoAsIDoError

    _, target = two_clips
    text = tmp_path / "notes.mp4"
    text.write_text("not a video\n")
    outputs = tf.TransferOutputs(mp4=tmp_path / "x.mp4", report=tmp_path / "r.json")
    job = tf.TransferJob(text, [target], _settings(tf), outputs)
    with pytest.raises(DoAsIDoError) as err:
        job.run_blocking(bpy.context)
    assert "\n" not in str(err.value)
    assert job.status["import"].state == "failed"
    assert not (tmp_path / "x.mp4").exists() and not (tmp_path / "r.json").exists()
    assert len(bpy.data.objects) == 0


def test_the_source_as_a_target_is_refused(doasido, two_clips, tmp_path):
    from doasido.doasido_addon.transfer import job as tf
    from doasido.solvers.errors import FootageError, SolverInputError

    source, target = two_clips
    with pytest.raises(SolverInputError, match="both the source and a target"):
        tf.TransferJob(source, [target, source])
    link = tmp_path / "same clip.avi"
    link.symlink_to(source)
    with pytest.raises(SolverInputError, match="both the source and a target"):
        tf.TransferJob(source, [link])
    with pytest.raises(FootageError, match="not found"):
        tf.TransferJob(tmp_path / "missing.mp4", [target])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"blend": "multiply"}, "use one of over, poisson"),
        ({"render_height": 10}, "use 64-4320"),
        ({"samples": 0}, "use 1 or more"),
        ({"frames": 1}, "at least 2"),
        ({"contacts": "/nonexistent/contacts.json"}, "no such file"),
    ],
)
def test_bad_settings_are_refused(doasido, two_clips, kwargs, message):
    from doasido.doasido_addon.transfer import job as tf
    from doasido.solvers.errors import SolverInputError

    source, target = two_clips
    with pytest.raises(SolverInputError, match=message):
        tf.TransferJob(source, [target], tf.TransferSettings(**kwargs))


def test_cli_refuses_an_existing_output_without_overwrite(doasido, two_clips, tmp_path):
    source, target = two_clips
    mp4 = tmp_path / "result.mp4"
    mp4.write_bytes(b"keep me")
    r = run_batch(
        "transfer", "--source", source, "--target", target, "--out", mp4, "--report", tmp_path / "r.json"
    )
    assert r.returncode == 2, r.stderr
    assert "--overwrite" in one_error_line(r)
    assert mp4.read_bytes() == b"keep me" and not (tmp_path / "r.json").exists()


# ------------------------------------------------------------------------------------------- Run All
def test_run_all_needs_a_source_and_a_target_body(doasido, two_clips):
    with pytest.raises(RuntimeError, match="import a source video first"):
        bpy.ops.doasido.run_all()
    assert bpy.ops.doasido.import_source_video(filepath=str(two_clips[0])) == {"FINISHED"}
    n_objects = len(bpy.data.objects)
    with pytest.raises(RuntimeError, match=r"no .Target. body and no target videos"):
        bpy.ops.doasido.run_all()
    assert len(bpy.data.objects) == n_objects
    assert len(bpy.context.scene.doasido.transfer_stages) == 0


def test_run_all_output_relative_to_an_unsaved_file_is_refused(doasido, two_clips):
    from doasido.doasido_addon.scene import body

    assert bpy.ops.doasido.import_source_video(filepath=str(two_clips[0])) == {"FINISHED"}
    body.add_body(bpy.context, name="Target")
    with pytest.raises(RuntimeError, match=r"save the \.blend first"):
        bpy.ops.doasido.run_all()


@pytest.mark.slow
def test_run_all_operator_fills_the_stage_rows(doasido, clips, tmp_path):
    from doasido.doasido_addon.scene import body, target
    from doasido.doasido_addon.transfer import job as tf

    source, _ = clips
    scene = bpy.context.scene
    assert bpy.ops.doasido.import_source_video(filepath=str(source)) == {"FINISHED"}
    rgb = (np.indices((512, 512)).sum(axis=0)[..., None] * [1, 3, 7] % 256).astype(np.uint8)
    target.apply_target_body(bpy.context, body.get_model().shape_default.copy(), rgb, summary="test target")
    d = scene.doasido
    out = tmp_path / "renders é" / "result.mp4"
    d.transfer_output = str(out)
    d.transfer_height, d.transfer_samples, d.transfer_denoise, d.transfer_frames = (
        OUT_HEIGHT,
        1,
        False,
        OUT_FRAMES,
    )
    assert bpy.ops.doasido.run_all() == {"FINISHED"}

    rows = {r.name: r for r in d.transfer_stages}
    assert list(rows) == list(tf.STAGES)
    assert rows["import"].state == "cached"  # the scene's footage is kept
    assert rows["target"].state == "skipped" and "Target" in rows["target"].summary
    assert rows["render"].state == "done" and rows["render"].seconds > 0
    assert all(r.state in ("done", "cached", "skipped") and r.label and r.summary for r in rows.values())
    res = d.transfer_result
    assert res.frames == OUT_FRAMES and res.s_per_frame > 0
    assert len(read_frames(out)) == OUT_FRAMES
    report = Path(d.transfer_report)
    on_disk = json.loads(report.read_text())
    assert report == out.with_name("result_report.json") and on_disk["frames"] == OUT_FRAMES
    # The panel's numbers are the report's (single-precision properties).
    for prop, key in (("ssim_mean", "ssim_consecutive_mean"), ("ssim_min", "ssim_consecutive_min"),
                      ("missed_rate", "missed_detection_rate"), ("foot_skate_mm", "foot_skate_mm_per_frame"),
                      ("s_per_frame", "render_s_per_frame")):  # fmt: skip
        assert getattr(res, prop) == pytest.approx(on_disk[key], rel=1e-6, abs=1e-7), prop
    assert 0 < res.ssim_min <= res.ssim_mean < 1  # the body moves: no two frames are the same
    assert res.summary.startswith(f"Transfer: {OUT_FRAMES} frames") and "wrote" in res.summary
    # The report to look at (#16), beside <name>_report.json; the panel's buttons now work.
    assert out.with_name("result_report.html").is_file()
    assert len(read_frames(out.with_name("result_report_overlay.mp4"))) == OUT_FRAMES
    assert bpy.ops.doasido.open_report.poll() and bpy.ops.doasido.load_overlay.poll()

    # Run All again, with a body left over from the Body panel at the origin: only the Target renders
    # (#12.5), so the picture is the same and the video is replaced from the render cache (#12.1).
    leftover = body.add_body(bpy.context, name="Body")
    assert bpy.ops.doasido.run_all() == {"FINISHED"}
    assert d.transfer_stages["render"].state == "cached"
    assert "replaced" in d.transfer_result.summary
    warnings = json.loads(report.read_text())["warnings"]
    assert any("'Body' was hidden for the render" in w for w in warnings), warnings
    assert not leftover.mesh.hide_render  # the artist's scene as it was
    body.remove_body(leftover.armature)
    _draw_transfer_panel(doasido)

    # No Target body, but the videos Build Target was given: Run All builds the Target from them.
    body.remove_body(bpy.data.objects["Target"])
    d.target_videos = json.dumps([str(clips[1])])
    assert bpy.ops.doasido.run_all() == {"FINISHED"}
    assert d.transfer_stages["target"].state in ("done", "cached")
    tgt = bpy.data.objects.get("Target")
    assert tgt is not None and body.body_of(tgt) is tgt


def _draw_transfer_panel(doasido):

    from doasido.doasido_addon import panels
    from doasido.doasido_addon.transfer import job as tf

    log: list = []
    panels.DOASIDO_PT_transfer.draw(fake_panel(log), bpy.context)
    texts = [e[1] for e in log if e[0] == "label"]
    for name in tf.STAGES:
        assert tf.STAGE_LABELS[name] in texts
    assert any(t.startswith("SSIM consecutive: ") and "–" not in t for t in texts)
    assert any(t.startswith("Limb angle off: ") for t in texts)
    assert "LPIPS: unavailable" in texts
    assert ("operator", "doasido.run_all") in log


def test_transfer_panel_shows_the_limb_agreement(doasido):
    """#13.1: the report's limb agreement reaches the panel (no transfer run: a report is given)."""
    from doasido.doasido_addon import panels
    from doasido.doasido_addon.transfer import job as tf

    scene = bpy.context.scene
    la = {"visible_median_deg": 8.26, "occluded_median_deg": None, "frames_with_limb_over_45deg": 0.125,
          "per_limb_median_deg": {}, "frames_compared": 40}  # fmt: skip
    tf.store_limb_agreement(scene, {"limb_agreement": la})
    res = scene.doasido.transfer_result
    assert res.limb_visible_deg == pytest.approx(8.26) and res.limb_occluded_deg == -1.0
    assert res.limb_over_45_rate == pytest.approx(0.125) and res.limb_frames == 40
    res.summary = "Transfer: 40 frames"
    log: list = []
    panels.DOASIDO_PT_transfer.draw(fake_panel(log), bpy.context)
    texts = [e[1] for e in log if e[0] == "label"]
    assert "Limb angle off: 8.3° visible, – occluded" in texts
    assert "Frames with a limb > 45° off: 12.5% of 40" in texts
    tf.store_limb_agreement(scene, {"limb_agreement": None})  # quality off: nothing measured
    assert (res.limb_visible_deg, res.limb_over_45_rate, res.limb_frames) == (-1.0, -1.0, -1)


def test_transfer_panel_draws_before_any_run(doasido):

    from doasido.doasido_addon import panels

    log: list = []
    panels.DOASIDO_PT_transfer.draw(fake_panel(log), bpy.context)
    assert ("operator", "doasido.run_all") in log and ("prop", "transfer_output") in log
    # #16: the report buttons are drawn before any run too (greyed out by their polls)
    assert ("operator", "doasido.open_report") in log and ("operator", "doasido.load_overlay") in log
    icons = [e[2] for e in log if e[0] == "label" and e[2] != "NONE"]
    assert icons and set(icons) == {"RADIOBUT_OFF"}  # every stage pending


# ------------------------------------------------------------------------- the modal (UI) path, faked
def _modal_op(doasido, two_clips, n_steps):
    """An object with Run All's modal methods around a real (unstarted) job and a fake step generator."""
    import time
    from types import SimpleNamespace

    from doasido.doasido_addon.transfer import job as tf
    from doasido.operators import run_all

    job = tf.TransferJob(*two_clips[:1], two_clips[1:])
    cleaned = []

    def steps():
        try:
            for name in tf.STAGES[:n_steps]:
                job.status[name].state, job.stage = "running", tf.STAGE_LABELS[name]
                time.sleep(0.03)
                yield
                job.status[name].state, job.status[name].summary = "done", f"{name} ok"
            job.report = {"frames": 6, "render_s_per_frame": 0.25, "ssim_consecutive_mean": 0.9,
                          "ssim_consecutive_min": 0.8, "missed_detection_rate": 0.0, "out": "/o/x.mp4",
                          "report": "/o/x_report.json", "warnings": ["a warning"]}  # fmt: skip
        finally:
            cleaned.append(True)

    class Op:
        modal, cancel = run_all.DOASIDO_OT_run_all.modal, run_all.DOASIDO_OT_run_all.cancel
        _end, _finish = run_all.DOASIDO_OT_run_all._end, run_all.DOASIDO_OT_run_all._finish

    op = Op()
    op.job, op.steps, op.t0, op.replaced, op.timer = job, steps(), time.perf_counter(), True, "timer"
    op.reports = []
    op.report = lambda kind, msg: op.reports.append((set(kind).pop(), msg))
    wm, ws = Recorder(), Recorder()
    ctx = SimpleNamespace(scene=bpy.context.scene, window_manager=wm, workspace=ws, screen=None)
    run_all._ACTIVE.append(op)
    return op, ctx, cleaned


def test_run_all_modal_steps_on_timer_ticks_and_finishes(doasido, two_clips):
    from types import SimpleNamespace

    from doasido.operators import run_all

    op, ctx, _ = _modal_op(doasido, two_clips, 4)
    assert run_all.is_running()
    assert op.modal(ctx, SimpleNamespace(type="MOUSEMOVE")) == {"PASS_THROUGH"}
    ticks = 0
    while (r := op.modal(ctx, SimpleNamespace(type="TIMER"))) == {"RUNNING_MODAL"}:
        ticks += 1
        assert ctx.workspace.calls[-1][1].startswith("doasido: ")
    assert r == {"FINISHED"} and ticks >= 1  # a tick steps for at most STEP_BUDGET_S
    assert not run_all.is_running() and ("status_text_set", None) in ctx.workspace.calls
    rows = bpy.context.scene.doasido.transfer_stages
    assert [rows[n].state for n in ("import", "estimate", "target", "contacts", "retarget")] == [
        "done", "done", "done", "done", "pending"]  # fmt: skip
    res = bpy.context.scene.doasido.transfer_result
    assert (
        res.frames == 6
        and res.summary.endswith("replaced /o/x.mp4")
        and "SSIM consecutive 0.900" in res.summary
    )
    assert op.reports[0][0] == "INFO" and op.reports[1] == ("WARNING", "a warning")


def test_run_all_modal_esc_stops_and_keeps_finished_stages(doasido, two_clips):
    from types import SimpleNamespace

    from doasido.operators import run_all

    op, ctx, cleaned = _modal_op(doasido, two_clips, 9)
    assert op.modal(ctx, SimpleNamespace(type="TIMER")) == {"RUNNING_MODAL"}
    assert op.modal(ctx, SimpleNamespace(type="ESC")) == {"CANCELLED"}
    assert op.job.cancelled.is_set() and cleaned == [True] and not run_all.is_running()
    rows = bpy.context.scene.doasido.transfer_stages
    assert rows["import"].state == "done"
    stopped = [r for r in rows if r.summary == "cancelled"]
    assert len(stopped) == 1 and stopped[0].state == "pending"
    assert op.reports[-1][0] == "WARNING" and "stopped at" in op.reports[-1][1]
    assert bpy.context.scene.doasido.transfer_result.summary == ""


def test_surface_catchers_render_only_while_the_person_stands_on_them(doasido):
    from doasido.doasido_addon.transfer import render as transfer_render

    scene = bpy.context.scene
    ob = bpy.data.objects.new("catcher", bpy.data.meshes.new("catcher"))
    scene.collection.objects.link(ob)
    frames = np.zeros(20, bool)
    frames[5:10] = True  # motion frames 5-9 = scene frames 6-10 (the motion starts at scene frame 1)
    transfer_render.key_visibility(ob, frames, 1, pad=1)
    seen = []
    for f in range(1, 21):
        scene.frame_set(f)
        seen.append(not ob.hide_render)
    assert [f for f, v in zip(range(1, 21), seen, strict=True) if v] == list(range(5, 12))
    transfer_render.key_visibility(ob, np.ones(20, bool), 1)  # on every frame: no keys at all
    assert ob.animation_data is None and not ob.hide_render


def test_a_target_filmed_small_is_warned_about(doasido):
    from types import SimpleNamespace

    from doasido.solvers.pipeline.report import resolution_warnings

    def track(height_px, frames=5):
        kp = np.zeros((frames, 33, 2))
        kp[:, :, 1] = np.linspace(100.0, 100.0 + height_px, 33)
        return SimpleNamespace(keypoints_2d=kp, visibility=np.ones((frames, 33)), lost=np.zeros(frames, bool))

    render = {"resolution": [1280, 720]}
    source = track(600.0)  # the source person: 600 px of 994, so 435 px in the 720p output
    (warning,) = resolution_warnings({"person_height_px": [150.0, 200.0]}, source, render, 994)
    assert "200 px tall in its video but 435 px in the output" in warning
    # 435 / 400 < 1.5: sharp enough
    assert resolution_warnings({"person_height_px": [400.0]}, source, render, 994) == []


def test_a_moving_camera_warning_reaches_the_report(doasido, monkeypatch):
    from types import SimpleNamespace

    from doasido.doasido_addon.transfer import job as tf
    from doasido.doasido_addon.transfer import stages as transfer_stages
    from doasido.doasido_addon.transfer.state import TransferState
    from doasido.solvers.plate import masks as plate_masks
    from doasido.solvers.plate import sequence as plate_sequence

    moving = "the camera moves (40 px over the clip): the background plate will smear; use a tripod"
    seq = SimpleNamespace(
        warnings=(moving,), cached=False, seen_fraction=1.0, inpainted_fraction=0.0,
        camera={"moving": True, "drift_px": 40.0}, frames_dir=Path("/nowhere"),
    )  # fmt: skip

    class FakePlateJob:
        def __init__(self, *args, **kwargs):
            self.result = seq

        def steps(self):
            yield SimpleNamespace(fraction=1.0)

    monkeypatch.setattr(plate_sequence, "PlateSequenceJob", FakePlateJob)
    monkeypatch.setattr(plate_masks, "actor_masks", lambda *a, **k: None)
    monkeypatch.setattr(transfer_stages, "source_silhouettes", lambda state, context: None)
    state = TransferState(
        source=Path("/nowhere/s.mp4"), targets=[], settings=tf.TransferSettings(), outputs=None
    )
    state.footage = SimpleNamespace(width=64, height=48)  # the plate is built at the render's size
    state.track = SimpleNamespace(masks=np.zeros((2, 12, 16), np.uint8))
    st = tf.StageStatus("plate")
    list(transfer_stages.plate(state, bpy.context, st))
    assert state.warnings == [moving]
    assert "MOVING (the plate will smear)" in st.summary
