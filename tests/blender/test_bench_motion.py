"""``batch.py bench-motion``: a tiny synthetic run writes report.json with the documented keys; bad input."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("bpy")
ROOT = Path(__file__).resolve().parents[2]
BATCH = ROOT / "doasido_addon" / "batch.py"
KEYS = (
    "command", "motion", "out_dir", "video", "frames", "fps", "size", "samples", "focal_mm",
    "actor_height_m", "joints", "alignment",
    "pa_mpjpe_mm", "mpjpe_mm", "root_err_mm", "accel_err",
    "pa_mpjpe_mm_raw", "mpjpe_mm_raw", "root_err_mm_raw", "accel_err_raw",
    "tracked_frames", "pose_fps", "fit_fps", "pose_s", "fit_s", "render_s", "goals", "machine", "commit",
)  # fmt: skip
NUMBERS = (
    "pa_mpjpe_mm", "mpjpe_mm", "root_err_mm", "accel_err", "pa_mpjpe_mm_raw", "mpjpe_mm_raw",
    "root_err_mm_raw", "accel_err_raw", "pose_fps", "fit_fps", "render_s",
)  # fmt: skip


def run(*args, cwd=None):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return subprocess.run(
        [sys.executable, str(BATCH), *args], capture_output=True, text=True, timeout=600, cwd=cwd, env=env
    )


def write_bvh(path, n=8, fps=30.0):
    """A short SMPL-named BVH (centimetres): arms down, a small step, the root moving 0.3 m along +X."""
    from doasido.doasido_addon import body
    from doasido.solvers import bvh
    from doasido.solvers.skeleton import JOINT_NAMES, PARENTS
    from scipy.spatial.transform import Rotation

    rest = body.get_model().rest(None).joints
    pose = np.zeros((n, 24, 3))
    s = np.sin(np.linspace(0.0, math.pi, n))
    pose[:, JOINT_NAMES.index("left_shoulder"), 2] = -1.2
    pose[:, JOINT_NAMES.index("right_shoulder"), 2] = 1.2
    pose[:, JOINT_NAMES.index("left_hip"), 0] = -0.3 * s
    pose[:, JOINT_NAMES.index("left_knee"), 0] = 0.4 * s
    root = np.tile(rest[0], (n, 1))
    root[:, 0] += np.linspace(0.0, 0.3, n)
    local = Rotation.from_rotvec(pose.reshape(-1, 3)).as_euler("ZXY", degrees=True).reshape(n, 24, 3)
    offsets = 100.0 * (rest - np.where(PARENTS[:, None] >= 0, rest[np.maximum(PARENTS, 0)], 0.0))
    channels = [("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")] + [
        ("Zrotation", "Xrotation", "Yrotation")
    ] * 23
    ends = np.full((24, 3), np.nan)
    ends[~np.isin(np.arange(24), PARENTS)] = [0.0, 5.0, 0.0]
    clip = bvh.BvhClip(
        names=tuple(JOINT_NAMES),
        parents=PARENTS.copy(),
        offsets=offsets,
        channels=tuple(channels),
        channel_start=np.array([0, *range(6, 6 + 3 * 23, 3)]),
        values=np.concatenate([100.0 * root, local.reshape(n, -1)], axis=1),
        frame_time=1.0 / fps,
        end_sites=ends,
    )
    Path(path).write_text(bvh.format_bvh(clip, precision=8))


@pytest.mark.slow
def test_tiny_bench_writes_a_finite_report(tmp_path, doasido, pose_models):
    motion, out = tmp_path / "step.bvh", tmp_path / "bench out"
    write_bvh(motion)
    r = run("bench-motion", "--motion", str(motion), "--out", str(out), "--frames", "8",
            "--size", "160x120", "--samples", "2")  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    report = json.loads(r.stdout[r.stdout.index("{") :])
    assert json.loads((out / "report.json").read_text()) == report
    assert tuple(report) == KEYS
    assert report["frames"] == 8 and report["size"] == "160x120"
    assert len(report["joints"]) == 12 and report["machine"]["cpu_cores"] >= 1
    for k in NUMBERS:
        assert isinstance(report[k], float) and math.isfinite(report[k]), k
    assert Path(report["video"]).is_file()
    assert sorted(p.name for p in out.iterdir()) == ["arrays.npz", "clip.avi", "report.json"]  # no cache left
    # The report is never replaced without --overwrite.
    again = run("bench-motion", "--motion", str(motion), "--out", str(out))
    assert again.returncode == 2 and "--overwrite" in again.stderr


def test_missing_bvh_is_one_line_and_writes_nothing(tmp_path, doasido):
    r = run("bench-motion", "--motion", "nope.bvh", "--out", "bench", cwd=tmp_path)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("doasido: error: ") and "does not exist" in lines[0]
    assert list(tmp_path.iterdir()) == []
