"""The modal side of the operators that run a long job (Import Video, Estimate Motion, Build Target, Run All).

Headless (background mode, or no window) such an operator runs its job synchronously: a modal operator
never gets timer events there (:func:`interactive`). In the UI it steps or polls the job from a window
timer (:func:`begin`, :func:`end`), shows the progress bar and its stage in the status bar
(:func:`show_progress`), and Esc cancels. A job that is a generator of steps advances for a time
budget per tick (:func:`advance`); a job that runs in a worker thread is polled by :class:`WorkerModal`.

These are module functions (the operators keep their own ``timer`` and ``job`` attributes), so an
operator's ``modal`` and ``cancel`` run on a stand-in object in the tests as well.
"""

import time

import bpy

from ..solvers.errors import DoAsIDoError


def interactive(context):
    """True where a modal operator gets timer events (a UI session with a window)."""
    return not bpy.app.background and context.window is not None


def begin(operator, context, interval_s, progress_max=100):
    """Start ``operator``'s modal run: the progress bar (0..``progress_max``), a timer, the handler.

    Returns:
        The window timer (``event_timer_add``), ticking every ``interval_s`` seconds.
    """
    wm = context.window_manager
    wm.progress_begin(0, progress_max)
    timer = wm.event_timer_add(interval_s, window=context.window)
    wm.modal_handler_add(operator)
    return timer


def end(context, timer):
    """End a modal run: remove ``timer`` (if any), end the progress bar, clear the status bar."""
    wm = context.window_manager
    if timer is not None:
        wm.event_timer_remove(timer)
    wm.progress_end()
    status(context, None)


def status(context, text):
    """Show ``text`` in the status bar (None clears it), where there is a workspace."""
    if context.workspace is not None:
        context.workspace.status_text_set(text)


def show_progress(context, value, text):
    """Move the progress bar to ``value`` (in ``begin``'s 0..progress_max) and show ``text``."""
    context.window_manager.progress_update(int(value))
    status(context, text)


def advance(steps, budget_s):
    """Advance the generator ``steps`` until ``budget_s`` seconds have passed (at least one step).

    Returns:
        (the last step yielded, or None; True if the generator finished). Its exceptions propagate.
    """
    deadline = time.perf_counter() + budget_s
    step = None
    for step in steps:
        if time.perf_counter() >= deadline:
            return step, False
    return step, True


class WorkerModal:
    """Mixin: ``execute`` / ``modal`` for a job that runs in a worker thread (Estimate Motion, Build Target).

    A job has ``steps()`` (a generator), ``progress`` in [0, 1], ``stage`` (text), ``cancelled`` (an
    Event), ``error`` and ``run_in_thread()``. Headless the steps run synchronously; in the UI a timer
    polls the thread, the status bar shows the stage, and Esc cancels with the scene unchanged. The
    operator supplies ``_job(context)``, ``_finish(context)`` and ``_cancel_message``.
    """

    _cancel_message = "cancelled; the scene is unchanged"

    def execute(self, context):
        """Headless: run synchronously. In the UI: a worker thread, progress in the status bar."""
        self.t0 = time.perf_counter()
        try:
            self.job = self._job(context)
            if not interactive(context):
                for _ in self.job.steps():
                    pass
                return self._finish(context)
        except DoAsIDoError as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        self.thread = self.job.run_in_thread()
        self.timer = begin(self, context, 0.2)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        """Poll the worker; ESC cancels and leaves the scene unchanged."""
        if event.type == "ESC":
            self.job.cancelled.set()
            end(context, self.timer)
            self.report({"WARNING"}, self._cancel_message)
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        pct = 100 * self.job.progress
        show_progress(context, pct, f"doasido: {self.job.stage} {pct:.0f}% (Esc cancels)")
        if self.thread.is_alive():
            return {"RUNNING_MODAL"}
        end(context, self.timer)
        if self.job.error is not None:
            if isinstance(self.job.error, DoAsIDoError):
                self.report({"ERROR"}, str(self.job.error))
                return {"CANCELLED"}
            raise self.job.error
        try:
            return self._finish(context)
        except DoAsIDoError as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
