"""Render + composite benchmark (issue #6 §5): seconds per 720p frame with Cycles CPU, and the quality.

A representative transfer scene, built once per case:

* a plate image sequence: frames of the Sports2D clip (``demo.mp4``, resized to the render size, JPEG
  q95 like the footage cache) when it exists, else a synthetic textured background;
* one doasido body wearing a 1024² image texture (a target character's material, as
  ``target.apply_target`` makes it), keyed with the built-in greeting plus a sideways walk across the
  middle of the frame, soles on the floor; cases ``h50`` (the body 50 % of the frame height) and ``h30``
  (30 %, like the Sports2D man);
* a camera, the shadow catcher, the plate's :func:`solvers.plate.lighting.estimate_lighting` applied, the
  compositor.

Each configuration (``CONFIGS``) renders the frames with :func:`composite.render_video` to an H.264 MP4
and PNG frames; it reports wall and process CPU seconds per frame (render + composite + encode, the
first frame included) and the load average. Quality: PSNR of the body-and-shadow region (pixels where
the reference differs from the plate by more than 2 levels, dilated 3 px) against a reference of
128 samples + OIDN HIGH (adaptive threshold 0.01), pooled over the frames.

Run: ``.venv/bin/python bench/bench_render.py --out DIR [--frames 8] [--resolution 1280x720]
[--cases h50,h30] [--configs name,...] [--list]``. Prints one JSON report and writes
``DIR/report.json``; the reference frames are cached in ``DIR/<case>/reference`` (delete to redo).
"""

from __future__ import annotations

import argparse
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
import numpy.typing as npt

#: bench/bench_common.py, taken by path (the benches load as single files).
_COMMON = runpy.run_path(str(Path(__file__).with_name("bench_common.py")))

ROOT = Path(__file__).resolve().parent.parent
SHARED_VIDEO = Path("/work/shared/data/video/sports2d/demo.mp4")
DEFAULT_VIDEO = ROOT / "../shared/data/video/sports2d/demo.mp4"
#: Per case: the body's height as a share of the frame height, and how far it walks sideways (share of
#: the frame width, centred).
CASES = {"h50": (0.5, 0.5), "h30": (0.3, 0.5), "h50_static": (0.5, 0.0)}
#: Reference render settings (quality only).
REFERENCE = {"samples": 128, "denoise": True, "denoise_quality": "HIGH", "adaptive_threshold": 0.01}
#: Configurations: setup_render keyword arguments plus "border" (none / union / per_frame), "png"
#: (write PNG frames too), "compositing" (False: the compositor is bypassed, timing only).
CONFIGS: dict[str, dict[str, Any]] = {
    "old_default_full": {"samples": 8, "denoise_quality": "FAST", "border": "none"},
    "old_default_union": {"samples": 8, "denoise_quality": "FAST", "border": "union"},
    "s8_fast_per_frame": {"samples": 8, "denoise_quality": "FAST", "border": "per_frame"},
    "s4_fast_per_frame": {"samples": 4, "denoise_quality": "FAST", "border": "per_frame"},
    "s6_fast_per_frame": {"samples": 6, "denoise_quality": "FAST", "border": "per_frame"},
    "s12_fast_per_frame": {"samples": 12, "denoise_quality": "FAST", "border": "per_frame"},
    "s16_fast_per_frame": {"samples": 16, "denoise_quality": "FAST", "border": "per_frame"},
    "s8_balanced_per_frame": {"samples": 8, "denoise_quality": "BALANCED", "border": "per_frame"},
    "s8_fast_prefilter_none": {"samples": 8, "denoise_prefilter": "NONE", "border": "per_frame"},
    "s8_nodenoise_per_frame": {"samples": 8, "denoise": False, "border": "per_frame"},
    "s8_fast_per_frame_1thread": {"samples": 8, "threads": 1, "border": "per_frame"},
    "s8_fast_per_frame_no_comp": {"samples": 8, "border": "per_frame", "compositing": False},
    "s8_fast_per_frame_mp4_only": {"samples": 8, "border": "per_frame", "png": False},
}
DEFAULT_CONFIGS = ("old_default_full", "old_default_union", "s8_fast_per_frame", "s4_fast_per_frame")


def load_package() -> Any:
    """The checkout as package ``doasido``, through batch.py's loader, registered."""
    pkg = runpy.run_path(str(ROOT / "doasido_addon" / "batch.py"))["load_checkout"]()
    pkg.register()
    return pkg


def _sub(pkg: Any, name: str) -> Any:
    return importlib.import_module(f"{pkg.__name__}.{name}")


def _machine() -> dict[str, Any]:
    import bpy

    return _COMMON["machine_info"](blender=bpy.app.version_string, numpy=np.__version__)


# ---------------------------------------------------------------------------------------------
# Scene


def _plate_frames(
    n: int, size: tuple[int, int], video: Path | None
) -> tuple[list[npt.NDArray[np.uint8]], str]:
    """N (H, W, 3) uint8 BGR plate frames and where they came from."""
    import cv2

    w, h = size
    if video is not None and video.is_file():
        cap = cv2.VideoCapture(str(video))
        total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        want = set(np.linspace(0, max(total - 1, 0), n).round().astype(int).tolist())
        frames: list[npt.NDArray[np.uint8]] = []
        i = 0
        while len(frames) < n:
            ok, fr = cap.read()
            if not ok:
                break
            if i in want:
                frames.append(np.asarray(cv2.resize(fr, (w, h), interpolation=cv2.INTER_AREA), np.uint8))
            i += 1
        cap.release()
        while len(frames) < n:
            frames.append(frames[-1])
        return frames, f"{video.name} ({total} frames) resized to {w}x{h}"
    rng = np.random.default_rng(0)
    base = cv2.resize(rng.integers(0, 255, (h // 16, w // 16, 3)).astype(np.uint8), (w, h))
    grad = np.linspace(0.6, 1.2, h)[:, None, None]
    noise = cv2.GaussianBlur(rng.integers(0, 255, (h, w, 3)).astype(np.uint8), (0, 0), 1.5)
    img = np.clip((0.7 * base + 0.3 * noise) * grad, 0, 255).astype(np.uint8)
    return [img] * n, f"synthetic {w}x{h}"


def _texture(size: int) -> npt.NDArray[np.uint8]:
    """(S, S, 3) uint8 RGB: blended coloured cells with fine noise, like a baked character texture."""
    import cv2

    rng = np.random.default_rng(1)
    cells = cv2.resize(
        rng.integers(30, 230, (16, 16, 3)).astype(np.uint8), (size, size), interpolation=cv2.INTER_LINEAR
    )
    noise = rng.normal(0, 12, (size, size, 3))
    return np.clip(cells + noise, 0, 255).astype(np.uint8)


def build_scene(
    pkg: Any,
    out: Path,
    *,
    frames: int,
    size: tuple[int, int],
    height_frac: float,
    video: Path | None,
    walk: float = 0.5,
) -> dict[str, Any]:
    """Build the case's scene in the current (factory) file; return what the renders need."""
    import bpy
    import cv2

    body = _sub(pkg, "doasido_addon.scene.body")
    comp = _sub(pkg, "doasido_addon.render.composite")
    light = _sub(pkg, "doasido_addon.render.lighting")
    lighting = _sub(pkg, "solvers.plate.lighting")
    nodes = _sub(pkg, "doasido_addon.render.nodes")
    poses = _sub(pkg, "solvers.body.poses")
    out.mkdir(parents=True, exist_ok=True)
    plates, plate_source = _plate_frames(frames, size, video)
    pdir = out / "plate"
    pdir.mkdir(exist_ok=True)
    for i, fr in enumerate(plates, start=1):
        cv2.imwrite(str(pdir / f"plate_{i:04d}.jpg"), fr, [cv2.IMWRITE_JPEG_QUALITY, 95])
    tex_path = out / "texture.png"
    cv2.imwrite(str(tex_path), cv2.cvtColor(_texture(1024), cv2.COLOR_RGB2BGR))

    sc = bpy.context.scene
    sc.frame_start, sc.frame_end = 1, frames
    objs = body.add_body(bpy.context, name="Actor")
    img = bpy.data.images.load(str(tex_path))
    mat = objs.mesh.data.materials[0]
    tex = mat.node_tree.nodes.new("ShaderNodeTexImage")
    tex.image = img
    bsdf = mat.node_tree.nodes.get("Principled BSDF")
    mat.node_tree.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    bsdf.inputs["Roughness"].default_value = 0.6

    # Camera: 35 mm on a 36 mm sensor, 1.6 m high, the body height_frac of the frame high.
    stature = float(objs.armature.doasido.standing_height)
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    sc.collection.objects.link(cam)
    cam.data.lens, cam.data.sensor_width, cam.data.sensor_fit = 35.0, 36.0, "HORIZONTAL"
    w, h = size
    half_v = math.atan(18.0 * h / w / 35.0)
    dist = stature / (height_frac * 2.0 * math.tan(half_v))
    cam_z = 1.6
    # The body's middle at 20 % + half its height from the bottom of the frame (feet on the plate's ground).
    below_axis = math.atan((0.5 - (0.2 + height_frac / 2.0)) * 2.0 * math.tan(half_v))
    pitch = math.atan2(cam_z - stature / 2.0, dist) - below_axis
    cam.location = (0.0, -dist, cam_z)
    cam.rotation_euler = (math.pi / 2.0 - pitch, 0.0, 0.0)
    sc.camera = cam

    # Motion: the greeting, walking sideways across the middle `walk` of the frame width.
    mo = poses.demo_motion(max(frames, 2), fps=30.0)
    half_w = dist * 18.0 / 35.0
    trans = mo.trans.copy()
    trans[:, 0] += np.linspace(-walk * half_w, walk * half_w, mo.n_frames)
    mo = type(mo)(pose=mo.pose, trans=trans, fps=mo.fps)
    body.apply_motion(objs.armature, mo, frame_start=1)

    comp.setup_render(sc, resolution=size)
    est = lighting.estimate_lighting(np.stack([p[::4, ::4, ::-1] for p in plates]))
    light.add_shadow_catcher(sc)
    light.apply_lighting(sc, est)
    nodes.build_compositor(sc, pdir / "plate_0001.jpg", frames, lighting=est)

    # The body's height in the frame, measured (frame 1).
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    sc.frame_set(1)
    dg = bpy.context.evaluated_depsgraph_get()
    ev = objs.mesh.evaluated_get(dg)
    co = np.empty(len(ev.data.vertices) * 3, np.float32)
    ev.data.vertices.foreach_get("co", co)
    mw = np.array(ev.matrix_world)
    pts = co.reshape(-1, 3) @ mw[:3, :3].T + mw[:3, 3]
    ys = [
        world_to_camera_view(sc, cam, Vector(p)).y for p in (pts[pts[:, 2].argmin()], pts[pts[:, 2].argmax()])
    ]
    return {
        "mesh": objs.mesh,
        "plates": plates,
        "plate_source": plate_source,
        "body_height_frac": round(abs(ys[1] - ys[0]), 3),
        "camera_distance_m": round(dist, 2),
        "lighting": {
            "ambient": round(est.ambient, 3),
            "sun_strength": round(est.sun_strength, 3),
            "fit_r2": round(est.fit_r2, 3),
        },
    }


# ---------------------------------------------------------------------------------------------
# Renders


def _apply_config(pkg: Any, sc: Any, mesh: Any, cfg: dict[str, Any], size: tuple[int, int]) -> dict[str, Any]:
    comp = _sub(pkg, "doasido_addon.render.composite")
    border = _sub(pkg, "doasido_addon.render.border")
    kw = {k: v for k, v in cfg.items() if k not in ("border", "png", "compositing")}
    comp.setup_render(sc, resolution=size, **kw)
    sc.render.use_compositing = cfg.get("compositing", True)
    mode = cfg.get("border", "per_frame")
    info: dict[str, Any] = {"border": mode}
    if mode == "none":
        border.clear_render_border(sc)
        info["rendered_fraction"] = 1.0
    else:
        b = border.fit_render_border(sc, [mesh], per_frame=mode == "per_frame")
        if b is None:
            info["rendered_fraction"] = 1.0
        elif mode == "per_frame":
            fr = [1.0 if pb is None else pb.fraction for _f, pb in b.per_frame]
            info["rendered_fraction"] = round(float(np.mean(fr)), 3)
            info["union_fraction"] = round(b.fraction, 3)
        else:
            info["rendered_fraction"] = round(b.fraction, 3)
    return info


def _render(pkg: Any, sc: Any, folder: Path, png: bool) -> dict[str, Any]:
    comp = _sub(pkg, "doasido_addon.render.composite")
    load0 = os.getloadavg()[0]
    c0, t0 = time.process_time(), time.perf_counter()
    res = comp.render_video(sc, folder / "out.mp4", png_dir=(folder / "png") if png else None, overwrite=True)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    n = res.n_frames
    return {
        "frames": n,
        "wall_s_per_frame": round(wall / n, 3),
        "cpu_s_per_frame": round(cpu / n, 3),
        "encode_s_per_frame": round(res.encode_seconds / n, 3),
        "frame_by_frame": res.frame_by_frame,
        "load_before": round(load0, 2),
        "load_after": round(os.getloadavg()[0], 2),
        "png_paths": [str(p) for p in res.png_paths],
    }


def _region_psnr(
    ref_paths: list[Path], test_paths: list[Path], plates: list[npt.NDArray[np.uint8]]
) -> dict[str, Any]:
    import cv2

    se, n_px = 0.0, 0
    frac = []
    for rp, tp, plate in zip(ref_paths, test_paths, plates, strict=True):
        ref = cv2.imread(str(rp)).astype(np.float64)
        test = cv2.imread(str(tp)).astype(np.float64)
        plate_dec = cv2.imdecode(cv2.imencode(".jpg", plate, [cv2.IMWRITE_JPEG_QUALITY, 95])[1], 1)
        mask = (np.abs(ref - plate_dec.astype(np.float64)).max(axis=2) > 2).astype(np.uint8)
        mask = cv2.dilate(mask, np.ones((7, 7), np.uint8)).astype(bool)
        se += float(((ref[mask] - test[mask]) ** 2).sum())
        n_px += int(mask.sum()) * 3
        frac.append(float(mask.mean()))
    mse = se / max(n_px, 1)
    psnr = 99.0 if mse <= 0 else 10.0 * math.log10(255.0**2 / mse)
    return {"psnr_db": round(psnr, 2), "region_fraction": round(float(np.mean(frac)), 3)}


def _inputs_key(cdir: Path, case: str, size: tuple[int, int], frames: int) -> dict[str, Any]:
    """What the cached reference depends on: the case, size, settings and the input files' hashes."""
    import hashlib

    files = [cdir / "texture.png", *sorted((cdir / "plate").glob("plate_*.jpg"))]
    digest = hashlib.sha256(b"".join(hashlib.sha256(p.read_bytes()).digest() for p in files)).hexdigest()
    return {
        "case": [case, *CASES[case]],
        "size": list(size),
        "frames": frames,
        "ref": REFERENCE,
        "inputs": digest,
    }


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print and write the JSON report."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--resolution", default="1280x720")
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--configs", default=",".join(DEFAULT_CONFIGS))
    ap.add_argument("--video", type=Path, default=None, help="plate source (default: the Sports2D clip)")
    ap.add_argument("--list", action="store_true", help="print the configurations and exit")
    args = ap.parse_args(argv)
    if args.list:
        print(json.dumps(CONFIGS, indent=1))
        return 0
    w, h = (int(v) for v in args.resolution.lower().split("x"))
    size = (w, h)
    video = args.video
    if video is None:
        video = next((p for p in (DEFAULT_VIDEO, SHARED_VIDEO) if p.is_file()), None)
    names = [c for c in args.configs.split(",") if c]
    unknown = [c for c in names if c not in CONFIGS]
    if unknown:
        ap.error(f"unknown config(s) {unknown}; available: {', '.join(CONFIGS)}")

    import bpy

    # Blender logs each frame on stdout: send that to stderr and keep stdout for the JSON report.
    sys.stdout.flush()
    json_out = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    pkg = load_package()
    report: dict[str, Any] = {"machine": _machine(), "frames": args.frames, "resolution": f"{w}x{h}"}
    report["load_average_at_start"] = os.getloadavg()
    for case in [c for c in args.cases.split(",") if c]:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        cdir = args.out / case
        frac, walk = CASES[case]
        scene = build_scene(
            pkg, cdir, frames=args.frames, size=size, height_frac=frac, video=video, walk=walk
        )
        sc = bpy.context.scene
        mesh, plates = scene.pop("mesh"), scene.pop("plates")
        rep_case: dict[str, Any] = {"scene": scene, "configs": {}}
        ref_dir = cdir / "reference" / "png"
        ref_paths = [ref_dir / f"frame_{f:04d}.png" for f in range(1, args.frames + 1)]
        key = _inputs_key(cdir, case, size, args.frames)
        key_file = cdir / "reference" / "inputs.json"
        cached = key_file.is_file() and json.loads(key_file.read_text()) == key
        if not (cached and all(p.is_file() for p in ref_paths)):
            info = _apply_config(pkg, sc, mesh, {**REFERENCE, "border": "per_frame"}, size)
            info.update(_render(pkg, sc, cdir / "reference", True))
            info.pop("png_paths")
            rep_case["reference"] = info
            key_file.write_text(json.dumps(key))
        for name in names:
            cfg = CONFIGS[name]
            info = _apply_config(pkg, sc, mesh, cfg, size)
            info.update(_render(pkg, sc, cdir / name, cfg.get("png", True)))
            paths = [Path(p) for p in info.pop("png_paths")]
            if paths and cfg.get("compositing", True):
                info.update(_region_psnr(ref_paths, paths, plates))
            rep_case["configs"][name] = info
            print(case, name, json.dumps(info), file=sys.stderr, flush=True)
        report[case] = rep_case
    text = json.dumps(report, indent=1)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "report.json").write_text(text + "\n")
    print(text, file=json_out, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
