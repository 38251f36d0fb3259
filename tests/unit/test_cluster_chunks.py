"""The cluster dispatch's pure parts (issue #17): chunks of frames, the worker's command."""

import sys

from solvers.pipeline.cluster import ClusterRun, chunk_frames, render_frames_command


def test_chunks_are_nearly_equal_runs_of_the_frames_asked():
    assert chunk_frames(range(1, 11), 4) == [(1, 3), (4, 6), (7, 9), (10, 10)]
    assert chunk_frames([1, 2, 3, 7, 8, 9], 2) == [(1, 3), (7, 9)]
    assert chunk_frames([1, 2, 5, 6], 1) == [(1, 2), (5, 6)]  # a gap of cached frames splits a range
    assert chunk_frames([4], 8) == [(4, 4)]
    assert chunk_frames([], 3) == []
    covered = [f for a, b in chunk_frames(range(1, 231), 4) for f in range(a, b + 1)]
    assert covered == list(range(1, 231))


def test_the_worker_runs_the_plain_render_frames_command():
    cmd = render_frames_command("/cache/render/k/job", "5-9")
    assert cmd[0] == sys.executable and cmd[1].endswith("doasido_addon/batch.py")
    assert cmd[2:] == ["render-frames", "--job", "/cache/render/k/job", "--frames", "5-9"]
    assert render_frames_command("/j", "1-2", threads=2)[-2:] == ["--threads", "2"]


def test_the_cluster_report():
    run = ClusterRun("local", "192.0.2.2:6379", ("h:1", "h:2"), {"h:1": 4, "h:2": 2}, ("1-3", "4-6"), 1,
                     12.34567, 4.5, cpus=2.0)  # fmt: skip
    rep = run.as_report()
    assert rep["workers"] == ["h:1", "h:2"] and rep["frames_per_worker"] == {"h:1": 4, "h:2": 2}
    assert rep["seconds"] == 12.346 and rep["retried_chunks"] == 1 and rep["cpus"] == 2.0
