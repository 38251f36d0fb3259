"""Probe renders of the character: its ungraded pixels per body region, for the grade (issue #15).

:func:`probe_character` renders a few frames of the scene as it is set up for the transfer's render
(Cycles, the plate's lights, a transparent film) without the compositor, small, and cuts the character
into the regions ``solvers.quality.appearance.region_masks`` uses for footage (torso: inside the
shoulder–hip quadrilateral; legs: along hip → knee → ankle), with the render's own alpha as the person
mask and the body's joints projected through the scene camera as the keypoints. The pixels come back
as linear Rec.709 RGB, straight alpha (what the compositor's character branch grades):
``solvers.plate.grade.fit_grade`` turns them into the grade.

Verified on bpy 5.0.1: with ``use_compositing`` off and a transparent film, a PNG still holds the
view-transformed (Standard: sRGB-encoded) colour with straight alpha, clipped at 1: a probe at the
plate estimate's strengths clipped 1 % of a sunlit character (its feet), hiding the highlights the
grade must hold back, so the probes are lit at ``1 / PROBE_LIGHT_DIVISOR`` and scaled back (light
transport is linear; Cycles' light changes reach a render with persistent data, checked).
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import bpy
import numpy as np
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Vector

from ...solvers.errors import OutputError, SceneError
from ..scene import bridge

#: BlazePose landmark index -> the SMPL-24 joint there (the person's own left and right).
LANDMARK_JOINTS = {
    11: "left_shoulder", 12: "right_shoulder", 23: "left_hip", 24: "right_hip",
    25: "left_knee", 26: "right_knee", 27: "left_ankle", 28: "right_ankle",
}  # fmt: skip
#: The probes' long side at most, pixels (the regions' medians need no more).
PROBE_MAX_SIDE = 640
#: The probes light the character at 1/this of the lights' strengths (16-bit PNGs clip at 1).
PROBE_LIGHT_DIVISOR = 16.0
#: A render pixel belongs to the character at this alpha or more (edges and motion blur left out).
ALPHA_MIN = 0.99


def probe_frames(n_frames, count=4):
    """``count`` scene frames (1-based) spread over ``1..n_frames``: the middles of equal parts."""
    count = max(1, min(int(count), int(n_frames)))
    return sorted({int(1 + (2 * i + 1) * n_frames // (2 * count)) for i in range(count)})


def projected_keypoints(scene, arm, frames):
    """(F, 33, 2) image pixels (x right, y down, top-left origin) and (F, 33) visibility of the body's joints.

    Only the landmarks of :data:`LANDMARK_JOINTS` are set (visibility 1 when in front of the camera);
    the others are NaN with visibility 0.
    """
    names = list(LANDMARK_JOINTS.values())
    joints = bridge.read_joints(arm, names, frames, scene)  # (F, 8, 3) armature space
    mw = np.array(arm.matrix_world)
    world = joints @ mw[:3, :3].T + mw[:3, 3]
    w = scene.render.resolution_x * scene.render.resolution_percentage / 100.0
    h = scene.render.resolution_y * scene.render.resolution_percentage / 100.0
    kp = np.full((len(frames), 33, 2), np.nan)
    vis = np.zeros((len(frames), 33))
    for k in range(len(frames)):
        for j, idx in enumerate(LANDMARK_JOINTS):
            ndc = world_to_camera_view(scene, scene.camera, Vector(world[k, j]))
            kp[k, idx] = (ndc.x * w, (1.0 - ndc.y) * h)
            vis[k, idx] = 1.0 if ndc.z > 0 else 0.0
    return kp, vis


def probe_character(scene, arm, frames, borders=None):
    """Render ``frames`` small, without the compositor, in each light alone: the character's pixels.

    Each frame is rendered twice: lit by doasido's plate sun alone (the world's strength at 0) and by the
    world alone (the sun's at 0). Light transport is linear in the lights' strengths, so the two give the
    character under any balance of them (``solvers.plate.grade``).

    Args:
        scene: the scene, set up for the transfer's render (lights, film transparent, camera).
        arm: the character's body armature (its joints give the regions).
        frames: scene frames to render.
        borders: callable(frame) that sets that frame's render border, or None for the whole frame.

    Returns:
        ``solvers.plate.grade.GradeProbe`` of all frames pooled, and the frames' character pixel counts.

    Raises:
        OutputError: Blender wrote no probe image.
        SceneError: doasido's plate sun or world is missing (``apply_lighting`` first).
    """
    from ...solvers.plate.grade import GradeProbe
    from ...solvers.quality.appearance import AppearanceOptions, region_masks

    sun, background = plate_lights(scene)
    r = scene.render
    settings = r.image_settings
    saved = (r.resolution_percentage, r.use_compositing, r.filepath, settings.file_format,
             settings.color_mode, settings.color_depth, scene.frame_current, r.use_border,
             sun.data.energy, background.inputs["Strength"].default_value)  # fmt: skip
    pct = max(1, min(100, int(100 * PROBE_MAX_SIDE / max(r.resolution_x, r.resolution_y))))
    folder = Path(tempfile.mkdtemp(prefix="doasido-probe-"))
    pooled = {f"{n}_{light}": [] for n in ("torso", "legs", "person") for light in ("sun", "ambient")}
    counts = []
    try:
        r.resolution_percentage = pct
        r.use_compositing = False
        settings.file_format, settings.color_mode, settings.color_depth = "PNG", "RGBA", "16"
        kp, vis = projected_keypoints(scene, arm, frames)
        options = AppearanceOptions(erode_px=1)
        for k, f in enumerate(frames):
            scene.frame_set(int(f))
            if borders is not None:
                borders(int(f))
            # Each light at 1 / PROBE_LIGHT_DIVISOR of its strength and the pixels scaled back: the PNG's
            # 0..1 then holds highlights up to PROBE_LIGHT_DIVISOR (a sunlit foot can exceed 1).
            sun.data.energy, background.inputs["Strength"].default_value = saved[8] / PROBE_LIGHT_DIVISOR, 0.0
            sun_rgba = _render_rgba(scene, folder / f"sun_{int(f):05d}.png", f)
            sun.data.energy, background.inputs["Strength"].default_value = 0.0, saved[9] / PROBE_LIGHT_DIVISOR
            amb_rgba = _render_rgba(scene, folder / f"ambient_{int(f):05d}.png", f)
            for rgba in (sun_rgba, amb_rgba):
                rgba[..., :3] *= PROBE_LIGHT_DIVISOR
            # Opaque in both (they are the same geometry; the denoiser may differ at the edges).
            alpha = np.where(np.minimum(sun_rgba[..., 3], amb_rgba[..., 3]) >= ALPHA_MIN, 255, 0).astype(
                np.uint8
            )
            counts.append(int(np.count_nonzero(alpha)))
            regions = region_masks(kp[k], vis[k], alpha, 1.0, options=options)
            person = alpha > 0
            for light, rgba in (("sun", sun_rgba), ("ambient", amb_rgba)):
                for name, sel in (("torso", regions.torso), ("legs", regions.legs), ("person", person)):
                    pooled[f"{name}_{light}"].append(rgba[..., :3][sel])
    finally:
        r.resolution_percentage, r.use_compositing, r.filepath = saved[0], saved[1], saved[2]
        settings.file_format, settings.color_mode, settings.color_depth = saved[3], saved[4], saved[5]
        r.use_border = saved[7]
        sun.data.energy, background.inputs["Strength"].default_value = saved[8], saved[9]
        scene.frame_set(saved[6])
        shutil.rmtree(folder, ignore_errors=True)
    arrays = {k: np.concatenate(v) if v else np.zeros((0, 3)) for k, v in pooled.items()}
    return GradeProbe(**arrays), counts


def _render_rgba(scene, path, frame):
    """Render the current frame to ``path`` (PNG RGBA 16-bit): (H, W, 4) float64, linear RGB + alpha."""
    import cv2

    from ...solvers.plate.lighting import srgb_to_linear

    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True, scene=scene.name)
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None or img.ndim != 3 or img.shape[2] != 4:
        raise OutputError(f"Blender wrote no probe image for frame {frame} at {path}")
    rgba = img[..., [2, 1, 0, 3]].astype(np.float64) / 65535.0
    rgba[..., :3] = srgb_to_linear(rgba[..., :3])
    return rgba


def plate_lights(scene):
    """The plate sun (object) and the world's Background node that doasido's lighting made.

    Raises:
        SceneError: either is missing (``render.lighting.apply_lighting`` makes them).
    """
    from .lighting import owned

    sun = owned(bpy.data.objects, "sun")
    world = scene.world
    bg = None if world is None or world.node_tree is None else world.node_tree.nodes.get("Background")
    if sun is None or bg is None:
        raise SceneError(
            "doasido's plate sun or world is missing: run the lighting set-up (apply_lighting) first"
        )
    return sun, bg


def scale_plate_lights(scene, sun_scale, ambient_scale):
    """Multiply doasido's plate sun strength and world strength by the grade's factors."""
    sun, bg = plate_lights(scene)
    sun.data.energy = float(sun.data.energy) * float(sun_scale)
    bg.inputs["Strength"].default_value = float(bg.inputs["Strength"].default_value) * float(ambient_scale)


def make_diffuse(mesh):
    """Skin and cloth read as diffuse: no specular, coat or sheen on the body's Principled BSDFs.

    The baked texture already carries the target footage's shading; a specular highlight on top of it
    is what blew out the character's torso (issue #15).

    Returns:
        The number of BSDF nodes changed.
    """
    changed = 0
    for slot in mesh.material_slots:
        mat = slot.material
        if mat is None or mat.node_tree is None:
            continue
        for node in mat.node_tree.nodes:
            if node.bl_idname != "ShaderNodeBsdfPrincipled":
                continue
            for name, value in (("Specular IOR Level", 0.0), ("Coat Weight", 0.0), ("Sheen Weight", 0.0),
                                ("Metallic", 0.0), ("Roughness", 1.0)):  # fmt: skip
                sock = node.inputs.get(name)
                if sock is not None and sock.default_value != value:
                    sock.default_value = value
                    changed += 1
    return changed
