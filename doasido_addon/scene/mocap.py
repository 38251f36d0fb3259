"""Mocap in and out: BVH import onto a doasido body, BVH and FBX export through Blender's exporters.

Import reads and retargets the whole file first (solvers.io.bvh_retarget), and only then touches the
scene, so a bad file leaves nothing behind. The motion is keyed with body.apply_motion: rotations into
the 24 pose bones, the root path (metres, body space) into the pelvis location, so root motion is part
of the Action.

Export writes the body's armature with Blender's own exporters. Blender's BVH exporter writes armature
space, which is body space here (Y up, facing +Z, metres): a standard BVH. The FBX exporter writes world
space (its default axes, -Z forward, Y up) with the baked Action. Files are written to a temporary name and
renamed, and an existing file is replaced only with ``overwrite=True``.
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np

from ...solvers.body.skeleton import JOINT_NAMES
from ...solvers.errors import OutputError, SceneError, SolverInputError
from ..render import still as render
from . import body, bridge


@dataclass(frozen=True)
class BvhImport:
    """What :func:`import_bvh` did.

    Attributes:
        armature: the body armature that holds the motion.
        action: the new Action.
        created_body: True when a new body was added.
        retarget: the solvers.io.bvh_retarget.BvhRetarget (motion, mapping, unit, scale …).
        frames: number of keyed frames.
        fps: the motion's frame rate.
        root_travel_m: horizontal distance from the first to the last pelvis position, metres.
        root_path_m: horizontal length of the pelvis path, metres.
        seconds: wall time of the whole import.
    """

    armature: bpy.types.Object
    action: bpy.types.Action
    created_body: bool
    retarget: object
    frames: int
    fps: float
    root_travel_m: float
    root_path_m: float
    seconds: float


def set_scene_rate(scene, fps, n_frames, frame_start=1):
    """Set the scene's frame rate (integer fps and fps_base) and its frame range for a motion."""
    whole = max(1, round(fps))
    scene.render.fps = whole
    scene.render.fps_base = 1.0 if abs(whole - fps) <= 1e-3 * fps else whole / fps
    scene.frame_start = frame_start
    scene.frame_end = frame_start + n_frames - 1
    scene.frame_set(frame_start)


def import_bvh(context, filepath, *, arm=None, joint_map=None, fps=None, shape=None, name="Body"):
    """Retarget a BVH file onto a body and key it, with its root motion.

    Args:
        context: Blender context.
        filepath: the .bvh file.
        arm: an existing body armature to animate; None adds a new body (``shape``, ``name``).
        joint_map: SMPL joint → BVH joint: a dict, JSON text, a JSON file path, or None to auto-detect.
        fps: resample to this frame rate; None or 0 keeps the file's.
        shape: (6,) β of a new body; None for the default human.
        name: base name of a new body.

    Returns:
        BvhImport. Sets the scene's frame rate and range (frames 1…F).

    Raises:
        DoAsIDoError subclasses (bad file, unmapped joints, bad joint map) before anything is created.
    """
    from ...solvers.io import bvh_retarget

    t0 = time.perf_counter()
    if not str(filepath).strip() or str(filepath).strip() in (".", "//"):
        raise SolverInputError("no BVH file chosen: pick a .bvh file")
    path = Path(bpy.path.abspath(str(filepath)))
    if path.is_dir():
        raise SolverInputError(f"{path} is a folder, not a BVH file: pick a .bvh file")
    if not path.is_file():
        raise SolverInputError(f"BVH file {path} does not exist")
    if arm is not None:
        if body.body_of(arm) is None:
            raise SceneError(f"'{arm.name}' is not a doasido body: select a body or add one")
        arm = body.body_of(arm)
        rest_joints = bridge.read_rest_joints(arm, JOINT_NAMES)
    else:
        rest_joints = body.get_model(context).rest(shape).joints
    res = bvh_retarget.load_motion(path, rest_joints, joint_map=joint_map or None, fps=fps or None)
    motion = res.motion
    created = arm is None
    if created:
        arm = body.add_body(context, shape, name=name).armature
    try:
        action = body.apply_motion(arm, motion, frame_start=1, action_name=f"{arm.name} {path.stem}")
        set_scene_rate(context.scene, motion.fps, motion.n_frames)
        arm.doasido.status = (
            f"BVH '{path.name}': {motion.n_frames} frames at {motion.fps:.4g} fps ({res.mapping.table})"
        )
    except BaseException:
        if created:
            body.remove_body(arm)
        raise
    xz = motion.trans[:, [0, 2]]
    return BvhImport(
        armature=arm,
        action=action,
        created_body=created,
        retarget=res,
        frames=motion.n_frames,
        fps=motion.fps,
        root_travel_m=float(np.linalg.norm(xz[-1] - xz[0])),
        root_path_m=float(np.linalg.norm(np.diff(xz, axis=0), axis=1).sum()),
        seconds=time.perf_counter() - t0,
    )


# ---------------------------------------------------------------------------------------- export
def animated_range(arm):
    """(first, last) whole frames of the armature's Action.

    Raises:
        SceneError: the armature has no Action.
    """
    ad = arm.animation_data
    if ad is None or ad.action is None:
        raise SceneError(f"body '{arm.name}' has no motion: import a BVH or apply a motion first")
    lo, hi = ad.action.frame_range
    return math.floor(lo), math.ceil(hi)


@contextmanager
def _only_selected(context, objects, active):
    """Select exactly ``objects`` with ``active`` active, in Object Mode; restore the selection after."""
    view_layer = context.view_layer
    prev_active = view_layer.objects.active
    prev_selected = [o for o in view_layer.objects if o.select_get()]
    if prev_active is not None and prev_active.mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    for o in prev_selected:
        o.select_set(False)
    for o in objects:
        o.select_set(True)
    view_layer.objects.active = active
    try:
        yield
    finally:
        for o in objects:
            o.select_set(False)
        for o in prev_selected:
            try:
                o.select_set(True)
            except ReferenceError:
                pass
        view_layer.objects.active = prev_active


def _export_target(arm, path, overwrite, suffix):
    """(the body of ``arm``, the checked output path); raises what :func:`export_bvh` says."""
    a = body.body_of(arm)
    if a is None:
        raise SceneError("select a doasido body to export")
    p = Path(bpy.path.abspath(str(path)))
    if p.suffix.lower() == suffix and p.exists() and not overwrite:
        raise OutputError(f"{p} exists: choose another name, or overwrite it (batch: --overwrite)")
    return a, render.check_output(p, overwrite=overwrite, suffixes=(suffix,))


def _frames(arm, frame_start, frame_end):
    lo, hi = animated_range(arm)
    return (lo if frame_start is None else int(frame_start)), (hi if frame_end is None else int(frame_end))


def export_bvh(context, arm, filepath, *, overwrite=False, frame_start=None, frame_end=None):
    """Write a body's motion as BVH with Blender's exporter (body space: Y up, facing +Z, metres).

    Args:
        context: Blender context.
        arm: body armature (or its mesh).
        filepath: output .bvh.
        overwrite: replace an existing file.
        frame_start: first frame; None for the Action's first.
        frame_end: last frame; None for the Action's last.

    Returns:
        (path, n_frames).

    Raises:
        OutputError: the file exists (without ``overwrite``), or cannot be written.
        SceneError: not a body, or no motion.
    """
    a, p = _export_target(arm, filepath, overwrite, ".bvh")
    lo, hi = _frames(a, frame_start, frame_end)
    with _only_selected(context, [a], a):
        path = render.write_atomically(
            p,
            lambda tmp: bpy.ops.export_anim.bvh(
                filepath=str(tmp),
                check_existing=False,
                frame_start=lo,
                frame_end=hi,
                global_scale=1.0,
                rotate_mode="NATIVE",
                root_transform_only=False,
            ),
        )
    return path, hi - lo + 1


def export_fbx(context, arm, filepath, *, overwrite=False, include_mesh=True):
    """Write a body (armature, its baked Action with root motion, optionally the skinned mesh) as FBX.

    Args:
        context: Blender context.
        arm: body armature (or its mesh).
        filepath: output .fbx.
        overwrite: replace an existing file.
        include_mesh: also write the skinned body mesh.

    Returns:
        (path, n_frames), and raises, as :func:`export_bvh`.
    """
    a, p = _export_target(arm, filepath, overwrite, ".fbx")
    lo, hi = animated_range(a)
    objects = [a] + ([a.doasido.mesh] if include_mesh and a.doasido.mesh is not None else [])
    scene = context.scene
    prev = scene.frame_start, scene.frame_end
    scene.frame_start, scene.frame_end = lo, hi  # the FBX exporter bakes the scene range
    try:
        with _only_selected(context, objects, a):
            path = render.write_atomically(
                p,
                lambda tmp: bpy.ops.export_scene.fbx(
                    filepath=str(tmp),
                    check_existing=False,
                    use_selection=True,
                    object_types={"ARMATURE", "MESH"} if include_mesh else {"ARMATURE"},
                    add_leaf_bones=False,
                    primary_bone_axis="Y",
                    secondary_bone_axis="X",
                    bake_anim=True,
                    bake_anim_use_all_bones=True,
                    bake_anim_use_nla_strips=False,
                    bake_anim_use_all_actions=False,
                    bake_anim_force_startend_keying=True,
                    bake_anim_step=1.0,
                    bake_anim_simplify_factor=0.0,
                    apply_unit_scale=True,
                ),
            )
    finally:
        scene.frame_start, scene.frame_end = prev
    return path, hi - lo + 1
