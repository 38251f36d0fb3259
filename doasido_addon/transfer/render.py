"""The transfer's render and encode stages: Cycles + the compositor, one PNG per frame, then the MP4.

Stage generators ``stage(state, context, st)`` over the run's :class:`.transfer_state.TransferState`
(see :mod:`.transfer_stages`). The rendered frames are keyed per frame
(:func:`.transfer_keys.render_keys`): after the artist moves one empty, only the frames whose motion
moved are rendered again. The render cache key hashes this module's source (``RENDER_SHALLOW``).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import bpy
import numpy as np

from ...solvers.errors import FootageError, OutputError, SceneError
from ...solvers.pipeline.frames import render_size
from ...solvers.pipeline.records import read_json, write_image, write_json
from ..scene import body
from .blend import link_or_copy
from .keys import SUPPORT_KEY, appearance_key, grade_key, key_digest, render_keys

#: The character's blown share the grade may always allow (besides 1.5 x the target footage's).
MIN_BLOWN_ALLOWED = 0.001
#: Margin around the footprint of a raised surface's shadow catcher, metres.
SUPPORT_MARGIN_M = 0.5


def render(state, context, st):
    """Render every frame not in the render cache (``render/<key>/``); Poisson-blend them if asked.

    Sets ``state.frame_pngs`` (the frames in order), ``state.fg_pngs`` (the graded character's straight
    RGBA layer of each) and ``state.render_numbers``.
    """
    from ..render import border as composite_border

    scene = context.scene
    w, h = _setup(state, context)
    n = state.footage.n_frames
    if state.settings.frames is not None:
        n = min(n, state.settings.frames)
    scene.frame_start, scene.frame_end = 1, n
    frames = list(range(1, n + 1))
    glob, keys = render_keys(scene, state, frames)
    grade = yield from _grade(state, context, frames, glob, keys)
    graded = grade_key(grade)
    keys = {f: key_digest(k, graded)[:24] for f, k in keys.items()}  # a new grade renders anew
    folder = state.cache_dir / "render" / glob
    folder.mkdir(parents=True, exist_ok=True)
    mesh = state.target_arm.doasido.mesh
    settings = scene.render.image_settings
    saved = (scene.render.filepath, settings.media_type, settings.file_format, settings.color_mode)
    settings.media_type = "IMAGE"
    settings.file_format = "PNG"
    settings.color_mode = "RGB"
    settings.color_depth = "8"
    # The graded character's layer beside every frame: the Poisson blend's foreground and the quality
    # stage's person mask (the appearance of the character in the output, issue #15).
    fg_node = _add_foreground_output(scene, folder)
    state.frame_pngs, state.fg_pngs = [], []
    rendered, reused, seconds, borders = 0, 0, 0.0, []
    keep = scene.frame_current
    cluster = None
    try:
        if state.settings.cluster:
            try:
                cluster = yield from _render_on_cluster(state, scene, folder, frames, keys, mesh, fg_node)
            finally:
                if state.cluster_session is not None:
                    state.cluster_session.close()
                    state.cluster_session = None
        for f in frames:
            state.check_cancel()
            path = folder / f"frame_{f:05d}_{keys[f]}.png"
            fg = folder / f"fg_{f:05d}_{keys[f]}.png"
            if path.is_file() and fg.is_file():
                reused += 1
                state.frame_pngs.append(path)
                state.fg_pngs.append(fg)
                continue
            t0 = time.perf_counter()
            scene.frame_set(f)
            border = composite_border.fit_render_border(
                scene, [mesh], frames=[f], floor_z=_floor_at(state, f)
            )
            borders.append(1.0 if border is None else border.fraction)
            _render_still(scene, path, fg_node, fg, f)
            seconds += time.perf_counter() - t0
            rendered += 1
            state.frame_pngs.append(path)
            state.fg_pngs.append(fg)
            state.progress = state.share(len(state.frame_pngs) / n)
            yield state.progress
    finally:
        for ob in state.hidden_for_render:  # the artist's other bodies as they were
            ob.hide_render = False
        fg_node.id_data.nodes.remove(fg_node)
        scene.render.filepath = saved[0]
        settings.media_type, settings.file_format = saved[1], saved[2]
        try:
            settings.color_mode = saved[3]
        except TypeError:
            pass
        scene.frame_set(keep)
    if state.settings.blend == "poisson":
        yield from _poisson(state, folder, frames, keys)
    if cluster is not None:  # the loop found the cluster's frames on disk: they were rendered, not reused
        rendered, reused, seconds = cluster["rendered"], reused - cluster["rendered"], cluster["seconds"]
    if reused == n:
        st.state = "cached"
    state.render_numbers = {
        "resolution": [w, h],
        "frames": n,
        "frames_rendered": rendered,
        "frames_from_cache": reused,
        "s_per_frame": round(seconds / rendered, 3) if rendered else None,
        "render_border_fraction_mean": round(float(np.mean(borders)), 4) if borders else None,
        "samples": state.settings.samples,
        "denoise": state.settings.denoise,
        "blend": state.settings.blend,
        "cache": str(folder),
        "grade": grade,
        "cluster": None if cluster is None else cluster["report"],
    }
    st.numbers = dict(state.render_numbers)
    per = f", {seconds / rendered:.2f} s/frame" if rendered else ""
    st.summary = f"{w}x{h}: {rendered} frames rendered, {reused} from the cache{per}"


class RenderJobWritten(Exception):  # noqa: N818 - a stop, not an error
    """``--ray job``: the render job folder is written and the run stops before rendering.

    Attributes:
        job: the job folder.
        frames: the scene frames still to render.
    """

    def __init__(self, job, frames):
        super().__init__(f"render job {job}: {len(frames)} frames to render")
        self.job = job
        self.frames = list(frames)


def _render_on_cluster(state, scene, folder, frames, keys, mesh, fg_node):
    """Render the frames not in the cache on the Ray cluster ``settings.cluster`` (a worker thread waits).

    Writes the job folder (``farm.write_render_job``), dispatches it (``solvers.pipeline.cluster``) and
    checks every frame came back. Returns ``{"report": ClusterRun.as_report(), "rendered", "seconds"}``,
    or None when nothing was missing.
    """
    import time

    from ...solvers.pipeline.cluster import run_render_job
    from .farm import check_job_outputs, write_render_job

    files = {
        f: (folder / f"frame_{f:05d}_{keys[f]}.png", folder / f"fg_{f:05d}_{keys[f]}.png") for f in frames
    }
    todo = [f for f in frames if not (files[f][0].is_file() and files[f][1].is_file())]
    if not todo:
        return None
    t0 = time.perf_counter()
    floors = {f: _floor_at(state, f) for f in frames}
    job = write_render_job(scene, folder, frames, files, floors, mesh=mesh, fg_node=fg_node)
    if state.settings.cluster == "job":  # a render farm renders it: stop here
        raise RenderJobWritten(job, todo)
    from ...solvers.pipeline.cluster import ClusterSession

    state.cluster_session = ClusterSession(state.settings.cluster)
    run = yield from state.wait(
        lambda: run_render_job(job, todo, state.cluster_session, cancelled=state.cancelled),
        lambda: state.share(sum(files[f][0].is_file() for f in todo) / max(len(todo), 1)),
    )
    check_job_outputs(job)
    return {"report": run.as_report(), "rendered": len(todo), "seconds": time.perf_counter() - t0}


def _grade(state, context, frames, glob, keys):
    """The character's grade (``solvers.plate.grade``): from the ``grade/`` cache, or probe renders.

    Sets ``state.source_appearance`` and ``state.grade`` and puts the grade on the compositor.

    Returns:
        The grade's record (JSON-able, the report's ``render.grade``).
    """
    from ...solvers.plate.grade import CharacterGrade, fit_grade, identity_grade
    from ...solvers.quality.appearance import appearance_from_record, appearance_record
    from ..render import border as composite_border
    from ..render import nodes as composite_nodes
    from ..render import probe as render_probe

    scene = context.scene
    probes = render_probe.probe_frames(len(frames))
    target = None if state.target_appearance is None else appearance_record(state.target_appearance)
    key = key_digest("grade", glob, [keys[f] for f in probes], appearance_key(target))
    path = state.cache_dir / "grade" / f"{key[:40]}.json"
    rec = read_json(path)
    if rec is not None and appearance_from_record(rec.get("source_actor")) is not None:
        state.source_appearance = appearance_from_record(rec["source_actor"])
        state.grade = CharacterGrade.from_record(rec)
        composite_nodes.set_character_grade(scene, state.grade)
        render_probe.scale_plate_lights(scene, state.grade.sun_scale, state.grade.ambient_scale)
        return rec
    state.source_appearance = yield from state.wait(lambda: source_appearance(state))
    mesh = state.target_arm.doasido.mesh

    def border(f):
        composite_border.fit_render_border(scene, [mesh], frames=[f], floor_z=_floor_at(state, f))

    probe, counts = render_probe.probe_character(scene, state.target_arm, probes, border)
    black = state.lighting.black_rgb
    if probe.torso_sun.shape[0] + probe.legs_sun.shape[0] == 0:
        plain = identity_grade(black)
        note = ("the character was not seen in the probe frames: no grade",)
        grade = CharacterGrade(plain.slope_rgb, plain.offset_rgb, plain.power, notes=note)
        state.warnings.append("the character's grade was not fitted: it was not seen in the probe frames")
    else:
        src, tgt = state.source_appearance, state.target_appearance
        lstar = {r: None if getattr(src, r).median_lab is None else getattr(src, r).median_lab[0]
                 for r in ("torso", "legs")}  # fmt: skip
        lab = None if tgt is None else {r: getattr(tgt, r).median_lab for r in ("torso", "legs")}
        spread = {r: getattr(src, r).lstar_spread for r in ("torso", "legs")}
        allowed = max(MIN_BLOWN_ALLOWED, 1.5 * (tgt.blown_share or 0.0) if tgt is not None else 0.0)
        grade = fit_grade(probe, lstar, lab, black, source_spread=spread, blown_allowed=allowed,
                          tone=composite_nodes.rolloff_lut())  # fmt: skip
    # The grade as the cache holds it (its record's rounding): a re-run, or a render worker opening the
    # job's .blend, then renders with exactly the numbers of this run.
    grade = CharacterGrade.from_record(json.loads(json.dumps(grade.as_record())))
    state.grade = grade
    composite_nodes.set_character_grade(scene, grade)
    render_probe.scale_plate_lights(scene, grade.sun_scale, grade.ambient_scale)
    rec = {**grade.as_record(), "probe_frames": probes, "probe_pixels": counts,
           "source_actor": appearance_record(state.source_appearance), "target": target}  # fmt: skip
    write_json(path, rec)
    return rec


def source_appearance(state, max_frames=48):
    """How the source actor looks in the source footage (``AppearanceStats``; no bpy: a worker thread)."""
    from ...solvers.pipeline.target_build import footage_appearance

    return footage_appearance([state.footage], [state.track], state.cancelled, max_frames)


def _setup(state, context):
    """Render settings, the plate's lighting, the shadow catchers, the compositor; hide what must not render.

    Returns:
        The output's (width, height), pixels.
    """
    import cv2

    from ...solvers.plate.lighting import estimate_lighting
    from ..render import composite
    from ..render import lighting as composite_lighting
    from ..render import nodes as composite_nodes
    from ..render.probe import make_diffuse

    scene = context.scene
    info = state.footage
    seq = state.plate
    w, h = render_size(info.width, info.height, state.settings.render_height)
    composite.setup_render(
        scene, resolution=(w, h), samples=state.settings.samples, denoise=state.settings.denoise
    )
    mid = seq.first_frame.with_name(seq.first_frame.name.replace("000001", f"{info.n_frames // 2 + 1:06d}"))
    bgr = cv2.imread(str(mid if mid.is_file() else seq.first_frame), cv2.IMREAD_COLOR)
    if bgr is None:
        raise FootageError(f"the plate frame {mid} is unreadable: delete {seq.frames_dir}")
    est = estimate_lighting(bgr[..., ::-1])
    state.lighting = est
    floor = composite_lighting.add_shadow_catcher(scene)
    raised = support_catchers(scene, state.levels[1:])
    lo = state.source_motion.first_frame
    for ob, lv in zip([floor, *raised], state.levels, strict=True):
        key_visibility(ob, lv.frames, lo)
    composite_lighting.apply_lighting(scene, est)
    composite_nodes.build_compositor(scene, seq.first_frame, seq.n_frames, lighting=est)
    make_diffuse(state.target_arm.doasido.mesh)  # the texture holds the target's shading: no highlights
    for ob in (state.source_arm, state.source_arm.doasido.mesh):
        if ob is not None:
            ob.hide_render = True
    for ob in scene.objects:
        if ob.type == "EMPTY" and ob.doasido.role == "CONTACT":
            ob.hide_render = True
    state.hidden_for_render = hide_other_bodies(state, scene)
    return w, h


def hide_other_bodies(state, scene):
    """Hide every doasido body but the Target (and the Source) for the render, with a warning.

    Returns:
        The objects hidden, to show again after the render. The scene's own objects, which the
        artist placed on purpose, keep rendering.
    """
    keep = {state.target_arm, state.source_arm}
    hidden, names = [], []
    for ob in scene.objects:
        arm = body.body_of(ob)
        if arm is None or arm in keep or ob.hide_render:
            continue
        hidden.append(ob)
        ob.hide_render = True
        if arm.name not in names:
            names.append(arm.name)
    for name in names:
        state.warnings.append(
            f"the body '{name}' was hidden for the render: only the Target renders (delete it, or "
            "make it the Target, if it should be in the shot)"
        )
    return hidden


def _floor_at(state, frame):
    """Height of the surface the person stands on at a scene frame (its catcher takes the shadow)."""
    i = frame - state.run_first_frame
    for lv in state.levels:
        if 0 <= i < lv.frames.shape[0] and lv.frames[i]:
            return float(lv.height)
    return 0.0


def _poisson(state, folder, frames, keys):
    """The paper's Poisson post-pass on every rendered frame (cached beside them)."""
    import cv2

    from ...solvers.plate.blend import poisson_blend

    out = []
    for f, path in zip(frames, state.frame_pngs, strict=True):
        p_path = folder / f"poisson_{f:05d}_{keys[f]}.png"
        if not p_path.is_file():
            comp = cv2.imread(str(path), cv2.IMREAD_COLOR)
            fg = cv2.imread(str(folder / f"fg_{f:05d}_{keys[f]}.png"), cv2.IMREAD_UNCHANGED)
            if comp is None or fg is None or fg.ndim != 3 or fg.shape[2] != 4:
                raise FootageError(f"the rendered frame {path} is unreadable: delete {folder}")
            blended = poisson_blend(comp, cv2.cvtColor(fg, cv2.COLOR_BGRA2RGBA))
            write_image(p_path, blended)
        out.append(p_path)
        state.check_cancel()
        yield state.progress
    state.frame_pngs = out


def encode(state, context, st):
    """The H.264 MP4 (``--out``) and the PNG sequence (``--png-dir``) from the rendered frames."""
    from ..render.encode import encode_mp4

    outputs = state.outputs
    if outputs.mp4 is not None:
        encode_mp4(state.frame_pngs, state.footage.fps, outputs.mp4, overwrite=outputs.overwrite)
        st.numbers["mp4"] = str(Path(outputs.mp4).resolve())
    if outputs.png_dir is not None:
        out = Path(outputs.png_dir)
        out.mkdir(parents=True, exist_ok=True)
        for i, src in enumerate(state.frame_pngs, start=1):
            link_or_copy(src, out / f"frame_{i:04d}.png")
        st.numbers["png_dir"] = str(out.resolve())
    if not st.numbers:
        st.state = "skipped"
    st.summary = ", ".join(f"{k} {v}" for k, v in st.numbers.items()) or "no video asked for"
    yield state.progress


# ------------------------------------------------------------------------------------------- scene
def support_catchers(scene, levels):
    """Shadow catchers on the raised surfaces the source stood on (a box top), over their footprints.

    The ground (z = 0) has composite's full floor; each raised level gets a quad at its height covering
    the feet's footprint there grown by :data:`SUPPORT_MARGIN_M`. Earlier ones are replaced.
    """
    for ob in [o for o in bpy.data.objects if o.get(SUPPORT_KEY)]:
        me = ob.data
        bpy.data.objects.remove(ob)
        if me is not None and me.users == 0:
            bpy.data.meshes.remove(me)
    floor = next((o for o in scene.objects if o.get("doasido_composite") == "floor"), None)
    made = []
    for i, lv in enumerate(levels):
        (x0, y0), (x1, y1) = lv.lo - SUPPORT_MARGIN_M, lv.hi + SUPPORT_MARGIN_M
        me = bpy.data.meshes.new(f"doasido support {i + 1}")
        me.from_pydata([(x0, y0, 0.0), (x1, y0, 0.0), (x1, y1, 0.0), (x0, y1, 0.0)], [], [(0, 1, 2, 3)])
        if floor is not None and floor.data.materials:
            me.materials.append(floor.data.materials[0])
        ob = bpy.data.objects.new(f"doasido support {i + 1}", me)
        ob[SUPPORT_KEY] = i + 1
        ob.location = (0.0, 0.0, lv.height)
        ob.is_shadow_catcher = True
        scene.collection.objects.link(ob)
        made.append(ob)
    return made


def key_visibility(ob, frames, first_frame, pad=2):
    """Key ``ob.hide_render`` so it renders only on ``frames`` (grown by ``pad``).

    A surface's shadow catcher then catches shadows only while the person stands on that surface (a
    body on a box casts none on the ground far behind it, which the box would hide in reality).

    Args:
        ob: the catcher object.
        frames: (F,) bool, motion frames on the surface (frame 0 = scene frame ``first_frame``).
        first_frame: the scene frame of motion frame 0.
        pad: frames of overlap at each change.
    """
    from scipy.ndimage import binary_dilation

    on = (
        binary_dilation(np.asarray(frames, dtype=bool), iterations=pad)
        if pad > 0
        else np.asarray(frames, bool)
    )
    if ob.animation_data is not None:
        ob.animation_data_clear()
    ob.hide_render = False
    if on.all():
        return
    prev = None
    for i, v in enumerate(on):
        if v != prev:
            ob.hide_render = not bool(v)
            ob.keyframe_insert("hide_render", frame=first_frame + i)
            prev = v


def _add_foreground_output(scene, folder):
    """A File Output node writing the graded character (straight RGBA) beside the composite."""
    tree = scene.compositing_node_group
    node = tree.nodes.get("Exposure trim")
    if node is None:
        raise SceneError("the compositor has no 'Exposure trim' node: run build_compositor again")
    fo = tree.nodes.new("CompositorNodeOutputFile")
    fo.name = fo.label = "doasido foreground"
    fo.directory = str(Path(folder) / ".fg") + os.sep
    fo.file_name = "fg_"
    fo.format.media_type = "IMAGE"
    fo.format.file_format = "PNG"
    fo.format.color_mode = "RGBA"
    fo.format.color_depth = "8"
    fo.file_output_items.new("RGBA", "")
    tree.links.new(node.outputs["Image"], fo.inputs[0])
    return fo


def _render_still(scene, path, fg_node, fg_path, frame):
    """Render the current frame through the compositor to ``path`` (and the foreground), atomically."""
    from ..render.still import write_atomically

    def write(tmp):
        scene.render.filepath = str(tmp)
        return bpy.ops.render.render(write_still=True, scene=scene.name)

    fg_dir = None if fg_node is None else Path(fg_node.directory)
    if fg_dir is not None:  # a still render's File Output writes "fg_.png" (no frame number): one at a time
        shutil.rmtree(fg_dir, ignore_errors=True)
    write_atomically(path, write)
    if fg_dir is not None:
        made = sorted(fg_dir.glob("*.png")) if fg_dir.is_dir() else []
        if len(made) != 1:
            raise OutputError(f"Blender wrote no foreground layer for frame {frame}")
        os.replace(made[0], fg_path)


__all__ = [
    "SUPPORT_MARGIN_M",
    "RenderJobWritten",
    "encode",
    "hide_other_bodies",
    "key_visibility",
    "render",
    "support_catchers",
]
