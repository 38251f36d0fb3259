"""A transfer's per-frame work spread over a Ray cluster (issue #17; no bpy, Ray imported only here).

The render stage writes a job folder (``doasido_addon.transfer.farm``); :func:`run_render_job` cuts its
frames into chunks and runs each as a Ray task that runs the plain command
``batch.py render-frames --job DIR --frames A-B`` in a fresh process of the same environment (bpy is
not fork-safe and opens one .blend per process). A task whose process or whole worker dies is run
again (``max_retries``; a frame already written is skipped), so a lost worker costs only its
unfinished frames. ``address`` ``"local"`` starts a one-machine cluster for the run and stops it after
(Ray listens on the node's own address: it maps 127.0.0.1 to it on purpose); any other address joins
an existing cluster (``ray start --head`` on one machine, ``ray start --address=HEAD:6379`` on the others,
all with this checkout, its ``.venv`` and the cache folder at the same path, e.g. on a shared disk).
"""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import OutputError, SolverInputError

#: Chunks per worker CPU: one (opening bpy and the .blend costs 3–5 s a chunk on 2 cores); a lost
#: worker then costs its whole chunk, re-run.
CHUNKS_PER_WORKER = 1
#: How many times Ray runs a chunk whose worker was lost (or whose process failed) again.
MAX_RETRIES = 3


@dataclass(frozen=True)
class ClusterRun:
    """Where a job's frames were rendered (the report's ``render.cluster``).

    Attributes:
        address: the cluster's address as asked ("local" or HOST:PORT).
        ray_address: the address Ray reported (its GCS, HOST:PORT).
        workers: the workers (host:pid of the render process) that rendered at least one frame.
        frames_per_worker: worker → number of frames it rendered.
        chunks: the frame ranges the job was cut into.
        retried_chunks: chunks that found some of their frames already rendered: an earlier run of the
            same chunk (a lost worker, a failed process) had made them.
        seconds: wall time of the dispatch, s (cluster start or join included).
        start_s: time the cluster took to start or join, s.
        cpus: the cluster's CPUs (one chunk runs per CPU at a time).
    """

    address: str
    ray_address: str
    workers: tuple[str, ...]
    frames_per_worker: dict[str, int]
    chunks: tuple[str, ...]
    retried_chunks: int
    seconds: float
    start_s: float
    cpus: float = 0.0

    def as_report(self) -> dict[str, Any]:
        """JSON-able, for ``report.json``."""
        return {
            "address": self.address,
            "ray_address": self.ray_address,
            "cpus": self.cpus,
            "workers": list(self.workers),
            "frames_per_worker": dict(self.frames_per_worker),
            "chunks": list(self.chunks),
            "retried_chunks": self.retried_chunks,
            "seconds": round(self.seconds, 3),
            "start_s": round(self.start_s, 3),
        }


def chunk_frames(frames: Sequence[int], n_chunks: int) -> list[tuple[int, int]]:
    """Consecutive runs of ``frames`` cut into at most ``n_chunks`` nearly equal (first, last) ranges.

    A range holds only frames of the list (a gap of cached frames splits a range).
    """
    fs = sorted(int(f) for f in frames)
    if not fs:
        return []
    n = max(1, min(int(n_chunks), len(fs)))
    size = -(-len(fs) // n)
    out = []
    for i in range(0, len(fs), size):
        part = fs[i : i + size]
        start = part[0]
        for a, b in itertools.pairwise(part):
            if b != a + 1:
                out.append((start, a))
                start = b
        out.append((start, part[-1]))
    return out


def ray_available() -> str | None:
    """None when Ray can be imported, else the one-line fix."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return "Ray is not installed: run `make venv` (it installs the pinned ray from constraints.txt)"
    return None


def render_frames_command(job_dir: str | Path, frames: str, *, threads: int = 0) -> list[str]:
    """The plain command that renders ``frames`` (``A-B``) of a job (what each worker runs)."""
    batch = Path(__file__).resolve().parents[2] / "doasido_addon" / "batch.py"
    cmd = [sys.executable, str(batch), "render-frames", "--job", str(job_dir), "--frames", frames]
    return cmd + (["--threads", str(threads)] if threads else [])


def _run_chunk(job_dir: str, frames: str, threads: int) -> dict[str, Any]:
    """The Ray task: run render-frames in a fresh process; its JSON result (raise on failure: retried)."""
    proc = subprocess.run(
        render_frames_command(job_dir, frames, threads=threads),
        capture_output=True, text=True, check=False,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    if proc.returncode == 0:
        try:
            result: dict[str, Any] = json.loads(proc.stdout)  # batch.py's stdout is its JSON alone
            return result
        except ValueError:
            pass
    tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or [f"exit status {proc.returncode}"]
    raise RuntimeError(f"render-frames {frames} failed (exit status {proc.returncode}): {tail[0]}")


class ClusterSession:
    """A connection to a Ray cluster, made by :meth:`wait` in the thread that dispatches.

    ``"local"`` starts a one-machine cluster (stopped by :meth:`close`); any other address joins one.

    Not in the background of Blender's work: a render holds Python's lock for seconds, Ray's client
    then misses its start-up handshake and ends the process (seen on bpy 5.0.1 with Ray 2.61).

    Args:
        address: "local" or HOST:PORT.
        num_cpus: CPUs of a local cluster (None: the machine's).
    """

    def __init__(self, address: str, num_cpus: int | None = None) -> None:
        missing = ray_available()
        if missing:
            raise SolverInputError(missing)
        self.address = address
        self.start_s = 0.0
        self._num_cpus = num_cpus
        self._started = False

    def wait(self) -> None:
        """Start or join the cluster (once); returns when it is up.

        Raises:
            SolverInputError: it could not be started or joined (the fix in the message).
        """
        if self._started:
            return
        import ray

        t0 = time.perf_counter()
        try:
            if self.address == "local":
                ray.init(num_cpus=self._num_cpus, include_dashboard=False, log_to_driver=False,
                         configure_logging=False)  # fmt: skip
            else:
                ray.init(address=self.address, log_to_driver=False, configure_logging=False)
        except (ConnectionError, RuntimeError, ValueError) as err:
            raise SolverInputError(
                f"--ray {self.address}: cannot start or join the cluster ({err}); start one with "
                "`ray start --head`, or use --ray local"
            ) from None
        self._started = True
        self.start_s = time.perf_counter() - t0

    def close(self) -> None:
        """Disconnect (a local cluster stops with it); safe to call twice."""
        import ray

        if self._started and ray.is_initialized():
            ray.shutdown()
        self._started = False


def run_render_job(
    job_dir: str | Path,
    frames: Sequence[int],
    session: ClusterSession,
    *,
    cancelled: threading.Event | None = None,
    chunks_per_worker: int = CHUNKS_PER_WORKER,
) -> ClusterRun:
    """Render ``frames`` of the job on the session's cluster; blocks until done (polls ``cancelled``).

    One task per CPU at a time, each rendering with one Cycles thread (the pixels do not depend on the
    thread count), ``chunks_per_worker`` chunks per CPU.

    Args:
        job_dir: the job folder (``doasido_addon.transfer.farm.write_render_job``).
        frames: the scene frames still to render.
        session: the :class:`ClusterSession`.
        cancelled: stops waiting when set (the running chunks are cancelled; their finished frames stay).
        chunks_per_worker: chunks per worker CPU.

    Returns:
        :class:`ClusterRun`.

    Raises:
        SolverInputError: the cluster could not be started or joined.
        OutputError: a chunk failed even after its retries.
    """
    import ray

    t0 = time.perf_counter()
    session.wait()
    cpus = float(ray.cluster_resources().get("CPU", 1.0))
    workers = max(1, int(cpus))
    ranges = chunk_frames(frames, workers * chunks_per_worker)
    labels = [f"{a}-{b}" for a, b in ranges]
    # The workers cannot import this package by its name (Blender loads it as an add-on, or batch.py
    # under the name "doasido"): the task's code travels with it, by value.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # type: ignore[no-untyped-call]
    task = ray.remote(num_cpus=1, max_retries=MAX_RETRIES, retry_exceptions=True)(_run_chunk)
    refs = {task.remote(str(job_dir), label, 1): label for label in labels}
    results: list[dict[str, Any]] = []
    errors: list[str] = []
    pending = list(refs)
    while pending:
        done, pending = ray.wait(pending, num_returns=1, timeout=0.5)
        if cancelled is not None and cancelled.is_set():
            for ref in pending:
                ray.cancel(ref, force=True)
            break
        for ref in done:
            try:
                results.append(ray.get(ref))
            except Exception as err:  # the chunk failed MAX_RETRIES + 1 times
                errors.append(f"frames {refs[ref]}: {err}")
    if errors:
        raise OutputError(f"the render on {session.address} failed for {len(errors)} chunks; {errors[0]}")
    per: dict[str, int] = {}
    for res in results:
        if res["rendered"]:
            who = f"{res['host']}:{res['pid']}"
            per[who] = per.get(who, 0) + len(res["rendered"])
    return ClusterRun(
        address=session.address, ray_address=str(ray.get_runtime_context().gcs_address),
        workers=tuple(sorted(per)), frames_per_worker=per, chunks=tuple(labels),
        retried_chunks=sum(1 for res in results if res["skipped"]), seconds=time.perf_counter() - t0,
        start_s=session.start_s, cpus=cpus,
    )  # fmt: skip


__all__ = [
    "CHUNKS_PER_WORKER",
    "MAX_RETRIES",
    "ClusterRun",
    "ClusterSession",
    "chunk_frames",
    "ray_available",
    "render_frames_command",
    "run_render_job",
]
