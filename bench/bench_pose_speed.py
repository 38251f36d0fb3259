"""Pose pass speed against MediaPipe's own Pose pipeline, on the same frames, in one run (issue #17).

Run from the repository root (``make bench-pose``)::

    PYTHONPATH=. .venv/bin/python bench/bench_pose_speed.py --mp-python .venv-mediapipe/bin/python \
        [--video ../shared/data/video/pose2sim_single_person/cam01.mp4] [--frames 100] [--repeats 3] \
        [--source video|jpeg] [--profile] [--record out.npz] [--check before.npz] [--threads N] \
        [--before-root DIR]

Interleaved A B A B ... (``--repeats`` each), every run in a fresh subprocess that prints one JSON line:

- **A (ours)**: the pose pass as the transfer runs it: ``BlazePose.from_models("full")`` and
  ``solvers.pipeline.pose_pass.run_pose_pass`` (the body of ``pose_track`` on a cache miss: frames read
  ahead in a worker thread, ``PoseVideoJob``), in ``.venv``; in an older checkout without it,
  ``PoseVideoJob`` over ``prefetch(frames)`` as its ``pose_track`` did.
- **B (MediaPipe)**: ``mp.solutions.pose.Pose(static_image_mode=False, model_complexity=1,
  enable_segmentation=True)`` (0.10.21) over the same frames, in the reference venv ``.venv-mediapipe``
  (MediaPipe pins protobuf < 5, so it never shares a venv with the add-on). This file is that worker too:
  its top level imports only the standard library.

Frames: ``--source video`` (default) decodes the clip with ``cv2.VideoCapture`` in both; ``--source
jpeg`` first writes the frames once as the footage cache does (quality-95 JPEG, not timed) and both read
those files (``solvers.pipeline.jobs.read_frames`` for ours, ``cv2.imread`` for MediaPipe). Decoding is
inside the timed loop in both. ``setup_s`` (sessions / graph) is timed apart from ``loop_s``.

Each side runs with the thread budget it uses by default on this machine; the JSON says what that is
(``threads``). CPU time is ``time.process_time()`` inside each worker (all its threads). ``--profile``
adds a run of ours with per-stage timers (decode, resize, detector, crops, landmark model, landmark
decoding, masks, descriptors, tracking, the rest = Python overhead). ``--record`` / ``--check`` write /
compare our track (keypoints, world, visibility, masks) for the accuracy check. ``--before-root DIR``
adds a third side, ours from an older checkout (``git archive <commit> solvers | tar -x -C DIR``),
interleaved A A0 B, with this checkout's model files.
"""

from __future__ import annotations

import argparse
import json
import os
import runpy
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
CLIP = ROOT.parent / "shared" / "data" / "video" / "pose2sim_single_person" / "cam01.mp4"
MP_PYTHON = ROOT / ".venv-mediapipe" / "bin" / "python"
OUR_PYTHON = Path(sys.executable)
WORKER = " [read-ahead thread]"


#: bench/bench_common.py, taken by path (the benches load as single files).
_COMMON = runpy.run_path(str(Path(__file__).with_name("bench_common.py")))


# ---------------------------------------------------------------------------------------------------
# Frame sources (used inside the workers)


def _video_frames(path: str, n: int) -> Any:
    import cv2

    cap = cv2.VideoCapture(path)
    try:
        k = 0
        while k < n:
            ok, frame = cap.read()
            if not ok:
                break
            k += 1
            yield frame
    finally:
        cap.release()


def _jpeg_paths(folder: str, n: int) -> list[str]:
    return [os.path.join(folder, f"frame_{i:06d}.jpg") for i in range(1, n + 1)]


# ---------------------------------------------------------------------------------------------------
# Worker A: ours


class _StageTimers:
    """Wraps named module functions with wall-clock accumulators (the --profile run only)."""

    def __init__(self) -> None:
        self.ms: dict[str, float] = {}
        self.cpu_ms: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self._undo: list[tuple[Any, str, Any]] = []

    def wrap(self, owner: Any, attr: str, stage: str) -> None:
        orig = getattr(owner, attr)

        def timed(*args: Any, **kwargs: Any) -> Any:
            t, c = time.perf_counter(), time.thread_time()
            try:
                return orig(*args, **kwargs)
            finally:
                key = stage if threading.current_thread() is threading.main_thread() else stage + WORKER
                self.add(key, t, c)

        setattr(owner, attr, timed)
        self._undo.append((owner, attr, orig))

    def add(self, key: str, t: float, c: float) -> None:
        """Add the wall and this thread's CPU time since ``t`` / ``c`` to ``key``."""
        self.ms[key] = self.ms.get(key, 0.0) + (time.perf_counter() - t) * 1000.0
        self.cpu_ms[key] = self.cpu_ms.get(key, 0.0) + (time.thread_time() - c) * 1000.0
        self.calls[key] = self.calls.get(key, 0) + 1


class _TimedSession:
    """An onnxruntime session whose runs are timed under ``stage``."""

    def __init__(self, session: Any, timers: _StageTimers, stage: str) -> None:
        self._s, self._t, self._stage = session, timers, stage

    def run(self, names: Any, feed: Any) -> Any:
        t, c = time.perf_counter(), time.thread_time()
        out = self._s.run(names, feed)
        self._t.add(self._stage, t, c)
        return out


def worker_ours(args: argparse.Namespace) -> dict[str, Any]:
    import cv2
    import numpy as np
    import onnxruntime as ort

    from solvers.pipeline.jobs import read_frames
    from solvers.source import blazepose, pose_frame, pose_video, tracking
    from solvers.source.blazepose import BlazePose
    from solvers.source.pose_video import PoseVideoJob, prefetch, read_video

    try:
        from solvers.pipeline.pose_pass import run_pose_pass
    except ImportError:  # a checkout from before issue #17 (--before-root): pose_track's body then
        run_pose_pass = None

    t0, c0 = time.perf_counter(), time.process_time()
    model = (
        BlazePose.from_models("full")
        if args.threads is None
        else BlazePose.from_models("full", threads=args.threads)
    )
    t1, c1 = time.perf_counter(), time.process_time()
    timers = _StageTimers() if args.profile else None
    if timers is not None:
        model.detector = _TimedSession(model.detector, timers, "detector model (ORT)")
        model.landmark = _TimedSession(model.landmark, timers, "landmark model (ORT)")
        timers.wrap(pose_frame, "downscale", "resize: frame to mask size (descriptor)")
        if hasattr(pose_frame, "frame_hsv"):
            timers.wrap(pose_frame, "frame_hsv", "resize + HSV: frame to mask size (descriptor)")
        timers.wrap(pose_frame, "letterbox", "resize: letterbox (detector input)")
        timers.wrap(pose_frame, "decode_detections", "detector decoding + NMS")
        timers.wrap(pose_frame, "weighted_nms", "detector decoding + NMS")
        timers.wrap(pose_frame, "crop_roi", "warp: ROI crop (landmark input)")
        timers.wrap(pose_frame, "decode_landmarks", "landmark decoding (refine, sigmoid mask)")
        timers.wrap(blazepose.LandmarkResult, "mask_image", "mask warp to the image")
        if hasattr(pose_frame.FrameWork, "descriptor"):  # its HSV window, then the histogram
            timers.wrap(pose_frame.FrameWork, "descriptor", "appearance descriptor (HSV + histogram)")
        else:
            timers.wrap(pose_frame, "hsv_descriptor", "appearance descriptor (histogram)")
        timers.wrap(tracking.PersonTracker, "update", "tracking (scores, gates, update)")
        timers.wrap(pose_video, "dedupe", "tracking (scores, gates, update)")
        timers.wrap(pose_video, "select_target", "tracking (scores, gates, update)")
        timers.wrap(pose_video, "fill_gaps", "result assembly")
        timers.wrap(pose_video.PoseVideoJob, "_read", "next frame (waiting for the decoder, checks)")
    if args.source == "jpeg":
        frames = read_frames(args.frames_dir, args.frames)
    else:
        frames = read_video(args.video, max_frames=args.frames)
    if run_pose_pass is not None:
        track = run_pose_pass(frames, model, 60.0)
    else:
        track = PoseVideoJob(prefetch(frames), model, fps=60.0).run()
    assert track is not None
    t2, c2 = time.perf_counter(), time.process_time()
    out: dict[str, Any] = {
        "side": "ours",
        "frames": track.n_frames,
        "setup_s": t1 - t0,
        "setup_cpu_s": c1 - c0,
        "loop_s": t2 - t1,
        "loop_cpu_s": c2 - c1,
        "landmark_runs": int(track.timings.landmark_calls.sum()),
        "detector_frames": int(np.count_nonzero(track.timings.detector_ms > 0)),
        "threads": {
            "onnxruntime_intra_op": _session_threads(model),
            "decode": "1 prefetch thread (+ OpenCV/FFmpeg decoder threads)",
            "opencv": cv2.getNumThreads(),
        },
        "versions": {"onnxruntime": ort.__version__, "opencv": cv2.__version__, "numpy": np.__version__},
    }
    if timers is not None:
        loop_ms = (t2 - t1) * 1000.0
        # Decoding runs in the prefetch thread (overlapped): timed alone, after the pass.
        td = time.perf_counter()
        src = (
            read_frames(args.frames_dir, args.frames)
            if args.source == "jpeg"
            else read_video(args.video, max_frames=args.frames)
        )
        n_dec = sum(1 for _ in src)
        decode_ms = (time.perf_counter() - td) * 1000.0
        stages = {k: round(v, 1) for k, v in sorted(timers.ms.items(), key=lambda kv: -kv[1])}
        stages_cpu = {k: round(timers.cpu_ms[k], 1) for k in stages}
        inner = sum(v for k, v in timers.ms.items() if not k.endswith(WORKER))
        out["profile"] = {
            "loop_ms": round(loop_ms, 1),
            "stages_ms": stages,
            "stages_thread_cpu_ms": stages_cpu,
            "loop_cpu_ms": round((c2 - c1) * 1000.0, 1),
            "calls": dict(timers.calls),
            "python_and_waiting_ms": round(loop_ms - inner, 1),
            "decode_alone_ms": round(decode_ms, 1),
            "decode_frames": n_dec,
            "note": "stages_ms: wall clock; stages_thread_cpu_ms: the calling thread's CPU time (OpenCV's "
            "own worker threads not included); python_and_waiting = loop - the main thread's stages (wall); "
            f"decoding (and the stages marked{WORKER}) overlap them in a worker thread",
        }
    if args.record:
        np.savez_compressed(
            args.record,
            keypoints_2d=track.keypoints_2d,
            visibility=track.visibility,
            presence=track.presence,
            world=track.world,
            masks=track.masks,
            roi=track.roi,
            detected=track.detected,
            tracked=track.tracked,
            lost=track.lost,
        )
    if args.mp_landmarks:
        out["_keypoints"] = track.keypoints_2d.tolist()
    return out


def _session_threads(model: Any) -> Any:
    s = getattr(model.landmark, "_s", model.landmark)
    try:
        opts = s.get_session_options()
        return int(opts.intra_op_num_threads)
    except AttributeError:
        return None


# ---------------------------------------------------------------------------------------------------
# Worker B: MediaPipe (reference venv; no solvers import)


def worker_mediapipe(args: argparse.Namespace) -> dict[str, Any]:
    import cv2
    import mediapipe as mp
    import numpy as np

    t0, c0 = time.perf_counter(), time.process_time()
    pose = mp.solutions.pose.Pose(static_image_mode=False, model_complexity=1, enable_segmentation=True)
    t1, c1 = time.perf_counter(), time.process_time()
    if args.source == "jpeg":
        frames: Any = (cv2.imread(p, cv2.IMREAD_COLOR) for p in _jpeg_paths(args.frames_dir, args.frames))
    else:
        frames = _video_frames(args.video, args.frames)
    n, found, kps = 0, 0, []
    mask_px = 0
    for frame in frames:
        h, w = frame.shape[:2]
        res = pose.process(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
        n += 1
        if res.pose_landmarks is not None:
            found += 1
            kps.append([[p.x * w, p.y * h] for p in res.pose_landmarks.landmark])
        else:
            kps.append([[float("nan")] * 2] * 33)
        if res.segmentation_mask is not None:
            mask_px = int(res.segmentation_mask.size)
    t2, c2 = time.perf_counter(), time.process_time()
    pose.close()
    out: dict[str, Any] = {
        "side": "mediapipe",
        "frames": n,
        "frames_with_pose": found,
        "mask_pixels": mask_px,
        "setup_s": t1 - t0,
        "setup_cpu_s": c1 - c0,
        "loop_s": t2 - t1,
        "loop_cpu_s": c2 - c1,
        "threads": {
            "xnnpack_per_model": "1 (MediaPipe's desktop default, inference_calculator_utils.cc)",
            "graph_executor": f"default pool ({os.cpu_count()} cores)",
            "opencv": cv2.getNumThreads(),
        },
        "versions": {"mediapipe": mp.__version__, "opencv": cv2.__version__, "numpy": np.__version__},
    }
    if args.mp_landmarks:
        out["_keypoints"] = kps
    return out


# ---------------------------------------------------------------------------------------------------
# Driver


def _run_worker(
    python: Path, side: str, args: argparse.Namespace, extra: list[str], root: Path = ROOT
) -> dict[str, Any]:
    cmd = [str(python), str(Path(__file__).resolve()), "--worker", side, "--frames", str(args.frames)]
    cmd += ["--video", str(args.video), "--source", args.source, *extra]
    if side == "ours" and args.threads is not None:
        cmd += ["--threads", str(args.threads)]
    if args.frames_dir:
        cmd += ["--frames-dir", str(args.frames_dir)]
    env = dict(os.environ)
    env["PYTHONPATH"] = str(root)
    if root != ROOT:  # an older checkout (--before-root) without data/: this checkout's models
        env.setdefault("DOASIDO_MODELS", str(ROOT / "data" / "models"))
    env.setdefault("GLOG_minloglevel", "2")  # MediaPipe's start-up warnings
    env.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False, cwd=ROOT)
    if proc.returncode != 0:
        raise SystemExit(f"{side} worker failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    return dict(json.loads(lines[-1]))


def _write_jpegs(video: Path, n: int, folder: Path) -> int:
    import cv2

    k = 0
    for frame in _video_frames(str(video), n):
        k += 1
        ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, 95])
        if not ok:
            raise SystemExit(f"cannot encode frame {k}")
        (folder / f"frame_{k:06d}.jpg").write_bytes(buf.tobytes())
    return k


def _load_avg() -> list[float] | None:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return None


def _summary(runs: list[dict[str, Any]], key: str) -> dict[str, Any]:
    vals = [float(r[key]) for r in runs]
    return {"median": round(statistics.median(vals), 3), "all": [round(v, 3) for v in vals]}


def _compare(record: str, reference: str) -> dict[str, Any]:
    import numpy as np

    with np.load(record) as a, np.load(reference) as b:
        out: dict[str, Any] = {}
        for k in ("keypoints_2d", "world", "visibility", "presence", "roi"):
            out[f"{k}_max_abs_diff"] = float(np.max(np.abs(a[k] - b[k])))
        dm = np.abs(a["masks"].astype(np.int16) - b["masks"].astype(np.int16))
        out["masks_max_abs_diff"] = int(dm.max())
        out["masks_pixels_differing"] = int(np.count_nonzero(dm))
        for k in ("detected", "tracked", "lost"):
            out[f"{k}_same"] = bool(np.array_equal(a[k], b[k]))
        out["landmarks_within_1e-3_px"] = out["keypoints_2d_max_abs_diff"] <= 1e-3
    return out


def drive(args: argparse.Namespace) -> dict[str, Any]:
    import numpy as np

    if not Path(args.video).is_file():
        raise SystemExit(f"no clip at {args.video}: pass --video (the Pose2Sim clip is in ../shared/data)")
    if not Path(args.mp_python).is_file():
        raise SystemExit(f"no MediaPipe venv at {args.mp_python}: run 'make bench-pose' (it creates it)")
    tmp = tempfile.TemporaryDirectory(prefix="bench-pose-")
    if args.source == "jpeg":
        args.frames_dir = Path(tmp.name)
        _write_jpegs(Path(args.video), args.frames, args.frames_dir)
    load_before = _load_avg()
    ours: list[dict[str, Any]] = []
    theirs: list[dict[str, Any]] = []
    before: list[dict[str, Any]] = []
    order: list[str] = []
    for i in range(args.repeats):
        extra = ["--mp-landmarks"] if i == 0 else []
        rec = ["--record", args.record] if (args.record and i == 0) else []
        ours.append(_run_worker(OUR_PYTHON, "ours", args, extra + rec))
        order.append("A")
        if args.before_root:
            before.append(_run_worker(OUR_PYTHON, "ours", args, [], Path(args.before_root).resolve()))
            order.append("A0")
        theirs.append(_run_worker(Path(args.mp_python), "mediapipe", args, extra))
        order.append("B")
    report: dict[str, Any] = {
        "clip": str(args.video),
        "frames": ours[0]["frames"],
        "source": args.source,
        "order": " ".join(order),
        "load_average_before": load_before,
        "load_average_after": _load_avg(),
        "cpu_cores": os.cpu_count(),
        "cpu": _COMMON["cpu_name"](),
    }
    kp_a = np.asarray(ours[0].pop("_keypoints"))
    kp_b = np.asarray(theirs[0].pop("_keypoints"))
    both = np.isfinite(kp_b).all(axis=(1, 2))
    d = np.hypot(*(kp_a[both] - kp_b[both]).reshape(-1, 2).T)
    report["agreement_with_mediapipe_px"] = {
        "frames_compared": int(both.sum()),
        "median": round(float(np.median(d)), 2) if d.size else None,
        "p90": round(float(np.percentile(d, 90)), 2) if d.size else None,
    }
    for name, runs in (("ours", ours), ("mediapipe", theirs)):
        report[name] = {
            "loop_s": _summary(runs, "loop_s"),
            "loop_cpu_s": _summary(runs, "loop_cpu_s"),
            "setup_s": _summary(runs, "setup_s"),
            "frames_per_s": round(runs[0]["frames"] / statistics.median(r["loop_s"] for r in runs), 2),
            "threads": runs[0]["threads"],
            "versions": runs[0]["versions"],
        }
        for k in ("landmark_runs", "detector_frames", "frames_with_pose", "mask_pixels"):
            if k in runs[0]:
                report[name][k] = runs[0][k]
    pairs = [a["loop_s"] / b["loop_s"] for a, b in zip(ours, theirs, strict=True)]
    cpu_pairs = [a["loop_cpu_s"] / b["loop_cpu_s"] for a, b in zip(ours, theirs, strict=True)]
    tot_pairs = [
        (a["loop_s"] + a["setup_s"]) / (b["loop_s"] + b["setup_s"]) for a, b in zip(ours, theirs, strict=True)
    ]
    report["ratio_ours_over_mediapipe"] = {
        "wall_median_of_medians": round(
            report["ours"]["loop_s"]["median"] / report["mediapipe"]["loop_s"]["median"], 3
        ),
        "wall_per_pair": [round(r, 3) for r in pairs],
        "cpu_median_of_medians": round(
            report["ours"]["loop_cpu_s"]["median"] / report["mediapipe"]["loop_cpu_s"]["median"], 3
        ),
        "cpu_per_pair": [round(r, 3) for r in cpu_pairs],
        "wall_with_setup_per_pair": [round(r, 3) for r in tot_pairs],
    }
    if before:
        report["before"] = {
            "root": str(Path(args.before_root).resolve()),
            "loop_s": _summary(before, "loop_s"),
            "loop_cpu_s": _summary(before, "loop_cpu_s"),
            "frames_per_s": round(before[0]["frames"] / statistics.median(r["loop_s"] for r in before), 2),
            "threads": before[0]["threads"],
            "landmark_runs": before[0]["landmark_runs"],
            "ratio_over_mediapipe_wall_per_pair": [
                round(a["loop_s"] / b["loop_s"], 3) for a, b in zip(before, theirs, strict=True)
            ],
            "ratio_over_mediapipe_cpu_per_pair": [
                round(a["loop_cpu_s"] / b["loop_cpu_s"], 3) for a, b in zip(before, theirs, strict=True)
            ],
            "speed_up_wall_per_pair": [
                round(a["loop_s"] / b["loop_s"], 3) for a, b in zip(before, ours, strict=True)
            ],
        }
    if args.profile:
        prof = _run_worker(OUR_PYTHON, "ours", args, ["--profile"])
        report["profile_ours"] = prof["profile"]
        if args.before_root:
            prof0 = _run_worker(OUR_PYTHON, "ours", args, ["--profile"], Path(args.before_root).resolve())
            report["profile_before"] = prof0["profile"]
    if args.record and args.check:
        report["check_against"] = {"reference": str(args.check), **_compare(args.record, str(args.check))}
    tmp.cleanup()
    return report


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--video", default=str(CLIP), help="clip (default: Pose2Sim cam01 in ../shared)")
    p.add_argument("--frames", type=int, default=100, help="frames from the start (default 100)")
    p.add_argument("--repeats", type=int, default=3, help="runs of each side, interleaved (default 3)")
    p.add_argument("--source", choices=("video", "jpeg"), default="video", help="what both decode")
    p.add_argument("--mp-python", default=str(MP_PYTHON), help="python of the MediaPipe reference venv")
    p.add_argument("--profile", action="store_true", help="add a run of ours with per-stage timers")
    p.add_argument("--record", default="", help="write our track's arrays (first run) to this .npz")
    p.add_argument("--check", default="", help="compare the recorded track with this earlier .npz")
    p.add_argument(
        "--before-root",
        default="",
        help="also run ours from this older checkout (e.g. 'git archive <commit> solvers | tar -x -C DIR'), "
        "interleaved, with this checkout's models",
    )
    p.add_argument(
        "--threads", type=int, default=None, help="our ORT intra-op threads (default: as the transfer runs)"
    )
    p.add_argument("--worker", choices=("ours", "mediapipe"), help=argparse.SUPPRESS)
    p.add_argument("--frames-dir", default="", help=argparse.SUPPRESS)
    p.add_argument("--mp-landmarks", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.frames < 1 or args.repeats < 1:
        p.error("--frames and --repeats must be >= 1")
    if args.check and not args.record:
        args.record = str(Path(tempfile.gettempdir()) / "bench-pose-track.npz")
    if args.worker == "ours":
        out = worker_ours(args)
    elif args.worker == "mediapipe":
        out = worker_mediapipe(args)
    else:
        out = drive(args)
        sys.stdout.write(json.dumps(out, indent=2) + "\n")
        return 0
    sys.stdout.write(json.dumps(out) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
