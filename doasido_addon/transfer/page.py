"""The report to look at, beside ``--report X.json``: ``X.html`` and ``X_overlay.mp4`` (issue #16).

Written after the last stage, from the finished report and what the quality stage measured: the
overlay frames (``solvers.pipeline.overlay``) and the page (``solvers.pipeline.report_page``) are drawn
in a worker thread, the overlay is encoded with the add-on's one H.264 encoder on the main thread.
A report that cannot be drawn is a warning in ``report.json``, never a lost transfer; nothing
half-written is left (temporary folder, atomic writes).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from ...solvers.io.atomic import temporary_folder_beside
from ...solvers.pipeline.report import report_files
from .state import CancelledError

log = logging.getLogger(__name__)


def write_report_media(state, report):
    """Write ``X.html`` and ``X_overlay.mp4`` beside the report; a generator (yields while it works).

    Adds ``timings_s.report`` and ``report_page`` to ``report`` (in place); on a failure, a warning
    instead (``report.json`` is complete either way).

    Raises:
        CancelledError: the run was cancelled meanwhile (nothing is left behind).
    """
    files = report_files(state.outputs.report)
    t0 = time.perf_counter()
    try:
        numbers = yield from _write(state, report, files)
    except CancelledError:
        raise
    except Exception as err:  # a report that cannot be drawn must not lose the transfer
        log.exception("report page")
        message = f"the report page could not be drawn ({err}); report.json is complete"
        report["warnings"] = [*report.get("warnings", []), message]
        numbers = {"error": str(err)}
    seconds = round(time.perf_counter() - t0, 3)
    report["timings_s"]["report"] = seconds
    report["report_page"] = {**numbers, "seconds": seconds}


def _write(state, report, files):
    from ...solvers.pipeline.jobs import read_frames
    from ...solvers.pipeline.overlay import frame_marks, pick_thumbnails, write_overlay_frames
    from ...solvers.pipeline.report_page import Thumbnail, write_report_page
    from ...solvers.quality.limbs import LIMB_NAMES
    from ..render.encode import encode_mp4

    pf = report["per_frame"]
    n = len(state.frame_pngs)
    # JSON's None (not compared) reads as NaN.
    limb_deg = np.array([pf["limb_deg"][name] for name in LIMB_NAMES], dtype=np.float64).T.reshape(n, -1)
    marks = frame_marks(limb_deg, pf["source_lost"], pf["output_found"])
    picks = pick_thumbnails(np.array(pf["limb_max_deg"], dtype=np.float64))
    track, poses = state.track, state.output_poses
    with temporary_folder_beside(files.overlay) as tmp:

        def overlay():
            return write_overlay_frames(
                tmp, read_frames(state.footage.frames_dir, n, state.cancelled), state.frame_pngs,
                track.keypoints_2d, track.visibility, poses.keypoints, poses.visibility, marks,
                thumbnail_frames=[f for f, _ in picks], cancelled=state.cancelled,
            )  # fmt: skip

        frames = yield from state.wait(overlay)
        if frames is None:
            raise CancelledError()
        yield state.progress
        encode_mp4(frames.pngs, state.footage.fps, files.overlay, overwrite=state.outputs.overwrite)
    thumbs = [Thumbnail(f, caption, frames.thumbnails[f]) for f, caption in picks if f in frames.thumbnails]
    page = yield from state.wait(
        lambda: write_report_page(report, files.html, thumbnails=thumbs, overlay=files.overlay)
    )
    return {
        "html": str(Path(files.html).resolve()),
        "overlay": str(Path(files.overlay).resolve()),
        "overlay_frames": len(frames.pngs),
        "overlay_size": list(frames.size),
        "marked_frames": list(frames.marked),
        "figures": list(page.figures),
        "thumbnail_frames": list(page.thumbnails),
    }


def stale_media(outputs):
    """The page and overlay of an earlier run beside the report (when this run writes none)."""
    files = report_files(outputs.report)
    return [p for p in (files.html, files.overlay) if Path(p).exists()]


__all__ = ["stale_media", "write_report_media"]
