"""Benchmark of the eq. 1 window fit: frames per second and final cost of each solver of ``fit_window``.

Run from the repository root: ``PYTHONPATH=. .venv/bin/python bench/bench_fit.py [--real-frames 30]``
(``make bench-fit``). Prints one JSON
object: for the synthetic 30-frame scene of ``tests/unit/test_motion_fit.py`` (1 px noise) and, when
``../shared`` holds the pose2sim clip, a real window (BlazePose "full" on the first frames of
``cam01.mp4``, calibrated intrinsics, MakeHuman default body), each solver's seconds, frames per second,
final robust cost (``fit_window``'s ``cost``), reprojection RMS and evaluations; on the synthetic scene
also the median / max 3D point error against the ground truth, millimetres.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from solvers.body.camera import R_CAM_FROM_BODY
from solvers.body.kinematic_jacobian import attached_positions
from solvers.body.kinematics import forward_kinematics
from solvers.body.skeleton import N_JOINTS, PARENTS
from solvers.source.motion_fit import fit_window, initial_translation
from solvers.source.motion_problem import WindowProblem

ROOT = Path(__file__).resolve().parent.parent
CLIP = ROOT.parent / "shared" / "data" / "video" / "pose2sim_single_person" / "cam01.mp4"
# cam01 of Calib.qca.txt: QCA sensor units are 1/64 pixel.
K_CAM01 = np.array(
    [[107599.671875 / 64, 0.0, 34110.316406 / 64], [0.0, 107588.828125 / 64, 60680.792969 / 64], [0, 0, 1]]
)
SOLVERS = ("lm", "scipy")


def _fit(problem: WindowProblem, pose0: Any, trans0: Any, solver: str, repeats: int) -> dict[str, Any]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = fit_window(problem, pose0, trans0, solver=solver)  # type: ignore[arg-type]
        times.append(time.perf_counter() - t0)
    dt = float(np.median(times))
    return {
        "seconds": round(dt, 4),
        "frames_per_s": round(problem.n_frames / dt, 2),
        "cost": float(res.cost),
        "reprojection_rms_px": round(res.reprojection_rms_px, 5),
        "n_evaluations": res.n_evaluations,
        "status": res.status.value,
        "_result": res,
    }


def synthetic(repeats: int) -> dict[str, Any]:
    """Both solvers on the 30-frame synthetic scene (seed 4, 1 px noise) from a rough facing direction."""
    spec = importlib.util.spec_from_file_location("_tmf", ROOT / "tests" / "unit" / "test_motion_fit.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    problem, pose, _trans, cam = mod._scene(n_frames=30, seed=4, noise_px=1.0)
    pose0 = np.zeros_like(pose)
    pose0[:, 0] = pose[:, 0] + 0.2
    trans0 = initial_translation(problem, pose0)
    out: dict[str, Any] = {"frames": problem.n_frames}
    for solver in SOLVERS:
        r = _fit(problem, pose0, trans0, solver, repeats)
        res = r.pop("_result")
        fk = forward_kinematics(PARENTS, problem.rest_joints, res.pose, res.trans)
        got = attached_positions(fk, problem.points) @ R_CAM_FROM_BODY.T
        err = np.linalg.norm(got - cam, axis=-1) * 1000.0
        r["median_mm"] = round(float(np.median(err)), 3)
        r["max_mm"] = round(float(err.max()), 3)
        out[solver] = r
    return out


def real(n_frames: int, cache: Path | None) -> dict[str, Any]:
    """Both solvers on the first window of the real clip, started as ``iter_estimate`` starts it."""
    from solvers.body.landmarks import makehuman_correspondence
    from solvers.body.makehuman import MakeHumanBody
    from solvers.source.motion_estimation import EstimateSettings, Observations, _facing_init, _window_problem

    if cache is not None and cache.is_file():
        d = np.load(cache)
        kp, vis, world, lost, fps = d["keypoints"], d["visibility"], d["world"], d["lost"], float(d["fps"])
    else:
        from solvers.source.blazepose import BlazePose
        from solvers.source.pose_video import PoseVideoJob, read_video

        tr = PoseVideoJob(
            read_video(CLIP, max_frames=n_frames), BlazePose.from_models("full"), fps=30.0
        ).run()
        kp, vis, world, lost, fps = tr.keypoints_2d, tr.visibility, tr.world, tr.lost, tr.fps
        if cache is not None:
            np.savez(cache, keypoints=kp, visibility=vis, world=world, lost=lost, fps=fps)
    obs = Observations(keypoints=kp, visibility=vis, world=world, valid=~lost, fps=fps)
    model = MakeHumanBody()
    rest = model.rest()
    corr = makehuman_correspondence(model, rest)
    e = min(n_frames, obs.n_frames)
    prob = _window_problem(obs, corr, rest, K_CAM01, 0, e, EstimateSettings())
    pose0 = np.zeros((e, N_JOINTS, 3))
    pose0[:, 0] = _facing_init(obs, 0, e)
    trans0 = initial_translation(prob, pose0)
    out: dict[str, Any] = {"frames": e, "points": int(corr.points.joints.size)}
    for solver in SOLVERS:
        r = _fit(prob, pose0, trans0, solver, 1)
        r.pop("_result")
        out[solver] = r
    return out


def main() -> None:
    """Print the benchmark JSON."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--real-frames", type=int, default=30)
    ap.add_argument("--track-cache", type=Path, default=None, help="npz to reuse the BlazePose track")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    report: dict[str, Any] = {"machine": platform.processor() or platform.machine(), "cpus": _cpus()}
    report["synthetic_30"] = synthetic(args.repeats)
    if CLIP.is_file():
        report["real_window"] = real(args.real_frames, args.track_cache)
    text = json.dumps(report, indent=2)
    print(text)
    if args.out is not None:
        args.out.write_text(text)


def _cpus() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


if __name__ == "__main__":
    main()
