"""Render borders: trace only the part of the frame the bodies and their shadows can touch (issue #6 §2).

:func:`fit_render_border` fits one border per frame (stored on the scene, ``BORDERS_KEY``) and their
union; :func:`.composite.render_video` renders frame by frame with them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import bpy
import numpy as np

from ...solvers.errors import SceneError
from .lighting import owned, scene_camera
from .nodes import sync_region_mask


@dataclass(frozen=True)
class RenderBorder:
    """The render region :func:`fit_render_border` set: relative coordinates, (0, 0) = bottom left.

    Attributes:
        min_x, min_y, max_x, max_y: the region; for a per-frame fit, the union of the frames' regions.
        per_frame: for a per-frame fit, ``(frame, border)`` for every scene frame covered, ``border``
            None where that frame is rendered whole; empty otherwise.
    """

    min_x: float
    min_y: float
    max_x: float
    max_y: float
    per_frame: tuple[tuple[int, RenderBorder | None], ...] = ()

    @property
    def fraction(self):
        """Share of the frame's pixels inside the border."""
        return (self.max_x - self.min_x) * (self.max_y - self.min_y)

    @property
    def mean_fraction(self):
        """Mean share of the frame rendered per frame (per-frame fit; else :attr:`fraction`)."""
        if not self.per_frame:
            return self.fraction
        return float(np.mean([1.0 if b is None else b.fraction for _f, b in self.per_frame]))


#: Scene ID property holding the per-frame borders of :func:`fit_render_border`: a flat float array,
#: 5 values a frame (frame, min_x, min_y, max_x, max_y; min_x < 0 = the whole frame).
BORDERS_KEY = "doasido_render_borders"


def clear_render_border(scene):
    """Render the whole frame again: the scene's border off and any per-frame borders forgotten."""
    scene.render.use_border = False
    if BORDERS_KEY in scene:
        del scene[BORDERS_KEY]
    sync_region_mask(scene)


def stored_frame_borders(scene):
    """The per-frame borders :func:`fit_render_border` stored: {frame: RenderBorder or None}, or {}."""
    flat = scene.get(BORDERS_KEY)
    if flat is None:
        return {}
    a = np.asarray(list(flat), dtype=np.float64).reshape(-1, 5)
    return {int(f): None if x0 < 0 else RenderBorder(x0, y0, x1, y1) for f, x0, y0, x1, y1 in a}


def fit_render_border(
    scene, objects, *, frames=None, margin_px=16, max_fraction=0.8, contact_m=0.3, per_frame=True, floor_z=0.0
):
    """Render only the part of the frame the bodies and their shadows can touch (a render border).

    Cycles then traces and denoises only that region; the compositor shows the plate elsewhere. A
    frame's region is the box around the projected evaluated (deformed) vertices of ``objects``,
    their shadows on the floor along doasido's plate sun (:func:`.composite_lighting.apply_lighting`),
    and the floor under the feet (vertices below 15 cm) grown by ``contact_m`` (contact shadows and
    ambient occlusion), plus ``margin_px``. A region of more than ``max_fraction`` of the frame, or
    with a point behind the camera, means the whole frame.

    With ``per_frame`` (default) every frame gets its own region: they are stored on the scene
    (``BORDERS_KEY``) and :func:`.composite.render_video` renders frame by frame, each with its border
    (an animation render keeps the border of its first frame: checked on 5.0.1, the border is not
    animatable and a ``frame_change_pre`` or ``render_pre`` handler that changes it has no effect).
    For a body walking across the frame this is a fraction of the union (figures in BENCHMARKS.md,
    "Render + composite").
    The scene's own (static) border is set to the union, as without ``per_frame``, so other ways of
    rendering stay correct. The borders are saved with the scene: fit them again after changing the
    animation or the camera (:func:`clear_render_border` forgets them).

    Args:
        scene: the scene (camera set).
        objects: the objects to keep in the region (the body meshes).
        frames: scene frames to cover; None for the scene's range.
        margin_px: padding, pixels.
        max_fraction: above this share of the frame a border is not worth it.
        contact_m: floor padding around the objects' footprint, metres.
        per_frame: also fit and store one border per frame.
        floor_z: height of the surface the shadows fall on in these frames, metres (a box top the person
            stands on, whose catcher is the only one rendered then); 0 for the ground.

    Returns:
        The :class:`RenderBorder` (the union; with ``per_frame``, the frames' borders in
        ``per_frame``), or None when every frame is rendered whole.

    Raises:
        SceneError: no camera, or no objects.
    """
    cam = scene_camera(scene, None)
    objects = list(objects)
    if not objects:
        raise SceneError("fit_render_border needs the objects to render (the body meshes)")
    sun = owned(bpy.data.objects, "sun")
    if sun is not None and scene.objects.get(sun.name) is None:
        sun = None
    frames = range(scene.frame_start, scene.frame_end + 1) if frames is None else list(frames)
    r = scene.render
    keep = scene.frame_current
    pct = r.resolution_percentage / 100.0
    pad = np.array([margin_px / (r.resolution_x * pct), margin_px / (r.resolution_y * pct)])
    boxes: list[tuple[int, RenderBorder | None]] = []
    try:
        for f in frames:
            scene.frame_set(f)
            dg = bpy.context.evaluated_depsgraph_get()
            to_light = None
            if sun is not None:  # the evaluated sun: matrix_world is stale until the depsgraph runs
                d = np.array(sun.evaluated_get(dg).matrix_world.to_3x3().col[2].normalized())
                to_light = d if d[2] > 0.05 else None
            pts = []
            for ob in objects:
                v = _evaluated_points_world(ob, dg)  # (n, 3) metres, world
                pts.append(v)
                z0 = float(floor_z)
                if to_light is not None:  # the shadow of every vertex on the floor z = floor_z
                    pts.append(v - np.maximum(v[:, 2:3] - z0, 0.0) / to_light[2] * to_light)
                near = v[:, 2] < z0 + 0.15
                low = v[near] if np.any(near) else v
                (x0, y0), (x1, y1) = low[:, :2].min(axis=0) - contact_m, low[:, :2].max(axis=0) + contact_m
                pts.append(np.array([[x0, y0, z0], [x1, y0, z0], [x0, y1, z0], [x1, y1, z0]]))
            rel, ok = _project_relative(scene, cam, dg, np.concatenate(pts))
            box = None
            if ok:
                lo = np.clip(rel.min(axis=0) - pad, 0.0, 1.0)
                hi = np.clip(rel.max(axis=0) + pad, 0.0, 1.0)
                if np.all(hi > lo):
                    box = RenderBorder(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
                    if box.fraction > max_fraction:
                        box = None
            boxes.append((f, box))
    finally:
        scene.frame_set(keep)
    if BORDERS_KEY in scene:
        del scene[BORDERS_KEY]
    whole = any(b is None for _f, b in boxes)
    kept = [b for _f, b in boxes if b is not None]
    if not kept:
        r.use_border = False
        sync_region_mask(scene)
        return None
    union = RenderBorder(
        min(b.min_x for b in kept),
        min(b.min_y for b in kept),
        max(b.max_x for b in kept),
        max(b.max_y for b in kept),
    )
    if per_frame:
        flat = []
        for f, b in boxes:
            flat += (
                [float(f), -1.0, -1.0, -1.0, -1.0]
                if b is None
                else [float(f), b.min_x, b.min_y, b.max_x, b.max_y]
            )
        scene[BORDERS_KEY] = flat
        union = dataclasses.replace(union, per_frame=tuple(boxes))
    elif whole or union.fraction > max_fraction:
        r.use_border = False
        sync_region_mask(scene)
        return None
    if whole or union.fraction > max_fraction:
        r.use_border = False
    else:
        set_border(scene, union)
    sync_region_mask(scene)
    return union


def set_border(scene, border):
    """Set the scene's render border to ``border`` (a :class:`RenderBorder`), or turn it off for None."""
    r = scene.render
    if border is None:
        r.use_border = False
        return
    r.use_border = True
    r.use_crop_to_border = False
    r.border_min_x, r.border_min_y = border.min_x, border.min_y
    r.border_max_x, r.border_max_y = border.max_x, border.max_y


def _evaluated_points_world(ob, depsgraph):
    """(n, 3) float64 world positions (metres) of an evaluated mesh's vertices, else its bound-box corners."""
    ev = ob.evaluated_get(depsgraph)
    mw = np.array(ev.matrix_world, dtype=np.float64)
    if ev.type == "MESH" and len(ev.data.vertices):
        co = np.empty(len(ev.data.vertices) * 3, dtype=np.float32)
        ev.data.vertices.foreach_get("co", co)
        local = co.reshape(-1, 3).astype(np.float64)
    else:
        local = np.array([list(c) for c in ev.bound_box], dtype=np.float64)
    return local @ mw[:3, :3].T + mw[:3, 3]


def _project_relative(scene, cam, depsgraph, pts_world):
    """Project (n, 3) world points to relative frame coordinates ((n, 2), (0, 0) = bottom left).

    Also returns False if a point is behind the camera. Uses the camera's own projection matrix
    (``Object.calc_matrix_camera``: lens, sensor fit, shift and pixel aspect included).
    """
    r = scene.render
    pct = r.resolution_percentage / 100.0
    clip_from_cam = np.array(
        cam.calc_matrix_camera(
            depsgraph,
            x=int(r.resolution_x * pct),
            y=int(r.resolution_y * pct),
            scale_x=r.pixel_aspect_x,
            scale_y=r.pixel_aspect_y,
        )
    )
    cam_from_world = np.array(cam.matrix_world.inverted())
    hom = np.c_[pts_world, np.ones(len(pts_world))] @ (clip_from_cam @ cam_from_world).T  # (n, 4)
    if np.any(hom[:, 3] <= 1e-9):
        return None, False
    return (hom[:, :2] / hom[:, 3:4] + 1.0) / 2.0, True
