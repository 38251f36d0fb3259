"""Target-character benchmark (``batch.py bench-target``): a synthetic turnaround, known shape and texture.

A MakeHuman body of a chosen shape (default: a short, heavy-ish woman, clearly not the default body) wears a
known patterned texture on MakeHuman's UV layout (coloured cells with letters, so that misregistration shows),
stands in an A-pose and turns once around its vertical axis in front of a fixed camera. Cycles renders it
unlit (an emission shader: the pixels are the texture's colours, so texture errors are the pipeline's, not
the lighting's) over a grey background; the alpha channel gives the true person masks. The clip then goes
the user's way through :class:`solvers.pipeline.target_build.BuildTargetJob` (decode, BlazePose tracking,
shape fit, texture bake, face fusion), once with the true height given and once without, and is scored:

* ``height_err_mm``: fitted standing height minus the true one (with the height given / estimated);
* ``vertex_err_mm``: mean distance of the fitted rest vertices from the true ones after a rigid alignment;
* ``silhouette_iou``: the fitted posed model's silhouette against the true masks, mean over the fitted frames;
* ``texture_ssim`` / ``texture_psnr``: the baked texture against the true one over observed texels;
* ``texture_ssim_true_pose`` / ``texture_psnr_true_pose`` (height-given run): the same frames and masks baked
  through the *true* posed meshes and camera, i.e. the ceiling this footage allows (its resolution and
  MJPG encoding), and ``texture_ssim_vs_true_pose``: the fitted bake against that oracle bake;
* ``texture_px_per_texel``: median over observed texels of the best view's image pixels per texel
  (linear); below 1 the footage cannot carry the texture's finest detail;
* ``reprojection_px`` / ``reprojection_px_max``: per fitted frame, the mean image distance between the
  fitted and the true mesh over the true mesh's visible vertices; median and maximum over the frames
  (what misregisters the texture);
* ``texture_ssim_ratio_true_pose``: ``texture_ssim`` / ``texture_ssim_true_pose``, the share of this clip's
  ceiling the fitted bake reaches (goal ``texture_ssim_ge_0.85_true_pose``);
* the face region (its observed texels), SSIM against the true texture: ``face_ssim_bake`` (the plain bake,
  before the face step), ``face_ssim_unregistered`` (fusion without registration), ``face_ssim_before``
  (registered fusion), ``face_ssim_enhanced`` (registered fusion + enhancement) and ``face_ssim_after``
  (what the pipeline delivers, ``texture_image``: the candidate the face step chose, ``face_chosen``, by
  its agreement with the footage, ``face_agreement`` and ``face_gain_t``, after any later step such as the
  de-lighting; ``face_ssim_chosen``: the face step's own output); goal ``face_step_never_lowers_ssim``
  (``face_ssim_after >= face_ssim_bake``). The issue-#5 goals ``face_step_raises_ssim`` (``_or_is_off``)
  compare the enhanced face with the registered fusion, as they did;
* timings per stage (``face_timings_s``: the face step's own).

Run: ``.venv/bin/python doasido_addon/batch.py bench-target --out DIR [--shape gender=0.2,height=0.3]``
(``--frames 48`` by default).
"""

from __future__ import annotations

import importlib
import inspect
import math
import re
import runpy
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

#: bench/bench_common.py, taken by path (the benches load as single files).
_COMMON = runpy.run_path(str(Path(__file__).with_name("bench_common.py")))

FPS = 30.0
DEFAULT_SHAPE = "gender=0.15,age=0.5,muscle=0.4,weight=0.7,height=0.25,proportions=0.5"
A_POSE_SHOULDER = 1.1  # radians the arms come down from the T-pose


def _sub(pkg: Any, name: str) -> Any:
    return importlib.import_module(f"{pkg.__name__}.{name}")


def pattern_texture(size: int = 1024, seed: int = 0) -> np.ndarray:
    """(S, S, 3) uint8 RGB: 16 × 16 cells of distinct colours, each with a letter and a thin grid."""
    import cv2

    rng = np.random.default_rng(seed)
    n = 16
    cell = size // n
    img = np.zeros((size, size, 3), np.uint8)
    letters = "ABCDEFGHJKLMNPQRSTUVWXYZ23456789"
    for i in range(n):
        for j in range(n):
            colour = rng.integers(40, 230, 3)
            y0, x0 = i * cell, j * cell
            img[y0 : y0 + cell, x0 : x0 + cell] = colour
            ink = (255 - colour).tolist()
            org = (x0 + cell // 5, y0 + 4 * cell // 5)
            letter = letters[(i * n + j) % len(letters)]
            cv2.putText(
                img, letter, org, cv2.FONT_HERSHEY_SIMPLEX, cell / 40.0, ink, max(1, cell // 20), cv2.LINE_AA
            )
    img[::cell] = 20
    img[:, ::cell] = 20
    return img


def parse_shape(mh: Any, errors: Any, text: str) -> np.ndarray:
    """``name=value,…`` over the six macros (the rest stay 0.5)."""
    shape = np.full(6, 0.5)
    for item in filter(None, (t.strip() for t in text.split(","))):
        name, _, value = item.partition("=")
        if name.strip() not in mh.SHAPE_NAMES:
            raise errors.SolverInputError(
                f"--shape: unknown macro '{name.strip()}'; available: {', '.join(mh.SHAPE_NAMES)}"
            )
        try:
            shape[mh.SHAPE_NAMES.index(name.strip())] = float(value)
        except ValueError:
            raise errors.SolverInputError(f"--shape: '{item}' needs a number, e.g. height=0.3") from None
    return shape


def parse_size(errors: Any, text: str) -> tuple[int, int]:
    """``"WxH"`` -> (W, H) image pixels; a one-line SolverInputError when malformed or out of range."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", str(text))
    if m is None:
        raise errors.SolverInputError(f"--size {text!r}: give WIDTHxHEIGHT in pixels, e.g. 540x960")
    w, h = int(m.group(1)), int(m.group(2))
    if not (128 <= w <= 4096 and 128 <= h <= 4096):
        raise errors.SolverInputError(f"--size {text}: width and height must be 128-4096 pixels")
    return w, h


def turnaround_pose(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, 24, 3) A-pose turning once about the body's up axis (Y), and (n, 3) zero translation."""
    from scipy.spatial.transform import Rotation

    pose = np.zeros((n, 24, 3))
    pose[:, 16, 2] = -A_POSE_SHOULDER  # left shoulder: the left arm (+X) comes down
    pose[:, 17, 2] = A_POSE_SHOULDER
    pose[:, 1, 2] = 0.12  # feet a little apart
    pose[:, 2, 2] = -0.12
    yaw = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    pose[:, 0] = Rotation.from_euler("y", yaw[:, None]).as_rotvec()
    return pose, np.zeros((n, 3))


def _texture_material(mesh_obj: Any, image_path: Path) -> None:
    """Replace the body material by an unlit (emission) image texture on the mesh's UVs."""
    import bpy

    mat = bpy.data.materials.new("bench texture")
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    for node in list(nodes):
        nodes.remove(node)
    out = nodes.new("ShaderNodeOutputMaterial")
    emit = nodes.new("ShaderNodeEmission")
    tex = nodes.new("ShaderNodeTexImage")
    tex.image = bpy.data.images.load(str(image_path))
    tex.interpolation = "Linear"
    links.new(tex.outputs["Color"], emit.inputs["Color"])
    emit.inputs["Strength"].default_value = 1.0
    links.new(emit.outputs["Emission"], out.inputs["Surface"])
    mesh_obj.data.materials.clear()
    mesh_obj.data.materials.append(mat)


def render_turnaround(
    pkg: Any, out_dir: Path, shape: np.ndarray, n: int, size: tuple[int, int], samples: int
):
    """Build the scene, render the clip and its masks. Returns (video, masks (n, H, W) bool, truth dict)."""
    import bpy
    import cv2

    body = _sub(pkg, "doasido_addon.scene.body")
    poses = _sub(pkg, "solvers.body.poses")
    video_mod = _sub(pkg, "solvers.io.video")
    bm = _load_bench_motion()

    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    scene = bpy.context.scene
    objs = body.add_body(bpy.context, shape, name="Truth")
    arm, mesh = objs.armature, objs.mesh
    pose, trans = turnaround_pose(n)
    body.apply_motion(arm, poses.Motion(pose, trans, FPS), frame_start=1)
    tex_path = out_dir / "true_texture.png"
    cv2.imwrite(str(tex_path), cv2.cvtColor(pattern_texture(), cv2.COLOR_RGB2BGR))
    _texture_material(mesh, tex_path)
    # Camera 35 mm, 1.1 m high, looking at the body along +Y from the front (the body faces −Y in the world).
    model = body.get_model()
    rest = model.rest(shape)
    height = float(rest.standing_height)
    # Keep the whole turn in view: the A-posed body's widest extent in any heading, feet to head.
    reach = 0.75 * float(np.abs(rest.vertices[:, 0]).max()) + 0.1
    top = np.array(
        [[x, y, z] for x in (-reach, reach) for y in (-reach, reach) for z in (0.0, height + 0.03)]
    )
    t_world_from_cam = bm.place_camera(
        top, size, 35.0, np.array([0.0, 1.0, 0.0]), height_m=0.5 * height, margin=0.04
    )
    bm._camera(scene, t_world_from_cam, size, 35.0, video_mod.blender_camera_settings)
    masks: list[np.ndarray] = []
    video, render_s, _ = bm.render_clip(
        scene, out_dir, n, size, samples, background=(110, 110, 110), masks=masks
    )
    truth = {
        "shape": shape,
        "rest_vertices": rest.vertices,
        "height_m": height,
        "texture": pattern_texture(),
        "t_world_from_cam": t_world_from_cam,
        "render_s": render_s,
        "arm_matrix": np.array(arm.matrix_world),
        "pose": pose,
        "trans": trans,
    }
    return video, np.stack(masks), truth


def true_camera_vertices(model: Any, truth: dict) -> np.ndarray:
    """(n, V, 3) float64 true posed vertices of every clip frame, metres, OpenCV camera frame.

    Numpy skinning of the true shape and pose, through the armature's ``T_world_from_body`` and the
    camera; it matches Blender's evaluated mesh within 1e-6 m (checked on this bench's scene).
    """
    posed = model.pose(model.rest(truth["shape"]), truth["pose"], truth["trans"]).vertices
    t_cam_from_body = np.linalg.inv(truth["t_world_from_cam"]) @ truth["arm_matrix"]
    return np.asarray(posed @ t_cam_from_body[:3, :3].T + t_cam_from_body[:3, 3])


def _reprojection_px(raster: Any, faces: np.ndarray, fit_cam: np.ndarray, true_cam: np.ndarray, k: np.ndarray,
                     size: tuple[int, int]) -> float:  # fmt: skip
    """Mean image distance, pixels, between fitted and true vertices over the true mesh's visible ones."""

    def proj(v: np.ndarray) -> np.ndarray:
        p = v @ k.T
        return p[:, :2] / p[:, 2:]

    depth = raster.rasterize(true_cam, faces, k, size).depth
    pt = proj(true_cam)
    col = np.clip(np.floor(pt[:, 0]).astype(int), 0, size[0] - 1)
    row = np.clip(np.floor(pt[:, 1]).astype(int), 0, size[1] - 1)
    visible = true_cam[:, 2] <= depth[row, col] + 0.01
    return float(np.linalg.norm(proj(fit_cam) - pt, axis=1)[visible].mean())


def rigid_vertex_error_mm(a: np.ndarray, b: np.ndarray) -> float:
    """Mean distance after the best rotation + translation of ``a`` onto ``b`` (Kabsch), millimetres."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    u, _, vt = np.linalg.svd((b - cb).T @ (a - ca))
    d = np.sign(np.linalg.det(u @ vt))
    rot = u @ np.diag([1.0, 1.0, d]) @ vt
    return 1000.0 * float(np.linalg.norm((a - ca) @ rot.T + cb - b, axis=1).mean())


def _load_bench_motion() -> Any:
    """bench_motion.py (camera placement, Cycles clip rendering) as a module."""
    import importlib.util
    import sys

    name = "doasido_bench_motion_helpers"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, Path(__file__).with_name("bench_motion.py"))
        assert spec is not None and spec.loader is not None
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
    return sys.modules[name]


def _finite(value: float, digits: int) -> float | None:
    """``value`` rounded, or None when it is not finite (JSON has no NaN or infinity)."""
    return round(float(value), digits) if math.isfinite(value) else None


def _scores(
    pkg: Any,
    build: Any,
    truth: dict,
    masks: np.ndarray,
    k: np.ndarray,
    save: Path | None = None,
    *,
    oracle: bool = False,
) -> dict:
    """Shape, silhouette and texture figures of one build against the truth (``save``: the baked PNG).

    ``oracle``: also bake the build's frames and masks through the true meshes (``texture_*_true_pose``).
    """
    tex = _sub(pkg, "solvers.target.texture")
    uvl = _sub(pkg, "solvers.target.uv_layout")
    sim = _sub(pkg, "solvers.quality.ssim")
    tsil = _sub(pkg, "solvers.target.silhouette")
    raster = _sub(pkg, "solvers.body.raster")
    body = _sub(pkg, "doasido_addon.scene.body")
    model = body.get_model()
    fit = build.fit
    rest = model.rest(fit.shape)
    out: dict[str, Any] = {
        "height_m": round(fit.height_m, 4),
        "height_err_mm": round(1000.0 * (fit.height_m - truth["height_m"]), 2),
        "vertex_err_mm": round(rigid_vertex_error_mm(rest.vertices, truth["rest_vertices"]), 2),
    }
    vf = fit.views[0]
    posed = model.pose(rest, vf.pose, vf.trans).vertices
    cam = posed @ vf.T_cam_from_fit[:3, :3].T + vf.T_cam_from_fit[:3, 3]
    size = (masks.shape[2], masks.shape[1])
    ious = [
        tsil.silhouette_iou(tsil.render_silhouette(cam[i], model.faces, k, size), masks[f])
        for i, f in enumerate(vf.frames)
    ]
    out["silhouette_iou"] = round(float(np.mean(ious)), 4)
    out["silhouette_iou_min"] = round(float(np.min(ious)), 4)
    true_cam = true_camera_vertices(model, truth)
    reproj = [
        _reprojection_px(raster, model.faces, cam[i], true_cam[f], k, size) for i, f in enumerate(vf.frames)
    ]
    out["reprojection_px"] = round(float(np.median(reproj)), 2)
    out["reprojection_px_max"] = round(float(np.max(reproj)), 2)
    true_tex = truth["texture"]
    if save is not None:
        import cv2

        cv2.imwrite(str(save), cv2.cvtColor(build.texture.image, cv2.COLOR_RGB2BGR))
    obs = build.texture.observed
    out["texture_ssim"] = round(float(sim.ssim(build.texture.image, true_tex, obs)), 4)
    out["texture_psnr"] = round(float(sim.psnr(build.texture.image, true_tex, obs)), 2)
    out["texture_observed_fraction"] = round(float(obs.mean() / max(build.texture.covered.mean(), 1e-9)), 4)
    if oracle:
        jobs = _sub(pkg, "solvers.pipeline.jobs")
        t0 = time.perf_counter()
        layout = uvl.makehuman_uv_layout(model, model.rest(truth["shape"]), size=build.texture.image.shape[0])
        frames = jobs.footage_frames(build.footage[0], vf.frames)
        views = [
            tex.Observation(true_cam[f], k, img, build.tracks[0].masks[f])
            for img, f in zip(frames, vf.frames, strict=True)
        ]
        best = np.zeros(layout.triangles.shape[0])
        for o in views:
            best = np.maximum(best, uvl.sampling_density(layout, o.vertices_cam, k))
        ref = tex.bake_texture(layout, views)
        both = ref.observed & obs
        out["texture_ssim_true_pose"] = round(float(sim.ssim(ref.image, true_tex, ref.observed)), 4)
        out["texture_psnr_true_pose"] = round(float(sim.psnr(ref.image, true_tex, ref.observed)), 2)
        out["texture_ssim_vs_true_pose"] = round(float(sim.ssim(build.texture.image, ref.image, both)), 4)
        out["texture_ssim_ratio_true_pose"] = round(out["texture_ssim"] / out["texture_ssim_true_pose"], 4)
        seen = ref.observed.reshape(-1)[layout.texel]
        out["texture_px_per_texel"] = round(float(np.median(best[layout.texel_triangle[seen]])), 3)
        out["true_pose_bake_s"] = round(time.perf_counter() - t0, 2)
        if save is not None:
            import cv2

            cv2.imwrite(
                str(save.with_name("baked_true_pose.png")), cv2.cvtColor(ref.image, cv2.COLOR_RGB2BGR)
            )
    if build.face is not None:
        target = _sub(pkg, "solvers.pipeline.target_build")
        face = build.face
        region = face.region & obs
        out["face_ssim_before"] = round(float(sim.ssim(face.fused, true_tex, region)), 4)
        out["face_ssim_enhanced"] = round(float(sim.ssim(face.enhanced, true_tex, region)), 4)
        out["face_ssim_after"] = round(float(sim.ssim(target.texture_image(build), true_tex, region)), 4)
        out["face_ssim_chosen"] = round(float(sim.ssim(face.image, true_tex, region)), 4)
        out["face_ssim_unregistered"] = round(float(sim.ssim(face.unregistered, true_tex, region)), 4)
        out["face_ssim_bake"] = round(float(sim.ssim(build.texture.image, true_tex, region)), 4)
        out["face_chosen"] = face.chosen
        out["face_agreement"] = {kk: _finite(v, 4) for kk, v in face.scores.items()}
        out["face_gain_t"] = {kk: _finite(v, 2) for kk, v in face.gain_t.items()}
        out["face_timings_s"] = {kk: round(float(v), 3) for kk, v in face.timings.items()}
    out["timings_s"] = {kk: round(v, 3) for kk, v in build.timings.items()}
    return out


def run(pkg: Any, args: Any) -> dict:
    """The ``bench-target`` command; returns the report (also written to DIR/report.json)."""
    import json
    import os

    errors = _sub(pkg, "solvers.errors")
    mh = _sub(pkg, "solvers.body.makehuman")
    target = _sub(pkg, "solvers.pipeline.target_build")
    body = _sub(pkg, "doasido_addon.scene.body")
    video_mod = _sub(pkg, "solvers.io.video")
    out_dir = Path(args.out)
    report_path = _COMMON["report_path"](out_dir, args.overwrite, errors)
    if args.frames < 8:
        raise errors.SolverInputError(f"--frames {args.frames}: a turnaround needs at least 8")
    shape = parse_shape(mh, errors, args.shape)
    size = parse_size(errors, args.size)  # portrait by default, like a phone: the body fills the height
    _load_bench_motion()
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    video, masks, truth = render_turnaround(pkg, out_dir, shape, int(args.frames), size, int(args.samples))
    render_s = time.perf_counter() - t0
    k = video_mod.K_from_focal(size[0], size[1], 35.0)
    cache = out_dir / ".cache"
    old = os.environ.get("XDG_CACHE_HOME")
    os.environ["XDG_CACHE_HOME"] = str(cache.resolve())
    try:
        runs = {}
        for label, height in (("height_given", truth["height_m"]), ("height_estimated", None)):
            job = target.BuildTargetJob([video], model=body.get_model(), height_m=height, focal_mm=35.0)
            for _ in job.steps():
                pass
            runs[label] = _scores(
                pkg, job.result, truth, masks, k, out_dir / f"baked_{label}.png", oracle=height is not None
            )
    finally:
        if old is None:
            os.environ.pop("XDG_CACHE_HOME", None)
        else:
            os.environ["XDG_CACHE_HOME"] = old
        shutil.rmtree(cache, ignore_errors=True)
    given, est = runs["height_given"], runs["height_estimated"]
    enhance_default = bool(inspect.signature(target.BuildTargetJob).parameters["face_enhance"].default)
    face_after = given.get("face_ssim_after", 0.0)
    enhance_raises = given.get("face_ssim_enhanced", 0.0) > given.get("face_ssim_before", 1.0)
    report: dict[str, Any] = {
        "command": "bench-target",
        "frames": int(args.frames),
        "size": f"{size[0]}x{size[1]}",
        "true_shape": dict(zip(mh.SHAPE_NAMES, [round(float(v), 4) for v in shape], strict=True)),
        "true_height_m": round(truth["height_m"], 4),
        "render_s": round(render_s, 2),
        **{kk: v for kk, v in given.items()},
        "height_err_mm_estimated": est["height_err_mm"],
        "vertex_err_mm_estimated": est["vertex_err_mm"],
        "silhouette_iou_estimated": est["silhouette_iou"],
        "runs": runs,
        "goals": {
            "height_le_10mm_given": abs(given["height_err_mm"]) <= 10.0,
            "height_le_30mm_estimated": abs(est["height_err_mm"]) <= 30.0,
            "silhouette_iou_ge_0.9": given["silhouette_iou"] >= 0.9,
            "texture_ssim_ge_0.8": given["texture_ssim"] >= 0.8,
            "texture_ssim_ge_0.85_true_pose": given.get("texture_ssim_ratio_true_pose", 0.0) >= 0.85,
            # issue #15: what the face step delivers is never worse than the plain bake's face
            "face_step_never_lowers_ssim": face_after >= given.get("face_ssim_bake", 1.0),
            # issue #5: the enhancement raises the face SSIM of the registered fusion, or it is off by default
            "face_step_raises_ssim": enhance_raises,
            "face_step_raises_ssim_or_is_off": enhance_raises or not enhance_default,
        },
        "face_enhance_default": enhance_default,
    }
    part = out_dir / ".report.part.json"
    part.write_text(json.dumps(report, indent=2) + "\n")
    os.replace(part, report_path)
    return report
