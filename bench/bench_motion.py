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

Camera: ``--azimuth`` degrees around the actor from the direction it faces, towards its right seen from
above (0 = in front, looking at its face; 45 = front-right, the default; 90 = its right side; 180 =
behind). Facing: the body's forward axis from the true hips and shoulders over the clip
(:func:`facing_direction`).

Render cache: ``clip.json`` beside ``clip.avi`` holds the digest of everything the pixels depend on
(:func:`render_key`); a later run with the same key reuses the clip (``render_reused``, ``render_s`` 0).

Scores and their alignment: ``bench/bench_motion_scores.py``. ``arrays.npz`` holds what its
:func:`rescore` needs to re-run the estimator and score it without Blender.
"""

from __future__ import annotations

import ast
import contextlib
import importlib
import importlib.util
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
#: bench/bench_motion_scores.py: the scores and the offline re-run (:func:`rescore`).
_SCORES = runpy.run_path(str(Path(__file__).with_name("bench_motion_scores.py")))
EVAL_JOINTS, BLAZEPOSE_INDEX, SCORE_KEYS, OCCLUDED_BELOW, RESCORE_ARRAYS = (
    _SCORES[k] for k in ("EVAL_JOINTS", "BLAZEPOSE_INDEX", "SCORE_KEYS", "OCCLUDED_BELOW", "RESCORE_ARRAYS")
)
umeyama, joint_errors, visibility_split, scores, rounded_scores = (
    _SCORES[k] for k in ("umeyama", "joint_errors", "visibility_split", "scores", "rounded_scores")
)
raw_translation, raw_world, estimate_world, rescore = (
    _SCORES[k] for k in ("raw_translation", "raw_world", "estimate_world", "rescore")
)

#: The keys of report.json (and of the JSON on stdout), in order.
REPORT_KEYS = (
    "command", "motion", "out_dir", "video", "frames", "fps", "size", "samples", "focal_mm", "azimuth_deg",
    "pose_model", "actor_height_m", "joints", "alignment",
    "pa_mpjpe_mm", "mpjpe_mm", "root_err_mm", "accel_err", "pa_mpjpe_mm_occluded", "pa_mpjpe_mm_visible",
    "pa_mpjpe_mm_raw", "mpjpe_mm_raw", "root_err_mm_raw", "accel_err_raw",
    "pa_mpjpe_mm_occluded_raw", "pa_mpjpe_mm_visible_raw", "occluded_fraction",
    "tracked_frames", "pose_fps", "fit_fps", "pose_s", "fit_s", "render_s", "render_reused", "goals",
    "machine", "commit",
)  # fmt: skip
#: Azimuth limits, degrees.
AZIMUTH_RANGE = (-360.0, 360.0)
ALIGNMENT = (
    "root_err: estimate mapped into the true world by T_true_world_from_cam @ inv(T_est_world_from_cam), "
    "SMPL pelvis vs pelvis; root_err_raw: BlazePose world landmarks rotated by the true camera, placed by "
    "the estimator's linear reprojection translation init, mid-hip vs mean of the true hip joints; "
    "mpjpe: mid-hip aligned, true world orientation; pa_mpjpe: per-frame similarity (Umeyama); "
    "accel_err: mid-hip aligned, mm/frame^2; pa_mpjpe_occluded / _visible: the pa_mpjpe per-joint errors "
    "split by BlazePose visibility < 0.5 / >= 0.5 of that joint in that frame"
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


def facing_direction(true_world, joint_names):
    """The horizontal direction the actor's body faces, over the clip.

    The body's forward axis ``left x up``, where ``left`` is the horizontal part of the right-to-left hip
    and shoulder joint vectors summed over all frames (a walk's travel is not used: cmu_131_01 drifts
    0.6 m at 47° from where the body faces).

    Args:
        true_world: (F, 24, 3) true SMPL joints, metres, world Z up.
        joint_names: the 24 SMPL joint names.

    Returns:
        (3,) unit vector, z = 0 (world -Y, the rest facing, when the hips and shoulders give none).
    """
    left = sum(
        true_world[:, joint_names.index(f"left_{j}")] - true_world[:, joint_names.index(f"right_{j}")]
        for j in ("hip", "shoulder")
    ).sum(axis=0)
    left = np.array([left[0], left[1], 0.0])
    norm = np.linalg.norm(left)
    if norm < 1e-6:
        return np.array([0.0, -1.0, 0.0])
    return np.array([left[1], -left[0], 0.0]) / norm


def view_direction(facing, azimuth_deg):
    """The camera's horizontal viewing direction for a camera ``azimuth_deg`` around the actor.

    The camera stands in the direction ``cos(a) facing + sin(a) right`` from the actor (right = facing
    turned -90° about Z), looking back at it: 0 looks at the face, 45 from the front-right, 90 at the
    right side, 180 at the back. cos and sin are rounded to 12 decimals and the vector is divided by
    the larger of the two, so that 45° gives exactly ``-facing + left``, and 90° exactly ``left``.

    Args:
        facing: (3,) horizontal unit vector (:func:`facing_direction`).
        azimuth_deg: degrees, towards the actor's right seen from above.

    Returns:
        (3,) horizontal viewing direction, camera towards the actor (not unit length).
    """
    a = math.radians(float(azimuth_deg))
    c, s = round(math.cos(a), 12) + 0.0, round(math.sin(a), 12) + 0.0
    m = max(abs(c), abs(s))
    left = np.array([-facing[1], facing[0], 0.0])
    return -facing * (c / m) + left * (s / m)


def view_points(true_world, joint_names):
    """The world points the camera keeps in view: every joint's 0.3 m cube and the head's top.

    Args:
        true_world: (F, 24, 3) true SMPL joints, metres, world Z up.
        joint_names: the 24 SMPL joint names.

    Returns:
        (P, 3) metres, world, clamped to z >= 0.
    """
    head = true_world[:, joint_names.index("head")] + [0.0, 0.0, 0.18]
    corners = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)]) * 0.15
    pts = np.concatenate([(true_world[:, :, None] + corners).reshape(-1, 3), head])
    pts[:, 2] = np.maximum(pts[:, 2], 0.0)
    return pts


def stage(scene, mesh, model, true_world, joint_names, size, azimuth_deg, camera_settings):
    """Dress the body, place the known camera, add floor, camera and lights.

    Args:
        scene: the scene holding the BVH-driven body.
        mesh: the body's mesh object.
        model: the MakeHuman body model (skinning weights for the outfit).
        true_world: (F, 24, 3) true SMPL joints, metres, world Z up.
        joint_names: the 24 SMPL joint names.
        size: (width, height) pixels.
        azimuth_deg: camera azimuth (:func:`view_direction`).
        camera_settings: ``solvers.io.video.blender_camera_settings``.

    Returns:
        (4, 4) T_world_from_cam, OpenCV camera axes.
    """
    dress(mesh, model.weights, joint_names)
    pts = view_points(true_world, joint_names)
    view = view_direction(facing_direction(true_world, joint_names), azimuth_deg)
    t_world_from_cam = place_camera(pts, size, FOCAL_MM, view)
    _floor(scene, pts.mean(axis=0), 30.0)
    _camera(scene, t_world_from_cam, size, FOCAL_MM, camera_settings)
    _lights(scene)
    return t_world_from_cam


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


#: The functions and constants of this file that the rendered pixels depend on (:func:`render_code_digest`).
RENDER_CODE = (
    "FPS", "FOCAL_MM", "_CV_TO_BLENDER_CAMERA", "_SKIN", "_OUTFIT", "_apply", "ground_truth", "dress",
    "_floor", "facing_direction", "view_direction", "view_points", "place_camera", "stage", "_camera",
    "_lights", "render_clip",
)  # fmt: skip
#: Beside clip.avi: the key of the render that wrote it (:func:`render_key`).
CLIP_KEY_FILE = "clip.json"


def render_code_digest(cache_key):
    """Digest of the code of :data:`RENDER_CODE` in this file.

    Each definition is hashed as its syntax tree without docstrings (``ast.dump``), so edits elsewhere
    in the file, comments, docstrings and formatting keep the key.

    Args:
        cache_key: the ``solvers.io.cache_key`` module.
    """
    found = {}
    for node in ast.parse(Path(__file__).read_text(encoding="utf-8")).body:
        if isinstance(node, ast.FunctionDef | ast.ClassDef):
            names = [node.name]
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                node.body = body[1:] or [ast.Pass()]  # the docstring
        elif isinstance(node, ast.Assign):
            names = [t.id for t in node.targets if isinstance(t, ast.Name)]
        else:
            continue
        for name in set(names) & set(RENDER_CODE):
            found[name] = ast.dump(node)
    return cache_key.stable_digest("bench-motion render code", [(n, found.get(n)) for n in RENDER_CODE])


def render_key(cache_key, motion, frames, size, samples, azimuth_deg, t_world_from_cam, true_world, blender):
    """The key of a rendered clip: equal keys, equal pixels.

    Args:
        cache_key: the ``solvers.io.cache_key`` module.
        motion: the BVH file (hashed by content).
        frames: frames rendered.
        size: (width, height) pixels.
        samples: Cycles samples per pixel.
        azimuth_deg: camera azimuth, degrees (quantised to 0.001°: no float enters the key).
        t_world_from_cam: (4, 4) the camera placed (quantised to 1 µm / 1e-6; it covers the body model
            and the BVH import, which move the joints the camera frames).
        true_world: (F, 24, 3) the true joints, metres (quantised to 0.01 mm).
        blender: Blender's version string (Cycles).

    Returns:
        (SHA-256 hex, the parts as a JSON-ready dict).
    """
    parts = {
        "motion_sha256": cache_key.file_digest(motion),
        "frames": int(frames),
        "size": [int(size[0]), int(size[1])],
        "samples": int(samples),
        "azimuth_mdeg": int(cache_key.quantised(azimuth_deg, 1e-3)),
        "render_code": render_code_digest(cache_key),
        "blender": str(blender),
    }
    key = cache_key.stable_digest(
        "bench-motion clip",
        parts,
        cache_key.quantised(t_world_from_cam, 1e-6),
        cache_key.quantised(true_world, 1e-5),
    )
    return key, parts


def reusable_clip(out_dir, key, n_frames, size):
    """True when ``out_dir/clip.avi`` was written by a render with ``key`` and holds its frames.

    Args:
        out_dir: the bench's output folder.
        key: :func:`render_key`'s digest.
        n_frames: frames expected.
        size: (width, height) expected.
    """
    import cv2

    video, meta = out_dir / "clip.avi", out_dir / CLIP_KEY_FILE
    if not (video.is_file() and meta.is_file()):
        return False
    try:
        if json.loads(meta.read_text()).get("key") != key:
            return False
    except (OSError, ValueError, AttributeError):
        return False
    cap = cv2.VideoCapture(str(video))
    try:
        got = (
            int(cap.get(cv2.CAP_PROP_FRAME_COUNT)),
            int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
            int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
        )
    finally:
        cap.release()
    return got == (n_frames, size[0], size[1])


def _write_json(path, data):
    part = path.with_name(f".{path.name}.part")
    part.write_text(json.dumps(data, indent=2) + "\n")
    os.replace(part, path)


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
def ground_truth(body, mocap, kin, skel, path, frames):
    """The BVH on a default-shape body in a new empty scene, resampled to 30 fps, and its FK.

    Args:
        body: the ``doasido_addon.scene.body`` module.
        mocap: the ``doasido_addon.scene.mocap`` module.
        kin: the ``solvers.body.kinematics`` module.
        skel: the ``solvers.body.skeleton`` module.
        path: the .bvh file.
        frames: frames wanted (the clip may have fewer).

    Returns:
        (model, BvhImport, rest body of the default shape, (F, 24, 3) true joints, metres, world).
    """
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    model = body.get_model()
    shape = model.shape_default.copy()
    done = mocap.import_bvh(bpy.context, path, fps=FPS, shape=shape, name="Truth")
    n = min(int(frames), done.frames)
    rest = model.rest(shape)
    mot = done.retarget.motion
    fk = kin.forward_kinematics(skel.PARENTS, rest.joints, mot.pose[:n], mot.trans[:n])
    return model, done, rest, _apply(np.array(done.armature.matrix_world), fk.joints)


def run(pkg, args, resolution):
    """The ``bench-motion`` command (see the module docstring); returns the report dict.

    Raises:
        DoAsIDoError subclasses: bad input (before anything is written), or a failed import/estimate.
    """
    import bpy

    errors = _sub(pkg, "solvers.errors")
    body = _sub(pkg, "doasido_addon.scene.body")
    mocap = _sub(pkg, "doasido_addon.scene.mocap")
    motion_mod = _sub(pkg, "doasido_addon.scene.motion")
    video_mod = _sub(pkg, "solvers.io.video")
    kin = _sub(pkg, "solvers.body.kinematics")
    skel = _sub(pkg, "solvers.body.skeleton")
    pose_models = _sub(pkg, "solvers.source.pose_models")
    cache_key = _sub(pkg, "solvers.io.cache_key")

    path = _COMMON["bvh_path"](args.motion, errors)
    if args.frames < 3:
        raise errors.SolverInputError(f"--frames {args.frames}: need at least 3")
    if not 1 <= args.samples <= 4096:
        raise errors.SolverInputError(f"--samples {args.samples}: need 1 … 4096")
    azimuth = float(args.azimuth)
    lo, hi = AZIMUTH_RANGE
    if not (math.isfinite(azimuth) and lo <= azimuth <= hi):
        raise errors.SolverInputError(
            f"--azimuth {azimuth:g}: need {lo:g} … {hi:g} degrees around the actor from its front, towards "
            "its right (0 in front, 45 front-right, 90 right side, 180 behind)"
        )
    size = resolution
    out_dir = Path(args.out)
    report_path = _COMMON["report_path"](out_dir, args.overwrite, errors)
    clip = out_dir / "clip.avi"
    if clip.exists() and not args.overwrite and not (out_dir / CLIP_KEY_FILE).is_file():
        raise errors.OutputError(f"{clip} exists: pass --overwrite to replace it")
    pose_models.model_path("pose_detection")
    pose_models.model_path(f"pose_landmark_{args.model.split('_')[0]}")

    # Ground truth: the BVH on a default-shape body, resampled to 30 fps (parsed before the scene changes).
    model, done, rest, true_world = ground_truth(body, mocap, kin, skel, path, args.frames)
    n = len(true_world)
    if n < 3:
        raise errors.SolverInputError(f"{path} has {done.frames} frames at 30 fps: need at least 3")
    scene = bpy.context.scene
    names = list(skel.JOINT_NAMES)
    t_world_from_cam = stage(
        scene, done.armature.doasido.mesh, model, true_world, names, size, azimuth,
        video_mod.blender_camera_settings,
    )  # fmt: skip
    key, key_parts = render_key(
        cache_key, path, n, size, args.samples, azimuth, t_world_from_cam, true_world, bpy.app.version_string
    )
    reused = reusable_clip(out_dir, key, n, size)
    if clip.exists() and not reused and not args.overwrite:
        raise errors.OutputError(f"{clip} exists from another render: pass --overwrite to replace it")
    out_dir.mkdir(parents=True, exist_ok=True)
    if reused:
        video, render_s = clip, 0.0
    else:
        (out_dir / CLIP_KEY_FILE).unlink(missing_ok=True)  # no stale key beside a clip being replaced
        video, render_s, rendered = render_clip(scene, out_dir, n, size, args.samples)
        if rendered != n:
            raise errors.OutputError(f"Cycles wrote {rendered} of {n} frames into {out_dir}")
        _write_json(out_dir / CLIP_KEY_FILE, {"key": key, **key_parts, "render_s": round(render_s, 2)})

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
            res = bpy.ops.doasido.estimate_motion(height=height, model=args.model)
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
    rest_est = model.rest(job.shape)
    est_world = estimate_world(kin, skel.PARENTS, rest_est.joints, est, t_world_from_cam)
    k = video_mod.K_from_focal(size[0], size[1], FOCAL_MM)
    raw = raw_world(track.world, track.keypoints_2d, track.visibility, k, t_world_from_cam)
    values = scores(true_world, est_world, raw, track.visibility, names)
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
        "azimuth_deg": azimuth,
        "pose_model": args.model,
        "actor_height_m": round(height, 4),
        "joints": list(EVAL_JOINTS),
        "alignment": ALIGNMENT,
        **rounded_scores(values),
        "tracked_frames": int(np.sum(~track.lost)),
        "pose_fps": round(n / pose_s, 3),
        "fit_fps": round(n / fit_s, 3),
        "pose_s": round(pose_s, 3),
        "fit_s": round(fit_s, 3),
        "render_s": round(render_s, 2),
        "render_reused": reused,
        "goals": {
            "pa_mpjpe_le_40mm": bool(values["pa_mpjpe_mm"] <= 40.0),
            "pa_mpjpe_30pct_below_raw": bool(values["pa_mpjpe_mm"] <= 0.7 * values["pa_mpjpe_mm_raw"]),
            "fit_ge_200fps": bool(n / fit_s >= 200.0),
            "pose_ge_30fps": bool(n / pose_s >= 30.0),
            # issue #13: <= 45 mm at 45 degrees, <= 50 mm elsewhere; <= 0.8 x raw; hidden joints <= 1.2 x the
            # visible ones; root error <= 0.7 x raw
            "pa_mpjpe_le_issue13": bool(values["pa_mpjpe_mm"] <= (45.0 if azimuth == 45.0 else 50.0)),
            "pa_mpjpe_le_0.8_raw": bool(values["pa_mpjpe_mm"] <= 0.8 * values["pa_mpjpe_mm_raw"]),
            "occluded_le_1.2_visible": None
            if values["pa_mpjpe_mm_occluded"] is None
            else bool(values["pa_mpjpe_mm_occluded"] <= 1.2 * values["pa_mpjpe_mm_visible"]),
            "root_err_le_0.7_raw": bool(values["root_err_mm"] <= 0.7 * values["root_err_mm_raw"]),
        },
        "machine": _machine(),
        "commit": _commit(),
    }
    report = {key: report[key] for key in REPORT_KEYS}
    footage = job.footage
    np.savez_compressed(
        out_dir / "arrays.npz",
        true_joints_world=true_world,
        est_joints_world=est_world,
        raw_landmarks_world=raw,
        keypoints_2d=track.keypoints_2d,
        visibility=track.visibility,
        world_landmarks=track.world,
        lost=track.lost,
        fps=FPS,
        T_world_from_cam=t_world_from_cam,
        T_est_world_from_cam=est.T_world_from_cam,
        k_matrix=k,
        # What the operator passed to estimate_motion, for rescore().
        est_k_matrix=video_mod.K_from_focal(footage.width, footage.height, footage.focal_mm),
        est_fps=float(footage.fps),
        est_shape=np.asarray(job.shape, dtype=np.float64),
        true_shape=np.asarray(model.shape_default, dtype=np.float64),
        actor_height_m=height,
        azimuth_deg=azimuth,
        est_pose=est.pose,
        est_trans=est.trans,
        T_est_world_from_fit=est.T_world_from_fit,
    )
    _write_json(report_path, report)
    return report
