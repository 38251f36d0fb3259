"""The plate's inputs: frame and mask sequences, the footage read at the plate's size, their checks.

No bpy; numpy and OpenCV. Images are (H, W, 3) uint8 **BGR** (OpenCV order), pixel (row, column) = (y, x)
with the origin at the top-left corner, x right, y down. Frame ``t`` is 0-based here (scene frame
``t + 1``).
"""

from __future__ import annotations

from typing import Any, Protocol

import cv2
import numpy as np

from ..arrays import BoolArray, UInt8Array
from ..errors import FootageError, SolverInputError
from ..io.video import FootageInfo

#: :class:`FootageFrames` decodes a JPEG at a reduced scale only while it stays this many times the
#: asked size on both axes (the final ``cv2.INTER_AREA`` step then still averages 4x4 pixels or more).
REDUCED_DECODE_MARGIN = 4


# ------------------------------------------------------------------------------------------ inputs
class FrameSequence(Protocol):
    """Random-access frames: ``len(seq)`` and ``seq[t]`` -> (H, W, 3) uint8 BGR (0-based ``t``).

    A (F, H, W, 3) uint8 array is one; :class:`FootageFrames` reads the footage cache lazily.
    """

    def __len__(self) -> int: ...

    def __getitem__(self, t: int, /) -> Any: ...


class MaskSequence(Protocol):
    """Random-access masks: ``len(seq)`` and ``seq[t]`` -> (H, W) bool, True on the actor.

    A (F, H, W) bool array is one; :class:`ActorMasks` computes them lazily from the pose masks.
    """

    def __len__(self) -> int: ...

    def __getitem__(self, t: int, /) -> Any: ...


def plate_size(size: tuple[int, int] | None, full: tuple[int, int]) -> tuple[int, int]:
    """The plate's (width, height): ``size``, or the footage's ``full`` size when None.

    Raises:
        SolverInputError: ``size`` is not positive or is larger than the footage.
    """
    got = full if size is None else check_image_size(size)
    if got[0] > full[0] or got[1] > full[1]:
        raise SolverInputError(
            f"a {got[0]}x{got[1]} plate asked of {full[0]}x{full[1]} footage: the plate is built at the "
            "footage's size or smaller"
        )
    return got


class FootageFrames:
    """The frames of imported footage, read lazily from its cache folder (``frame_000001.jpg`` …).

    ``frames[t]`` is footage frame ``t + 1`` as (H, W, 3) uint8 BGR, where (W, H) is ``size``: the
    footage's own size (the default: the file as decoded), or a smaller one (the render's, so a plate
    for a small output costs what its pixels cost), reached by ``cv2.INTER_AREA``. A JPEG is then
    decoded at 1/2, 1/4 or 1/8 scale first (libjpeg's scaled IDCT, itself a block average), as far as
    that stays at least :data:`REDUCED_DECODE_MARGIN` times ``size`` (faster, and nearly the same
    pixels as a full decode).
    """

    def __init__(self, footage: FootageInfo, size: tuple[int, int] | None = None) -> None:
        """Describe the frames; nothing is read yet.

        Args:
            footage: the imported footage.
            size: (width, height) of the frames returned, pixels, at most the footage's; None for the
                footage's own size.

        Raises:
            SolverInputError: ``size`` is not positive or is larger than the footage.
        """
        self.footage = footage
        full = (int(footage.width), int(footage.height))
        self.size: tuple[int, int] = plate_size(size, full)
        self._flag = cv2.IMREAD_COLOR
        if self.size != full and footage.frame_path(1).suffix.lower() in (".jpg", ".jpeg"):
            for k, flag in (
                (8, cv2.IMREAD_REDUCED_COLOR_8),
                (4, cv2.IMREAD_REDUCED_COLOR_4),
                (2, cv2.IMREAD_REDUCED_COLOR_2),
            ):
                if min(full[0] // k / self.size[0], full[1] // k / self.size[1]) >= REDUCED_DECODE_MARGIN:
                    self._flag = flag
                    break

    def __len__(self) -> int:
        return self.footage.n_frames

    def __getitem__(self, t: int, /) -> UInt8Array:
        if not 0 <= t < self.footage.n_frames:
            raise SolverInputError(f"frame index {t} out of range 0-{self.footage.n_frames - 1}")
        path = self.footage.frame_path(t + 1)
        try:
            data = np.fromfile(path, dtype=np.uint8)  # not cv2.imread: non-ASCII paths on Windows
        except OSError as err:
            raise FootageError(
                f"footage frame {path.name} is missing from the cache ({err.strerror or err}): "
                "import the footage again"
            ) from err
        img = cv2.imdecode(data, self._flag)
        if img is None:
            raise FootageError(f"footage frame {path} is unreadable: import the footage again")
        if (img.shape[1], img.shape[0]) != self.size:
            img = cv2.resize(img, self.size, interpolation=cv2.INTER_AREA)
        return np.asarray(img, dtype=np.uint8)


def check_image_size(image_size: tuple[int, int]) -> tuple[int, int]:
    """``image_size`` as (width, height) ints, pixels.

    Raises:
        SolverInputError: not two numbers, or not both >= 1.
    """
    try:
        width, height = (int(v) for v in image_size)
    except (TypeError, ValueError):
        raise SolverInputError(f"image size must be (width, height) pixels, got {image_size!r}") from None
    if width < 1 or height < 1:
        raise SolverInputError(f"image size must be positive, got {width}x{height}")
    return width, height


def check_frame(frame: Any, t: int, shape: tuple[int, ...] | None) -> UInt8Array:
    """Frame ``t`` as an (H, W, 3) uint8 BGR array, of ``shape`` (frame 0's) unless that is None.

    Raises:
        SolverInputError: the wrong dtype or shape, or a size other than frame 0's.
    """
    arr = np.asarray(frame)
    if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3:
        raise SolverInputError(f"frame {t} must be (H, W, 3) uint8 BGR, got {arr.dtype} {arr.shape}")
    if shape is not None and arr.shape != shape:
        raise SolverInputError(
            f"frame {t} is {arr.shape[1]}x{arr.shape[0]} but frame 0 is {shape[1]}x{shape[0]}: "
            "all frames must have the same size"
        )
    return arr


def check_mask(mask: Any, t: int, shape: tuple[int, ...]) -> BoolArray:
    """Actor mask ``t`` as an (H, W) bool array of ``shape`` (the frames' (H, W)).

    Raises:
        SolverInputError: a shape other than the frames'.
    """
    arr = np.asarray(mask)
    if arr.shape != shape:
        raise SolverInputError(
            f"actor mask {t} is {arr.shape}, expected (H, W) = {shape} like the frames: pass masks at "
            "the footage resolution"
        )
    return arr if arr.dtype == np.bool_ else arr.astype(bool)
