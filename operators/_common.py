"""Shared pieces of the operators: the polls, selecting what one made, the one-shot operators' reports."""

from ..doasido_addon.scene import body
from ..solvers.errors import DoAsIDoError


def poll_object_mode(cls, context, message="Switch to Object Mode"):
    """Needs Object Mode (``message`` says so otherwise)."""
    if context.mode != "OBJECT":
        cls.poll_message_set(message)
        return False
    return True


def poll_check(cls, check):
    """Needs ``check()`` to pass; its DoAsIDoError's message is the greyed-out button's reason."""
    try:
        check()
    except DoAsIDoError as err:
        cls.poll_message_set(str(err))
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


class ReportedOperator:
    """Mixin of the one-shot operators: ``run(context)`` does the work and returns the INFO line to report.

    A :class:`DoAsIDoError` from ``run`` is reported as an ERROR and the operator is cancelled.
    """

    def run(self, context):
        """Do the operator's work; return its one-line result (raise DoAsIDoError to cancel)."""
        raise NotImplementedError

    def execute(self, context):
        """Run; report the result line, or the error."""
        try:
            message = self.run(context)
        except DoAsIDoError as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        self.report({"INFO"}, message)
        return {"FINISHED"}
