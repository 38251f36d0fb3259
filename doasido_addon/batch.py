"""doasido batch entry point, for pipelines.

Runs unchanged in both ways::

    blender -b --factory-startup --python-exit-code 1 -P doasido_addon/batch.py -- <command> [args]
    .venv/bin/python doasido_addon/batch.py <command> [args]        # the bpy module

Commands:
    body   build one MakeHuman body in a new scene, save it, optionally render a still.
    demo   two bodies of different shape posed by the built-in motion; saves demo.blend + demo.png.
    bvh    retarget a BVH file onto a new body, key it (root motion too), save; optionally export BVH/FBX.
    bench-motion  render a BVH on a textured body with a known camera, estimate the motion back, score it.
    bench-multiview  triangulate BlazePose from calibrated views, score the monocular estimate against it.
    build-target  fit a textured target body to one or more videos of the person; save the .blend + PNG.
    retarget  retarget a scene's Source motion onto a target body with contacts; save the .blend.
    bench-target  render a synthetic textured turnaround, build the target back, score shape and texture.
    bench-retarget  retarget a BVH onto a body of another height, score it against the naive copy.
    bench-contacts  detect foot contacts in a .trc marker file, score them against force plates (.mot).
    transfer  source video + target video(s) -> the target performing the source motion in the source
              scene: MP4 (+ PNGs), report.json with the quality measures, optionally the .blend;
              ``--ray ADDRESS`` renders on a Ray cluster.
    render-frames  frames A-B of a transfer's render job folder (what a Ray worker or a render-farm
              manager runs per chunk).
    transfer-batch  many transfers from a JSON list of their arguments: one report each, and a summary.

Exit code 0 on success; on an expected error, exit 2 with one line ``doasido: error: ...`` on stderr
and no output file written or changed.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import os
import sys
import threading
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parent.parent


class _UsageError(Exception):
    pass


#: Exit status after Ctrl-C (128 + SIGINT), as shells report it.
EXIT_INTERRUPTED = 130


class Interrupted(Exception):  # noqa: N818 (what happened, not an error: the user stopped the run)
    """The user pressed Ctrl-C; the message says what was kept and how to resume."""


class _Interrupt:
    """SIGINT handling for the batch commands.

    The first Ctrl-C sets the Events the running command registered with :meth:`watch` (a transfer's or
    a build's ``cancelled``): it stops at its next step (a rendered frame, a tracked frame, a stage),
    keeps its caches, and the command exits with :data:`EXIT_INTERRUPTED`. Without a registered Event,
    or at a second Ctrl-C, ``KeyboardInterrupt`` is raised at once. Never raising inside Cycles' own
    Python callbacks matters: an exception there is swallowed by the render engine, which then goes on
    rendering every remaining frame.
    """

    def __init__(self):
        self.events = []
        self.count = 0

    def watch(self, event):
        """Set ``event`` (a threading.Event) at the first Ctrl-C instead of raising."""
        self.events.append(event)
        return event

    def __call__(self, signum, frame):
        self.count += 1
        if self.count == 1 and self.events:
            for e in self.events:
                e.set()
            sys.stderr.write("doasido: stopping after the current step (Ctrl-C again to stop at once)\n")
            return
        raise KeyboardInterrupt

    @contextlib.contextmanager
    def installed(self):
        """Install the handler (main thread only) for the duration; the previous one is restored."""
        import signal
        import threading

        if threading.current_thread() is not threading.main_thread():
            yield self
            return
        previous = signal.signal(signal.SIGINT, self)
        try:
            yield self
        finally:
            signal.signal(signal.SIGINT, previous)


INTERRUPT = _Interrupt()


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise _UsageError(f"{message} (see '{self.prog} --help')")


def script_args(argv):
    """Arguments meant for this script, under Blender (after ``--``) or the bpy module (argv[1:])."""
    if "--" in argv:
        return argv[argv.index("--") + 1 :]
    import bpy

    return argv[1:] if not bpy.app.binary_path else []


def load_checkout():
    """Import this checkout as the package ``doasido`` (not registered); reuses an earlier import.

    Tests and benchmarks use this too: ``runpy.run_path(".../batch.py")["load_checkout"]()``.
    """
    if "doasido" not in sys.modules:
        spec = importlib.util.spec_from_file_location(
            "doasido", PACKAGE_ROOT / "__init__.py", submodule_search_locations=[str(PACKAGE_ROOT)]
        )
        mod = importlib.util.module_from_spec(spec)
        sys.modules["doasido"] = mod
        spec.loader.exec_module(mod)
    return sys.modules["doasido"]


def load_package():
    """The registered doasido package: the enabled extension if it is this folder, else this checkout."""
    import addon_utils

    for mod in addon_utils.modules():
        path = getattr(mod, "__file__", None)
        if path and Path(path).resolve().parent == PACKAGE_ROOT and getattr(mod, "__addon_enabled__", False):
            return mod
    fresh = "doasido" not in sys.modules
    mod = load_checkout()
    if fresh:
        mod.register()
    return mod


def _path(text):
    """The argparse type of a file or folder argument: an empty one is 'no file chosen', not '.'."""
    if not str(text).strip():
        raise argparse.ArgumentTypeError("no file chosen (an empty path was given)")
    return Path(text)


#: Frame rates ``bvh --fps`` may resample to (above this only memory grows, no motion detail).
MAX_FPS = 480.0
#: Cycles samples a command accepts.
MAX_SAMPLES = 65536


def _check_limits(pkg, args):
    """Numbers outside what a command can use: one line with the valid range, before any work."""
    err = sub(pkg, "solvers.errors").SolverInputError
    samples = getattr(args, "samples", None)
    if samples is not None and not 1 <= samples <= MAX_SAMPLES:
        raise err(f"--samples {samples}: use 1-{MAX_SAMPLES} samples per pixel (e.g. 32)")
    fps = getattr(args, "fps", None)
    if fps is not None and not (1 <= fps <= MAX_FPS):  # NaN fails too
        raise err(f"--fps {fps:g}: use 1-{MAX_FPS:g} frames per second, or leave it out for the file's rate")


def _shape_args(p):
    p.add_argument("--gender", type=float, default=0.5, help="0 female … 1 male (default 0.5)")
    p.add_argument("--age", type=float, default=0.5, help="0 = 1 y, 0.5 = 25 y, 1 = 90 y (default 0.5)")
    p.add_argument("--muscle", type=float, default=0.5, help="0 … 1 (default 0.5)")
    p.add_argument("--weight", type=float, default=0.5, help="0 … 1 (default 0.5)")
    p.add_argument("--proportions", type=float, default=0.5, help="0 uncommon … 1 ideal (default 0.5)")
    p.add_argument("--height", type=float, default=None, help="standing height in metres (solves the macro)")


def _report_args(p):
    """``--out`` (the folder of a bench's report.json) and ``--overwrite``."""
    p.add_argument("--out", required=True, type=_path, help="output folder for report.json")
    p.add_argument("--overwrite", action="store_true", help="replace an existing report.json")


def _pin_args(p, flag="--person", dest="person", who="the person to follow", repeat=False):
    """``--person X,Y[@FRAME]`` and ``--person-box X0,Y0,X1,Y1[@FRAME]`` into one list, in order."""
    each = " (repeat: one per video, in order)" if repeat else ""
    p.add_argument(
        flag,
        dest=dest,
        action="append",
        type=lambda t: ("point", t),
        default=None,
        metavar="X,Y[@FRAME]",
        help=f"{who}: a point on them, image pixels, frame from 1{each}",
    )
    p.add_argument(f"{flag}-box", dest=dest, action="append", type=lambda t: ("box", t),
                   metavar="X0,Y0,X1,Y1[@FRAME]", help=f"{who}: a box around them{each}")  # fmt: skip


def _pins(pkg, raw, n_videos, flag, *, one=False):
    """The parsed pins of ``_pin_args`` (None when not given), checked against the videos' count.

    Raises:
        SolverInputError: a malformed pin, or not one per video.
    """
    if not raw:
        return None
    tracking = sub(pkg, "solvers.source.tracking")
    max_frame = sub(pkg, "solvers.source.pose_video").PoseVideoOptions().max_buffer
    pins = [tracking.parse_pin(text, box=kind == "box", max_frame=max_frame) for kind, text in raw]
    if one and len(pins) > 1:
        raise sub(pkg, "solvers.errors").SolverInputError(f"give {flag} (or {flag}-box) once")
    if not one and len(pins) != n_videos:
        raise sub(pkg, "solvers.errors").SolverInputError(
            f"{len(pins)} {flag} pins for {n_videos} videos: give one {flag} or {flag}-box per video, "
            "in order"
        )
    return pins


def build_parser():
    """The command-line interface."""
    ap = _Parser(prog="batch.py", description="doasido batch commands")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _scene_parsers(sub)
    _estimate_bench_parsers(sub)
    _pipeline_parsers(sub)
    _target_bench_parsers(sub)
    return ap


def _scene_parsers(sub):
    """body, demo, bvh."""
    b = sub.add_parser("body", help="build a body in a new scene and save it")
    _shape_args(b)
    b.add_argument("--out", required=True, type=_path, help="output .blend")
    b.add_argument("--render", type=_path, default=None, help="also render a still PNG here (Cycles CPU)")
    b.add_argument("--samples", type=int, default=32)
    b.add_argument("--resolution", default="640x480", help="WxH of the still (default 640x480)")
    b.add_argument("--overwrite", action="store_true", help="replace existing output files")
    d = sub.add_parser("demo", help="two bodies posed by the built-in motion: demo.blend + demo.png")
    d.add_argument("--out-dir", type=_path, default=Path("out/demo"))
    d.add_argument("--frames", type=int, default=48)
    d.add_argument("--samples", type=int, default=32)
    d.add_argument("--resolution", default="800x600")
    d.add_argument("--overwrite", action="store_true", help="replace existing output files")
    m = sub.add_parser("bvh", help="retarget a BVH motion onto a new body and save it")
    m.add_argument("--motion", required=True, type=_path, help="input .bvh (CMU, Mixamo, SMPL names…)")
    m.add_argument("--joint-map", default=None, help='JSON file or text {"smpl_joint": "bvh_joint"}')
    m.add_argument("--fps", type=float, default=None, help="resample to this rate (default: the file's)")
    _shape_args(m)
    m.add_argument("--out", required=True, type=_path, help="output .blend")
    m.add_argument("--export-bvh", type=_path, default=None, help="also write the body's motion as BVH")
    m.add_argument("--export-fbx", type=_path, default=None, help="also write the body and motion as FBX")
    m.add_argument("--overwrite", action="store_true", help="replace existing output files")


def _estimate_bench_parsers(sub):
    """bench-motion, bench-multiview, bench-contacts."""
    bm = sub.add_parser("bench-motion", help="render a BVH on a textured body, estimate it back, score it")
    bm.add_argument("--motion", required=True, type=_path, help="input .bvh (resampled to 30 fps)")
    bm.add_argument("--out", required=True, type=_path, help="folder for clip.avi, report.json, arrays.npz")
    bm.add_argument("--frames", type=int, default=90, help="frames to render and estimate (default 90)")
    bm.add_argument("--size", default="640x360", help="WxH of the rendered clip (default 640x360)")
    bm.add_argument("--samples", type=int, default=8, help="Cycles samples per pixel (default 8)")
    bm.add_argument(
        "--azimuth", type=float, default=45.0, metavar="DEG",
        help="camera angle from the actor's front, to its right: 0 front, 45 (default), 90 side, 180 back",
    )  # fmt: skip
    bm.add_argument(
        "--model", default="full", choices=("lite", "full", "heavy", "full_flip"),
        help="BlazePose landmark model (default full; _flip: averaged with the mirrored image)",
    )  # fmt: skip
    bm.add_argument(
        "--overwrite", action="store_true", help="replace an existing report.json (a matching clip is reused)"
    )
    mv = sub.add_parser(
        "bench-multiview", help="score the monocular estimate against a multi-view triangulation"
    )
    mv.add_argument("--views", required=True, type=_path, help="folder with camNN.mp4 and Calib.qca.txt")
    mv.add_argument("--view", default=None, help="view to estimate from (default: the clearest one)")
    mv.add_argument("--out", type=_path, default=Path("out/bench-multiview"), help="output folder")
    mv.add_argument("--frames", type=int, default=None, help="use only the first N frames")
    _pin_args(mv, who="the person to follow in each view", repeat=True)
    mv.add_argument(
        "--height", type=float, default=None, help="actor height, m (default: from the triangulation)"
    )
    bc = sub.add_parser("bench-contacts", help="detect foot contacts in mocap, score against force plates")
    bc.add_argument("--trc", required=True, type=_path, help="OpenSim .trc marker file (Y up)")
    bc.add_argument("--grf", required=True, type=_path, help="ground reaction forces .mot (+ .xml beside it)")
    _report_args(bc)


def _pipeline_parsers(sub):
    """build-target, retarget, transfer."""
    bt = sub.add_parser("build-target", help="fit a textured target body to videos of the person")
    bt.add_argument("--video", required=True, type=_path, action="append", help="a video (repeat for views)")
    bt.add_argument("--height", type=float, default=None, help="the person's standing height, m")
    bt.add_argument("--calibration", type=_path, default=None, help="Qualisys .qca of synchronised views")
    bt.add_argument(
        "--focal-length", type=float, default=28.0, help="35 mm-equiv. focal of uncalibrated videos"
    )
    bt.add_argument("--texture-size", type=int, default=1024, choices=(1024, 2048))
    bt.add_argument(
        "--face-model", type=_path, default=None, help="your ONNX face-restoration model (README)"
    )
    bt.add_argument(
        "--face-enhance", action="store_true", help="also sharpen the fused face (off: see BENCHMARKS)"
    )
    bt.add_argument(
        "--offsets", action="store_true", help="also fit free-form offsets to the silhouettes (clothing)"
    )
    _pin_args(bt, who="the target person", repeat=True)
    bt.add_argument("--out", required=True, type=_path, help="output .blend (the texture PNG goes beside it)")
    bt.add_argument("--overwrite", action="store_true", help="replace existing output files")
    rt = sub.add_parser("retarget", help="retarget a scene's source motion onto a target body (eq. 6)")
    rt.add_argument(
        "--scene", required=True, type=_path, help="input .blend with a Source body that has motion"
    )
    rt.add_argument("--source-body", default=None, help="the source armature's name (default: 'Source')")
    rt.add_argument("--target-body", default=None, help="an existing body in the scene to retarget onto")
    _shape_args(rt)
    rt.add_argument(
        "--contacts",
        default="scene",
        help="auto (detect) | none | scene (the empties there, default) | FILE.json",
    )
    rt.add_argument("--foot-lock", default="auto", choices=("auto", "always", "never", "grounding"))
    rt.add_argument("--window", type=float, default=2.0, help="window length, seconds (default 2)")
    rt.add_argument("--out", required=True, type=_path, help="output .blend")
    rt.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    tr = sub.add_parser("transfer", help="the whole transfer: source + target videos -> MP4 + report.json")
    tr.add_argument("--source", required=True, type=_path, help="the source video (motion and scene)")
    tr.add_argument("--target", required=True, type=_path, action="append",
                    help="a video of the target person (repeat for several views or clips)")  # fmt: skip
    _pin_args(tr, who="the source person (default: the most persistent large person)")
    _pin_args(tr, "--target-person", "target_person", who="the target person", repeat=True)
    tr.add_argument("--target-height", type=float, default=None, help="the target's standing height, m")
    tr.add_argument("--calibration", type=_path, default=None, help="Qualisys .qca of the target views")
    tr.add_argument("--contacts", default="auto", help="auto (detected), none, or a contacts JSON file")
    tr.add_argument("--foot-lock", default="auto", choices=("auto", "always", "never", "grounding"))
    tr.add_argument(
        "--height", dest="render_height", type=int, default=720, help="output height (default 720)"
    )
    tr.add_argument("--samples", type=int, default=None, help="Cycles samples (default: the render default)")
    tr.add_argument("--no-denoise", action="store_true", help="turn OpenImageDenoise off")
    tr.add_argument("--blend-mode", default="over", choices=("over", "poisson"),
                    help="alpha over (default) or the paper's Poisson blending post-pass")  # fmt: skip
    tr.add_argument("--frames", type=int, default=None, help="render only the first N frames")
    tr.add_argument("--no-quality", action="store_true", help="skip the pose-model pass over the output")
    tr.add_argument("--out", required=True, type=_path, help="output .mp4")
    tr.add_argument("--png-dir", type=_path, default=None, help="also write the frames as PNGs here")
    tr.add_argument("--report", required=True, type=_path, help="output report.json")
    tr.add_argument("--blend", type=_path, default=None, help="also save the scene as this .blend")
    tr.add_argument("--overwrite", action="store_true", help="replace existing output files")
    tr.add_argument("--ray", default=None, metavar="ADDRESS",
                    help="render on a Ray cluster: local or HOST:PORT (job: write a farm's job)")  # fmt: skip
    rf = sub.add_parser("render-frames", help="render frames A-B of a transfer's render job folder")
    rf.add_argument("--job", required=True, type=_path, help="the job folder (render/<key>/job)")
    rf.add_argument("--frames", required=True, help="scene frames A-B (or A)")
    rf.add_argument("--threads", type=int, default=0, help="Cycles threads (default: all)")
    tb = sub.add_parser("transfer-batch", help="many transfers from a JSON list of their arguments")
    tb.add_argument(
        "--shots", required=True, type=_path, help="JSON list: one object of transfer arguments each"
    )
    tb.add_argument("--ray", default=None, metavar="ADDRESS", help="render every shot on this Ray cluster")
    tb.add_argument("--summary", type=_path, default=None, help="also write the summary JSON here")


def _target_bench_parsers(sub):
    """bench-target, bench-retarget."""
    bg = sub.add_parser(
        "bench-target", help="synthetic turnaround: build the target back, score shape/texture"
    )
    bg.add_argument("--out", required=True, type=_path, help="folder for clip.avi and report.json")
    bg.add_argument(
        "--shape", default=None, help="true macros, e.g. 'gender=0.2,height=0.3' (default: a short woman)"
    )
    bg.add_argument("--frames", type=int, default=48, help="frames of the turnaround (default 48)")
    bg.add_argument("--samples", type=int, default=8, help="Cycles samples (default 8)")
    bg.add_argument(
        "--size", default="540x960", help="clip size WxH in pixels (default 540x960, a portrait phone clip)"
    )
    bg.add_argument("--overwrite", action="store_true", help="replace an existing report.json")
    br = sub.add_parser(
        "bench-retarget", help="retarget a BVH onto another body: our solver vs the naive copy"
    )
    br.add_argument("--motion", required=True, type=_path, help="input .bvh (resampled to 30 fps)")
    br.add_argument("--target-height", required=True, type=float, help="target standing height, m")
    br.add_argument("--target-shape", default="", help="other macros, e.g. 'gender=0.2,weight=0.7'")
    br.add_argument("--frames", type=int, default=None, help="use only the first N frames")
    br.add_argument("--compare-fd", action="store_true", help="also time one window with dense FD Jacobians")
    _report_args(br)


def sub(pkg, name):
    """Import a submodule of the loaded package, e.g. ``sub(pkg, "doasido_addon.render.still")``."""
    return importlib.import_module(f"{pkg.__name__}.{name}")


def _bench_module(pkg, name):
    """Load ``bench/<name>.py`` from the checkout (the extension zip leaves bench/ out)."""
    path = PACKAGE_ROOT / "bench" / f"{name}.py"
    if not path.is_file():
        command = name.replace("_", "-")
        raise sub(pkg, "solvers.errors").SolverInputError(
            f"{command} needs {path} from the doasido checkout (the extension zip leaves bench/ out)"
        )
    spec = importlib.util.spec_from_file_location(f"doasido_{name}", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    return bench


def cmd_bench_motion(pkg, args):
    """Render a BVH on a textured body, estimate the motion from the clip, score it (bench/bench_motion)."""
    return _bench_module(pkg, "bench_motion").run(
        pkg, args, sub(pkg, "doasido_addon.batch_commands").resolution(args.size)
    )


def cmd_bench_multiview(pkg, args):
    """Triangulate BlazePose from calibrated views, score one view's estimate (bench/bench_multiview)."""
    return _bench_module(pkg, "bench_multiview").run(
        pkg, args, lambda n: _pins(pkg, args.person, n, "--person")
    )


def cmd_bench_contacts(pkg, args):
    """Detect foot contacts from heel/toe markers; score them against force plates (bench/bench_contacts)."""
    return _bench_module(pkg, "bench_contacts").run(pkg, args)


def texture_path_for(blend):
    """Where build-target writes the texture: ``<name>_texture.png`` beside the .blend."""
    blend = Path(blend)
    return blend.with_name(f"{blend.stem}_texture.png")


def cmd_build_target(pkg, args):
    """Decode, track, fit and texture the target person from one or more videos; save the .blend."""
    import bpy

    render = sub(pkg, "doasido_addon.render.still")
    target = sub(pkg, "doasido_addon.scene.target")
    tex_path = texture_path_for(args.out)
    render.check_not_inputs(
        {"--out": args.out, "the .blend's texture": tex_path},
        {"--video": list(args.video), "--calibration": args.calibration, "--face-model": args.face_model},
    )
    render.check_output(args.out, overwrite=args.overwrite, suffixes=(".blend",))
    render.check_output(tex_path, overwrite=args.overwrite, suffixes=(".png",))
    job = target.build_target_job(
        bpy.context, args.video, height_m=args.height, focal_mm=args.focal_length,
        calibration=args.calibration, texture_size=args.texture_size, face_model=args.face_model,
        face_enhance=args.face_enhance, offsets=args.offsets,
        pins=_pins(pkg, args.person, len(args.video), "--person"),
    )  # fmt: skip
    INTERRUPT.watch(job.cancelled)
    for _ in job.steps():  # every input check runs here: a bad input stops before anything is written
        pass
    build = job.result
    if build is None and job.cancelled.is_set():
        raise Interrupted(
            f"interrupted while {job.stage}; nothing was written (the decoded videos and tracks are "
            "cached), run again to resume"
        )
    for w in build.warnings:
        sys.stderr.write(f"doasido: warning: {w}\n")
    sub(pkg, "doasido_addon.batch_commands").new_scene()
    tex_existed = tex_path.exists()
    try:
        arm, summary = target.apply_target(bpy.context, job, tex_path)
        render.save_blend(args.out)
    except BaseException:
        if not tex_existed:  # no texture left behind without its .blend
            tex_path.unlink(missing_ok=True)
        raise
    fit = build.fit
    off_max = None if fit.offsets is None else round(float(((fit.offsets**2).sum(axis=1) ** 0.5).max()), 4)
    return {
        "command": "build-target",
        "videos": [str(Path(v).resolve()) for v in args.video],
        "blend": str(args.out.resolve()),
        "texture": str(tex_path.resolve()),
        "height_m": round(fit.height_m, 4),
        "height_given_m": args.height,
        "height_source": fit.height_source,
        "shape": dict(
            zip(
                sub(pkg, "solvers.body.makehuman").SHAPE_NAMES,
                [round(float(v), 4) for v in fit.shape],
                strict=True,
            )
        ),
        "silhouette_iou": [round(v.silhouette_iou, 4) for v in fit.views],
        "keypoint_rms_px": [round(v.keypoint_rms_px, 3) for v in fit.views],
        "frames_fitted": [len(v.frames) for v in fit.views],
        "texture_size": int(build.texture.image.shape[0]),
        "texture_unseen_fraction": round(float(build.texture.unseen_fraction), 4),
        "face_fused": build.face is not None,
        "face_enhanced": build.face is not None and build.face_enhance,
        "face_chosen": None if build.face is None else build.face.chosen,
        "offsets_max_m": off_max,
        "offsets_s": round(fit.timings_s["offsets"], 3) if "offsets" in fit.timings_s else None,
        "warnings": build.warnings,
        "input_checks": [v.summary() for v in build.checks.views] if build.checks is not None else None,
        "timings_s": {k: round(v, 3) for k, v in build.timings.items()},
        "summary": summary,
        "armature": arm.name,
    }


def cmd_transfer(pkg, args):
    """Run the end-to-end transfer on a new scene; the report is written and returned."""
    import bpy

    tf = sub(pkg, "doasido_addon.transfer.job")
    settings = tf.TransferSettings(
        target_height_m=args.target_height, calibration=args.calibration,
        contacts=args.contacts,
        foot_lock=args.foot_lock, render_height=args.render_height, denoise=not args.no_denoise,
        blend=args.blend_mode, frames=args.frames, quality=not args.no_quality, cluster=args.ray,
        source_pin=(_pins(pkg, args.person, 1, "--person", one=True) or [None])[0],
        target_pins=_pins(pkg, args.target_person, len(args.target), "--target-person"),
    )  # fmt: skip
    if args.samples is not None:
        settings.samples = args.samples
    outputs = tf.TransferOutputs(
        mp4=args.out, report=args.report, blend=args.blend, png_dir=args.png_dir, overwrite=args.overwrite
    )
    job = tf.TransferJob(args.source, args.target, settings, outputs)
    INTERRUPT.watch(job.cancelled)
    sub(pkg, "doasido_addon.batch_commands").new_scene()
    last = [None]

    def progress(j):
        if j.stage != last[0]:
            last[0] = j.stage
            sys.stderr.write(f"doasido: {j.stage} ...\n")

    report = job.run_blocking(bpy.context, progress)
    if job.render_job is not None:  # --ray job: the farm's commands
        return render_job_report(pkg, job.render_job)
    if report is None and job.cancelled.is_set():
        raise Interrupted(job.interrupted_message())
    for name in tf.STAGES:
        st = job.status[name]
        sys.stderr.write(f"doasido: {tf.STAGE_LABELS[name]}: {st.state}, {st.seconds:.1f} s. {st.summary}\n")
    return report


#: ``--ray job``: frames per render-frames command.
FARM_CHUNK = 24


def render_job_report(pkg, done):
    """What ``transfer --ray job`` prints: the job folder, its frames, one command per chunk."""
    cluster = sub(pkg, "solvers.pipeline.cluster")
    chunks = cluster.chunk_frames(done.frames, -(-len(done.frames) // FARM_CHUNK))
    return {
        "command": "transfer",
        "render_job": str(Path(done.job).resolve()),
        "frames": done.frames,
        "chunk_commands": [" ".join(cluster.render_frames_command(done.job, f"{a}-{b}")) for a, b in chunks],
        "then": "run the same transfer command again without --ray: it encodes and reports",
    }


def cmd_render_frames(pkg, args):
    """Render frames A-B of a render job folder (a Ray worker's or a render farm's chunk)."""
    farm = sub(pkg, "doasido_addon.transfer.farm")
    cancelled = threading.Event()
    INTERRUPT.watch(cancelled)
    return farm.render_job_frames(args.job, args.frames, threads=args.threads, cancelled=cancelled)


#: transfer-batch: a shot's keys that are lists of values (repeated options).
_SHOT_LISTS = ("target", "target_person", "target_person_box")


def shot_argv(shot, index):
    """One shot of ``--shots`` (an object of transfer arguments) as ``transfer`` command-line words.

    Keys are the option names without dashes (``source``, ``target`` (a list), ``out``, ``report``,
    ``target_height``, ``overwrite`` (true/false) ...).

    Raises:
        _UsageError: not an object, or a value that is not a string, number, true/false or list.
    """
    if not isinstance(shot, dict) or not shot:
        raise _UsageError(f"--shots: shot {index} is not an object of transfer arguments")
    argv = ["transfer"]
    for key, value in shot.items():
        flag = "--" + str(key).replace("_", "-")
        values = value if isinstance(value, list) else [value]
        for v in values:
            if isinstance(v, bool):
                if v:
                    argv.append(flag)
            elif isinstance(v, str | int | float):
                argv += [flag, str(v)]
            else:
                raise _UsageError(
                    f"--shots: shot {index}: {key} must be a string, number, true/false or list"
                )
    return argv


def cmd_transfer_batch(pkg, args):
    """Run every shot's transfer in turn (each on a new scene); one report per shot, and a summary."""
    import time

    try:
        shots = json.loads(Path(args.shots).read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise sub(pkg, "solvers.errors").SolverInputError(
            f"--shots {args.shots}: not a JSON file ({err})"
        ) from None
    if not isinstance(shots, list) or not shots:
        raise sub(pkg, "solvers.errors").SolverInputError(f"--shots {args.shots}: give a JSON list of shots")
    parser = build_parser()
    parsed = []
    for i, shot in enumerate(shots, start=1):
        try:
            shot_args = parser.parse_args(shot_argv(shot, i))
        except _UsageError as err:
            raise sub(pkg, "solvers.errors").SolverInputError(f"--shots shot {i}: {err}") from None
        if args.ray and not shot_args.ray:
            shot_args.ray = args.ray
        parsed.append(shot_args)
    results = []
    t0 = time.perf_counter()
    for i, shot_args in enumerate(parsed, start=1):
        if INTERRUPT.count:
            break
        t1 = time.perf_counter()
        entry = {"shot": i, "source": str(shot_args.source), "report": str(shot_args.report)}
        try:
            report = cmd_transfer(pkg, shot_args)
            entry.update(ok=True, frames=report.get("frames"), out=report.get("out"),
                         warnings=len(report.get("warnings", [])))  # fmt: skip
        except sub(pkg, "solvers.errors").DoAsIDoError as err:
            if INTERRUPT.count:
                raise
            entry.update(ok=False, error=str(err))
            sys.stderr.write(f"doasido: shot {i}: error: {err}\n")
        entry["seconds"] = round(time.perf_counter() - t1, 3)
        results.append(entry)
    summary = {"command": "transfer-batch", "shots": results, "ok": sum(r["ok"] for r in results),
               "failed": sum(not r["ok"] for r in results), "seconds": round(time.perf_counter() - t0, 3),
               "ray": args.ray}  # fmt: skip
    if args.summary is not None:
        sub(pkg, "solvers.pipeline.records").write_json(args.summary, summary)
    return summary


def cmd_bench_target(pkg, args):
    """Render a textured turnaround of a known body, build the target back, score it (bench/bench_target)."""
    bench = _bench_module(pkg, "bench_target")
    if args.shape is None:
        args.shape = bench.DEFAULT_SHAPE
    return bench.run(pkg, args)


def cmd_bench_retarget(pkg, args):
    """Retarget a BVH onto a body of another height; score ours and the naive copy (bench/bench_retarget)."""
    return _bench_module(pkg, "bench_retarget").run(pkg, args)


def _scene_command(name):
    """A command of ``doasido_addon/batch_commands.py`` (it takes the parsed arguments only)."""

    def run(pkg, args):
        return getattr(sub(pkg, "doasido_addon.batch_commands"), name)(args)

    return run


COMMANDS = {
    "body": _scene_command("cmd_body"),
    "demo": _scene_command("cmd_demo"),
    "bvh": _scene_command("cmd_bvh"),
    "bench-motion": cmd_bench_motion,
    "bench-multiview": cmd_bench_multiview,
    "bench-contacts": cmd_bench_contacts,
    "build-target": cmd_build_target,
    "retarget": _scene_command("cmd_retarget"),
    "bench-target": cmd_bench_target,
    "bench-retarget": cmd_bench_retarget,
    "transfer": cmd_transfer,
    "render-frames": cmd_render_frames,
    "transfer-batch": cmd_transfer_batch,
}


#: The input files of the bench commands: none may lie in the folder the bench writes (--out).
BENCH_INPUTS = {
    "bench-motion": ("motion",),
    "bench-contacts": ("trc", "grf"),
    "bench-retarget": ("motion",),
    "bench-multiview": ("views",),
}


def _check_bench_inputs(pkg, args):
    """Refuse a bench whose --out folder holds one of its inputs (it owns and rewrites that folder)."""
    if args.command not in BENCH_INPUTS:
        return
    out = os.path.realpath(args.out)
    for name in BENCH_INPUTS[args.command]:
        value = getattr(args, name, None)
        if value is None:
            continue
        inp = os.path.realpath(value)
        if inp == out or inp.startswith(out.rstrip(os.sep) + os.sep):
            raise sub(pkg, "solvers.errors").OutputError(
                f"--out {args.out} holds the --{name} input {value}: choose another output folder "
                "(--overwrite replaces earlier outputs, never an input)"
            )


def main(argv=None):
    """Parse, run, report JSON on stdout; one-line error and exit 2 on expected failures.

    Ctrl-C at any point (even while bpy loads) ends with one line and exit status 130; a transfer or a
    build stops at its next step with its caches intact (see :class:`_Interrupt`).
    """
    global INTERRUPT
    argv = sys.argv if argv is None else argv
    INTERRUPT = _Interrupt()
    try:
        with INTERRUPT.installed():
            return _main(argv)
    except Interrupted as done:
        sys.stderr.write(f"doasido: {done}\n")
    except KeyboardInterrupt:
        sys.stderr.write(
            "doasido: interrupted; run again to resume (an output is written whole or not at all)\n"
        )
    return EXIT_INTERRUPTED


def _main(argv):
    try:
        import bpy  # noqa: F401
    except ImportError:
        sys.stderr.write("doasido: error: run inside Blender (-b -P) or with the bpy module installed\n")
        return 2
    try:
        args = build_parser().parse_args(script_args(argv))
    except _UsageError as err:
        sys.stderr.write(f"doasido: error: {err}\n")
        return 2
    pkg = load_package()
    try:
        with _stdout_to_stderr():  # Blender's own messages (file reads, renders) must not mix into the JSON
            _check_limits(pkg, args)
            _check_bench_inputs(pkg, args)
            report = COMMANDS[args.command](pkg, args)
    except sub(pkg, "solvers.errors").DoAsIDoError as err:
        if INTERRUPT.count:  # a step that stopped early may report that as its error
            raise Interrupted("interrupted; what finished is cached, run again to resume") from None
        sys.stderr.write(f"doasido: error: {err}\n")
        return 2
    if INTERRUPT.count:  # Ctrl-C swallowed by Blender (a render) in a command that cannot stop early
        raise Interrupted("interrupted; the outputs written are complete, run again for the rest")
    sys.stdout.write(json.dumps(report, indent=2) + "\n")
    return 0


@contextlib.contextmanager
def _stdout_to_stderr():
    """Send file descriptor 1 (C code's stdout included) to stderr for the duration."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no real stdout (embedded): nothing to protect
        yield
        return
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


if __name__ == "__main__":
    sys.exit(main())
