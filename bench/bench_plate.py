"""Background plate (issue #6 §1): timings on real footage and an inpainting comparison with known answers.

Part 1, the real clip (Sports2D ``demo.mp4``, 1768x994, 230 frames, 30 fps; skipped with a message when
absent): import it into a cache under ``--out``, run BlazePose 'full' once (the track is cached in
``--out/track.npz``), build the actor masks and the plate, and report

* per-frame costs (median and p90 ms): JPEG decode, actor mask, camera-motion step;
* the plate build (read passes, median, inpaint): 10 s of 720p first (the clip forwards then backwards
  to 300 frames, resized to 1280x720, stored as q95 JPEG like the footage cache; peak RSS before and
  after), then the native size at the default memory budget and in one pass;
* the seen / inpainted fractions and the camera-motion verdict;
* global vs windowed (±2 s, keyframes every 1 s) median: the mean absolute difference between each
  frame and its plate over the pixels outside the actor mask, and the frame's mean brightness offset
  from the global plate (a lighting drift shows as a trend);
* writing the sequence: JPEG q95 vs PNG (compression 1) bytes and ms per frame, and the cache hit.

Part 2, inpainting with known answers: person-shaped holes cut into real background (256 px crops of
the clip's plate, where every pixel was seen, with a 160 px tall person; two 600 px crops with a
420 px person for the large-hole case) and into procedural textures; PSNR and SSIM in the hole,
the gradient-energy ratio in the hole (result / truth: < 1 means the fill is blurred, texture lost)
and the run time, for every :class:`solvers.plate.inpaint.InpaintMethod` (FSR_BEST only with ``--fsr-best``:
tens of seconds a case).

Run: ``PYTHONPATH=. .venv/bin/python bench/bench_plate.py --out DIR`` (``--skip-real`` for part 2 only).
Prints one JSON report and writes it, the plate and the seen map under ``--out``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import runpy
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from solvers.io import video
from solvers.plate.build import BackgroundPlate, PlateOptions, build_plate
from solvers.plate.camera import MotionEstimator
from solvers.plate.frames import FootageFrames
from solvers.plate.inpaint import InpaintMethod, hole_psnr, hole_ssim, inpaint
from solvers.plate.masks import actor_masks
from solvers.plate.sequence import PlateSequenceJob

#: bench/bench_common.py, taken by path (the benches load as single files).
_COMMON = runpy.run_path(str(Path(__file__).with_name("bench_common.py")))

DEFAULT_VIDEO = Path(__file__).resolve().parents[1] / "../shared/data/video/sports2d/demo.mp4"
SHARED_VIDEO = Path("/work/shared/data/video/sports2d/demo.mp4")
#: Real-background crops of the Sports2D plate: name -> (top row, left column), 256 x 256 pixels.
REAL_CROPS = {
    "louvres": (500, 150),
    "grass": (738, 800),
    "building": (220, 1250),
    "bush": (500, 800),
    "bark": (600, 1500),
    "sky_mountain": (120, 150),
}
CROP = 256
#: Large-hole cases: (top row, left column) of 600 x 600 crops of the plate, a 420 px tall person.
LARGE_CROPS = {"large_box_grass": (394, 100), "large_trees_building": (150, 1000)}
LARGE = 600
#: An exact fill has infinite PSNR; tables cap it here so that means stay finite (and JSON valid).
PSNR_CAP_DB = 99.0


def _machine() -> dict[str, Any]:
    return _COMMON["machine_info"](
        numpy=np.__version__,
        opencv=cv2.__version__,
        load_average_at_start=os.getloadavg() if hasattr(os, "getloadavg") else None,
    )


def _ms(samples: list[float]) -> dict[str, float]:
    arr = np.asarray(samples) * 1000.0
    return {"median_ms": round(float(np.median(arr)), 2), "p90_ms": round(float(np.percentile(arr, 90)), 2)}


def _pose_track(info: video.FootageInfo, out: Path) -> Any:
    from solvers.io.cache_key import code_digest, file_digest
    from solvers.source import blazepose as bp
    from solvers.source.pose_models import model_path
    from solvers.source.pose_video import PoseVideoJob, load_pose_track, read_video

    models = "|".join(file_digest(model_path(n)) for n in ("pose_detection", "pose_landmark_full"))
    key = f"{info.hash}|full|{code_digest('solvers/source/pose_video.py')}|{models}"
    path = out / "track.npz"
    tr = load_pose_track(path, key)
    if tr is not None:
        return tr, None
    model = bp.BlazePose.from_models("full", threads=2)
    t = time.perf_counter()
    tr = PoseVideoJob(read_video(info.path), model, fps=info.fps, cache_key=key).run()
    wall = time.perf_counter() - t
    tr.save(path)
    return tr, wall


def _build(frames: Any, masks: Any, fps: float, **kw: Any) -> tuple[BackgroundPlate, float]:
    t = time.perf_counter()
    res = build_plate(frames, masks, fps=fps, options=PlateOptions(**kw))
    return res, time.perf_counter() - t


def _plate_report(res: BackgroundPlate, wall: float, n: int) -> dict[str, Any]:
    return {
        "wall_s": round(wall, 2),
        "ms_per_frame": round(1000 * wall / n, 1),
        "phases_s": {k: round(v, 2) for k, v in res.timings_s.items()},
        "seen_fraction": round(res.seen_fraction, 5),
        "inpainted_fraction": round(res.inpainted_fraction, 5),
        "min_seen_frames": int(res.seen.min()),
    }


def _residuals(frames: Any, masks: Any, res: BackgroundPlate, step: int) -> dict[str, Any]:
    """Mean |frame - plate| and mean (frame - global plate) brightness outside the actor, per frame."""
    mae, offset = [], []
    g = res.plate.astype(np.float32).mean(axis=2)
    for t in range(0, len(frames), step):
        f = frames[t].astype(np.float32)
        bg = ~np.asarray(masks[t])
        p = res.frame(t).astype(np.float32)
        mae.append(float(np.mean(np.abs(f - p)[bg])))
        offset.append(float(np.mean(f.mean(axis=2)[bg] - g[bg])))
    return {
        "mean_abs_diff": round(statistics.fmean(mae), 3),
        "per_frame_mean_abs_diff": [round(v, 2) for v in mae],
        "brightness_offset_range": [round(min(offset), 2), round(max(offset), 2)],
        "per_frame_brightness_offset": [round(v, 2) for v in offset],
    }


def real_clip(path: Path, out: Path) -> tuple[dict[str, Any], np.ndarray | None]:
    rep: dict[str, Any] = {"video": str(path)}
    info = video.import_footage(path, cache_root=out / "cache" / "footage")
    rep["footage"] = {"size": [info.width, info.height], "frames": info.n_frames, "fps": info.fps}
    tr, pose_wall = _pose_track(info, out)
    rep["pose_pass_s"] = None if pose_wall is None else round(pose_wall, 1)
    n = info.n_frames
    frames = FootageFrames(info)
    masks = actor_masks(tr.masks, tr.image_size)

    dec, msk, mot = [], [], []
    est = MotionEstimator(tr.image_size, None)
    coverage = []
    for t in range(n):
        t0 = time.perf_counter()
        f = frames[t]
        t1 = time.perf_counter()
        m = masks[t]
        t2 = time.perf_counter()
        est.add(f, m)
        t3 = time.perf_counter()
        dec.append(t1 - t0)
        msk.append(t2 - t1)
        mot.append(t3 - t2)
        coverage.append(float(m.mean()))
    rep["per_frame"] = {"jpeg_decode": _ms(dec), "actor_mask": _ms(msk), "camera_motion_step": _ms(mot)}
    rep["mask_coverage_mean"] = round(statistics.fmean(coverage), 4)
    rep["mask_margin_px"] = masks.options.margin_for(tr.image_size)
    rep["camera"] = est.result().summary()

    info720, idx = _footage_720p(info, frames, out)
    masks720 = actor_masks(tr.masks[idx], (info720.width, info720.height))
    rss0 = _peak_rss_mb()
    res720, wall720 = _build(FootageFrames(info720), masks720, info.fps)
    n720 = len(idx)
    rep["plate_720p_10s"] = _plate_report(res720, wall720, n720)
    rep["plate_720p_10s"]["passes"] = _passes(n720, info720.width, info720.height, PlateOptions().memory_mb)
    rep["plate_720p_10s"]["peak_rss_mb_before_after"] = [rss0, _peak_rss_mb()]
    rep["plate_720p_10s"]["note"] = (
        f"{n720} frames (the clip played forwards, then backwards) resized to 1280x720 and stored as "
        "q95 JPEG like the footage cache, so the build decodes them"
    )

    res, wall = _build(frames, masks, info.fps)
    rep["plate_default"] = _plate_report(res, wall, n)
    rep["plate_default"]["passes"] = _passes(n, info.width, info.height, PlateOptions().memory_mb)
    res1, wall1 = _build(frames, masks, info.fps, memory_mb=4096, detect_camera=False)
    rep["plate_one_pass_no_camera"] = _plate_report(res1, wall1, n)
    rep["plate_one_pass_no_camera"]["same_plate"] = bool(np.array_equal(res.plate, res1.plate))
    cv2.imwrite(str(out / "plate.jpg"), res.plate, [cv2.IMWRITE_JPEG_QUALITY, 95])
    seen_img = (255.0 * res.seen / max(1, n)).astype(np.uint8)
    cv2.imwrite(str(out / "seen.png"), seen_img)

    resw, wallw = _build(frames, masks, info.fps, window_s=2.0, keyframe_s=1.0, detect_camera=False)
    rep["plate_windowed_2s"] = _plate_report(resw, wallw, n)
    rep["residual_global"] = _residuals(frames, masks, res, 5)
    rep["residual_windowed_2s"] = _residuals(frames, masks, resw, 5)

    params_jpg = [cv2.IMWRITE_JPEG_QUALITY, 95]
    params_png = [cv2.IMWRITE_PNG_COMPRESSION, 1]
    enc: dict[str, Any] = {}
    for name, ext, params in (("jpg_q95", ".jpg", params_jpg), ("png_c1", ".png", params_png)):
        times, size = [], 0
        for _ in range(5):
            t0 = time.perf_counter()
            _, buf = cv2.imencode(ext, res.plate, params)
            times.append(time.perf_counter() - t0)
            size = len(buf)
        t0 = time.perf_counter()
        for _ in range(5):
            cv2.imdecode(buf, cv2.IMREAD_COLOR)
        enc[name] = {
            "encode": _ms(times),
            "decode_ms": round(200 * (time.perf_counter() - t0), 2),
            "bytes": size,
        }
        if name == "jpg_q95":
            back = cv2.imdecode(buf, cv2.IMREAD_COLOR).astype(np.float64)
            enc[name]["psnr_vs_plate_db"] = round(
                10 * np.log10(255.0**2 / np.mean((back - res.plate) ** 2)), 2
            )
    rep["encoding"] = enc

    cache = out / "cache" / "plates"
    t0 = time.perf_counter()
    seq = PlateSequenceJob(info, masks, cache_root=cache).run()
    rep["write_sequence"] = {
        "wall_s": round(time.perf_counter() - t0, 2),
        "cached": seq.cached,
        "folder": str(seq.frames_dir),
        "files": seq.n_frames,
        "disk_bytes_unique": _unique_bytes(seq.frames_dir),
    }
    t0 = time.perf_counter()
    again = PlateSequenceJob(info, masks, cache_root=cache).run()
    rep["write_sequence_again"] = {"wall_s": round(time.perf_counter() - t0, 3), "cached": again.cached}
    return rep, res.plate


def _footage_720p(info: video.FootageInfo, frames: Any, out: Path) -> tuple[video.FootageInfo, np.ndarray]:
    """10 s of 720p: the clip forwards then backwards to 300 frames, as a q95 JPEG footage folder."""
    n = info.n_frames
    idx = np.r_[np.arange(n), np.arange(n - 2, -1, -1)][:300]
    folder = out / "cache" / "footage720"
    folder.mkdir(parents=True, exist_ok=True)
    for i, t in enumerate(idx, start=1):
        path = folder / video.frame_name(i)
        if not path.is_file():
            img = cv2.resize(frames[int(t)], (1280, 720), interpolation=cv2.INTER_AREA)
            cv2.imwrite(str(path), img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    info720 = dataclasses.replace(
        info,
        width=1280,
        height=720,
        n_frames=len(idx),
        frames_dir=folder,
        first_frame=folder / video.frame_name(1),
    )
    return info720, idx


def _peak_rss_mb() -> float | None:
    try:
        import resource
    except ImportError:
        return None
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)


def _passes(n: int, w: int, h: int, memory_mb: int) -> int:
    rows = max(1, min(h, (memory_mb << 20) // (n * w * 3)))
    return -(-h // rows)


def _unique_bytes(folder: Path) -> int:
    seen: set[int] = set()
    total = 0
    for p in folder.iterdir():
        st = p.stat()
        if st.st_ino not in seen:
            seen.add(st.st_ino)
            total += st.st_size
    return total


# ------------------------------------------------------------------------------------------ inpainting
def person_hole(n: int = CROP, height: float = 0.62) -> np.ndarray:
    """(n, n) bool: a standing person (head, torso, arms and legs) about ``height * n`` tall, centred."""
    m = np.zeros((n, n), np.uint8)
    s = n * height / 170.0
    cx, top = n // 2, int(n * 0.5 - 85 * s)
    th = max(3, int(9 * s))
    cv2.circle(m, (cx, int(top + 12 * s)), int(12 * s), 255, -1)
    cv2.ellipse(m, (cx, int(top + 55 * s)), (int(17 * s), int(32 * s)), 0, 0, 360, 255, -1)
    cv2.line(m, (cx - 6, int(top + 80 * s)), (int(cx - 14 * s), int(top + 165 * s)), 255, th)
    cv2.line(m, (cx + 6, int(top + 80 * s)), (int(cx + 14 * s), int(top + 165 * s)), 255, th)
    cv2.line(m, (int(cx - 15 * s), int(top + 35 * s)), (int(cx - 35 * s), int(top + 85 * s)), 255, th)
    cv2.line(m, (int(cx + 15 * s), int(top + 35 * s)), (int(cx + 35 * s), int(top + 85 * s)), 255, th)
    return m > 0


def procedural(name: str, n: int = CROP) -> np.ndarray:
    """(n, n, 3) uint8 BGR procedural backgrounds."""
    rng = np.random.default_rng(7)
    y, x = np.mgrid[0:n, 0:n].astype(np.float64)
    if name == "stripes":  # louvre-like horizontal stripes on a gradient
        g = 110 + 45 * np.sin(2 * np.pi * y / 12.0) + 40 * x / n
        img = np.stack([g * 0.9, g, g * 1.05], axis=2)
    elif name == "bricks":
        img = np.empty((n, n, 3))
        img[:] = (60, 80, 170)
        row = (y // 16).astype(int)
        mortar = (y % 16 < 2) | (((x + 16 * (row % 2)) % 32) < 2)
        img[mortar] = (200, 200, 200)
    elif name == "smooth":
        g = 128 + 60 * np.sin(x / 40.0) * np.cos(y / 55.0) + 30 * y / n
        img = np.stack([g, 0.8 * g + 30, 0.6 * g + 60], axis=2)
    else:  # "noise": stochastic texture (like grass)
        noise = cv2.GaussianBlur(rng.normal(0, 1, (n, n, 3)), (0, 0), 1.5)
        img = 120 + 60 * noise / noise.std()
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def grad_ratio(result: np.ndarray, truth: np.ndarray, hole: np.ndarray) -> float:
    def energy(img: np.ndarray) -> float:
        g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
        mag = np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1))
        return float(mag[hole].mean())

    return energy(result) / max(energy(truth), 1e-6)


def inpaint_comparison(plate: np.ndarray | None, fsr_best: bool, out: Path) -> dict[str, Any]:
    holes = {CROP: person_hole(), LARGE: person_hole(LARGE, 0.7)}
    cases: dict[str, np.ndarray] = {}
    if plate is not None:
        for name, (r, c) in REAL_CROPS.items():
            cases[f"real_{name}"] = plate[r : r + CROP, c : c + CROP].copy()
    for name in ("stripes", "bricks", "smooth", "noise"):
        cases[f"procedural_{name}"] = procedural(name)
    if plate is not None:
        for name, (r, c) in LARGE_CROPS.items():
            cases[name] = plate[r : r + LARGE, c : c + LARGE].copy()
    methods = [m for m in InpaintMethod if fsr_best or m is not InpaintMethod.FSR_BEST]
    rows: list[dict[str, Any]] = []
    mosaic = []
    for cname, truth in cases.items():
        hole = holes[truth.shape[0]]
        tiles = [truth]
        for m in methods:
            t0 = time.perf_counter()
            res = inpaint(truth, hole, m)
            dt = time.perf_counter() - t0
            rows.append(
                {
                    "case": cname,
                    "method": m.value,
                    "psnr_db": round(min(hole_psnr(res, truth, hole), PSNR_CAP_DB), 2),
                    "ssim": round(hole_ssim(res, truth, hole), 4),
                    "grad_ratio": round(grad_ratio(res, truth, hole), 3),
                    "ms": round(1000 * dt, 1),
                }
            )
            tiles.append(res)
        mosaic.append(cv2.resize(np.hstack(tiles), (CROP * len(tiles), CROP), interpolation=cv2.INTER_AREA))
    cv2.imwrite(str(out / "inpaint_mosaic.jpg"), np.vstack(mosaic), [cv2.IMWRITE_JPEG_QUALITY, 92])
    summary = {}
    for m in methods:
        sel = [r for r in rows if r["method"] == m.value and not r["case"].startswith("large_")]
        real = [r for r in sel if r["case"].startswith("real_")]
        large = [r for r in rows if r["method"] == m.value and r["case"].startswith("large_")]
        summary[m.value] = {
            "mean_psnr_db": round(statistics.fmean(r["psnr_db"] for r in sel), 2),
            "mean_ssim": round(statistics.fmean(r["ssim"] for r in sel), 4),
            "mean_grad_ratio": round(statistics.fmean(r["grad_ratio"] for r in sel), 3),
            "mean_ms": round(statistics.fmean(r["ms"] for r in sel), 1),
            "real_mean_psnr_db": round(statistics.fmean(r["psnr_db"] for r in real), 2) if real else None,
            "real_mean_ssim": round(statistics.fmean(r["ssim"] for r in real), 4) if real else None,
            "real_mean_grad_ratio": round(statistics.fmean(r["grad_ratio"] for r in real), 3)
            if real
            else None,
            "large_mean_psnr_db": round(statistics.fmean(r["psnr_db"] for r in large), 2) if large else None,
            "large_mean_ssim": round(statistics.fmean(r["ssim"] for r in large), 4) if large else None,
            "large_mean_grad_ratio": round(statistics.fmean(r["grad_ratio"] for r in large), 3)
            if large
            else None,
            "large_mean_ms": round(statistics.fmean(r["ms"] for r in large), 1) if large else None,
        }
    return {
        "hole_pixels": {"crop_256": int(holes[CROP].sum()), "crop_600": int(holes[LARGE].sum())},
        "psnr_cap_db": PSNR_CAP_DB,
        "summary_note": "mean_* over the 256 px cases (real and procedural); large_* over the 600 px ones",
        "mosaic_columns": ["truth", *(m.value for m in methods)],
        "rows": rows,
        "summary": summary,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="output folder (report, images, caches)")
    ap.add_argument("--video", type=Path, default=None, help="the Sports2D demo.mp4 (default: ../shared)")
    ap.add_argument("--skip-real", action="store_true", help="only the inpainting comparison")
    ap.add_argument("--fsr-best", action="store_true", help="include INPAINT_FSR_BEST (very slow)")
    args = ap.parse_args(argv)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    report: dict[str, Any] = {"machine": _machine()}
    plate = None
    path = args.video or next((p for p in (DEFAULT_VIDEO.resolve(), SHARED_VIDEO) if p.is_file()), None)
    if args.skip_real:
        report["real_clip"] = "skipped (--skip-real)"
    elif path is None or not Path(path).is_file():
        msg = f"real clip absent ({args.video or DEFAULT_VIDEO}): part 1 skipped"
        print(msg, file=sys.stderr)
        report["real_clip"] = msg
    else:
        report["real_clip"], plate = real_clip(Path(path), out)
    report["inpainting"] = inpaint_comparison(plate, args.fsr_best, out)
    text = json.dumps(report, indent=1)
    (out / "bench_plate.json").write_text(text, encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
