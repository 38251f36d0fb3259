"""The batch commands that build or change a scene and save it: body, demo, bvh, retarget.

``batch.py`` parses the command line and calls these with the parsed arguments; each returns the JSON
report it prints. The commands that stop on Ctrl-C (build-target, transfer) and the benches stay in
``batch.py``, beside its interrupt handling.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from ..solvers.errors import SceneError, SolverInputError
from .render import still as render
from .scene import body, mocap, retarget


def resolution(text):
    """``WxH`` (a still's or a clip's size) as (width, height) pixels.

    Raises:
        SolverInputError: not ``WxH``, or a side outside 16..8192.
    """
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise SolverInputError(f"resolution '{text}' must look like 640x480") from None
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise SolverInputError(f"resolution {w}x{h} must be between 16 and 8192 pixels per side")
    return w, h


def new_scene():
    """An empty scene from factory startup, keeping preferences (and so the enabled extension)."""
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)


def shape_from_args(args):
    """The body shape of the ``--gender``, ``--age``, ... ``--height`` options (height solved)."""
    model = body.get_model()
    shape = model.check_shape([args.gender, args.age, args.muscle, args.weight, 0.5, args.proportions])
    if args.height is not None:
        shape = model.solve_height(args.height, shape).shape
    return shape


def cmd_body(args):
    """Build one body in a new empty scene; save; optionally render."""
    import bpy

    from ..solvers.body.makehuman import SHAPE_NAMES

    render.check_output(args.out, overwrite=args.overwrite, suffixes=(".blend",))
    if args.render is not None:
        render.check_output(args.render, overwrite=args.overwrite, suffixes=(".png",))
    size = resolution(args.resolution)
    shape = shape_from_args(args)
    new_scene()
    t0 = time.perf_counter()
    objs = body.add_body(bpy.context, shape, name="Body")
    report = {
        "command": "body",
        "blend": str(args.out.resolve()),
        "standing_height_m": round(objs.armature.doasido.standing_height, 5),
        "shape": dict(
            zip(
                SHAPE_NAMES,
                (round(float(x), 5) for x in shape),
                strict=True,
            )
        ),
        "vertices": len(objs.mesh.data.vertices),
        "bones": len(objs.armature.data.bones),
        "build_s": round(time.perf_counter() - t0, 3),
    }
    if args.render is not None:
        render.setup_stage(bpy.context.scene, [objs.mesh], resolution=size, samples=args.samples)
        t1 = time.perf_counter()
        render.render_still(bpy.context.scene, args.render)
        report.update(png=str(args.render.resolve()), render_s=round(time.perf_counter() - t1, 2))
    render.save_blend(args.out)
    return report


def cmd_demo(args):
    """Two bodies of clearly different shape, posed by the built-in motion, rendered at mid-motion."""
    import bpy
    import numpy as np

    from ..solvers.body import poses

    out_blend, out_png = args.out_dir / "demo.blend", args.out_dir / "demo.png"
    render.check_output(out_blend, overwrite=args.overwrite, suffixes=(".blend",))
    render.check_output(out_png, overwrite=args.overwrite, suffixes=(".png",))
    size = resolution(args.resolution)
    motion = poses.demo_motion(args.frames)
    new_scene()
    scene = bpy.context.scene
    scene.render.fps = int(motion.fps)
    scene.frame_start, scene.frame_end = 1, motion.n_frames
    model = body.get_model()
    specs = (
        ("Slim", [0.0, 0.5, 0.3, 0.2, 0.5, 0.8], 1.58, (-0.45, 0.0, 0.0), (0.85, 0.62, 0.5), 0),
        (
            "Broad",
            [1.0, 0.6, 0.8, 0.9, 0.5, 0.5],
            1.92,
            (0.5, 0.0, 0.0),
            (0.55, 0.38, 0.28),
            motion.n_frames // 6,
        ),
    )
    t0 = time.perf_counter()
    bodies = []
    for name, shape, height, loc, color, lag in specs:
        sol = model.solve_height(height, shape)
        objs = body.add_body(bpy.context, sol.shape, name=name, location=loc, color=color)
        # The second body runs the same motion a little later, so the still shows two poses.
        lagged = poses.Motion(
            np.roll(motion.pose, lag, axis=0), np.roll(motion.trans, lag, axis=0), motion.fps
        )
        body.apply_motion(objs.armature, lagged, frame_start=1)
        bodies.append((objs, sol))
    build_s = time.perf_counter() - t0
    still = motion.n_frames // 3
    scene.frame_set(still)
    render.setup_stage(scene, [o.mesh for o, _ in bodies], resolution=size, samples=args.samples)
    t1 = time.perf_counter()
    render.render_still(scene, out_png)
    render_s = time.perf_counter() - t1
    scene.frame_set(1)
    render.save_blend(out_blend)
    return {
        "command": "demo",
        "blend": str(out_blend.resolve()),
        "png": str(out_png.resolve()),
        "frames": motion.n_frames,
        "still_frame": still,
        "bodies": {
            o.armature.name: {
                "height_m": round(s.height_m, 4),
                "shape": [round(float(x), 4) for x in s.shape],
            }
            for o, s in bodies
        },
        "build_and_key_s": round(build_s, 3),
        "render_s": round(render_s, 2),
    }


def cmd_bvh(args):
    """Retarget a BVH onto a new body in an empty scene; save; optionally export BVH and FBX."""
    import bpy

    joint_map = Path(args.joint_map) if args.joint_map and Path(args.joint_map).is_file() else None
    render.check_not_inputs(
        {"--out": args.out, "--export-bvh": args.export_bvh, "--export-fbx": args.export_fbx},
        {"--motion": args.motion, "--joint-map": joint_map},
    )
    render.check_output(args.out, overwrite=args.overwrite, suffixes=(".blend",))
    for path, ext in ((args.export_bvh, ".bvh"), (args.export_fbx, ".fbx")):
        if path is not None:
            render.check_output(path, overwrite=args.overwrite, suffixes=(ext,))
    shape = shape_from_args(args)
    new_scene()
    done = mocap.import_bvh(bpy.context, args.motion, joint_map=args.joint_map, fps=args.fps, shape=shape)
    res, arm = done.retarget, done.armature
    report = {
        "command": "bvh",
        "motion": str(args.motion.resolve()),
        "blend": str(args.out.resolve()),
        "frames": done.frames,
        "fps": round(done.fps, 4),
        "duration_s": round(done.frames / done.fps, 4),
        "root_travel_m": round(done.root_travel_m, 4),
        "root_path_m": round(done.root_path_m, 4),
        "name_table": res.mapping.table,
        "joints_mapped": len(res.mapping.names),
        "unit": res.unit,
        "metres_per_unit": round(res.scale, 7),
        "bvh_skeleton_height_m": round(res.bvh_height_m, 4),
        "root_scale": round(res.root_scale, 4),
        "body_height_m": round(arm.doasido.standing_height, 4),
        "import_s": round(done.seconds, 3),
    }
    if args.export_bvh is not None:
        path, _n = mocap.export_bvh(bpy.context, arm, args.export_bvh, overwrite=args.overwrite)
        report["bvh"] = str(path.resolve())
    if args.export_fbx is not None:
        path, _n = mocap.export_fbx(bpy.context, arm, args.export_fbx, overwrite=args.overwrite)
        report["fbx"] = str(path.resolve())
    render.save_blend(args.out)
    return report


def cmd_retarget(args):
    """Open a scene, retarget its source motion onto a target body (new or existing), save."""
    import bpy

    from ..solvers.retarget import spacetime as solver

    render.check_not_inputs(
        {"--out": args.out},
        {
            "--scene": args.scene,
            "--contacts": None if args.contacts in ("auto", "none", "scene") else args.contacts,
        },
    )
    render.check_output(args.out, overwrite=args.overwrite, suffixes=(".blend",))
    scene_path = Path(args.scene)
    if not scene_path.is_file() or scene_path.suffix.lower() != ".blend":
        raise SceneError(f"--scene {scene_path}: not an existing .blend file")
    contacts_file = None
    if args.contacts not in ("auto", "none", "scene"):
        contacts_file = Path(args.contacts)
        if not contacts_file.is_file():
            raise SolverInputError(f"--contacts {contacts_file}: no such file (or use auto, none, scene)")
    settings = solver.RetargetSettings(window_s=args.window)
    try:
        bpy.ops.wm.open_mainfile(filepath=str(scene_path))
    except RuntimeError as err:
        raise SceneError(f"cannot open {scene_path}: {str(err).splitlines()[0]}") from None
    ctx = bpy.context
    name = args.source_body or "Source"
    src = bpy.data.objects.get(name)
    if src is None or body.body_of(src) is not src:
        raise SceneError(f"{scene_path} has no doasido body named '{name}' (pass --source-body)")
    if args.target_body is not None:
        tgt = bpy.data.objects.get(args.target_body)
        if tgt is None or body.body_of(tgt) is not tgt:
            raise SceneError(f"{scene_path} has no doasido body named '{args.target_body}'")
    else:
        tgt = body.add_body(ctx, shape_from_args(args), name="Target").armature
    if args.contacts == "auto":
        retarget.detect_contacts(ctx, src, tgt, mode=args.foot_lock)
    elif args.contacts == "none":
        retarget.remove_contacts(retarget.contacts_of(ctx.scene, tgt))
    elif contacts_file is not None:
        retarget.remove_contacts(retarget.contacts_of(ctx.scene, tgt))
        retarget.contacts_from_json(ctx.scene, tgt, contacts_file)
    run = retarget.retarget(ctx, src, tgt, settings=settings, grounding=args.foot_lock == "grounding")
    res = run.result
    missed = retarget.missed_contacts(run)
    for line in missed:
        sys.stderr.write(f"doasido: warning: {line}\n")
    render.save_blend(args.out)
    n = int(res.pose.shape[0])
    return {
        "command": "retarget",
        "scene": str(scene_path.resolve()),
        "blend": str(args.out.resolve()),
        "source": src.name,
        "target": tgt.name,
        "target_height_m": round(tgt.doasido.standing_height, 4),
        "frames": n,
        "windows": [
            {
                "start": w.start,
                "stop": w.stop,
                "status": w.status.value,
                "iterations": w.iterations,
                "energy": round(w.final_cost, 6),
            }
            for w in res.windows
        ],
        "contacts": [
            {
                "name": ob.name,
                "joint": ob.doasido.contact.joint,
                "kind": ob.doasido.contact.kind,
                "frames": [ob.doasido.contact.frame_start, ob.doasido.contact.frame_end],
                "residual_mean_mm": round(1000 * r.mean_m, 3),
                "residual_max_mm": round(1000 * r.max_m, 3),
            }
            for ob, r in zip(run.contacts, res.constraint_residuals, strict=True)
        ],
        "solve_s": round(res.timings_s.total_s, 3),
        "solve_fps": round(n / max(res.timings_s.total_s, 1e-9), 1),
        "seconds": round(run.seconds, 3),
        "warnings": missed,
    }
