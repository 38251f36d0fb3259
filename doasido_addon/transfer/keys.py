"""The transfer's cache keys: what each cached stage's result depends on (issue #12).

A key is :func:`solvers.io.cache_key.stable_digest` of its parts: never a float's ``repr``; measured values
are quantised to integers first (:func:`levels_key`, :func:`lighting_key`, :func:`scene_objects_key`),
so last-bit differences between machines and −0.0 against 0.0 do not change it; and it covers the code
(each stage's modules and all they import), the model and body files and the library versions.

The cached stages' keys: :func:`estimate_key` (the Source's motion), :func:`target_key` (the Target's
shape and texture) and :func:`render_keys` (one per output frame); the plate's is the mask digest of
``solvers.plate``.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np

from ..scene import body

#: The code each cached stage's result depends on: these modules and, through ``solvers.io.cache_key``,
#: every module of the package they import (issue #12: a change in ``landmarks.py`` must not reuse a
#: stale estimate). The render also hashes ``transfer_render.py`` alone (its stage code lives there).
STAGE_CODE = {
    "estimate": ("doasido_addon/scene/motion.py", "solvers/pipeline/source_motion.py"),
    "target": ("doasido_addon/scene/target.py", "solvers/pipeline/target_build.py"),
    "render": (
        "doasido_addon/render/composite.py",
        "doasido_addon/render/probe.py",
        "doasido_addon/render/still.py",
        "doasido_addon/scene/body.py",
    ),
}
#: Files the render key hashes by content alone (their imports not followed).
RENDER_SHALLOW = ("doasido_addon/transfer/render.py",)
#: Libraries whose version changes a stage's numbers (decoding, the pose model, the solvers, Cycles).
KEY_LIBRARIES = ("numpy", "scipy", "opencv-contrib-python-headless", "onnxruntime")
_CODE_DIGESTS: dict = {}
#: Custom property of the shadow catchers on raised surfaces (their own key part: the levels).
SUPPORT_KEY = "doasido_transfer_support"
#: Bump when a stage's cached output would differ for the same inputs.
CACHE_VERSION = 1
#: Quantisation of a frame's target pose (radians) and root (metres) in its render key: changes below
#: these are invisible (0.006°, 0.1 mm), and a re-solve after moving one empty moves the other windows'
#: frames by less, so they keep their cached renders.
KEY_RAD = 1e-4
KEY_M = 1e-4


def key_digest(*parts):
    """The canonical, machine-independent digest of a cache key's parts (``solvers.io.cache_key``)."""
    from ...solvers.io.cache_key import stable_digest

    return stable_digest(*parts)


def stage_code_digest(stage):
    """Digest of the code (and library versions) a cached stage's result depends on."""
    from ...solvers.io.cache_key import code_digest, library_versions

    if stage not in _CODE_DIGESTS:
        shallow = RENDER_SHALLOW if stage == "render" else ()
        _CODE_DIGESTS[stage] = key_digest(
            code_digest(*STAGE_CODE[stage], shallow=shallow), library_versions(*KEY_LIBRARIES)
        )[:24]
    return _CODE_DIGESTS[stage]


def model_files_digest(pose_model):
    """Digest of the data files the pose pass and the body depend on (ONNX models, body asset)."""
    from ...solvers.body.assets import default_asset_path
    from ...solvers.io.cache_key import file_digest
    from ...solvers.source.blazepose import split_variant
    from ...solvers.source.pose_models import model_path

    names = ("pose_detection", f"pose_landmark_{split_variant(pose_model)[0]}")
    return key_digest([file_digest(model_path(n)) for n in names], file_digest(default_asset_path()))[:24]


def levels_key(levels):
    """The support levels as key parts: heights to 0.1 mm, footprints to 1 mm, frames as bits.

    Integers, never ``repr`` of a float: a level at -0.00001 m and one at 0.0 m are the same picture.
    """
    from ...solvers.io.cache_key import quantised

    return [
        (int(quantised(lv.height, 1e-4)), quantised(lv.lo, 1e-3), quantised(lv.hi, 1e-3),
         np.packbits(np.asarray(lv.frames, bool)).tobytes())
        for lv in levels
    ]  # fmt: skip


#: Object types that show in a render (the scene's own objects are part of the render key).
RENDERED_TYPES = ("MESH", "CURVE", "CURVES", "SURFACE", "META", "FONT", "LIGHT", "VOLUME", "POINTCLOUD")


def scene_objects_key(scene):
    """Key parts of the objects the artist put in the scene that render (not doasido's own).

    Per object: name, type, data name, placement (0.001 mm), its Action's name, and for a mesh its
    vertex count and coordinates; doasido bodies, contact empties and the compositor's floor, sun and
    support catchers are keyed elsewhere or hidden.
    """
    from ...solvers.io.cache_key import quantised
    from ..render.lighting import OWNER_KEY

    parts = []
    for ob in sorted(scene.objects, key=lambda o: o.name):
        if ob.type not in RENDERED_TYPES or ob.hide_render or body.body_of(ob) is not None:
            continue
        if ob.get(OWNER_KEY) or ob.get(SUPPORT_KEY):
            continue
        item = [ob.name, ob.type, getattr(ob.data, "name", ""), quantised(np.array(ob.matrix_world), 1e-6)]
        ad = ob.animation_data
        item.append(ad.action.name if ad is not None and ad.action is not None else "")
        if ob.type == "MESH":
            co = np.empty(len(ob.data.vertices) * 3, np.float32)
            ob.data.vertices.foreach_get("co", co)
            item.append(quantised(co, 1e-6))
        parts.append(item)
    return parts


def grade_key(grade):
    """The character grade's part of a frame's render key: its record's numbers, quantised (1e-6)."""
    from ...solvers.io.cache_key import quantised

    values = [
        *grade["slope_rgb"],
        *grade["offset_rgb"],
        grade["power"],
        grade["sun_scale"],
        grade["ambient_scale"],
    ]
    return quantised(values, 1e-6)


def appearance_key(rec):
    """A person's appearance record (``appearance_record``), quantised for a key; None gives "none".

    Medians to 1e-3 L*/a*/b* (-1e9 where a region had no pixel), the blown share to 1e-6, counts as they are.
    """
    from ...solvers.io.cache_key import quantised

    if rec is None:
        return "none"
    regions = []
    for r in ("torso", "legs"):
        lab = rec[r]["median_lab"]
        regions.append([quantised(lab if lab is not None else [-1e9] * 3, 1e-3), rec[r]["pixel_count"]])
    share = rec["blown_share"]
    return [regions, int(quantised(-1.0 if share is None else share, 1e-6)), rec["frames"]]


def lighting_key(est):
    """A :class:`~solvers.plate.lighting.LightingEstimate` as integer key parts (1e-6 steps), or None."""
    from ...solvers.io.cache_key import quantised

    if est is None:
        return None
    values = np.concatenate(
        [np.ravel(np.asarray(getattr(est, f.name), dtype=np.float64)) for f in fields(est)]
    )
    return quantised(values, 1e-6)


def estimate_key(ref, settings):
    """The Source motion's key: the footage, its focal length, the pose model and pin, code and models.

    Args:
        ref: the source's ``solvers.pipeline.source_motion.FootageRef``.
        settings: the ``transfer.TransferSettings``.
    """
    from ...solvers.io.cache_key import quantised
    from ...solvers.source.tracking import pin_tag

    return key_digest(
        "estimate", CACHE_VERSION, ref.hash, int(quantised(ref.focal_mm, 1e-4)), settings.pose_model,
        pin_tag(settings.source_pin), stage_code_digest("estimate"), model_files_digest(settings.pose_model),
    )  # fmt: skip


def target_key(targets, settings):
    """The Target's key: the videos' bytes, height, calibration, texture size, pose model, pins, code.

    Args:
        targets: the target videos.
        settings: the ``transfer.TransferSettings``.
    """
    from ...solvers.io.cache_key import file_digest, quantised
    from ...solvers.source.tracking import pin_tag

    s = settings
    calib = None if s.calibration is None else file_digest(s.calibration)
    pins = [pin_tag(p) for p in (s.target_pins or [None] * len(targets))]
    height = None if s.target_height_m is None else int(quantised(s.target_height_m, 1e-4))
    return key_digest(
        "target", CACHE_VERSION, [file_digest(v) for v in targets], height, calib,
        s.texture_size, s.pose_model, pins, stage_code_digest("target"), model_files_digest(s.pose_model),
    )  # fmt: skip


def render_keys(scene, state, frames):
    """Per scene frame: a digest of everything that changes its picture.

    The shared part covers the render settings, the plate, the Target's texture, shape and placement,
    the camera, the lighting, the support levels, the artist's own objects, the code and Blender; each
    frame adds the Target's pose and root there (:data:`KEY_RAD`, :data:`KEY_M`).

    Args:
        scene: the set-up scene (camera, compositor, resolution).
        state: the run's ``TransferState`` (Target, plate, lighting, levels, retarget run).
        frames: the scene frames.

    Returns:
        (the shared part's first 24 hex digits: the render cache's folder, {frame: 24 hex digits}).
    """
    import bpy

    from ...solvers.io.cache_key import quantised

    tgt = state.target_arm
    mesh = tgt.doasido.mesh
    img = None
    for slot in mesh.material_slots:
        if slot.material and slot.material.node_tree is not None:
            for n in slot.material.node_tree.nodes:
                if n.bl_idname == "ShaderNodeTexImage" and n.image is not None:
                    img = n.image
    tex = "none"
    if img is not None:
        px = np.empty(img.size[0] * img.size[1] * 4, np.float32)
        img.pixels.foreach_get(px)
        tex = key_digest(px)
    cam = scene.camera
    glob = key_digest(
        "render", CACHE_VERSION, state.settings.tag(), state.plate.key, tex,
        quantised(body.shape_of(tgt), 1e-6),
        quantised(np.array(tgt.matrix_world), 1e-6), quantised(np.array(cam.matrix_world), 1e-6),
        quantised([cam.data.lens, cam.data.sensor_width, cam.data.shift_x, cam.data.shift_y], 1e-6),
        cam.data.sensor_fit, lighting_key(state.lighting), scene.render.resolution_x,
        scene.render.resolution_y, levels_key(state.levels), scene_objects_key(scene),
        stage_code_digest("render"), bpy.app.version_string,
    )  # fmt: skip
    res = state.run.result
    lo = state.run_first_frame
    keys = {}
    for f in frames:
        i = min(max(f - lo, 0), res.pose.shape[0] - 1)
        keys[f] = key_digest(glob, quantised(res.pose[i], KEY_RAD), quantised(res.trans[i], KEY_M))[:24]
    return glob[:24], keys
