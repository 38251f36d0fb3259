"""Reading pickle-free ``.npz`` files that must hold a given set of arrays.

No bpy. The body-model loaders (:mod:`solvers.body.assets`, :mod:`solvers.body.smpl`) read their files
through :func:`read_npz`, so a file that lacks a key fails the same way everywhere.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from ..errors import ModelFileError


def read_npz(
    path: str | os.PathLike[str],
    required: Sequence[str],
    missing_message: Callable[[list[str]], str],
    *,
    only_required: bool = False,
) -> dict[str, npt.NDArray[Any]]:
    """The arrays of a ``.npz`` file (loaded with ``allow_pickle=False``), after checking its keys.

    Args:
        path: the file.
        required: keys the file must hold.
        missing_message: the error message for the missing keys (in ``required`` order).
        only_required: read only the ``required`` arrays (in that order); otherwise all, in file order.

    Returns:
        Key -> array.

    Raises:
        ModelFileError: a required key is missing.
        OSError, ValueError, EOFError: the file cannot be read, or holds pickled objects (the caller
            turns them into its own message).
    """
    with np.load(path, allow_pickle=False) as z:
        missing = [k for k in required if k not in z.files]
        if missing:
            raise ModelFileError(missing_message(missing))
        keys = list(required) if only_required else z.files
        return {k: np.asarray(z[k]) for k in keys}
