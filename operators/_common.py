"""Shared pieces of the operators: the Object Mode and active-body polls, selecting what one made."""

from ..doasido_addon import body


def poll_object_mode(cls, context, message="Switch to Object Mode"):
    """Needs Object Mode (``message`` says so otherwise)."""
    if context.mode != "OBJECT":
        cls.poll_message_set(message)
        return False
    return True


def poll_active_body(cls, context):
    """Needs a body as the active object, in Object or Pose Mode."""
    if body.body_of(context.active_object) is None:
        cls.poll_message_set("Select a doasido body (its armature or mesh)")
        return False
    if context.mode not in {"OBJECT", "POSE"}:
        cls.poll_message_set("Switch to Object Mode")
        return False
    return True


def select_only(context, ob):
    """Make ``ob`` the only selected object and the active one."""
    for other in context.view_layer.objects.selected:
        other.select_set(False)
    ob.select_set(True)
    context.view_layer.objects.active = ob
