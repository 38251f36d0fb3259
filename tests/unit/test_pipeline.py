"""solvers.pipeline: the transfer's report, its cached records and its output size (no bpy)."""

from pathlib import Path
from types import SimpleNamespace

import numpy as np

from solvers.pipeline.frames import render_size
from solvers.pipeline.records import load_npz, read_json, write_image, write_json, write_npz
from solvers.pipeline.report import (
    LPIPS_UNAVAILABLE,
    limbs_summary,
    quality_summary,
    resolution_warnings,
    transfer_report,
)

STAGES = ("import", "estimate", "target", "contacts", "retarget", "plate", "render", "encode", "quality")


def test_render_size_keeps_the_aspect_in_even_pixels():
    assert render_size(320, 240, 120) == (160, 120)
    assert render_size(1920, 1080, 720) == (1280, 720)
    assert render_size(320, 240, 4320) == (320, 240)  # never above the source
    assert render_size(333, 201, 101) == (166, 100)  # odd rows rounded down, the width to the aspect


def test_records_round_trip_and_read_as_none_when_missing_or_broken(tmp_path):
    write_json(tmp_path / "t" / "target.json", {"a": [1, 2.5]})
    assert (tmp_path / "t" / "target.json").read_text() == '{\n  "a": [\n    1,\n    2.5\n  ]\n}\n'
    assert read_json(tmp_path / "t" / "target.json") == {"a": [1, 2.5]}
    assert read_json(tmp_path / "missing.json") is None
    (tmp_path / "bad.json").write_text("{")
    assert read_json(tmp_path / "bad.json") is None
    write_npz(tmp_path / "e.npz", pose=np.arange(6.0).reshape(2, 3), rms=np.float64(1.5))
    rec = load_npz(tmp_path / "e.npz")
    assert rec is not None and rec["pose"].shape == (2, 3) and float(rec["rms"]) == 1.5
    assert load_npz(tmp_path / "none.npz") is None
    write_image(tmp_path / "texture.png", np.zeros((4, 4, 3), np.uint8))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.json", "e.npz", "t", "texture.png"]


def _track(height_px, frames=5):
    kp = np.zeros((frames, 33, 2))
    kp[:, :, 1] = np.linspace(100.0, 100.0 + height_px, 33)
    return SimpleNamespace(keypoints_2d=kp, visibility=np.ones((frames, 33)), lost=np.zeros(frames, bool))


def test_a_target_filmed_small_is_warned_about():
    render = {"resolution": [1280, 720]}
    (warning,) = resolution_warnings({"person_height_px": [150.0, 200.0]}, _track(600.0), render, 994)
    assert "200 px tall in its video but 435 px in the output" in warning
    assert resolution_warnings({"person_height_px": [400.0]}, _track(600.0), render, 994) == []
    assert resolution_warnings({"person_height_px": [150.0]}, None, render, 994) == []
    assert resolution_warnings({"person_height_px": [150.0]}, _track(600.0), {}, 994) == []


def test_the_report_gathers_the_stages_in_order(tmp_path):
    stages = {n: SimpleNamespace(state="done", seconds=1.23456, summary=n, numbers={}) for n in STAGES}
    stages["estimate"].numbers = {"coverage": 0.123456789}
    stages["quality"].numbers = {"ssim_consecutive_mean": 0.9, "foot_skate_mm_per_frame": 0.5}
    settings = SimpleNamespace(target_height_m=None, contacts=Path("c.json"), foot_lock="auto", samples=8,
                               denoise=True, blend="over", pose_model="full")  # fmt: skip
    report = transfer_report(
        source=tmp_path / "s.mp4", targets=[tmp_path / "t.mp4"],
        outputs={"out": tmp_path / "x.mp4", "blend": None, "report": None}, settings=settings, stages=stages,
        total_s=9.87654, fps=29.97002997, render={"frames": 6, "resolution": [160, 120], "s_per_frame": 0.5},
        warnings=["b", "a", "b"],
    )  # fmt: skip
    assert list(report["timings_s"]) == [*STAGES, "total"] and report["timings_s"]["total"] == 9.877
    assert list(report["stages"]) == list(STAGES) and report["stages"]["plate"]["seconds"] == 1.235
    assert report["out"] == str((tmp_path / "x.mp4").resolve()) and report["blend"] is None
    assert report["settings"]["contacts"] == "c.json" and report["fps"] == 29.97
    assert report["coverage"] == 0.12346 and report["lpips"] == LPIPS_UNAVAILABLE
    assert (
        report["frames"] == 6 and report["resolution"] == [160, 120] and report["render_s_per_frame"] == 0.5
    )
    assert report["ssim_consecutive_mean"] == 0.9 and report["ssim_consecutive_min"] is None
    assert report["warnings"] == ["b", "a"]


def test_the_quality_summary_names_each_measure():
    limbs = {"frames_compared": 0}
    assert limbs_summary(limbs) == "limb agreement: no frame compared"
    limbs = {"frames_compared": 4, "visible_median_deg": 1.44, "occluded_median_deg": None,
             "frames_with_limb_over_45deg": 0.25}  # fmt: skip
    assert limbs_summary(limbs) == "limbs off 1.4° visible / – occluded, 25.0% of frames with one > 45°"
    numbers = {"ssim_consecutive_mean": 0.9491, "ssim_consecutive_min": 0.932, "missed_detection_rate": 0.0,
               "limb_agreement": limbs, "foot_skate_mm_per_frame": 0.7234}  # fmt: skip
    assert quality_summary(numbers) == (
        "SSIM consecutive 0.949 (min 0.932), missed detections 0.0%, limbs off 1.4° visible / – occluded, "
        "25.0% of frames with one > 45°, foot skate 0.72 mm/frame"
    )
