"""Saving the transfer's scene as a self-contained .blend (issue #12): it opens without the caches.

The source footage is referenced by the source video's absolute path; the plate and the Target's texture
are written beside the .blend and referenced relative to it.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import bpy

from ...solvers.errors import OutputError
from ...solvers.io.atomic import temporary_folder_beside


def texture_path_beside(blend):
    """Where the transfer writes the Target's texture next to a saved .blend: ``<name>_texture.png``."""
    blend = Path(blend)
    return blend.with_name(f"{blend.stem}_texture.png")


def plate_dir_beside(blend):
    """Where the saved .blend's background plate frames go: ``<name>_plate/`` beside it."""
    blend = Path(blend)
    return blend.with_name(f"{blend.stem}_plate")


def footage_dir_beside(blend):
    """Where a rotated or variable-rate source's decoded frames go: ``<name>_footage/`` beside it."""
    blend = Path(blend)
    return blend.with_name(f"{blend.stem}_footage")


def _copy_sequence(first_frame, dest, *, overwrite):
    """Copy the image sequence that starts at ``first_frame`` into the folder ``dest``, atomically.

    Returns:
        The first frame's path in ``dest``.

    Raises:
        OutputError: ``dest`` exists without ``overwrite``, or cannot be written.
    """
    first = Path(first_frame)
    dest = Path(dest)
    if dest.exists() and not overwrite:
        raise OutputError(f"{dest} exists: pass --overwrite to replace it")
    stem = first.stem.rstrip("0123456789")
    frames = sorted(p for p in first.parent.glob(f"{stem}*{first.suffix}") if p.stem[len(stem) :].isdigit())
    try:
        with temporary_folder_beside(dest) as tmp:
            for f in frames:
                link_or_copy(f, tmp / f.name)
            if dest.exists():
                shutil.rmtree(dest)
            os.replace(tmp, dest)
    except OSError as err:
        raise OutputError(f"cannot write {dest}: {err.strerror or err}") from None
    return dest / first.name


def _swap_image(old, new_path, *, source):
    """Load ``new_path`` as an image of ``source`` ("MOVIE"/"SEQUENCE") and give it old's users."""
    new = bpy.data.images.load(str(new_path), check_existing=False)
    new.source = source
    new.colorspace_settings.name = old.colorspace_settings.name
    name = old.name
    old.user_remap(new)
    bpy.data.images.remove(old)
    new.name = name
    return new


def _in_folder(blender_path, folder):
    """True when a datablock's file path (``//`` relative or absolute) lies directly in ``folder``."""
    return Path(bpy.path.abspath(blender_path)).resolve().parent == Path(folder).resolve()


def save_self_contained(scene, blend, footage, *, overwrite=False):
    """Save the scene as ``blend`` so that it opens anywhere, without the transfer's caches.

    The source footage is referenced by the source video's absolute path (a rotated or variable-rate
    video by its decoded frames, copied to ``<name>_footage/``: Blender would show it unrotated or out of
    step); the background plate is copied to ``<name>_plate/`` and the Target's texture is
    ``<name>_texture.png``, both referenced relative to the .blend, so the three move together.

    Args:
        scene: the transfer's scene.
        blend: the .blend path.
        footage: the source's ``solvers.io.video.FootageInfo``.
        overwrite: replace earlier ``<name>_plate`` / ``<name>_footage`` folders.

    Raises:
        OutputError: a folder beside it exists without ``overwrite``, or a file cannot be written.
    """
    from ..render.still import save_blend

    blend = Path(blend).resolve()
    blend.parent.mkdir(parents=True, exist_ok=True)
    tree = scene.compositing_node_group
    plate_node = None if tree is None else tree.nodes.get("Plate")
    if plate_node is not None and plate_node.image is not None:
        src = Path(bpy.path.abspath(plate_node.image.filepath))
        first = _copy_sequence(src, plate_dir_beside(blend), overwrite=overwrite)
        plate_node.image = _swap_image(plate_node.image, first, source="SEQUENCE")
        plate_node.image.filepath = f"//{first.parent.name}/{first.name}"
    cam = scene.doasido.source_camera
    if footage is not None and cam is not None:
        if footage.rotation or footage.vfr:
            ref = _copy_sequence(footage.first_frame, footage_dir_beside(blend), overwrite=overwrite)
            path, source, rel = ref, "SEQUENCE", f"//{ref.parent.name}/{ref.name}"
        else:
            path, source, rel = Path(footage.path).resolve(), "MOVIE", None
        for bg in cam.data.background_images:
            if bg.image is not None and _in_folder(bg.image.filepath, footage.frames_dir):
                bg.image = _swap_image(bg.image, path, source=source)
                if rel is not None:
                    bg.image.filepath = rel
        clip = scene.active_clip
        if clip is not None and _in_folder(clip.filepath, footage.frames_dir):
            new = bpy.data.movieclips.load(str(path), check_existing=False)
            name = clip.name
            clip.user_remap(new)
            bpy.data.movieclips.remove(clip)
            new.name, new.frame_start, new.frame_offset = name, 1, 0
            scene.active_clip = new
            if rel is not None:
                new.filepath = rel
    tex = texture_path_beside(blend)
    for img in bpy.data.images:
        if img.source == "FILE" and img.filepath and Path(bpy.path.abspath(img.filepath)) == tex:
            img.filepath = f"//{tex.name}"
    save_blend(blend, relative_remap=False)


def link_or_copy(src, dst):
    """Hard-link ``src`` at ``dst`` (replacing it), or copy it where links are not possible."""
    dst = Path(dst)
    if dst.exists():
        dst.unlink()
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)
