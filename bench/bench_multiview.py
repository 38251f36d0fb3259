"""bench-multiview: triangulate BlazePose from calibrated views, score the monocular estimate against it.

Run through ``batch.py bench-multiview --views DIR [--view camNN] [--frames N] [--height M] [--person …]
--out DIR``; writes ``report.json`` (figures in BENCHMARKS.md).
"""

from __future__ import annotations

import argparse
import importlib
import json
import time
from collections.abc import Callable
from typing import Any

import numpy as np


def _sub(pkg: Any, name: str) -> Any:
    """A submodule of the loaded package."""
    return importlib.import_module(f"{pkg.__name__}.{name}")


def _video_fps(path):
    import cv2

    cap = cv2.VideoCapture(str(path))
    try:
        return float(cap.get(cv2.CAP_PROP_FPS)) or 30.0
    finally:
        cap.release()


def run(pkg: Any, args: argparse.Namespace, pins_for: Callable[[int], list | None]) -> dict[str, Any]:
    """The ``bench-multiview`` command (see the module docstring); returns the report dict.

    Args:
        pkg: the loaded doasido package (batch.py).
        args: the parsed command line.
        pins_for: ``pins_for(n_views)``: the ``--person`` pins, one per view, or None.
    """
    errors, mvw = _sub(pkg, "solvers.errors"), _sub(pkg, "solvers.target.multiview")
    pv, bp = _sub(pkg, "solvers.source.pose_video"), _sub(pkg, "solvers.source.blazepose")
    me, lm, kin = (
        _sub(pkg, "solvers.source.motion_estimation"),
        _sub(pkg, "solvers.body.landmarks"),
        _sub(pkg, "solvers.body.kinematics"),
    )
    kj, sk, camera = (
        _sub(pkg, "solvers.body.kinematic_jacobian"),
        _sub(pkg, "solvers.body.skeleton"),
        _sub(pkg, "solvers.body.camera"),
    )
    calib = args.views / "Calib.qca.txt"
    if not calib.is_file():
        raise errors.FootageError(f"{calib} not found: --views must hold camNN.mp4 and Calib.qca.txt")
    cams = [c for c in mvw.parse_qca(calib) if (args.views / f"{c.name}.mp4").is_file()]
    if len(cams) < 2:
        raise errors.FootageError(f"{args.views} needs at least two calibrated camNN.mp4 videos")
    names = [c.name for c in cams]
    pins = pins_for(len(cams)) or [None] * len(cams)
    if args.view is not None and args.view not in names:
        raise errors.SolverInputError(f"--view {args.view!r} not found; available: {', '.join(names)}")
    if args.frames is not None and args.frames < 2:
        raise errors.SolverInputError(f"--frames must be at least 2, got {args.frames}")
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    model, tracks, pose_s = None, [], {}
    motion_mod = _sub(pkg, "solvers.pipeline.pose_pass")
    for c, pin in zip(cams, pins, strict=True):
        video = args.views / f"{c.name}.mp4"
        st = video.stat()
        stamp = f"{video.resolve()}:{st.st_size}:{st.st_mtime_ns}:{args.frames}"
        key = motion_mod.pose_cache_key(stamp, "full", pin)
        cache = args.out / "tracks" / f"{c.name}.npz"
        track = pv.load_pose_track(cache, key) if cache.is_file() else None
        t = time.perf_counter()
        if track is None:
            model = model or bp.BlazePose.from_models("full")
            frames = pv.read_video(video, max_frames=args.frames)
            track = pv.PoseVideoJob(frames, model, fps=_video_fps(video), cache_key=key, pin=pin).run()
            track.save(cache)
        pose_s[c.name] = round(time.perf_counter() - t, 2)
        tracks.append(track)
    n = min(tr.n_frames for tr in tracks)
    t1 = time.perf_counter()
    uv = np.stack([tr.keypoints_2d[:n] for tr in tracks], axis=2)
    vis = np.stack([np.where(tr.lost[:n, None], 0.0, tr.visibility[:n]) for tr in tracks], axis=2)
    tri = mvw.triangulate_robust(cams, uv, vis)
    t2 = time.perf_counter()
    names33 = lm.LANDMARK_NAMES
    joints = [
        f"{s}_{j}" for j in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle") for s in ("left", "right")
    ]
    jidx = [names33.index(j) for j in joints]
    hips = [joints.index("left_hip"), joints.index("right_hip")]
    med_err = np.nanmedian(
        np.where(tri.valid[:, jidx, None], tri.reprojection_px[:, jidx], np.nan), axis=(0, 1)
    )
    view = args.view or names[int(np.nanargmin(med_err))]
    v = names.index(view)
    cam, track = cams[v], tracks[v]
    # Height: eye-to-heel height in the world (Z up), scaled by the same distance on the rest body.
    body_mod = _sub(pkg, "doasido_addon.scene.body")
    mh = body_mod.get_model()
    eye, heel = (
        [names33.index(f"{s}_eye") for s in ("left", "right")],
        [names33.index(f"{s}_heel") for s in ("left", "right")],
    )
    eye_heel_m = (
        float(np.nanmedian(tri.points[:, eye, 2].mean(axis=1) - tri.points[:, heel, 2].min(axis=1))) / 1000
    )
    if args.height is not None:
        height, height_source = float(args.height), "--height"
        shape = mh.solve_height(height).shape
    else:
        height, height_source, shape = (
            1.75,
            "triangulation (eye-to-heel height scaled by the rest body)",
            None,
        )
        for _ in range(3):
            shape = mh.solve_height(height).shape
            rest = mh.rest(shape)
            corr = lm.makehuman_correspondence(mh, rest)
            fk0 = kin.forward_kinematics(sk.PARENTS, rest.joints, np.zeros((1, 24, 3)))
            p0 = kj.attached_positions(fk0, corr.points)[0]
            model_eye_heel = float(p0[eye, 1].mean() - p0[heel, 1].min())
            height = rest.standing_height * eye_heel_m / model_eye_heel
        shape = mh.solve_height(height).shape
    rest = mh.rest(shape)
    corr = lm.makehuman_correspondence(mh, rest)
    keypoints = mvw.undistort_pixels(cam, track.keypoints_2d[:n])
    obs = me.Observations(
        keypoints=keypoints,
        visibility=track.visibility[:n],
        world=track.world[:n],
        valid=~track.lost[:n],
        fps=track.fps,
    )
    t3 = time.perf_counter()
    est = me.estimate_motion(obs, corr, rest, cam.k_matrix)
    t4 = time.perf_counter()
    ref = cam.to_camera(tri.points[:, jidx])  # mm, OpenCV camera frame of the estimated view

    def in_cam(pose, trans):
        fk = kin.forward_kinematics(sk.PARENTS, rest.joints, pose, trans)
        return 1000.0 * kj.attached_positions(fk, corr.points)[:, jidx] @ camera.R_CAM_FROM_BODY.T

    def score(pred):
        pa = mvw.pa_mpjpe(pred, ref)
        rt = mvw.mpjpe_root_aligned(pred, ref, hips)
        return round(float(np.nanmean(pa)), 1), round(float(np.nanmean(rt)), 1), pa

    pa, mp, pa_f = score(in_cam(est.pose, est.trans))
    pa_u, mp_u, _ = score(in_cam(est.raw_pose, est.raw_trans))
    pa_raw, mp_raw, _ = score(1000.0 * track.world[:n, jidx])
    report = {
        "command": "bench-multiview",
        "views": names,
        "frames": n,
        "calibration": str(calib.resolve()),
        "triangulation": {
            "reprojection_rms_px": dict(
                zip(names, (round(float(x), 2) for x in tri.view_rms_px()), strict=True)
            ),
            "median_reprojection_px_common_joints": dict(
                zip(names, (round(float(x), 2) for x in med_err), strict=True)
            ),
            "inlier_fraction": dict(
                zip(names, (round(float(x), 3) for x in tri.inliers[:, jidx].mean(axis=(0, 1))), strict=True)
            ),
            "valid_fraction_common_joints": round(float(tri.valid[:, jidx].mean()), 4),
        },
        "view": view,
        "view_selected_by": "--view"
        if args.view
        else "lowest median reprojection error of the common joints",
        "lost_frames_in_view": int(track.lost[:n].sum()),
        "k_matrix": np.round(cam.k_matrix, 3).tolist(),
        "keypoints_undistorted": True,
        "height_m": round(float(rest.standing_height), 4),
        "height_source": height_source,
        "eye_to_heel_m_triangulated": round(eye_heel_m, 4),
        "joints": joints,
        "pa_mpjpe_mm": pa,
        "mpjpe_mm": mp,
        "pa_mpjpe_mm_unsmoothed": pa_u,
        "mpjpe_mm_unsmoothed": mp_u,
        "pa_mpjpe_mm_raw": pa_raw,
        "mpjpe_mm_raw": mp_raw,
        "pa_mpjpe_mm_median_frame": round(float(np.nanmedian(pa_f)), 1),
        "goal_pa_mpjpe_mm": 50.0,
        "goal_met": bool(pa <= 50.0),
        "reprojection_px_estimate_median_window": round(
            float(np.median([w.reprojection_rms_px for w in est.windows])), 2
        ),
        "timings_s": {
            "pose_per_view": pose_s,
            "pose_total": round(t1 - t0, 2),
            "triangulation": round(t2 - t1, 3),
            "shape_and_correspondence": round(t3 - t2, 2),
            "estimate": round(t4 - t3, 2),
            "estimate_fps": round(n / (t4 - t3), 3),
            "estimate_stages": {k: round(float(x), 2) for k, x in est.timings_s.items()},
        },
    }
    (args.out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    return report
