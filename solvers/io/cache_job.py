"""Jobs that build a cache folder step by step: the step-job base, and the temporary folder they build in.

No bpy. A job (house style section 10) is a generator of progress steps: ``for step in job.steps()``,
then ``job.result``; :meth:`StepJob.run` drains it synchronously. A cache folder is built under a
temporary name ``.part-<stem>-*`` inside the cache and renamed into place when complete, so the cache
holds only complete folders: :func:`part_folder` makes that temporary folder (after removing the ones
interrupted jobs left behind) and removes it again when the job ends, finished, failed or cancelled.
Used by the footage import (:mod:`solvers.io.video`) and the plate (:mod:`solvers.plate`).
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Generic, TypeVar

from ..errors import FootageError, SolverInputError
from .atomic import temporary_folder

#: A ``.part-*`` folder older than this, seconds, was left by an interrupted job and is removed.
STALE_PART_S = 3600.0

R = TypeVar("R")


class StepJob(Generic[R]):
    """A job run as steps; :attr:`result` once :meth:`steps` is exhausted.

    Subclasses implement :meth:`steps`, which sets ``self._result`` at its end, and name what is
    unfinished in :attr:`unfinished` (the error when :attr:`result` is read too early).
    """

    #: What :attr:`result` says before the steps are done ("the plate build has not finished").
    unfinished = "the job has not finished"
    _result: R | None = None

    @property
    def result(self) -> R:
        """What the job made; only after :meth:`steps` has been exhausted."""
        if self._result is None:
            raise SolverInputError(f"{self.unfinished}: exhaust steps() first")
        return self._result

    def run(self) -> R:
        """Drain :meth:`steps` synchronously and return :attr:`result`."""
        for _ in self.steps():
            pass
        return self.result

    def steps(self) -> Iterator[object]:
        """The job's progress steps; exhausting them sets :attr:`result`."""
        raise NotImplementedError


def remove_stale_parts(root: Path) -> None:
    """Delete temporary folders that interrupted jobs (a crash, a killed Blender) left in ``root``."""
    now = time.time()
    for p in root.glob(".part-*"):
        try:
            if now - p.stat().st_mtime > STALE_PART_S:
                shutil.rmtree(p, ignore_errors=True)
        except OSError:
            pass


@contextmanager
def part_folder(root: Path, stem: str, what: str) -> Iterator[Path]:
    """A new empty folder ``root/.part-<stem>-*`` to build in, removed (with what is left) on exit.

    Args:
        root: the cache folder (created if missing); stale parts in it are removed first.
        stem: the start of the folder's name (the first 16 hex digits of the content hash).
        what: the cache in words, for the error message (``"footage cache"``).

    Raises:
        FootageError: the cache folder cannot be written.
    """
    with ExitStack() as stack:
        try:
            root.mkdir(parents=True, exist_ok=True)
            remove_stale_parts(root)
            tmp = stack.enter_context(temporary_folder(root, f".part-{stem}-"))
        except OSError as err:
            raise FootageError(f"cannot write the {what} {root}: {err.strerror or err}") from err
        yield tmp


__all__ = ["STALE_PART_S", "StepJob", "part_folder", "remove_stale_parts"]
