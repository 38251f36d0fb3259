"""Shared lookups of the retarget operators: which bodies are source and target."""

import bpy

from ..doasido_addon.scene import body
from ._common import poll_object_mode


def source_body(context):
    """The scene's Retarget source, or the body named "Source"."""
    s = context.scene.doasido.retarget_source
    if s is None:
        ob = bpy.data.objects.get("Source")
        s = ob if ob is not None and body.body_of(ob) is ob else None
    return s


def target_body(context):
    """The scene's Retarget target, or the active body when it is not the source."""
    t = context.scene.doasido.retarget_target
    if t is None:
        t = body.body_of(context.active_object)
    return t if t is not None and t != source_body(context) else None


def poll_bodies(cls, context):
    """Source with motion and a distinct target, in Object Mode."""
    src = source_body(context)
    if src is None or src.animation_data is None or src.animation_data.action is None:
        cls.poll_message_set("Needs a Source body with motion (Estimate Motion or Import BVH)")
        return False
    if target_body(context) is None:
        cls.poll_message_set("Pick a Target body (another body than the source)")
        return False
    return poll_object_mode(cls, context)
