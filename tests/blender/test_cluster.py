"""The render spread over a local Ray cluster (issue #17): the same frames as one machine, a lost worker.

Each test renders the synthetic session clips (conftest.py's ``clips``) once on this process, keeps the
frames, deletes the render cache and renders again through ``--ray local`` (a cluster on this machine,
two workers), whose workers run ``batch.py render-frames`` on the job folder.
"""

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tests.helpers.batch import batch_env

bpy = pytest.importorskip("bpy")
ray = pytest.importorskip("ray")
cv2 = pytest.importorskip("cv2")

FRAMES, HEIGHT = 6, 120
#: Not test_transfer.py's samples: these tests' renders must not fill its render cache (keys differ).
SAMPLES = 2


def _settings(tf, **kw):
    return tf.TransferSettings(
        **{"render_height": HEIGHT, "samples": SAMPLES, "denoise": False, "frames": FRAMES, "quality": False,
           "texture_size": 512, **kw}
    )  # fmt: skip


def _one_machine(tf, clips, out):
    """The frames of this process's render (the reference), with the render cache then emptied."""
    job = tf.TransferJob(
        *_inputs(clips), _settings(tf), tf.TransferOutputs(mp4=out / "one.mp4", overwrite=True)
    )
    report = job.run_blocking(bpy.context)
    frames = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in job.state.frame_pngs]
    layers = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in job.state.fg_pngs]
    shutil.rmtree(report["render"]["cache"])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return frames, layers


def _inputs(clips):
    source, target = clips
    return source, [target]


def test_two_ray_workers_render_the_same_frames_as_one_machine(doasido, clips, tmp_path):
    from doasido.doasido_addon.transfer import job as tf

    frames, layers = _one_machine(tf, clips, tmp_path)
    job = tf.TransferJob(*_inputs(clips), _settings(tf, cluster="local"),
                         tf.TransferOutputs(mp4=tmp_path / "ray.mp4"))  # fmt: skip
    report = job.run_blocking(bpy.context)
    got = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in job.state.frame_pngs]
    got_layers = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in job.state.fg_pngs]
    assert len(got) == FRAMES
    for i, (a, b) in enumerate(zip(frames + layers, got + got_layers, strict=True)):
        d = np.abs(a.astype(int) - b.astype(int))
        where = np.argwhere(d.max(axis=-1) > 0)
        info = (i, int(d.max()), float(d.mean()), len(where), where.min(0).tolist() if len(where) else None,
                where.max(0).tolist() if len(where) else None)  # fmt: skip
        assert a.shape == b.shape and np.array_equal(a, b), info  # identical pixels
    cluster = report["render"]["cluster"]
    assert cluster["address"] == "local" and cluster["cpus"] >= 1
    assert sum(cluster["frames_per_worker"].values()) == FRAMES == report["render"]["frames_rendered"]
    assert len(cluster["workers"]) == len(cluster["frames_per_worker"]) >= 1
    assert report["render"]["frames_from_cache"] == 0
    job_dir = Path(report["render"]["cache"]) / "job"
    assert (job_dir / "job.blend").is_file() and (job_dir / "job.json").is_file()

    # The plain command a render-farm manager runs per chunk: a missing frame is rendered again, the
    # same; the ones there are skipped.
    gone = Path(job.state.frame_pngs[2])
    gone.unlink()
    proc = subprocess.run(
        [sys.executable, "doasido_addon/batch.py", "render-frames", "--job", str(job_dir), "--frames", "1-4"],
        cwd=Path(__file__).resolve().parents[2], env=batch_env(), capture_output=True, text=True,
        timeout=300, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    import json

    res = json.loads(proc.stdout)
    assert res["rendered"] == [3] and res["skipped"] == [1, 2, 4]
    assert np.array_equal(cv2.imread(str(gone), cv2.IMREAD_UNCHANGED), frames[2])


def _kill_first_render_process(stop, killed):
    """Kill (SIGKILL) the first ``render-frames`` process seen, while it works (a lost worker)."""
    while not stop.is_set():
        for pid in os.listdir("/proc"):
            if not pid.isdigit():
                continue
            try:
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"render-frames" in cmd and killed == []:
                time.sleep(0.3)  # mid-job: it is loading bpy and the job's .blend (about 1.5 s here)
                try:
                    os.kill(int(pid), signal.SIGKILL)
                    killed.append(int(pid))
                except ProcessLookupError:
                    continue
                return
        time.sleep(0.05)


def test_a_killed_worker_is_rerun_and_the_job_finishes(doasido, clips, tmp_path):
    from doasido.doasido_addon.transfer import job as tf

    frames, _ = _one_machine(tf, clips, tmp_path)
    stop, killed = threading.Event(), []
    killer = threading.Thread(target=_kill_first_render_process, args=(stop, killed), daemon=True)
    killer.start()
    try:
        job = tf.TransferJob(*_inputs(clips), _settings(tf, cluster="local"),
                             tf.TransferOutputs(mp4=tmp_path / "ray.mp4"))  # fmt: skip
        report = job.run_blocking(bpy.context)
    finally:
        stop.set()
        killer.join(5)
    assert killed, "no render-frames process was seen to kill"
    got = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in job.state.frame_pngs]
    assert all(np.array_equal(a, b) for a, b in zip(frames, got, strict=True))
    assert report["render"]["frames_rendered"] == FRAMES
    cache = Path(report["render"]["cache"])
    assert not [
        p for p in cache.rglob("*") if ".part" in p.name or p.suffix == ".blend1"
    ]  # nothing half-written


def test_render_frames_refuses_a_bad_job_or_range_in_one_line(doasido, tmp_path):
    from tests.helpers.batch import one_error_line, run_batch

    res = run_batch("render-frames", "--job", tmp_path, "--frames", "1-4")
    assert res.returncode == 2 and "is not a render job folder" in one_error_line(res)
    (tmp_path / "job.json").write_text('{"version": 1, "frames": {"1": {}}}')
    (tmp_path / "job.blend").write_bytes(b"")
    res = run_batch("render-frames", "--job", tmp_path, "--frames", "9-3")
    assert res.returncode == 2 and "ends before it starts" in one_error_line(res)
    res = run_batch("render-frames", "--job", tmp_path, "--frames", "5-8")
    assert res.returncode == 2 and "has no frame there (it has 1-1)" in one_error_line(res)


def test_transfer_batch_runs_every_shot_and_sums_them_up(doasido, clips, tmp_path, _cache_root):
    import json

    from tests.helpers.batch import run_batch

    source, target = clips
    good = {"source": str(source), "target": [str(target)], "out": str(tmp_path / "a.mp4"),
            "report": str(tmp_path / "a.json"), "frames": 2, "height": HEIGHT, "samples": SAMPLES,
            "no_denoise": True, "no_quality": True}  # fmt: skip
    bad = {**good, "source": str(tmp_path / "missing.mp4"), "out": str(tmp_path / "b.mp4"),
           "report": str(tmp_path / "b.json")}  # fmt: skip
    shots = tmp_path / "shots.json"
    shots.write_text(json.dumps([good, bad]))
    summary_path = tmp_path / "summary.json"
    res = run_batch(
        "transfer-batch", "--shots", shots, "--summary", summary_path, cache=_cache_root, timeout=900
    )
    assert res.returncode == 0, res.stderr[-3000:]
    summary = json.loads(res.stdout)
    assert json.loads(summary_path.read_text()) == summary
    assert (summary["ok"], summary["failed"]) == (1, 1)
    first, second = summary["shots"]
    assert (
        first["ok"] and first["frames"] == 2 and json.loads((tmp_path / "a.json").read_text())["frames"] == 2
    )
    assert not second["ok"] and "missing.mp4" in second["error"] and not (tmp_path / "b.json").exists()


def test_a_render_farm_runs_the_job_then_the_transfer_only_encodes(doasido, clips, tmp_path):
    """``--ray job``: the job folder and its frames; the farm's render-frames chunks; the run again."""
    import json

    from doasido.doasido_addon.transfer import job as tf
    from doasido.solvers.pipeline.cluster import render_frames_command

    frames, _ = _one_machine(tf, clips, tmp_path)
    job = tf.TransferJob(
        *_inputs(clips), _settings(tf, cluster="job"), tf.TransferOutputs(mp4=tmp_path / "f.mp4")
    )
    assert job.run_blocking(bpy.context) is None and job.stopped_at == "render"
    written = job.render_job
    assert written.frames == list(range(1, FRAMES + 1)) and not (tmp_path / "f.mp4").exists()
    for chunk in ("1-3", "4-6"):  # what a farm manager runs, one task per chunk
        proc = subprocess.run(render_frames_command(written.job, chunk), env=batch_env(), capture_output=True,
                              text=True, timeout=300, check=False)  # fmt: skip
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert json.loads(proc.stdout)["rendered"] == list(range(int(chunk[0]), int(chunk[-1]) + 1))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    again = tf.TransferJob(*_inputs(clips), _settings(tf), tf.TransferOutputs(mp4=tmp_path / "f.mp4"))
    report = again.run_blocking(bpy.context)
    assert report["render"]["frames_rendered"] == 0 and report["render"]["frames_from_cache"] == FRAMES
    got = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in again.state.frame_pngs]
    assert all(np.array_equal(a, b) for a, b in zip(frames, got, strict=True))
