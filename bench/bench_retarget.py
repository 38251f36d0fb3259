"""Retargeting benchmark (``batch.py bench-retarget``): our eq. 6 solver against the naive copy, same run.

A BVH goes onto the default MakeHuman body (the source, resampled to 30 fps, body space Y up). Contacts
are detected on the source (``solvers.retarget.contacts.detect_contacts``, foot lock "auto"): feet become
"floor"
constraints (the spot under the scaled source, see ``solvers.retarget.spacetime.scaled_source_joints``), hands
"fixed" ones at the scaled source position. The motion is retargeted onto a target of another height
(and shape) by ``solvers.retarget.spacetime.retarget_motion`` and by ``naive_retarget`` (joint rotations
copied,
root translation scaled by the leg-length ratio), and both are scored against the same constraints:

* ``contact_err_mm``: mean distance of constrained joints from their constraint positions over the
  constrained frames (frame-weighted over all constraints);
* ``foot_skate_mm_per_frame``: mean horizontal (x, z) motion per frame of each floor-constrained joint
  during its contact (``solvers.quality.skate.foot_skate``);
* ``bone_len_err_mm``: largest deviation of any bone's length from the target rest's, over all frames;
* ``angle_dev_deg``: mean rotation angle between the target's and the source's local joint rotations;
* ``solve_fps``: frames / seconds of ``retarget_motion``; ``scaling_ratio``: time of 3000 frames over
  time of 300 (the clip tiled forwards and backwards, so it stays continuous);
* ``fd_speedup`` (with ``--compare-fd``): one 2 s window solved with dense finite-difference Jacobians
  (scipy least_squares "2-point") against our solver with exact sparse Jacobians.

Run: ``.venv/bin/python doasido_addon/batch.py bench-retarget --motion F.bvh --target-height 1.5 --out DIR``.
"""

from __future__ import annotations

import importlib
import json
import os
import platform
import runpy
import time
from pathlib import Path
from typing import Any

import numpy as np

#: bench/bench_common.py, taken by path (the benches load as single files).
_COMMON = runpy.run_path(str(Path(__file__).with_name("bench_common.py")))

FPS = 30.0


def _sub(pkg: Any, name: str) -> Any:
    return importlib.import_module(f"{pkg.__name__}.{name}" if pkg is not None else name)


def tile(pose: np.ndarray, trans: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Repeat a clip forwards, backwards, forwards … to n frames (continuous: no jump at the seams)."""
    idx: list[int] = []
    f = pose.shape[0]
    fwd = list(range(f)) + list(range(f - 2, 0, -1))
    while len(idx) < n:
        idx.extend(fwd)
    sel = np.array(idx[:n])
    return pose[sel], trans[sel]


def to_constraints(constraint: Any, contacts: Any, found: tuple, scaled: np.ndarray) -> list:
    """Detected contacts -> solver constraints (floor spots / hand positions from the scaled source)."""
    out = []
    for c in found:
        if c.kind == "floor":
            out.append(constraint.Constraint("floor", c.joint, c.start, c.end))
        elif c.kind == "fixed":
            pos = scaled[c.start : c.end + 1, c.joint].mean(axis=0)
            out.append(constraint.Constraint("fixed", c.joint, c.start, c.end, position=pos))
    return out


def score(
    kin: Any,
    skel: Any,
    quality: Any,
    res: Any,
    constraints: list,
    target_rest: np.ndarray,
    source_pose: np.ndarray,
) -> dict:
    """The four quality figures of one result."""
    from scipy.spatial.transform import Rotation

    fk = kin.forward_kinematics(skel.PARENTS, target_rest, res.pose, res.trans)
    frames = sum(r.frames for r in res.constraint_residuals)
    err = sum(r.mean_m * r.frames for r in res.constraint_residuals) / max(frames, 1)
    floor = np.zeros(fk.joints.shape[:2], dtype=bool)
    for c in constraints:
        if c.kind == "floor":
            floor[c.start : c.end + 1, c.joint] = True
    skate_mm = quality.foot_skate(fk.joints, floor, up_axis="y").mean_mm_per_frame
    par = skel.PARENTS[1:]
    bone = np.linalg.norm(fk.joints[:, 1:] - fk.joints[:, par], axis=-1)
    rest_bone = np.linalg.norm(target_rest[1:] - target_rest[par], axis=-1)
    rel = Rotation.from_rotvec(res.pose[:, 1:].reshape(-1, 3)).inv() * Rotation.from_rotvec(
        source_pose[:, 1:].reshape(-1, 3)
    )
    return {
        "contact_err_mm": round(1000.0 * err, 3),
        "foot_skate_mm_per_frame": round(skate_mm, 3),
        "bone_len_err_mm": float(f"{1000.0 * float(np.abs(bone - rest_bone).max()):.3g}"),
        "angle_dev_deg": round(float(np.degrees(rel.magnitude()).mean()), 3),
    }


def run(pkg: Any, args: Any) -> dict:
    """The command; returns the report (also printed by batch.py and written to DIR/report.json)."""
    errors = _sub(pkg, "solvers.errors")
    bvh_retarget = _sub(pkg, "solvers.io.bvh_retarget")
    retarget = _sub(pkg, "solvers.retarget.spacetime")
    constraint = _sub(pkg, "solvers.retarget.constraint")
    contacts = _sub(pkg, "solvers.retarget.contacts")
    kin = _sub(pkg, "solvers.body.kinematics")
    skel = _sub(pkg, "solvers.body.skeleton")
    mh = _sub(pkg, "solvers.body.makehuman")
    quality = _sub(pkg, "solvers.quality.skate")

    path = _COMMON["bvh_path"](args.motion, errors)
    out_dir = Path(args.out)
    report_path = _COMMON["report_path"](out_dir, args.overwrite, errors)
    model = mh.MakeHumanBody()
    target_shape = model.shape_default.copy()
    if args.target_shape:
        for item in args.target_shape.split(","):
            name, _, value = item.partition("=")
            if name.strip() not in mh.SHAPE_NAMES:
                raise errors.SolverInputError(
                    f"--target-shape: unknown macro '{name.strip()}'; available: {', '.join(mh.SHAPE_NAMES)}"
                )
            target_shape[mh.SHAPE_NAMES.index(name.strip())] = float(value)
    target_shape = model.solve_height(float(args.target_height), target_shape).shape
    source_rest = model.rest(model.shape_default).joints
    target_rest = model.rest(target_shape).joints

    res_bvh = bvh_retarget.load_motion(path, source_rest, fps=FPS)
    motion = res_bvh.motion
    n = min(int(args.frames), motion.n_frames) if args.frames else motion.n_frames
    pose, trans = motion.pose[:n], motion.trans[:n]
    s = retarget.leg_length(target_rest) / retarget.leg_length(source_rest)

    def prepare(p: np.ndarray, t: np.ndarray) -> tuple[list, tuple]:
        joints = kin.forward_kinematics(skel.PARENTS, source_rest, p, t).joints
        found = contacts.detect_contacts(joints, FPS, mode="auto", up="y")
        scaled = retarget.scaled_source_joints(source_rest, p, t, s)
        return to_constraints(constraint, contacts, found, scaled), found

    t0 = time.perf_counter()
    constraints, _found = prepare(pose, trans)
    detect_s = time.perf_counter() - t0
    ours = retarget.retarget_motion(source_rest, pose, trans, target_rest, FPS, constraints)
    naive = retarget.naive_retarget(source_rest, pose, trans, target_rest, constraints)
    q_ours = score(kin, skel, quality, ours, constraints, target_rest, pose)
    q_naive = score(kin, skel, quality, naive, constraints, target_rest, pose)

    timings = {}
    for frames in (300, 3000):
        p, t = tile(pose, trans, frames)
        c, _ = prepare(p, t)
        tic = time.perf_counter()
        retarget.retarget_motion(source_rest, p, t, target_rest, FPS, c)
        timings[frames] = time.perf_counter() - tic

    report: dict[str, Any] = {
        "command": "bench-retarget",
        "motion": str(path.resolve()),
        "frames": int(n),
        "fps": FPS,
        "target_height_m": round(float(model.rest(target_shape).standing_height), 4),
        "target_shape": [round(float(v), 4) for v in target_shape],
        "leg_ratio": round(float(s), 4),
        "contacts": {
            "floor": sum(c.kind == "floor" for c in constraints),
            "fixed": sum(c.kind == "fixed" for c in constraints),
            "constrained_frames": int(sum(r.frames for r in ours.constraint_residuals)),
            "detect_s": round(detect_s, 4),
        },
        **q_ours,
        **{f"naive_{k}": v for k, v in q_naive.items()},
        "solve_fps": round(n / ours.timings_s.total_s, 1),
        "solve_s": round(ours.timings_s.total_s, 3),
        "windows": len(ours.windows),
        "window_status": sorted({w.status.value for w in ours.windows}),
        "time_300_s": round(timings[300], 3),
        "time_3000_s": round(timings[3000], 3),
        "scaling_ratio": round(timings[3000] / timings[300], 2),
    }
    if args.compare_fd:
        m = round(2.0 * FPS)
        p, t = pose[:m], trans[:m]
        c = [x for x in constraints if x.end < m]
        lm = retarget.retarget_motion(source_rest, p, t, target_rest, FPS, c)
        tic = time.perf_counter()
        fd = retarget.retarget_motion(
            source_rest,
            p,
            t,
            target_rest,
            FPS,
            c,
            retarget.RetargetSettings(solver="scipy-fd", max_iterations=10),
        )
        fd_s = time.perf_counter() - tic
        report["fd_compare"] = {
            "frames": m,
            "lm_s": round(lm.timings_s.total_s, 3),
            "fd_s": round(fd_s, 2),
            "lm_energy": float(lm.windows[0].final_cost),
            "fd_energy": float(fd.windows[0].final_cost),
            "fd_status": fd.windows[0].status.value,
        }
        report["fd_speedup"] = round(fd_s / lm.timings_s.total_s, 1)
    ratio = lambda a, b: b >= 5 * a  # noqa: E731
    report["goals"] = {
        "contact_err_le_10mm": report["contact_err_mm"] <= 10.0,
        "foot_skate_le_2mm": report["foot_skate_mm_per_frame"] <= 2.0,
        "contact_5x_better_than_naive": ratio(report["contact_err_mm"], report["naive_contact_err_mm"]),
        "skate_5x_better_than_naive": ratio(
            report["foot_skate_mm_per_frame"], report["naive_foot_skate_mm_per_frame"]
        ),
        "bone_len_le_0.1mm": report["bone_len_err_mm"] <= 0.1,
        "solve_ge_300fps": report["solve_fps"] >= 300.0,
        "scaling_le_11": report["scaling_ratio"] <= 11.0,
    }
    if "fd_speedup" in report:
        report["goals"]["fd_speedup_ge_10"] = report["fd_speedup"] >= 10.0
    report["machine"] = {
        "cpu_cores": len(os.sched_getaffinity(0)),
        "cpu": platform.processor() or platform.machine(),
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    part = out_dir / ".report.part.json"
    part.write_text(json.dumps(report, indent=2) + "\n")
    os.replace(part, report_path)
    return report
