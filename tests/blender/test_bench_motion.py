"""``batch.py bench-motion``: a tiny run's report keys, render reuse, rescore(), the azimuth, bad input.

A tiny synthetic run writes report.json with the documented keys; a second run with --overwrite reuses
the render; rescore() reproduces the scores from arrays.npz without Blender.
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import bench_module

from tests.helpers.batch import one_error_line, run_batch
from tests.helpers.bvh import write_step_bvh

pytest.importorskip("bpy")

KEYS = (
    "command", "motion", "out_dir", "video", "frames", "fps", "size", "samples", "focal_mm", "azimuth_deg",
    "pose_model", "actor_height_m", "joints", "alignment",
    "pa_mpjpe_mm", "mpjpe_mm", "root_err_mm", "accel_err", "pa_mpjpe_mm_occluded", "pa_mpjpe_mm_visible",
    "pa_mpjpe_mm_raw", "mpjpe_mm_raw", "root_err_mm_raw", "accel_err_raw",
    "pa_mpjpe_mm_occluded_raw", "pa_mpjpe_mm_visible_raw", "occluded_fraction",
    "tracked_frames", "pose_fps", "fit_fps", "pose_s", "fit_s", "render_s", "render_reused", "goals",
    "machine", "commit",
)  # fmt: skip
NUMBERS = (
    "pa_mpjpe_mm", "mpjpe_mm", "root_err_mm", "accel_err", "pa_mpjpe_mm_raw", "mpjpe_mm_raw",
    "root_err_mm_raw", "accel_err_raw", "pose_fps", "fit_fps", "render_s", "occluded_fraction",
)  # fmt: skip
#: The occluded / visible split: a number, or None when that set of joint-frames is empty.
SPLIT = ("pa_mpjpe_mm_occluded", "pa_mpjpe_mm_visible", "pa_mpjpe_mm_occluded_raw", "pa_mpjpe_mm_visible_raw")


@pytest.mark.slow
def test_tiny_bench_writes_a_finite_report(tmp_path, doasido, model, pose_models):
    motion, out = tmp_path / "step.bvh", tmp_path / "bench out"
    write_step_bvh(motion, model.rest(None).joints)
    r = run_batch("bench-motion", "--motion", str(motion), "--out", str(out), "--frames", "8",
            "--size", "160x120", "--samples", "2")  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    report = json.loads(r.stdout[r.stdout.index("{") :])
    assert json.loads((out / "report.json").read_text()) == report
    assert tuple(report) == KEYS
    assert report["frames"] == 8 and report["size"] == "160x120" and report["azimuth_deg"] == 45.0
    assert report["pose_model"] == "full"
    assert len(report["joints"]) == 12 and report["machine"]["cpu_cores"] >= 1
    for k in NUMBERS:
        assert isinstance(report[k], float) and math.isfinite(report[k]), k
    for k in SPLIT:
        assert report[k] is None or (isinstance(report[k], float) and math.isfinite(report[k])), k
    assert (report["pa_mpjpe_mm_occluded"] is None) == (report["occluded_fraction"] == 0.0)
    assert (report["pa_mpjpe_mm_visible"] is None) == (report["occluded_fraction"] == 1.0)
    assert report["render_reused"] is False and report["render_s"] > 0.0
    assert Path(report["video"]).is_file()
    names = ["arrays.npz", "clip.avi", "clip.json", "report.json"]
    assert sorted(p.name for p in out.iterdir()) == names  # no cache left
    bm = bench_module("bench_motion")
    with np.load(out / "arrays.npz") as arrays:
        assert set(bm.RESCORE_ARRAYS) <= set(arrays.files)
        assert arrays["true_joints_world"].shape == (8, 24, 3) and arrays["keypoints_2d"].shape == (8, 33, 2)
        # Known answer: the share of the 12 scored joints' landmarks (shoulders to ankles) seen below 0.5.
        vis = arrays["visibility"][:, [11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28]]
        assert report["occluded_fraction"] == round(float(np.mean(vis < 0.5)), 4)
    # The saved arrays reproduce the estimate and its scores without Blender.
    again = bm.rescore(out / "arrays.npz")
    assert tuple(again)[: len(bm.SCORE_KEYS)] == bm.SCORE_KEYS
    for k in ("pa_mpjpe_mm", "root_err_mm", "mpjpe_mm"):
        assert abs(again[k] - report[k]) <= 0.5, (k, again[k], report[k])
    for k in ("pa_mpjpe_mm_raw", "root_err_mm_raw", "pa_mpjpe_mm_visible_raw", "occluded_fraction"):
        assert again[k] == report[k], k
    # The report is never replaced without --overwrite.
    refused = run_batch("bench-motion", "--motion", str(motion), "--out", str(out))
    assert refused.returncode == 2 and "--overwrite" in refused.stderr
    # With --overwrite the identical render is reused; the estimate runs again.
    clip_time = (out / "clip.avi").stat().st_mtime_ns
    r = run_batch("bench-motion", "--motion", str(motion), "--out", str(out), "--frames", "8",
            "--size", "160x120", "--samples", "2", "--overwrite")  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    second = json.loads(r.stdout[r.stdout.index("{") :])
    assert second["render_reused"] is True and second["render_s"] == 0.0
    assert (out / "clip.avi").stat().st_mtime_ns == clip_time
    assert second["pa_mpjpe_mm_raw"] == report["pa_mpjpe_mm_raw"]  # the same pixels, the same track
    assert sorted(p.name for p in out.iterdir()) == names


def test_azimuth_goes_around_the_facing_direction():
    bm = bench_module("bench_motion")
    facing = np.array([0.6, -0.8, 0.0])
    left = np.array([0.8, 0.6, 0.0])
    # 45: front-right, exactly -facing + left.
    assert np.array_equal(bm.view_direction(facing, 45.0), -facing + left)
    # The camera stands at -view from the actor: in front, at its right, behind.
    for az, camera_at in ((0.0, facing), (90.0, -left), (180.0, -facing), (-90.0, left), (360.0, facing)):
        view = bm.view_direction(facing, az)
        assert np.allclose(-view / np.linalg.norm(view), camera_at, atol=1e-12), az
    # The actor faces the body's forward axis (left x up) from the true hips and shoulders.
    names = ("pelvis", "left_hip", "right_hip", "left_shoulder", "right_shoulder")
    joints = np.zeros((5, 5, 3))
    joints[:, 1:3, :2] = [0.1 * left[:2], -0.1 * left[:2]]
    joints[:, 3:5, :2] = [0.2 * left[:2], -0.2 * left[:2]]
    assert np.allclose(bm.facing_direction(joints, names), facing)
    joints[:, 0, 0] = np.linspace(0.0, 2.0, 5)  # travelling sideways does not change where it faces
    assert np.allclose(bm.facing_direction(joints, names), facing)


def test_render_key_quantises_the_azimuth(tmp_path):
    """No float in the clip's key: −0.0 and 0.0 (and 1e-6° apart) share a render, 0.01° apart do not."""
    from solvers.io import cache_key

    bm = bench_module("bench_motion")
    bvh = tmp_path / "m.bvh"
    bvh.write_text("HIERARCHY\n")  # hashed by content only
    cam, joints = np.eye(4), np.zeros((4, 24, 3))

    def key(az):
        return bm.render_key(cache_key, bvh, 4, (160, 120), 2, az, cam, joints, "5.0.1")

    assert key(-0.0) == key(0.0)
    assert key(45.0)[0] == key(45.000001)[0]
    assert key(45.0)[0] != key(45.01)[0]
    assert key(45.0)[1]["azimuth_mdeg"] == 45000


@pytest.mark.parametrize("azimuth", ["nan", "inf", "400", "-360.5"])
def test_bad_azimuth_is_one_line_and_writes_nothing(tmp_path, doasido, azimuth):
    motion = tmp_path / "in" / "step.bvh"
    motion.parent.mkdir()
    motion.write_text("HIERARCHY\n")  # never read: the azimuth is checked first
    r = run_batch(
        "bench-motion", "--motion", str(motion), "--out", "bench", "--azimuth", azimuth, cwd=tmp_path
    )
    assert r.returncode == 2, r.stderr[-2000:]
    line = one_error_line(r)
    assert line.startswith("doasido: error: --azimuth ") and "360" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in"]


def test_missing_bvh_is_one_line_and_writes_nothing(tmp_path, doasido):
    r = run_batch("bench-motion", "--motion", "nope.bvh", "--out", "bench", cwd=tmp_path)
    assert r.returncode == 2
    assert "does not exist" in one_error_line(r)
    assert list(tmp_path.iterdir()) == []
