"""Still renders of bodies: a floor, a camera that frames them, a key light, Cycles CPU.

World space: Z up, metres. Bodies face world −Y, so the camera looks at them from −Y.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import bpy
import numpy as np
from mathutils import Vector

from ...solvers.errors import OutputError
from ...solvers.io import atomic


def world_bounds(objects, depsgraph=None):
    """Axis-aligned world bounds of evaluated (deformed) objects: ((3,) min, (3,) max), metres."""
    depsgraph = depsgraph or bpy.context.evaluated_depsgraph_get()
    pts = []
    for ob in objects:
        ev = ob.evaluated_get(depsgraph)
        mw = np.array(ev.matrix_world, dtype=np.float64)
        corners = np.array([list(c) for c in ev.bound_box], dtype=np.float64)
        pts.append(corners @ mw[:3, :3].T + mw[:3, 3])
    allp = np.concatenate(pts)
    return allp.min(axis=0), allp.max(axis=0)


def setup_stage(scene, objects, *, resolution=(640, 480), samples=32, lens_mm=50.0, margin=1.15):
    """Add a floor, a framing camera and lights for ``objects``; set Cycles CPU render settings.

    Args:
        scene: the scene to render.
        objects: mesh objects to frame.
        resolution: (width, height) in pixels.
        samples: Cycles samples per pixel.
        lens_mm: camera focal length (36 mm sensor width).
        margin: how much wider than the objects the view is.

    Returns:
        the camera object.
    """
    lo, hi = world_bounds(objects)
    centre = (lo + hi) / 2.0
    size = hi - lo
    coll = scene.collection
    floor_me = bpy.data.meshes.new("doasido floor")
    s = float(max(size[0], size[1], 2.0)) * 3.0
    floor_me.from_pydata([(-s, -s, 0.0), (s, -s, 0.0), (s, s, 0.0), (-s, s, 0.0)], [], [(0, 1, 2, 3)])
    floor = bpy.data.objects.new("doasido floor", floor_me)
    coll.objects.link(floor)
    mat = bpy.data.materials.new("doasido floor")
    mat.diffuse_color = (0.35, 0.35, 0.37, 1.0)
    bsdf = mat.node_tree.nodes.get("Principled BSDF") if mat.node_tree else None
    if bsdf is not None:
        bsdf.inputs["Base Color"].default_value = (0.35, 0.35, 0.37, 1.0)
    floor_me.materials.append(mat)

    cam_data = bpy.data.cameras.new("doasido camera")
    cam_data.lens = lens_mm
    cam_data.sensor_width = 36.0
    cam = bpy.data.objects.new("doasido camera", cam_data)
    coll.objects.link(cam)
    w, h = resolution
    aspect = w / h
    half_fov_x = math.atan(cam_data.sensor_width / (2.0 * lens_mm))
    half_fov_y = math.atan(math.tan(half_fov_x) / aspect)
    need = max(size[0] / 2.0 / math.tan(half_fov_x), size[2] / 2.0 / math.tan(half_fov_y)) * margin
    dist = need + size[1] / 2.0
    tilt = math.radians(8.0)
    target = Vector(centre)
    cam.location = target + Vector((0.0, -dist * math.cos(tilt), dist * math.sin(tilt)))
    cam.rotation_euler = (target - cam.location).to_track_quat("-Z", "Y").to_euler()
    scene.camera = cam

    sun_data = bpy.data.lights.new("doasido key", "SUN")
    sun_data.energy = 3.0
    sun_data.angle = math.radians(5.0)
    sun = bpy.data.objects.new("doasido key", sun_data)
    sun.rotation_euler = (math.radians(50.0), 0.0, math.radians(-35.0))
    coll.objects.link(sun)
    if scene.world is None:
        scene.world = bpy.data.worlds.new("doasido world")
    scene.world.color = (0.25, 0.27, 0.3)
    bg = scene.world.node_tree.nodes.get("Background") if scene.world.node_tree else None
    if bg is not None:
        bg.inputs["Color"].default_value = (0.25, 0.27, 0.3, 1.0)
        bg.inputs["Strength"].default_value = 0.8

    r = scene.render
    r.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = int(samples)
    scene.cycles.use_denoising = False
    scene.cycles.seed = 0
    r.resolution_x, r.resolution_y = int(w), int(h)
    r.resolution_percentage = 100
    scene.view_settings.view_transform = "Standard"
    return cam


def check_output(path, *, overwrite, suffixes):
    """Validate an output path before any work: right extension, writable folder, no silent overwrite.

    Raises:
        OutputError: with the fix (``--overwrite``, another folder, another extension).
    """
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise OutputError(f"{p}: use a {' or '.join(suffixes)} file name")
    if p.exists() and not overwrite:
        raise OutputError(f"{p} exists: pass --overwrite to replace it")
    parent = p.parent if str(p.parent) else Path(".")
    if parent.exists() and not os.access(parent, os.W_OK):
        raise OutputError(f"cannot write into {parent}: choose another output folder")
    if parent.exists() and not parent.is_dir():
        raise OutputError(f"{parent} is not a folder")
    return p


def _same_file(a, b):
    """True when two paths name one file: the same path after resolving links, or the same inode."""
    a, b = Path(a), Path(b)
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return os.path.realpath(a) == os.path.realpath(b)


def check_not_inputs(outputs, inputs):
    """Refuse an output that is one of the command's inputs (``--overwrite`` never replaces an input).

    Args:
        outputs: ``{label: path or None}``, e.g. ``{"--out": Path("result.mp4")}``.
        inputs: ``{label: path or None}``, e.g. ``{"--source": Path("clip.mp4")}``; a label may map to
            a list of paths (``--target`` given several times).

    Raises:
        OutputError: naming both, with the fix.
    """
    flat = []
    for label, value in inputs.items():
        for p in value if isinstance(value, list | tuple) else [value]:
            if p is not None and str(p):
                flat.append((label, Path(p)))
    for out_label, out in outputs.items():
        if out is None or not str(out):
            continue
        for in_label, inp in flat:
            if _same_file(out, inp):
                raise OutputError(
                    f"{out_label} {out} is the {in_label} input: write the output to another file "
                    "(--overwrite replaces earlier outputs, never an input)"
                )


def write_atomically(path, write):
    """Call ``write(tmp_path)``, then move the temporary file (same folder) onto ``path``.

    ``write`` is a Blender operator call (or anything returning its result set); nothing is left at
    ``path`` or beside it when it fails (``solvers.io.atomic.write_atomically``).

    Raises:
        OutputError: the writer reported no FINISHED or wrote no file.
    """
    p = Path(path)

    def checked(tmp):
        tmp.unlink()  # Blender's writers make the file (an existing .blend is kept as a .blend1 backup)
        result = write(tmp)
        if "FINISHED" not in result or not tmp.exists():
            raise OutputError(f"Blender wrote nothing for {p}")

    atomic.write_atomically(p, checked)
    return p


def render_still(scene, path):
    """Render the scene's current frame to an 8-bit PNG, atomically."""
    settings = scene.render.image_settings
    settings.media_type = "IMAGE"
    settings.file_format = "PNG"
    settings.color_mode = "RGBA" if scene.render.film_transparent else "RGB"
    settings.color_depth = "8"

    def write(tmp):
        scene.render.filepath = str(tmp)
        return bpy.ops.render.render(write_still=True)

    return write_atomically(path, write)


def save_blend(path, *, relative_remap=True):
    """Save the open file as ``path``, atomically.

    Args:
        path: the .blend.
        relative_remap: Blender's remapping of file paths on save (they become relative to the new
            file); False keeps every path exactly as set (absolute stays absolute, ``//`` relative).
    """
    return write_atomically(
        path,
        lambda tmp: bpy.ops.wm.save_as_mainfile(
            filepath=str(tmp), check_existing=False, compress=True, relative_remap=relative_remap
        ),
    )
