"""Jobs that run as steps in a worker thread, and the footage-cache frame reader they share.

A :class:`ThreadJob` is what the add-on's modal helper drives (``doasido_addon/modal_job.py``): it has
``progress`` (a fraction in [0, 1]), ``stage`` (a line for the status bar), ``cancelled`` (a
:class:`threading.Event`), ``result`` (None until the steps are done), ``error`` (an exception raised in
the worker thread, handed to the main thread) and :meth:`ThreadJob.run_in_thread`. Headless callers
drain :meth:`ThreadJob.steps` synchronously.

Frames: the footage cache's JPEG files (``solvers.io.video.frame_name``, 1-based), read as (H, W, 3)
uint8 **BGR**; indices passed here are 0-based.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Generic, TypeVar

import numpy as np

from ..arrays import IntArray, UInt8Array
from ..errors import FootageError
from ..io.video import FootageInfo, frame_name

R = TypeVar("R")


class ThreadJob(Generic[R]):
    """A job run as steps, in a worker thread or synchronously; :attr:`result` once done."""

    def __init__(self) -> None:
        self.progress = 0.0
        self.stage = "starting"
        self.cancelled = threading.Event()
        self.result: R | None = None
        self.error: Exception | None = None

    def steps(self) -> Iterator[float]:
        """The job's steps, yielding :attr:`progress`; exhausting them sets :attr:`result`."""
        raise NotImplementedError

    def run_in_thread(self, name: str = "doasido-job") -> threading.Thread:
        """Start :meth:`steps` in a daemon thread; errors land in :attr:`error`."""
        return run_steps_in_thread(self, name)


def run_steps_in_thread(job: ThreadJob[R], name: str) -> threading.Thread:
    """Drain ``job.steps()`` in a daemon thread until done or cancelled; errors go to ``job.error``."""

    def work() -> None:
        try:
            for _ in job.steps():
                if job.cancelled.is_set():
                    return
        except Exception as err:  # handed to the main thread, which reports or re-raises it
            job.error = err

    thread = threading.Thread(target=work, name=name, daemon=True)
    thread.start()
    return thread


def read_frames(
    frames_dir: str | os.PathLike[str],
    n_frames: int,
    cancelled: threading.Event | None = None,
    indices: Sequence[int] | None = None,
) -> Iterator[UInt8Array]:
    """Yield the cached frames ((H, W, 3) uint8 BGR) 1..n, or only the 0-based ``indices``.

    Stops early when ``cancelled`` is set.

    Raises:
        FootageError: a frame is unreadable (the cache was damaged: import again).
    """
    import cv2

    for i in range(n_frames) if indices is None else indices:
        if cancelled is not None and cancelled.is_set():
            return
        img = cv2.imread(str(Path(frames_dir) / frame_name(int(i) + 1)), cv2.IMREAD_COLOR)
        if img is None:
            raise FootageError(f"frame {int(i) + 1} of {frames_dir} is unreadable: import the video again")
        yield np.asarray(img, dtype=np.uint8)


def footage_frames(info: FootageInfo, indices: Sequence[int] | IntArray) -> list[UInt8Array]:
    """(H, W, 3) uint8 **RGB** frames of decoded footage at 0-based ``indices``."""
    import cv2

    frames = read_frames(info.frames_dir, info.n_frames, None, [int(i) for i in indices])
    return [np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), dtype=np.uint8) for img in frames]
