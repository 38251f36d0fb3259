"""Build the target character from video(s) of the person: shape, texture, face (paper §3.3).

``solvers.pipeline.target_build.BuildTargetJob`` does the numerical work without bpy, in a worker thread
(:func:`build_target_job` makes one with the preferences' body model): decode, track, check, fit the
shape, bake the texture and fuse the face. :func:`apply_target` then builds the Blender side on the main
thread: a "Target" body with that shape and an image texture.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import body

TARGET_NAME = "Target"


def build_target_job(context, videos, **settings):
    """A ``solvers.pipeline.target_build.BuildTargetJob`` with the body model the preferences choose.

    Args:
        context: Blender context (its preferences name the body assets).
        videos: the target person's video files.
        **settings: the job's other keyword arguments (height, calibration, texture size, …).
    """
    from ...solvers.pipeline import target_build

    return target_build.BuildTargetJob(videos, model=body.get_model(context), **settings)


def apply_target(context, job, texture_path=None):
    """Build the "Target" body with the fitted shape and the baked texture (main thread).

    The texture becomes an Image datablock: written to ``texture_path`` (PNG) when given, else packed
    into the .blend. An earlier "Target" body is replaced. On failure the scene is unchanged.

    Returns:
        (armature, summary line).

    Raises:
        SceneError: the job has no result.
    """
    from ...solvers.errors import SceneError
    from ...solvers.pipeline.target_build import HEIGHT_NOTES, texture_image

    build = job.result
    if build is None:
        raise SceneError("Build Target has no result to apply (it was cancelled or failed)")
    rgb = texture_image(build)
    fit = build.fit
    source = HEIGHT_NOTES.get(fit.height_source, "")
    summary = (
        f"Target: height {fit.height_m:.3f} m{source}, silhouette IoU {fit.silhouette_iou:.3f}, "
        f"keypoints {fit.keypoint_rms_px:.1f} px, texture {rgb.shape[0]}² "
        f"({100 * (1 - build.texture.unseen_fraction):.0f}% seen), "
        f"{len(build.footage)} video(s), {sum(len(v.frames) for v in fit.views)} frames fitted"
    )
    arm = apply_target_body(context, fit.shape, rgb, texture_path, summary, offsets=fit.offsets)
    return arm, summary


def apply_target_body(context, shape, rgb, texture_path=None, summary="", offsets=None):
    """Build (or replace) the "Target" body: a doasido body of ``shape`` with ``rgb`` as its texture.

    Args:
        context: Blender context.
        shape: (6,) body shape β.
        rgb: (S, S, 3) uint8 RGB texture on the MakeHuman UV layout, row 0 at the top (V = 1).
        texture_path: where to write the texture PNG, or None to pack it into the .blend.
        summary: the status line stored on the body.
        offsets: (V, 3) float free-form vertex offsets (metres, body space, ``TargetFit.offsets``) or
            None. They are kept on the mesh as the ``body.OFFSETS_ATTRIBUTE`` attribute and re-added
            whenever the shape sliders rebuild the body.

    Returns:
        The armature. On failure the scene is unchanged.
    """
    import bpy

    from ..render.probe import make_diffuse
    from ..render.still import write_atomically

    size = rgb.shape[0]
    made = []
    old = bpy.data.objects.get(TARGET_NAME)
    try:
        img = bpy.data.images.new(f"{TARGET_NAME} texture", size, size, alpha=False)
        made.append(img)
        rgba = np.concatenate(
            [rgb[::-1].astype(np.float32) / 255.0, np.ones((size, size, 1), np.float32)], axis=2
        )
        img.pixels.foreach_set(rgba.ravel())  # Blender stores rows bottom-up
        objs = body.add_body(context, shape, name="Target build", color=(0.8, 0.8, 0.8))
        made += [objs.armature, objs.mesh]
        if offsets is not None:
            body.set_offsets(objs.armature, offsets, context)
        mat = objs.mesh.data.materials[0]
        nodes, links = mat.node_tree.nodes, mat.node_tree.links
        tex = nodes.new("ShaderNodeTexImage")
        tex.image = img
        bsdf = nodes.get("Principled BSDF")
        links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
        make_diffuse(objs.mesh)  # skin and cloth read as diffuse: the texture already holds their shading
        # the texture file last: nothing is written when building the body failed
        if texture_path is not None:
            import cv2

            path = Path(texture_path)
            bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
            write_atomically(path, lambda tmp: {"FINISHED"} if cv2.imwrite(str(tmp), bgr) else set())
            img.filepath_raw = str(path)
            img.source = "FILE"
            img.reload()
        else:
            img.pack()
    except BaseException:
        for idb in reversed(made):
            if isinstance(idb, bpy.types.Object) and idb.type == "ARMATURE":
                body.remove_body(idb)
            elif isinstance(idb, bpy.types.Image):
                bpy.data.images.remove(idb)
        raise
    if old is not None and body.body_of(old) is old:
        body.remove_body(old)
    for ob, name in ((objs.armature, TARGET_NAME), (objs.mesh, f"{TARGET_NAME} mesh")):
        ob.name = name
    objs.armature.doasido.status = summary
    return objs.armature
