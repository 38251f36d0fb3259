"""Atomic file writes: a temporary file in the destination's folder, moved onto it when complete.

No bpy. A reader (another run, a crash-interrupted one, the next stage) sees either the old file or the
whole new one, never a half-written file: :func:`os.replace` within one folder (one file system) is
atomic on POSIX and Windows. Nothing is left beside the destination when the writer fails.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TypeVar

T = TypeVar("T")

#: Permissions of a finished file (``mkstemp`` creates it 0600; caches and outputs are world-readable).
FILE_MODE = 0o644


def write_atomically(
    path: str | os.PathLike[str], write: Callable[[Path], T], *, mode: int | None = FILE_MODE
) -> T:
    """Call ``write(tmp)`` on a new, empty temporary file beside ``path``, then move it onto ``path``.

    The temporary file is hidden (``.<stem>.<random>.part<suffix>``) and ends with the destination's
    suffix, so writers that choose the format by the extension (``cv2.imwrite``) or append one when it
    is missing (``np.savez``) write the right file. The folder is created when missing.

    Args:
        path: the destination file.
        write: writes the whole file at the path it is given (it may replace the empty file there);
            raise to abandon the write.
        mode: permission bits set on the file before the move, or None to keep what ``write`` left
            (``mkstemp``'s 0600 when it wrote into the file itself).

    Returns:
        What ``write`` returned.
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=dest.parent, prefix=f".{dest.stem}.", suffix=f".part{dest.suffix}")
    os.close(fd)
    tmp = Path(name)
    try:
        result = write(tmp)
        if mode is not None:
            os.chmod(tmp, mode)
        os.replace(tmp, dest)
    finally:
        tmp.unlink(missing_ok=True)
    return result


@contextmanager
def temporary_folder(parent: Path, prefix: str, suffix: str = "") -> Iterator[Path]:
    """A new folder ``parent/<prefix><random><suffix>``, removed with what is left in it on exit.

    The folder may be renamed away before the exit (the finished output moved into place); nothing is
    removed then.

    Args:
        parent: an existing folder.
        prefix: the start of the folder's name.
        suffix: the end of the folder's name.

    Yields:
        The temporary folder.

    Raises:
        OSError: the folder cannot be created.
    """
    tmp = Path(tempfile.mkdtemp(prefix=prefix, suffix=suffix, dir=parent))
    try:
        yield tmp
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


@contextmanager
def temporary_folder_beside(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A new hidden folder beside ``path`` (``.<name>.<random>.part``), removed with what is left in it.

    For outputs made of several files, or written by a tool that picks its own file names (Blender's
    FFmpeg): fill the folder, then :func:`os.replace` the finished file or the folder itself onto
    ``path``; being in the same folder, the move stays on one file system.

    Args:
        path: the destination (file or folder); its parent folder is created when missing.

    Yields:
        The temporary folder.
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    with temporary_folder(dest.parent, f".{dest.name}.", ".part") as tmp:
        yield tmp


__all__ = ["FILE_MODE", "temporary_folder", "temporary_folder_beside", "write_atomically"]
