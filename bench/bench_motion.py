"""Motion-estimation benchmark on a synthetic clip with known ground truth (``batch.py bench-motion``).

A MakeHuman body is driven by a BVH (resampled to 30 fps), dressed in a vertex-colour outfit (skin,
shirt, shorts, shoes, from the dominant skinning bone), rendered with Cycles CPU over a checker floor
by a camera whose pose and focal length are known, and written as an MJPG ``clip.avi`` (the per-frame
joints used for scoring go to ``arrays.npz``, the scores to ``report.json``). The clip then
goes through the user's path: ``doasido.import_source_video`` (the true focal length) and
``doasido.estimate_motion`` (the true standing height, so the estimate's body has the ground truth's
shape). The estimate and the raw BlazePose world landmarks are scored against our FK of the BVH-driven
body on :data:`EVAL_JOINTS`.

Frames: world = Blender's (Z up, metres, floor z = 0); camera = OpenCV's (x right, y down, z forward).
``T_world_from_cam`` (true) is the render camera's ``matrix_world`` times diag(1, -1, -1, 1).

Alignment (also written into the report):
    * ``root_err_mm``: the estimate lives in its own world (floor from its feet, X along the camera's
      right); its ``T_world_from_cam`` and the true one give ``T_true_from_est = T_true_world_from_cam @
      inv(T_est_world_from_cam)``, which maps the estimated pelvis into the true world (equivalently: both
      are compared in the camera frame). Mean distance of the SMPL pelvis joint over frames.
    * ``root_err_mm_raw``: the hip-centred BlazePose world landmarks, rotated by the true camera rotation,
      placed per frame by the same linear least-squares translation the estimator starts from
      (``motion_fit.initial_translation``: the translation that best reprojects the 2D keypoints, weights
      = visibility >= 0.3); compared at the mid-hip (BlazePose's origin) with the mean of the true SMPL
      hip joints.
    * ``mpjpe_mm`` / ``mpjpe_mm_raw``: both skeletons translated so that their mid-hip (mean of the two hip
      joints) coincides with the truth's, in the true world orientation (no rotation fitted).
    * ``pa_mpjpe_mm`` / ``pa_mpjpe_mm_raw``: per frame, the best similarity transform (rotation, uniform
      scale, translation; Umeyama) of the predicted joints onto the truth.
    * ``accel_err`` / ``accel_err_raw``: mean over frames 1..F-2 and joints of |second difference of
      prediction - second difference of truth|, mid-hip-aligned joints, mm/frame².
"""

from __future__ import annotations

import contextlib
import importlib
import json
import math
import os
import runpy
import shutil
import sys
import time
from pathlib import Path

import numpy as np

#: bench/bench_common.py, taken by path (the benches load as single files).
_COMMON = runpy.run_path(str(Path(__file__).with_name("bench_common.py")))

#: The common joint set (SMPL names); BlazePose landmark indices of the same joints follow.
EVAL_JOINTS = (
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
)  # fmt: skip
BLAZEPOSE_INDEX = (11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28)
#: The keys of report.json (and of the JSON on stdout), in order.
REPORT_KEYS = (
    "command", "motion", "out_dir", "video", "frames", "fps", "size", "samples", "focal_mm",
    "actor_height_m", "joints", "alignment",
    "pa_mpjpe_mm", "mpjpe_mm", "root_err_mm", "accel_err",
    "pa_mpjpe_mm_raw", "mpjpe_mm_raw", "root_err_mm_raw", "accel_err_raw",
    "tracked_frames", "pose_fps", "fit_fps", "pose_s", "fit_s", "render_s", "goals", "machine", "commit",
)  # fmt: skip
ALIGNMENT = (
    "root_err: estimate mapped into the true world by T_true_world_from_cam @ inv(T_est_world_from_cam), "
    "SMPL pelvis vs pelvis; root_err_raw: BlazePose world landmarks rotated by the true camera, placed by "
    "the estimator's linear reprojection translation init, mid-hip vs mean of the true hip joints; "
    "mpjpe: mid-hip aligned, true world orientation; pa_mpjpe: per-frame similarity (Umeyama); "
    "accel_err: mid-hip aligned, mm/frame^2"
)
FPS = 30.0
FOCAL_MM = 35.0
_CV_TO_BLENDER_CAMERA = np.diag([1.0, -1.0, -1.0, 1.0])
#: Outfit by dominant skinning bone (SMPL joint = the bone from it to its child), linear RGB.
_SKIN = (0.80, 0.58, 0.46)
_OUTFIT = (
    ((0.10, 0.22, 0.55), ("spine1", "spine2", "spine3", "left_collar", "right_collar",
                          "left_shoulder", "right_shoulder")),
    ((0.06, 0.06, 0.08), ("pelvis", "left_hip", "right_hip")),
    ((0.02, 0.02, 0.02), ("left_ankle", "right_ankle", "left_foot", "right_foot")),
)  # fmt: skip


def _sub(pkg, name):
    return importlib.import_module(f"{pkg.__name__}.{name}")


# ------------------------------------------------------------------------------------------- metrics
def umeyama(pred, true):
    """Per-frame similarity alignment of ``pred`` onto ``true``.

    Args:
        pred: (F, J, 3) float, metres.
        true: (F, J, 3) float, metres.

    Returns:
        (F, J, 3) aligned prediction.
    """
    mp, mt = pred.mean(axis=1, keepdims=True), true.mean(axis=1, keepdims=True)
    p, t = pred - mp, true - mt
    cov = np.einsum("fji,fjk->fik", t, p)  # (F, 3, 3) true x pred
    u, s, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(u @ vt))
    fix = np.ones_like(s)
    fix[:, -1] = d
    rot = u @ (fix[:, :, None] * vt)
    var = np.sum(p**2, axis=(1, 2))
    scale = np.sum(s * fix, axis=1) / np.maximum(var, 1e-12)
    return scale[:, None, None] * np.einsum("fik,fjk->fji", rot, p) + mt


def joint_errors(pred, true, pred_root, true_root):
    """PA-MPJPE, root-aligned MPJPE, root error (mm) and acceleration error (mm/frame²).

    Args:
        pred: (F, J, 3) predicted joints, metres, true world.
        true: (F, J, 3) true joints, metres, world.
        pred_root: (F, 3) predicted root, metres, true world.
        true_root: (F, 3) true root, metres, world.
    """
    hips = [EVAL_JOINTS.index("left_hip"), EVAL_JOINTS.index("right_hip")]
    p_rel = pred - pred[:, hips].mean(axis=1, keepdims=True)
    t_rel = true - true[:, hips].mean(axis=1, keepdims=True)
    mpjpe = np.linalg.norm(p_rel - t_rel, axis=-1).mean()
    pa = np.linalg.norm(umeyama(pred, true) - true, axis=-1).mean()
    root = np.linalg.norm(pred_root - true_root, axis=-1).mean()
    acc = np.diff(p_rel, 2, axis=0) - np.diff(t_rel, 2, axis=0)
    accel = np.linalg.norm(acc, axis=-1).mean() if len(acc) else 0.0
    return 1e3 * float(pa), 1e3 * float(mpjpe), 1e3 * float(root), 1e3 * float(accel)


def raw_translation(world, keypoints, visibility, k_matrix, min_visibility=0.3):
    """Per-frame camera-frame translation of hip-centred landmarks that best reprojects the 2D keypoints.

    The linear least squares of ``motion_fit.initial_translation`` with the landmarks as the points:
    ``(q + t)_x - u (q + t)_z = 0`` and ``(q + t)_y - v (q + t)_z = 0`` per landmark, weighted by visibility.

    Args:
        world: (F, 33, 3) BlazePose world landmarks, metres, camera-aligned, hip-centred.
        keypoints: (F, 33, 2) pixels.
        visibility: (F, 33) in [0, 1].
        k_matrix: (3, 3) intrinsics.
        min_visibility: landmarks below it get weight 0.

    Returns:
        (F, 3) metres, OpenCV camera frame (NaN-free: frames without 2 landmarks get the mean).
    """
    n = world.shape[0]
    out = np.full((n, 3), np.nan)
    for i in range(n):
        w = np.where(visibility[i] >= min_visibility, visibility[i], 0.0)
        ok = w > 0
        if ok.sum() < 2:
            continue
        u = (keypoints[i, ok, 0] - k_matrix[0, 2]) / k_matrix[0, 0]
        v = (keypoints[i, ok, 1] - k_matrix[1, 2]) / k_matrix[1, 1]
        q = world[i, ok]
        one, zero = np.ones_like(u), np.zeros_like(u)
        a = np.concatenate([np.stack([one, zero, -u], 1), np.stack([zero, one, -v], 1)])
        rhs = np.concatenate([u * q[:, 2] - q[:, 0], v * q[:, 2] - q[:, 1]])
        sw = np.sqrt(np.concatenate([w[ok], w[ok]]))
        out[i] = np.linalg.lstsq(a * sw[:, None], rhs * sw, rcond=None)[0]
    bad = np.isnan(out[:, 0])
    out[bad] = np.nanmean(out, axis=0) if not bad.all() else 0.0
    return out


def _apply(t, pts):
    return pts @ t[:3, :3].T + t[:3, 3]


# ------------------------------------------------------------------------------------------- scene
def dress(mesh, weights, names):
    """Give a body mesh a vertex-colour outfit and a material that shows it.

    Args:
        mesh: the body mesh object (one material).
        weights: (V, 24) skinning weights (sparse or dense).
        names: the 24 joint names.
    """
    from_joint = np.asarray(weights.argmax(axis=1)).ravel()
    colour = np.tile(np.array([*_SKIN, 1.0]), (len(from_joint), 1))
    for rgb, bones in _OUTFIT:
        sel = np.isin(from_joint, [names.index(b) for b in bones])
        colour[sel, :3] = rgb
    me = mesh.data
    attr = me.color_attributes.new("doasido outfit", "FLOAT_COLOR", "POINT")
    attr.data.foreach_set("color", colour.astype(np.float32).ravel())
    mat = me.materials[0]
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    bsdf = nodes.get("Principled BSDF")
    node = nodes.new("ShaderNodeAttribute")
    node.attribute_name = attr.name
    links.new(node.outputs["Color"], bsdf.inputs["Base Color"])
    bsdf.inputs["Roughness"].default_value = 0.7


def _floor(scene, centre, size):
    import bpy

    s = float(size)
    cx, cy = float(centre[0]), float(centre[1])
    me = bpy.data.meshes.new("bench floor")
    me.from_pydata(
        [(cx - s, cy - s, 0.0), (cx + s, cy - s, 0.0), (cx + s, cy + s, 0.0), (cx - s, cy + s, 0.0)],
        [],
        [(0, 1, 2, 3)],
    )
    ob = bpy.data.objects.new("bench floor", me)
    scene.collection.objects.link(ob)
    mat = bpy.data.materials.new("bench floor")
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    bsdf = nodes.get("Principled BSDF")
    coord = nodes.new("ShaderNodeTexCoord")
    checker = nodes.new("ShaderNodeTexChecker")
    checker.inputs["Color1"].default_value = (0.42, 0.42, 0.43, 1.0)
    checker.inputs["Color2"].default_value = (0.28, 0.28, 0.29, 1.0)
    links.new(coord.outputs["Object"], checker.inputs["Vector"])
    checker.inputs["Scale"].default_value = 2.0  # object coordinates are metres: 0.5 m squares
    links.new(checker.outputs["Color"], bsdf.inputs["Base Color"])
    bsdf.inputs["Roughness"].default_value = 0.9
    me.materials.append(mat)


def place_camera(points, size, focal_mm, view, *, height_m=1.4, margin=0.08):
    """A camera pose that looks along ``view`` (horizontal) and sees every point.

    Args:
        points: (P, 3) world points to keep in view, metres.
        size: (width, height) pixels.
        focal_mm: focal length, 36 mm on the long side.
        view: (3,) horizontal viewing direction, camera towards the scene.
        height_m: camera height above the floor.
        margin: fraction of the image kept free on each side.

    Returns:
        (4, 4) T_world_from_cam, OpenCV camera axes (the nearest distance that fits, up to 60 m).
    """
    w, h = size
    f = focal_mm / 36.0 * max(w, h)
    target = (points.min(axis=0) + points.max(axis=0)) / 2.0
    view = np.asarray(view, dtype=np.float64) / np.linalg.norm(view)
    t = np.eye(4)
    for dist in np.geomspace(1.5, 60.0, 200):
        pos = target - view * dist
        pos[2] = height_m
        z = (target - pos) / np.linalg.norm(target - pos)
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        r = np.stack([x, np.cross(z, x), z], axis=1)  # world_from_cam
        t[:3, :3], t[:3, 3] = r, pos
        q = (points - pos) @ r
        if np.any(q[:, 2] < 0.3):
            continue
        u = f * q[:, 0] / q[:, 2] + w / 2.0
        v = f * q[:, 1] / q[:, 2] + h / 2.0
        if min(u.min(), w - u.max()) >= margin * w and min(v.min(), h - v.max()) >= margin * h:
            break
    return t


def _camera(scene, t_world_from_cam, size, focal_mm, settings):
    import bpy
    from mathutils import Matrix

    data = bpy.data.cameras.new("bench camera")
    s = settings(size[0], size[1], focal_mm)
    data.lens_unit = "MILLIMETERS"
    data.lens, data.sensor_width, data.sensor_height, data.sensor_fit = (
        s.lens, s.sensor_width, s.sensor_height, s.sensor_fit,
    )  # fmt: skip
    data.shift_x = data.shift_y = 0.0
    data.clip_start, data.clip_end = 0.05, 200.0
    cam = bpy.data.objects.new("bench camera", data)
    cam.matrix_world = Matrix((t_world_from_cam @ _CV_TO_BLENDER_CAMERA).tolist())
    scene.collection.objects.link(cam)
    scene.camera = cam
    return cam


def _lights(scene):
    import bpy

    sun_data = bpy.data.lights.new("bench key", "SUN")
    sun_data.energy = 3.0
    sun_data.angle = math.radians(5.0)
    sun = bpy.data.objects.new("bench key", sun_data)
    sun.rotation_euler = (math.radians(50.0), 0.0, math.radians(-35.0))
    scene.collection.objects.link(sun)
    if scene.world is None:
        scene.world = bpy.data.worlds.new("bench world")
    bg = scene.world.node_tree.nodes.get("Background") if scene.world.node_tree else None
    if bg is not None:
        bg.inputs["Color"].default_value = (0.55, 0.6, 0.68, 1.0)
        bg.inputs["Strength"].default_value = 0.9


@contextlib.contextmanager
def _stdout_to_stderr():
    """Send file descriptor 1 (C code's stdout included) to stderr for the duration."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def render_clip(scene, out_dir, n_frames, size, samples, *, background=None, masks=None):
    """Render frames 1..N with Cycles CPU, encode ``out_dir/clip.avi`` (MJPG, q 95) at 30 fps.

    Args:
        scene: the scene (its camera renders).
        out_dir: folder for the clip (frames go to a temporary subfolder, removed after).
        n_frames: frames 1..N.
        size: (width, height) pixels.
        samples: Cycles samples per pixel.
        background: (3,) BGR 0-255: render with a transparent film and composite over this colour.
        masks: a list that receives each frame's (H, W) bool alpha > 0.5 mask (with ``background``).

    Returns:
        (video path, seconds spent rendering, frames written).
    """
    import bpy
    import cv2

    r = scene.render
    r.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = int(samples)
    scene.cycles.use_denoising = False
    scene.cycles.seed = 0
    r.resolution_x, r.resolution_y = size
    r.resolution_percentage = 100
    r.fps, r.fps_base = int(FPS), 1.0
    scene.frame_start, scene.frame_end = 1, n_frames
    scene.view_settings.view_transform = "Standard"
    tmp = out_dir / ".frames"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    r.image_settings.media_type = "IMAGE"
    r.image_settings.file_format = "PNG"
    scene.render.film_transparent = background is not None
    r.image_settings.color_mode = "RGB" if background is None else "RGBA"
    r.filepath = str(tmp / "f_")
    r.use_file_extension = True
    t0 = time.perf_counter()
    with _stdout_to_stderr():  # Cycles' per-frame log lines would break the JSON on stdout
        bpy.ops.render.render(animation=True)
    render_s = time.perf_counter() - t0
    files = sorted(tmp.glob("f_*.png"))
    video = out_dir / "clip.avi"
    part = out_dir / ".clip.part.avi"
    writer = cv2.VideoWriter(str(part), cv2.VideoWriter_fourcc(*"MJPG"), FPS, tuple(size))
    writer.set(cv2.VIDEOWRITER_PROP_QUALITY, 95)
    for f in files:
        if background is None:
            writer.write(cv2.imread(str(f), cv2.IMREAD_COLOR))
            continue
        rgba = cv2.imread(str(f), cv2.IMREAD_UNCHANGED).astype(np.float32)
        a = rgba[..., 3:4] / 255.0
        frame = rgba[..., :3] * a + np.asarray(background, np.float32) * (1.0 - a)
        writer.write(np.clip(frame + 0.5, 0, 255).astype(np.uint8))
        if masks is not None:
            masks.append(a[..., 0] > 0.5)
    writer.release()
    os.replace(part, video)
    shutil.rmtree(tmp, ignore_errors=True)
    return video, render_s, len(files)


def _machine():
    import bpy
    import onnxruntime

    return _COMMON["machine_info"](
        numpy=np.__version__, onnxruntime=onnxruntime.__version__, blender=bpy.app.version_string
    )


def _commit():
    """The checkout's ``git describe --always --dirty``, or None outside a git checkout."""
    import subprocess

    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0 or not out.stdout.strip():
        return None
    return out.stdout.strip()


# ------------------------------------------------------------------------------------------- command
def run(pkg, args, resolution):
    """The ``bench-motion`` command (see the module docstring); returns the report dict.

    Raises:
        DoAsIDoError subclasses: bad input (before anything is written), or a failed import/estimate.
    """
    import bpy

    errors = _sub(pkg, "solvers.errors")
    body = _sub(pkg, "doasido_addon.body")
    mocap = _sub(pkg, "doasido_addon.mocap")
    motion_mod = _sub(pkg, "doasido_addon.motion")
    video_mod = _sub(pkg, "solvers.video")
    kin = _sub(pkg, "solvers.kinematics")
    skel = _sub(pkg, "solvers.skeleton")
    pose_models = _sub(pkg, "solvers.pose_models")

    path = Path(args.motion)
    if not path.is_file():
        raise errors.SolverInputError(f"BVH file {path} does not exist")
    if path.suffix.lower() != ".bvh":
        raise errors.SolverInputError(f"{path}: the motion must be a .bvh file")
    if args.frames < 3:
        raise errors.SolverInputError(f"--frames {args.frames}: need at least 3")
    if not 1 <= args.samples <= 4096:
        raise errors.SolverInputError(f"--samples {args.samples}: need 1 … 4096")
    size = resolution
    out_dir = Path(args.out)
    report_path = out_dir / "report.json"
    if out_dir.exists() and not out_dir.is_dir():
        raise errors.OutputError(f"{out_dir} is a file: --out takes a folder")
    for existing in (report_path, out_dir / "clip.avi"):
        if existing.exists() and not args.overwrite:
            raise errors.OutputError(f"{existing} exists: pass --overwrite to replace it")
    pose_models.model_path("pose_detection")
    pose_models.model_path("pose_landmark_full")

    # Ground truth: the BVH on a default-shape body, resampled to 30 fps (parsed before the scene changes).
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    scene = bpy.context.scene
    model = body.get_model()
    shape = model.shape_default.copy()
    done = mocap.import_bvh(bpy.context, path, fps=FPS, shape=shape, name="Truth")
    n = min(int(args.frames), done.frames)
    if n < 3:
        raise errors.SolverInputError(f"{path} has {done.frames} frames at 30 fps: need at least 3")
    arm = done.armature
    rest = model.rest(shape)
    mot = done.retarget.motion
    fk = kin.forward_kinematics(skel.PARENTS, rest.joints, mot.pose[:n], mot.trans[:n])
    t_world_from_body = np.array(arm.matrix_world)
    true_world = _apply(t_world_from_body, fk.joints)  # (N, 24, 3)
    dress(arm.doasido.mesh, model.weights, skel.JOINT_NAMES)

    # Stage and known camera.
    head = true_world[:, skel.JOINT_NAMES.index("head")] + [0.0, 0.0, 0.18]
    corners = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)]) * 0.15
    view_pts = np.concatenate([(true_world[:, :, None] + corners).reshape(-1, 3), head])
    view_pts[:, 2] = np.maximum(view_pts[:, 2], 0.0)
    # Oblique view: 45 degrees between facing the walk and its side; a motion in place is seen from -Y.
    pelvis = true_world[:, 0, :2]
    travel = pelvis[-1] - pelvis[0]
    if np.linalg.norm(travel) > 0.5:
        d = np.array([*travel, 0.0]) / np.linalg.norm(travel)
        view = -d + np.array([-d[1], d[0], 0.0])
    else:
        view = np.array([0.0, 1.0, 0.0])
    t_world_from_cam = place_camera(view_pts, size, FOCAL_MM, view)
    _floor(scene, view_pts.mean(axis=0), 30.0)
    _camera(scene, t_world_from_cam, size, FOCAL_MM, video_mod.blender_camera_settings)
    _lights(scene)
    out_dir.mkdir(parents=True, exist_ok=True)
    video, render_s, rendered = render_clip(scene, out_dir, n, size, args.samples)
    if rendered != n:
        raise errors.OutputError(f"Cycles wrote {rendered} of {n} frames into {out_dir}")

    # The user's path, with the footage and pose caches inside out_dir (no stale cache hit on re-runs).
    cache = out_dir / ".cache"
    shutil.rmtree(cache, ignore_errors=True)
    old_cache = os.environ.get("XDG_CACHE_HOME")
    os.environ["XDG_CACHE_HOME"] = str(cache.resolve())
    captured = {}
    apply_estimate = motion_mod.apply_estimate

    def capture(context, job):
        captured["job"] = job
        return apply_estimate(context, job)

    motion_mod.apply_estimate = capture
    height = float(rest.standing_height)
    try:
        with _stdout_to_stderr():  # the operators' reports go to the log, not into the JSON
            res = bpy.ops.doasido.import_source_video(filepath=str(video.resolve()), focal_length=FOCAL_MM)
            if res != {"FINISHED"}:
                raise errors.FootageError(f"Import Source Video failed on {video} (see the log)")
            res = bpy.ops.doasido.estimate_motion(height=height, model="full")
            if res != {"FINISHED"} or "job" not in captured:
                raise errors.TrackingError(f"Estimate Motion failed on {video} (see the log)")
    finally:
        motion_mod.apply_estimate = apply_estimate
        if old_cache is None:
            os.environ.pop("XDG_CACHE_HOME", None)
        else:
            os.environ["XDG_CACHE_HOME"] = old_cache
        shutil.rmtree(cache, ignore_errors=True)
    job = captured["job"]
    track, est = job.result

    # Scoring.
    sel = [skel.JOINT_NAMES.index(j) for j in EVAL_JOINTS]
    hips = [skel.JOINT_NAMES.index("left_hip"), skel.JOINT_NAMES.index("right_hip")]
    rest_est = model.rest(job.shape)
    fk_est = kin.forward_kinematics(skel.PARENTS, rest_est.joints, est.pose, est.trans)
    t_true_from_est = t_world_from_cam @ np.linalg.inv(est.T_world_from_cam)
    est_world = _apply(t_true_from_est @ est.T_world_from_fit, fk_est.joints)
    errs = joint_errors(est_world[:, sel], true_world[:, sel], est_world[:, 0], true_world[:, 0])

    k = video_mod.K_from_focal(size[0], size[1], FOCAL_MM)
    t_cam = raw_translation(track.world, track.keypoints_2d, track.visibility, k)
    raw_world = _apply(t_world_from_cam, track.world + t_cam[:, None])
    raw_j = raw_world[:, list(BLAZEPOSE_INDEX)]
    errs_raw = joint_errors(
        raw_j, true_world[:, sel], raw_j[:, [6, 7]].mean(axis=1), true_world[:, hips].mean(axis=1)
    )
    pose_s, fit_s = job.timings["pose_s"], job.timings["fit_s"]
    report = {
        "command": "bench-motion",
        "motion": str(path.resolve()),
        "out_dir": str(out_dir.resolve()),
        "video": str(video.resolve()),
        "frames": n,
        "fps": FPS,
        "size": f"{size[0]}x{size[1]}",
        "samples": int(args.samples),
        "focal_mm": FOCAL_MM,
        "actor_height_m": round(height, 4),
        "joints": list(EVAL_JOINTS),
        "alignment": ALIGNMENT,
        "pa_mpjpe_mm": round(errs[0], 2),
        "mpjpe_mm": round(errs[1], 2),
        "root_err_mm": round(errs[2], 2),
        "accel_err": round(errs[3], 3),
        "pa_mpjpe_mm_raw": round(errs_raw[0], 2),
        "mpjpe_mm_raw": round(errs_raw[1], 2),
        "root_err_mm_raw": round(errs_raw[2], 2),
        "accel_err_raw": round(errs_raw[3], 3),
        "tracked_frames": int(np.sum(~track.lost)),
        "pose_fps": round(n / pose_s, 3),
        "fit_fps": round(n / fit_s, 3),
        "pose_s": round(pose_s, 3),
        "fit_s": round(fit_s, 3),
        "render_s": round(render_s, 2),
        "goals": {
            "pa_mpjpe_le_40mm": bool(errs[0] <= 40.0),
            "pa_mpjpe_30pct_below_raw": bool(errs[0] <= 0.7 * errs_raw[0]),
            "fit_ge_200fps": bool(n / fit_s >= 200.0),
            "pose_ge_30fps": bool(n / pose_s >= 30.0),
        },
        "machine": _machine(),
        "commit": _commit(),
    }
    np.savez_compressed(
        out_dir / "arrays.npz",
        true_joints_world=true_world,
        est_joints_world=est_world,
        raw_landmarks_world=raw_world,
        keypoints_2d=track.keypoints_2d,
        visibility=track.visibility,
        world_landmarks=track.world,
        lost=track.lost,
        fps=FPS,
        T_world_from_cam=t_world_from_cam,
        T_est_world_from_cam=est.T_world_from_cam,
        k_matrix=k,
    )
    part = out_dir / ".report.part.json"
    part.write_text(json.dumps(report, indent=2) + "\n")
    os.replace(part, report_path)
    return report
