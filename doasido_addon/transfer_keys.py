"""The transfer's cache keys: what each cached stage's result depends on (issue #12).

A key is :func:`solvers.io.cache_key.stable_digest` of its parts: never a float's ``repr``; measured values
are quantised to integers first (:func:`levels_key`, :func:`lighting_key`, :func:`scene_objects_key`),
so last-bit differences between machines and −0.0 against 0.0 do not change it; and it covers the code
(each stage's modules and all they import), the model and body files and the library versions.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np

from . import body

#: The code each cached stage's result depends on: these modules and, through ``solvers.io.cache_key``,
#: every module of the package they import (issue #12: a change in ``landmarks.py`` must not reuse a
#: stale estimate). The render also hashes ``transfer.py`` alone (its stage code lives there).
STAGE_CODE = {
    "estimate": ("doasido_addon/motion.py",),
    "target": ("doasido_addon/target.py",),
    "render": ("doasido_addon/composite.py", "doasido_addon/render.py", "doasido_addon/body.py"),
}
#: Libraries whose version changes a stage's numbers (decoding, the pose model, the solvers, Cycles).
KEY_LIBRARIES = ("numpy", "scipy", "opencv-contrib-python-headless", "onnxruntime")
_CODE_DIGESTS: dict = {}
#: Custom property of the shadow catchers on raised surfaces (their own key part: the levels).
SUPPORT_KEY = "doasido_transfer_support"


def key_digest(*parts):
    """The canonical, machine-independent digest of a cache key's parts (``solvers.io.cache_key``)."""
    from ..solvers.io.cache_key import stable_digest

    return stable_digest(*parts)


def stage_code_digest(stage):
    """Digest of the code (and library versions) a cached stage's result depends on."""
    from ..solvers.io.cache_key import code_digest, library_versions

    if stage not in _CODE_DIGESTS:
        shallow = ("doasido_addon/transfer.py",) if stage == "render" else ()
        _CODE_DIGESTS[stage] = key_digest(
            code_digest(*STAGE_CODE[stage], shallow=shallow), library_versions(*KEY_LIBRARIES)
        )[:24]
    return _CODE_DIGESTS[stage]


def model_files_digest(pose_model):
    """Digest of the data files the pose pass and the body depend on (ONNX models, body asset)."""
    from ..solvers.body.assets import default_asset_path
    from ..solvers.io.cache_key import file_digest
    from ..solvers.source.blazepose import split_variant
    from ..solvers.source.pose_models import model_path

    names = ("pose_detection", f"pose_landmark_{split_variant(pose_model)[0]}")
    return key_digest([file_digest(model_path(n)) for n in names], file_digest(default_asset_path()))[:24]


def levels_key(levels):
    """The support levels as key parts: heights to 0.1 mm, footprints to 1 mm, frames as bits.

    Integers, never ``repr`` of a float: a level at -0.00001 m and one at 0.0 m are the same picture.
    """
    from ..solvers.io.cache_key import quantised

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
    from ..solvers.io.cache_key import quantised
    from .composite import OWNER_KEY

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


def lighting_key(est):
    """A :class:`~.composite.LightingEstimate` as integer key parts (1e-6 steps), or None."""
    from ..solvers.io.cache_key import quantised

    if est is None:
        return None
    values = np.concatenate(
        [np.ravel(np.asarray(getattr(est, f.name), dtype=np.float64)) for f in fields(est)]
    )
    return quantised(values, 1e-6)
