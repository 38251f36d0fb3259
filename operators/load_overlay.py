"""Load Overlay (issue #16): the last Run All's overlay video (source | output) as a Movie Clip.

The overlay is ``X_overlay.mp4`` beside the report ``X.json`` (:func:`solvers.pipeline.report.report_files`).
Loading it again reuses the clip of the same file, reloaded when the file changed since (a newer Run All),
and every open Movie Clip editor is switched to it.
"""

import bpy

from .. import ids
from ._common import ReportedOperator, poll_check
from .open_report import existing_file, last_report_files

#: Name of the overlay's MovieClip datablock.
CLIP_NAME = "Report overlay"
#: Custom property on the clip: the file's modification time and size when it was (re)loaded.
STAMP_KEY = "doasido_overlay_stamp"


def overlay_path(scene):
    """The last Run All's overlay video (``X_overlay.mp4``), absolute.

    Raises:
        SceneError: no report yet.
        OutputError: the overlay is not on disk.
    """
    return existing_file(last_report_files(scene), "overlay")


def _stamp(path):
    st = path.stat()
    return f"{st.st_mtime_ns}:{st.st_size}"


def load_clip(context, path):
    """The MovieClip of ``path``: the one already loaded (reloaded if the file changed), else a new one.

    Returns:
        (clip, how): ``how`` is "loaded", "reloaded" or "reused".
    """
    before = set(bpy.data.movieclips[:])
    clip = bpy.data.movieclips.load(str(path), check_existing=True)
    stamp = _stamp(path)
    if clip not in before:
        how = "loaded"
    elif clip.get(STAMP_KEY) != stamp:
        with context.temp_override(edit_movieclip=clip):
            bpy.ops.clip.reload()
        how = "reloaded"
    else:
        how = "reused"
    clip[STAMP_KEY] = stamp
    if clip.name != CLIP_NAME:
        clip.name = CLIP_NAME
    return clip, how


def show_in_clip_editors(context, clip):
    """Show ``clip`` in every Movie Clip editor of the open windows; return how many there are."""
    n = 0
    for window in context.window_manager.windows:
        for area in window.screen.areas if window.screen else ():
            if area.type == "CLIP_EDITOR":
                area.spaces.active.clip = clip
                area.tag_redraw()
                n += 1
    return n


class DOASIDO_OT_load_overlay(ReportedOperator, bpy.types.Operator):
    """Load the last Run All's overlay video (source | output side by side) into the Movie Clip editor"""

    bl_idname = ids.OP_LOAD_OVERLAY
    bl_label = "Load Overlay"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        """Needs the overlay video of a Run All on disk."""
        return poll_check(cls, lambda: overlay_path(context.scene))

    def run(self, context):
        """Load (or reuse) the clip, show it; its frames, size and rate."""
        path = overlay_path(context.scene)
        clip, how = load_clip(context, path)
        w, h = clip.size
        msg = f"{how.capitalize()} '{clip.name}' ({path.name}): {clip.frame_duration} frames, {w}×{h} px"
        if clip.fps > 0:
            msg += f", {clip.fps:g} fps"
        n = show_in_clip_editors(context, clip)
        if n:
            return f"{msg}; shown in {n} Movie Clip editor{'s' if n > 1 else ''}"
        return f"{msg}; open a Movie Clip editor to see it (the clip is loaded)"


CLASSES = (DOASIDO_OT_load_overlay,)
register, unregister = bpy.utils.register_classes_factory(CLASSES)
