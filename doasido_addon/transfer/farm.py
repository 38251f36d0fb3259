"""The render as a job other machines can run: a job folder, and ``batch.py render-frames`` (issue #17).

When the transfer renders on a cluster (``--ray ADDRESS``), the render stage writes a **job folder**
beside its frame cache (``render/<key>/job/``): ``job.blend``, the scene set up for the render (camera,
lights, shadow catchers, the compositor with the character's grade, the packed texture) and
``job.json``, each frame's output files and the floor its shadow falls on. Any process that has this
environment and sees the cache folder renders a range of it with

    .venv/bin/python doasido_addon/batch.py render-frames --job DIR --frames A-B

(what the Ray workers run, and what a render-farm manager such as Flamenco, Deadline or OpenCue can
run per chunk). A frame whose two files (the composited frame and the character's layer) are already
there is skipped, each file is written atomically, so a worker lost half-way and run again, or a job
interrupted and resumed, only renders what is missing and never keeps half a frame.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import bpy

from ...solvers.errors import OutputError, SolverInputError
from ...solvers.io.atomic import write_atomically
from ..render.still import write_atomically as write_blend_atomically

#: The job folder's files.
JOB_BLEND = "job.blend"
JOB_JSON = "job.json"
#: Bump when job.json's meaning changes (an old worker refuses a newer job).
JOB_VERSION = 1


def write_render_job(scene, folder, frames, files, floors, *, mesh, fg_node):
    """Write the job folder for ``frames`` of the render set up in ``scene``.

    Args:
        scene: the transfer's scene, set up for the render (the render stage's ``_setup`` and grade).
        folder: the render cache folder; the job goes to ``folder / "job"``.
        frames: the scene frames to render.
        files: ``{frame: (frame png, character layer png)}`` for every frame.
        floors: ``{frame: floor height, metres}`` (the surface its shadow falls on).
        mesh: the Target's mesh object (the render border follows it).
        fg_node: the compositor's File Output node of the character's layer.

    Returns:
        The job folder.
    """
    job = Path(folder) / "job"
    job.mkdir(parents=True, exist_ok=True)
    for img in bpy.data.images:  # a texture made in memory travels inside job.blend
        if img.source == "GENERATED" or (img.is_dirty and not img.packed_file and img.source == "FILE"):
            img.pack()
    write_blend_atomically(
        job / JOB_BLEND,
        lambda tmp: bpy.ops.wm.save_as_mainfile(
            filepath=str(tmp), check_existing=False, copy=True, compress=False, relative_remap=False
        ),
    )
    spec = {
        "version": JOB_VERSION,
        "scene": scene.name,
        "mesh": mesh.name,
        "fg_node": fg_node.name,
        "frames": {str(f): {"png": str(files[f][0]), "fg": str(files[f][1]), "floor_z": float(floors[f])}
                   for f in frames},
    }  # fmt: skip
    text = json.dumps(spec, indent=1) + "\n"
    write_atomically(job / JOB_JSON, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    return job


def read_job(job_dir):
    """The job's spec (``job.json``).

    Raises:
        SolverInputError: not a job folder, or one written by another version.
    """
    path = Path(job_dir) / JOB_JSON
    try:
        spec = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        raise SolverInputError(f"{job_dir} is not a render job folder (no readable {JOB_JSON})") from None
    if spec.get("version") != JOB_VERSION or not (Path(job_dir) / JOB_BLEND).is_file():
        raise SolverInputError(f"{job_dir}: a job of another doasido version, or {JOB_BLEND} is missing")
    return spec


def parse_frames(text, spec):
    """``A-B`` (or ``A``) as the job's frames in that range, in order.

    Raises:
        SolverInputError: not ``A-B`` with A ≤ B, or no frame of the job in the range.
    """
    try:
        a, _, b = str(text).partition("-")
        lo, hi = int(a), int(b or a)
    except ValueError:
        raise SolverInputError(f"--frames {text}: give a range A-B of scene frames, e.g. 1-48") from None
    if hi < lo:
        raise SolverInputError(f"--frames {text}: the range ends before it starts")
    frames = sorted(int(f) for f in spec["frames"] if lo <= int(f) <= hi)
    if not frames:
        have = sorted(int(f) for f in spec["frames"])
        raise SolverInputError(f"--frames {text}: the job has no frame there (it has {have[0]}-{have[-1]})")
    return frames


def render_job_frames(job_dir, frames_text, *, threads=0, cancelled=None):
    """Render the job's frames in ``frames_text`` (``A-B``) that are not there yet (the worker's side).

    Opens ``job.blend`` (the current file is replaced: run it in its own process), renders each missing
    frame with its render border, writes both files atomically.

    Args:
        job_dir: the job folder.
        frames_text: ``A-B``.
        threads: Cycles threads (0: all of the machine's).
        cancelled: a ``threading.Event`` that stops between frames, or None.

    Returns:
        JSON-able: ``frames`` (asked), ``rendered``, ``skipped`` (already there), ``seconds``, ``pid``,
        ``host``.
    """
    import socket
    import time

    from ..render import border as composite_border
    from .render import _render_still

    spec = read_job(job_dir)
    frames = parse_frames(frames_text, spec)
    todo = [f for f in frames if not _done(spec["frames"][str(f)])]
    out = {"frames": frames, "rendered": [], "skipped": sorted(set(frames) - set(todo)), "seconds": 0.0,
           "pid": os.getpid(), "host": socket.gethostname()}  # fmt: skip
    if not todo:
        return out
    t0 = time.perf_counter()
    bpy.ops.wm.open_mainfile(filepath=str(Path(job_dir) / JOB_BLEND), load_ui=False)
    scene = bpy.data.scenes[spec["scene"]]
    mesh = bpy.data.objects[spec["mesh"]]
    fg_node = scene.compositing_node_group.nodes[spec["fg_node"]]
    # Each worker writes the character's layer into its own folder (a still writes "fg_.png").
    fg_node.directory = str(Path(job_dir) / f".fg-{socket.gethostname()}-{os.getpid()}") + os.sep
    r = scene.render
    r.threads_mode, r.threads = ("FIXED", int(threads)) if threads else ("AUTO", r.threads)
    for f in todo:
        if cancelled is not None and cancelled.is_set():
            break
        item = spec["frames"][str(f)]
        scene.frame_set(f)
        composite_border.fit_render_border(scene, [mesh], frames=[f], floor_z=item["floor_z"])
        _render_still(scene, Path(item["png"]), fg_node, Path(item["fg"]), f)
        out["rendered"].append(f)
    out["seconds"] = round(time.perf_counter() - t0, 3)
    return out


def _done(item):
    return Path(item["png"]).is_file() and Path(item["fg"]).is_file()


def missing_frames(job_dir):
    """The job's frames whose files are not there (after the workers ran: re-run these)."""
    spec = read_job(job_dir)
    return sorted(int(f) for f, item in spec["frames"].items() if not _done(item))


def check_job_outputs(job_dir):
    """Raise OutputError naming the frames a job left unrendered (none: it is complete)."""
    missing = missing_frames(job_dir)
    if missing:
        raise OutputError(
            f"the render job {job_dir} left {len(missing)} frames unrendered ({missing[0]}…{missing[-1]}): "
            "run the transfer again (it renders only what is missing)"
        )


__all__ = [
    "JOB_BLEND",
    "JOB_JSON",
    "check_job_outputs",
    "missing_frames",
    "parse_frames",
    "read_job",
    "render_job_frames",
    "write_render_job",
]
