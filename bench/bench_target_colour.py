"""Target colour benchmark (#15): does the baked texture keep the person's own colours on real footage?

The clip (its first ``--frames`` frames, re-encoded as MJPG) goes the user's way through
:class:`solvers.pipeline.target_build.BuildTargetJob` (decode, BlazePose tracking, input checks, shape fit,
texture bake, face step) with :class:`solvers.body.makehuman.MakeHumanBody`, and is scored:

* ``torso_lab_clip`` / ``legs_lab_clip``: per-region median CIELAB of the person's own pixels in the clip
  (:func:`solvers.quality.appearance.appearance_of_track` over the build's track: torso = person pixels in
  the shoulder-hip quadrilateral, legs = near the hip-knee-ankle segments; mask >= 0.5, eroded 2 mask px);
* ``torso_lab_texture`` / ``legs_lab_texture``: median CIELAB of the baked texture's observed texels of the
  same regions. A texel is torso when its skinning weight (interpolated over its triangle) to the spine
  joints (spine1, spine2, spine3) is at least 0.5; legs when its weight to the hip and knee joints (thighs
  and shins) is at least 0.5;
* ``thighs_*``: the same for the thighs (texels of the hip joints; in the clip the legs region of the
  hip-knee segments only): the Sports2D man's shorts;
* ``torso_chroma_delta`` / ``legs_chroma_delta``: sqrt(Δa*² + Δb*²) between the two medians (ΔE CIE76 in
  ``torso_delta_e`` / ``legs_delta_e``, L* included); the goal of #15: torso chroma within 8;
* ``*_texel_delta_e_p50_p90``: percentiles of the observed texels' ΔE from the clip's median of their
  region, and ``*_texels_off_share`` the share farther than 10 (the bleed is in this tail: a median
  hardly moves);
* ``mask_cleaning``: :func:`solvers.target.bake_mask.clean_bake_mask` again on the baked frames: the light
  it measured (``rim_l_median``, ``contrast_l_median``: the backlight warning's two signs), the shares it
  removed, its milliseconds per frame;
* ``warnings``: the build's warnings; ``timings_s``: the build's stages and the whole run.

``--no-clean`` bakes with the raw BlazePose masks (the cleaning of ``solvers.target.bake_mask`` replaced by
a pass-through), for a before/after on the same code.

Run: ``.venv/bin/python bench/bench_target_colour.py --video PATH --out DIR [--frames 60]``.
The footage and pose caches (``$XDG_CACHE_HOME/doasido``) are shared with the add-on: a second run on the
same clip skips the decode and the tracking.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import math
import os
import runpy
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

#: bench/bench_common.py, taken by path (the benches load as single files).
_COMMON = runpy.run_path(str(Path(__file__).with_name("bench_common.py")))

TORSO_JOINTS = ("spine1", "spine2", "spine3")
LEGS_JOINTS = ("left_hip", "right_hip", "left_knee", "right_knee")
THIGHS_JOINTS = ("left_hip", "right_hip")
REGIONS = {"torso": TORSO_JOINTS, "legs": LEGS_JOINTS, "thighs": THIGHS_JOINTS}
OFF_DELTA_E = 10.0  # a texel this far (CIE76) from the clip's median of its region is off
MIN_WEIGHT = 0.5  # a texel belongs to a region at this skinning weight or more


def _sub(name: str) -> Any:
    if str(Path(__file__).resolve().parents[1]) not in sys.path:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    return importlib.import_module(f"solvers.{name}")


def cut_clip(source: Path, path: Path, n: int) -> tuple[Path, int]:
    """The first ``n`` frames of ``source`` (all when n <= 0) as MJPG at the source's fps; (path, frames)."""
    import cv2

    cap = cv2.VideoCapture(str(source))
    fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
    out = None
    count = 0
    while n <= 0 or count < n:
        ok, img = cap.read()
        if not ok:
            break
        if out is None:
            h, w = img.shape[:2]
            out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
        out.write(img)
        count += 1
    cap.release()
    if out is not None:
        out.release()
    return path, count


def texel_regions(model: Any, layout: Any) -> dict[str, np.ndarray]:
    """(N,) bool per region over the layout's covered texels, from interpolated skinning weights."""
    skel = _sub("body.skeleton")
    w = model.weights
    out = {}
    for name, joints in REGIONS.items():
        vw = np.zeros(w.shape[0])
        for j in joints:
            vw += np.asarray(w[:, skel.joint_index(j)].toarray()).reshape(-1)
        tri = layout.triangles[layout.texel_triangle]
        tw = np.einsum("nk,nk->n", layout.texel_barycentric.astype(np.float64), vw[tri])
        out[name] = tw >= MIN_WEIGHT
    return out


def _lab_median(lab: np.ndarray) -> list[float] | None:
    if lab.shape[0] == 0:
        return None
    return [round(float(v), 2) for v in np.median(lab.astype(np.float64), axis=0)]


def _nanmedian(x: np.ndarray, digits: int) -> float | None:
    """The median of the finite values, rounded; None when there is none."""
    x = x[np.isfinite(x)]
    return round(float(np.median(x)), digits) if x.size else None


def cleaning_stats(build: Any, info: Any, track: Any) -> dict[str, Any]:
    """The mask cleaning on the baked frames again: light, shares removed, milliseconds per frame.

    Light (medians over the frames, L*): ``rim_l`` the torso's rim minus its core, ``contrast_l`` the
    person's P90 - P10 (the two signs of the backlight warning), and ``ring_minus_person_p90_l`` the
    background ring's P90 minus the person's (the measure they replaced, for comparison).
    """
    jobs = _sub("pipeline.jobs")
    bm = _sub("target.bake_mask")
    frames = [int(f) for f in build.fit.views[0].frames]
    rows, ms = [], []
    for f, img in zip(frames, jobs.footage_frames(info, frames), strict=True):
        t0 = time.perf_counter()
        res = bm.clean_bake_mask(img, track.masks[f], track.keypoints_2d[f], track.visibility[f])
        ms.append(1000.0 * (time.perf_counter() - t0))
        s = res.stats
        if s is not None:
            rim = math.nan if s.rim_l is None else s.rim_l
            ring = math.nan if s.ring_l_high is None else s.ring_l_high - s.person_l_high
            rows.append((rim, s.contrast_l, ring, s.eroded_pixels / s.person_pixels,
                         s.rejected_pixels / s.person_pixels))  # fmt: skip
    a = np.asarray(rows, dtype=np.float64).reshape(-1, 5)
    return {
        "frames": len(frames),
        "rim_l_median": _nanmedian(a[:, 0], 2),
        "contrast_l_median": _nanmedian(a[:, 1], 2),
        "ring_minus_person_p90_l_median": _nanmedian(a[:, 2], 2),
        "eroded_share_median": _nanmedian(a[:, 3], 4),
        "rejected_share_median": _nanmedian(a[:, 4], 4),
        "ms_per_frame_median": round(float(np.median(ms)), 1),
        "ms_per_frame_p90": round(float(np.percentile(ms, 90)), 1),
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Build the target from the clip and score its colours; the report (also DIR/report.json)."""
    import cv2

    errors = _sub("errors")
    mh = _sub("body.makehuman")
    target = _sub("pipeline.target_build")
    jobs = _sub("pipeline.jobs")
    appearance = _sub("quality.appearance")
    uvl = _sub("target.uv_layout")
    out_dir = Path(args.out)
    report_path = _COMMON["report_path"](out_dir, args.overwrite, errors)
    video = Path(args.video)
    if not video.is_file():
        raise errors.SolverInputError(f"--video {video} does not exist")
    out_dir.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    clip, n = cut_clip(video, out_dir / f"{video.stem}_first{args.frames}.avi", args.frames)
    if n == 0:
        raise errors.FootageError(f"{video}: no frame could be read")
    if args.no_clean:
        bm = _sub("target.bake_mask")
        target.clean_bake_mask = lambda image, mask, *a, **k: bm.BakeMask(np.asarray(mask), None)
    model = mh.MakeHumanBody()
    job = target.BuildTargetJob([clip], model=model, texture_size=args.texture_size)
    for _ in job.steps():
        pass
    if job.error is not None:
        raise job.error
    build = job.result
    build_s = time.perf_counter() - t_all
    tex = build.texture
    cv2.imwrite(str(out_dir / "baked.png"), cv2.cvtColor(tex.image, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(out_dir / "texture.png"), cv2.cvtColor(target.texture_image(build), cv2.COLOR_RGB2BGR))

    info, track = build.footage[0], build.tracks[0]
    clip_stats = appearance.appearance_of_track(jobs.read_frames(info.frames_dir, info.n_frames), track)
    # thighs: the legs region of the hip->knee segments only (ankles hidden)
    vis = track.visibility.copy()
    vis[:, [27, 28]] = 0.0
    thighs = appearance.appearance_of_track(
        jobs.read_frames(info.frames_dir, info.n_frames), dataclasses.replace(track, visibility=vis)
    )
    clip = {"torso": clip_stats.torso, "legs": clip_stats.legs, "thighs": thighs.legs}
    rest = model.rest(build.fit.shape)
    layout = uvl.makehuman_uv_layout(model, rest, size=tex.image.shape[0])
    regions = texel_regions(model, layout)
    observed = tex.observed.reshape(-1)[layout.texel]
    texel_lab = appearance.bgr_to_lab(tex.image.reshape(-1, 3)[layout.texel][:, ::-1].copy())
    report: dict[str, Any] = {"command": "bench_target_colour", "video": str(video), "frames": n,
                              "cleaned": not args.no_clean}  # fmt: skip
    for name in REGIONS:
        clip_lab = clip[name].median_lab
        sel = regions[name] & observed
        tex_lab = _lab_median(texel_lab[sel])
        tex_all = _lab_median(texel_lab[regions[name]])
        report[f"{name}_lab_clip"] = None if clip_lab is None else [round(v, 2) for v in clip_lab]
        report[f"{name}_lab_texture"] = tex_lab
        report[f"{name}_lab_texture_all_texels"] = tex_all
        report[f"{name}_observed_texels"] = int(sel.sum())
        ok = clip_lab is not None and tex_lab is not None
        report[f"{name}_chroma_delta"] = (
            round(math.hypot(tex_lab[1] - clip_lab[1], tex_lab[2] - clip_lab[2]), 2) if ok else None
        )
        report[f"{name}_delta_e"] = round(math.dist(tex_lab, clip_lab), 2) if ok else None
        if ok:
            d = np.linalg.norm(texel_lab[sel].astype(np.float64) - np.asarray(clip_lab), axis=1)
            report[f"{name}_texel_delta_e_p50_p90"] = [round(float(np.percentile(d, q)), 2) for q in (50, 90)]
            report[f"{name}_texels_off_share"] = round(float(np.mean(d > OFF_DELTA_E)), 4)
    report["goal_torso_chroma_le_8"] = (
        report["torso_chroma_delta"] is not None and report["torso_chroma_delta"] <= 8.0
    )
    report["mask_cleaning"] = None if args.no_clean else cleaning_stats(build, info, track)
    checks = build.checks.views[0].summary() if build.checks is not None else None
    report["view"] = checks
    report["unseen_fraction"] = round(build.unseen_fraction, 4)
    report["warnings"] = list(build.warnings)
    report["timings_s"] = {k: round(v, 2) for k, v in build.timings.items()}
    report["timings_s"]["build_total_s"] = round(build_s, 2)
    report["timings_s"]["total_s"] = round(time.perf_counter() - t_all, 2)
    import cv2 as _cv2

    report["machine"] = _COMMON["machine_info"](numpy=np.__version__, opencv=_cv2.__version__)
    part = out_dir / ".report.part.json"
    part.write_text(json.dumps(report, indent=2) + "\n")
    os.replace(part, report_path)
    return report


def main(argv: list[str] | None = None) -> int:
    """Standalone, bpy-free entry point; the report's JSON on stdout."""
    ap = argparse.ArgumentParser(prog="bench_target_colour.py", description=__doc__.splitlines()[0])
    ap.add_argument("--video", required=True, type=Path, help="the target person's video")
    ap.add_argument("--out", required=True, type=Path, help="output folder (report.json, baked.png)")
    ap.add_argument("--frames", type=int, default=60, help="first frames of the clip used (0: all)")
    ap.add_argument("--texture-size", type=int, default=1024, help="texture side, texels")
    ap.add_argument("--no-clean", action="store_true", help="bake with the raw person masks (before #15)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing report.json")
    args = ap.parse_args(argv)
    return int(_COMMON["print_report"](lambda: run(args), _sub("errors"), "bench_target_colour"))


if __name__ == "__main__":
    sys.exit(main())
