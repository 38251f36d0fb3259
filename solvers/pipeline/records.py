"""The transfer's cached records on disk, written atomically (no bpy).

A record that is missing or unreadable reads as None: the stage then computes it again.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ..errors import OutputError
from ..io.atomic import write_atomically


def write_json(path: str | os.PathLike[str], data: Any) -> None:
    """``data`` as indented JSON (a trailing newline), atomically."""
    text = json.dumps(data, indent=2) + "\n"
    write_atomically(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def read_json(path: str | os.PathLike[str]) -> Any:
    """The JSON at ``path``, or None when it is missing or not JSON."""
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def write_npz(path: str | os.PathLike[str], **arrays: npt.ArrayLike) -> None:
    """``arrays`` as an uncompressed ``.npz`` (``np.savez``), atomically."""
    write_atomically(path, lambda tmp: np.savez(tmp, **arrays))


def load_npz(path: str | os.PathLike[str]) -> dict[str, npt.NDArray[Any]] | None:
    """Every array of the ``.npz`` at ``path`` (no pickles), or None when it is missing or unreadable."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, KeyError):
        return None


def write_image(path: str | os.PathLike[str], img: npt.NDArray[np.uint8]) -> None:
    """An image (cv2's BGR order; the format from the suffix), atomically.

    Raises:
        OutputError: cv2 wrote nothing (a full disk).
    """
    import cv2

    def write(tmp: Path) -> None:
        if not cv2.imwrite(str(tmp), img):
            raise OutputError(f"cannot write {path}: is the disk full?")

    write_atomically(path, write)


__all__ = ["load_npz", "read_json", "write_image", "write_json", "write_npz"]
