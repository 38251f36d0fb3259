"""The modal part shared by operators that run a job in a worker thread (Estimate Motion, Build Target).

A job has ``steps()`` (a generator), ``progress`` in [0, 1], ``stage`` (text), ``cancelled`` (an Event),
``error`` and ``run_in_thread()``. Headless (background mode or no window) the steps run synchronously;
in the UI a timer polls the thread, the status bar shows the stage, and Esc cancels with the scene
unchanged. The operator supplies ``_job(context)``, ``_finish(context)`` and ``_cancel_message``.
"""

import time

import bpy

from ..solvers.errors import DoAsIDoError


class WorkerModal:
    """Mixin: ``execute`` / ``modal`` for a threaded job (see the module docstring)."""

    _cancel_message = "cancelled; the scene is unchanged"

    def execute(self, context):
        """Headless: run synchronously. In the UI: a worker thread, progress in the status bar."""
        self.t0 = time.perf_counter()
        try:
            self.job = self._job(context)
            if bpy.app.background or context.window is None:
                for _ in self.job.steps():
                    pass
                return self._finish(context)
        except DoAsIDoError as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        self.thread = self.job.run_in_thread()
        wm = context.window_manager
        self.timer = wm.event_timer_add(0.2, window=context.window)
        wm.progress_begin(0, 100)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        """Poll the worker; ESC cancels and leaves the scene unchanged."""
        wm = context.window_manager
        if event.type == "ESC":
            self.job.cancelled.set()
            self._end(context)
            self.report({"WARNING"}, self._cancel_message)
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        wm.progress_update(int(100 * self.job.progress))
        context.workspace.status_text_set(
            f"doasido: {self.job.stage} {100 * self.job.progress:.0f}% (Esc cancels)"
        )
        if self.thread.is_alive():
            return {"RUNNING_MODAL"}
        self._end(context)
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

    def _end(self, context):
        wm = context.window_manager
        wm.event_timer_remove(self.timer)
        wm.progress_end()
        context.workspace.status_text_set(None)
