"""The operators' shared modal machinery (doasido_addon/modal_job.py), driven by hand with a faked UI.

Modal operators never tick in the bpy module (no event loop): these call ``execute`` / ``modal`` on a
stand-in object, as tests/blender/test_import_video.py does for Import Source Video.
"""

import threading
from types import SimpleNamespace

import pytest

from tests.helpers.ui import MODAL_START, Recorder

bpy = pytest.importorskip("bpy")


def _context():
    return SimpleNamespace(window="window", window_manager=Recorder(), workspace=Recorder())


class _Job:
    """A worker-thread job whose thread runs until ``release`` is set."""

    def __init__(self, error=None):
        self.progress, self.stage, self.error = 0.25, "tracking", error
        self.cancelled, self.release = threading.Event(), threading.Event()

    def steps(self):
        yield

    def run_in_thread(self):
        t = threading.Thread(target=self.release.wait, daemon=True)
        t.start()
        return t


def _operator(modal_job, job, monkeypatch):
    monkeypatch.setattr(modal_job, "interactive", lambda _ctx: True)
    finished = []

    class Op(modal_job.WorkerModal):
        _cancel_message = "Test cancelled; the scene is unchanged"

        def _job(self, context):
            return job

        def _finish(self, context):
            finished.append(True)
            return {"FINISHED"}

    op = Op()
    op.reports = []
    op.report = lambda kind, msg: op.reports.append((next(iter(kind)), msg))
    return op, finished


def test_worker_modal_polls_the_thread_and_finishes(doasido, monkeypatch):
    from doasido.doasido_addon import modal_job

    job = _Job()
    op, finished = _operator(modal_job, job, monkeypatch)
    ctx = _context()
    assert op.execute(ctx) == {"RUNNING_MODAL"}
    assert ctx.window_manager.names() == MODAL_START
    assert op.modal(ctx, SimpleNamespace(type="MOUSEMOVE")) == {"PASS_THROUGH"}
    assert op.modal(ctx, SimpleNamespace(type="TIMER")) == {"RUNNING_MODAL"}
    assert ("progress_update", 25) in ctx.window_manager.calls
    assert ctx.workspace.calls[-1] == ("status_text_set", "doasido: tracking 25% (Esc cancels)")
    job.release.set()
    op.thread.join()
    assert op.modal(ctx, SimpleNamespace(type="TIMER")) == {"FINISHED"} and finished == [True]
    assert ("event_timer_remove", "timer") in ctx.window_manager.calls
    assert ctx.window_manager.calls[-1] == ("progress_end",)
    assert ctx.workspace.calls[-1] == ("status_text_set", None)


def test_worker_modal_esc_cancels_and_errors_are_reported(doasido, monkeypatch):
    from doasido.doasido_addon import modal_job
    from doasido.solvers.errors import SolverInputError

    job = _Job()
    op, finished = _operator(modal_job, job, monkeypatch)
    ctx = _context()
    op.execute(ctx)
    assert op.modal(ctx, SimpleNamespace(type="ESC")) == {"CANCELLED"}
    assert job.cancelled.is_set() and not finished
    assert op.reports == [("WARNING", "Test cancelled; the scene is unchanged")]
    job.release.set()

    job = _Job(error=SolverInputError("no person"))
    job.release.set()
    op, finished = _operator(modal_job, job, monkeypatch)
    op.execute(ctx)
    op.thread.join()
    assert op.modal(ctx, SimpleNamespace(type="TIMER")) == {"CANCELLED"} and not finished
    assert op.reports == [("ERROR", "no person")]


def test_advance_steps_for_the_budget_and_says_when_done(doasido):
    from doasido.doasido_addon import modal_job

    steps = iter(range(5))
    assert modal_job.advance(steps, 0.0) == (0, False)  # at least one step
    assert modal_job.advance(steps, 60.0) == (4, True)
    assert modal_job.advance(iter(()), 60.0) == (None, True)
