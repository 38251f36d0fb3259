"""Open Report (issue #16): the last Run All's report page (``X.html`` beside its ``X.json``) in the browser.

The report's file names come from :func:`solvers.pipeline.report.report_files`; the last run's
``X.json`` is ``Scene.doasido.transfer_report``.
"""

from pathlib import Path

import bpy

from .. import ids
from ..solvers.errors import OutputError, SceneError
from ..solvers.pipeline.report import ReportFiles, report_files
from ._common import ReportedOperator, poll_check

#: Why the report buttons are greyed out before the first Run All.
NO_REPORT = "Run All first: no report yet"


def last_report_files(scene):
    """The files of the scene's last Run All report (they may be missing on disk).

    Raises:
        SceneError: no Run All has written a report yet (``Scene.doasido.transfer_report`` is empty).
    """
    raw = scene.doasido.transfer_report.strip()
    if not raw:
        raise SceneError(NO_REPORT)
    return report_files(Path(bpy.path.abspath(raw)))


def existing_file(files: ReportFiles, which):
    """``files.<which>`` ("html" or "overlay") as an absolute path, if it is on disk.

    Raises:
        OutputError: the file is not there ("<name> is not there: run Run All with Quality Report on").
    """
    path = Path(getattr(files, which)).resolve()
    if not path.is_file():
        raise OutputError(f"{path.name} is not there: run Run All with Quality Report on")
    return path


def report_page_url(scene):
    """The ``file://`` URI of the last Run All's report page (``X.html``).

    Raises:
        SceneError: no report yet.
        OutputError: the page is not on disk any more.
    """
    return existing_file(last_report_files(scene), "html").as_uri()


def _size(n_bytes):
    """``n_bytes`` for a message: "512 B", "40 KiB", "2.3 MiB"."""
    if n_bytes < 1024:
        return f"{n_bytes} B"
    if n_bytes < 1024**2:
        return f"{n_bytes / 1024:.0f} KiB"
    return f"{n_bytes / 1024**2:.1f} MiB"


def open_url(url):
    """Open ``url`` in the system's browser (``wm.url_open``); the tests replace this."""
    return bpy.ops.wm.url_open(url=url)


class DOASIDO_OT_open_report(ReportedOperator, bpy.types.Operator):
    """Open the last Run All's report page (figures, thumbnails, the numbers) in the web browser"""

    bl_idname = ids.OP_OPEN_REPORT
    bl_label = "Open Report"
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context):
        """Needs the report page of a Run All on disk."""
        return poll_check(cls, lambda: report_page_url(context.scene))

    def run(self, context):
        """Open the page; the path and its size."""
        url = report_page_url(context.scene)
        open_url(url)
        page = last_report_files(context.scene).html.resolve()
        return f"Opened {page} ({_size(page.stat().st_size)})"


CLASSES = (DOASIDO_OT_open_report,)
register, unregister = bpy.utils.register_classes_factory(CLASSES)
