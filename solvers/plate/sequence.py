"""The plate image sequence in the cache: keyed by the masks, size, settings and code, built once.

No bpy; numpy and OpenCV. :class:`PlateSequenceJob` (``run()``, or as steps) writes
the per-frame plates as an image sequence in the cache, ``cache_dir()/plates/<footage hash>-<key>/``,
numbered from 1 like the footage cache (``frame_000001.jpg``), content-addressed by the masks, size
and settings (:func:`plate_cache_key`), built in a temporary folder and renamed into place. A global
plate is encoded once and hard-linked per frame (one file's worth of disk). With
``PlateOptions.keep_footage`` each frame is the footage with only the actor replaced by the plate
(:func:`keep_footage_outside`).
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
import shutil
from collections.abc import Iterator
from dataclasses import asdict, dataclass, replace
from enum import Enum
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from ..arrays import UInt8Array
from ..body.assets import cache_dir
from ..errors import FootageError, SolverInputError
from ..io.cache_job import StepJob, part_folder
from ..io.video import FootageInfo
from .build import BackgroundPlate, PlateBuild, PlateOptions, PlateProgress
from .frames import (
    FootageFrames,
    FrameSequence,
    MaskSequence,
    check_frame,
    check_image_size,
    check_mask,
    plate_size,
)
from .masks import ActorMasks

log = logging.getLogger(__name__)

#: Bump when the plate cache layout or the algorithm changes; old cache folders are then ignored.
PLATE_FORMAT_VERSION = 1
PLATE_MANIFEST_NAME = "plate.json"
PLATE_PREFIX = "frame_"
#: The module whose code, with all it imports, is digested into the plate key.
PLATE_CODE_ENTRY = "solvers/plate/sequence.py"


# ------------------------------------------------------------------------------------------ cache
@dataclass(frozen=True)
class PlateSequence:
    """A plate image sequence in the cache.

    Attributes:
        frames_dir: the folder holding ``frame_000001.jpg`` … (``.png`` for PNG plates).
        first_frame: the first file (Blender's image-sequence start).
        n_frames: number of files, the footage's frame count; file ``i`` is footage frame ``i``.
        key: the content key of the masks and settings.
        cached: True when the sequence came from the cache without being built.
        seen_fraction: fraction of pixels some frame saw.
        inpainted_fraction: fraction of pixels filled by inpainting.
        camera: camera-motion summary (see :meth:`CameraMotion.summary`), or None.
        warnings: one-line messages for the user.
    """

    frames_dir: Path
    first_frame: Path
    n_frames: int
    key: str
    cached: bool
    seen_fraction: float
    inpainted_fraction: float
    camera: dict[str, Any] | None
    warnings: tuple[str, ...] = ()


def plate_cache_root(cache_root: str | os.PathLike[str] | None = None) -> Path:
    """Where plate sequences live: ``cache_root`` or ``cache_dir()/plates``."""
    return Path(cache_root) if cache_root is not None else cache_dir() / "plates"


def plate_cache_dir(footage_hash: str, key: str, *, cache_root: str | os.PathLike[str] | None = None) -> Path:
    """The cache folder of one plate sequence: ``<root>/<footage_hash>-<key>``.

    Args:
        footage_hash: :attr:`FootageInfo.hash` (hex).
        key: :func:`plate_cache_key` of the masks and options.
        cache_root: None for ``cache_dir()/plates``.
    """
    for name, v in (("footage hash", footage_hash), ("plate key", key)):
        if not v or not all(ch in "0123456789abcdef" for ch in v):
            raise SolverInputError(f"{name} must be lower-case hex, got {v!r}")
    return plate_cache_root(cache_root) / f"{footage_hash}-{key}"


def masks_digest(masks: MaskSequence) -> str:
    """SHA-256 hex of the masks: :meth:`ActorMasks.digest`, or of every packed (H, W) mask."""
    if isinstance(masks, ActorMasks):
        return masks.digest()
    h = hashlib.sha256(b"masks")
    for t in range(len(masks)):
        m = np.asarray(masks[t], dtype=bool)
        h.update(f"{m.shape}".encode())
        h.update(np.packbits(m).tobytes())
    return h.hexdigest()


def plate_cache_key(
    masks: MaskSequence, options: PlateOptions | None = None, size: tuple[int, int] | None = None
) -> str:
    """20 hex digits naming the plate of these masks and options (the footage hash is separate).

    Args:
        masks: the actor masks.
        options: settings; None for the defaults.
        size: (width, height) of the plate, pixels; None for the masks' size. Part of the key, so
            plates of one footage at different sizes never share a folder.
    """
    opts = options or PlateOptions()
    if size is None:
        if isinstance(masks, ActorMasks):
            size = masks.image_size
        else:
            first = np.asarray(masks[0])
            size = (int(first.shape[1]), int(first.shape[0]))
    w, h = check_image_size(size)
    text = f"plate-v{PLATE_FORMAT_VERSION}|{w}x{h}|{opts.tag()}|{masks_digest(masks)}|{_plate_code_digest()}"
    return hashlib.sha256(text.encode()).hexdigest()[:20]


@functools.cache
def _plate_code_digest() -> str:
    """Digest of the plate's code and the numpy/OpenCV versions.

    The code is this module and everything it imports (:func:`solvers.io.cache_key.code_digest`
    follows the imports), so every module of ``solvers/plate/`` (the build, masks, inpainting, camera
    motion and input checks) is in it. Part of the plate key, so a changed plate builder never reuses
    the old one's plates (issue #12).
    """
    from ..io.cache_key import code_digest, library_versions, stable_digest

    versions = library_versions("numpy", "opencv-contrib-python-headless")
    return stable_digest(code_digest(PLATE_CODE_ENTRY), versions)[:16]


def plate_frame_name(i: int, image_format: str = "jpg") -> str:
    """File name of plate frame ``i`` (1-based): ``frame_000001.jpg``."""
    return f"{PLATE_PREFIX}{i:06d}.{image_format}"


def _read_plate_manifest(folder: Path) -> PlateSequence | None:
    try:
        data = json.loads((folder / PLATE_MANIFEST_NAME).read_text(encoding="utf-8"))
        n = int(data["n_frames"])
        fmt = str(data["image_format"])
        if (
            not (folder / plate_frame_name(1, fmt)).is_file()
            or not (folder / plate_frame_name(n, fmt)).is_file()
        ):
            return None
        return PlateSequence(
            frames_dir=folder,
            first_frame=folder / plate_frame_name(1, fmt),
            n_frames=n,
            key=str(data["key"]),
            cached=True,
            seen_fraction=float(data["seen_fraction"]),
            inpainted_fraction=float(data["inpainted_fraction"]),
            camera=data["camera"],
            warnings=tuple(str(x) for x in data["warnings"]),
        )
    except (OSError, ValueError, KeyError, TypeError):
        return None


class PlateSequenceJob(StepJob[PlateSequence]):
    """Build (unless cached) and write the plate sequence of imported footage, as steps.

    Usage::

        job = PlateSequenceJob(footage, masks)
        for step in job.steps():      # PlateProgress; stop iterating to cancel
            ...
        seq = job.result

    Cancelling, or an error, removes the temporary folder: the cache holds only complete sequences.

    The plate is built at :attr:`size`: the footage's own, or the render's when that is smaller (a 4K
    clip rendered at 240p then costs a 240p plate). The frames are then read downscaled
    (:class:`FootageFrames`), the masks must be made at that size (:func:`actor_masks` with
    ``footage_size``), ``options.feather_px`` (footage pixels) is scaled by the ratio of the long
    sides, and camera motion is measured on the plate's pixels; the exemplar patch and search sizes
    stay in plate pixels (texture synthesis works on the pixels it fills).
    """

    unfinished = "the plate sequence has not been written"

    def __init__(
        self,
        footage: FootageInfo,
        masks: MaskSequence,
        *,
        options: PlateOptions | None = None,
        cache_root: str | os.PathLike[str] | None = None,
        frames: FrameSequence | None = None,
        size: tuple[int, int] | None = None,
    ) -> None:
        """Check the masks against the footage; compute the cache key (hashes the mask inputs).

        Args:
            footage: the imported footage (:func:`solvers.io.video.import_footage`).
            masks: one actor mask per footage frame, (H, W) bool each, at ``size``.
            options: settings; None for the defaults.
            cache_root: None for ``cache_dir()/plates``.
            frames: the footage frames if already in memory, at ``size``; None reads the footage cache.
            size: (width, height) of the plate, pixels, at most the footage's (the render's size);
                None for the footage's.

        Raises:
            SolverInputError: masks or frames not matching the footage or ``size``.
        """
        self.footage = footage
        self.masks = masks
        self.options = options or PlateOptions()
        full = (int(footage.width), int(footage.height))
        self.size: tuple[int, int] = plate_size(size, full)
        #: Plate pixels per footage pixel (ratio of the long sides), 1.0 at the footage's size.
        self.scale = 1.0 if self.size == full else max(self.size) / max(full)
        self.frames: FrameSequence = frames if frames is not None else FootageFrames(footage, self.size)
        if len(masks) != footage.n_frames:
            raise SolverInputError(
                f"{len(masks)} actor masks for {footage.n_frames} footage frames: run the pose pass on the "
                "whole footage"
            )
        if len(self.frames) != footage.n_frames:
            raise SolverInputError(f"{len(self.frames)} frames given for {footage.n_frames}-frame footage")
        size = self.size
        if isinstance(masks, ActorMasks) and masks.image_size != size:
            raise SolverInputError(
                f"actor masks are {masks.image_size[0]}x{masks.image_size[1]}, the plate is "
                f"{size[0]}x{size[1]}: make the masks at the plate's size"
            )
        if isinstance(masks, ActorMasks) and masks.footage_size != full:
            raise SolverInputError(
                f"actor masks are for {masks.footage_size[0]}x{masks.footage_size[1]} footage, this "
                f"footage is {full[0]}x{full[1]}: pass footage_size={full} to actor_masks"
            )
        self.root = plate_cache_root(cache_root)
        self.key = plate_cache_key(masks, self.options, size)
        self.folder = plate_cache_dir(footage.hash, self.key, cache_root=self.root)
        self._result = None
        self.plate: BackgroundPlate | None = None

    def steps(self) -> Iterator[PlateProgress]:
        """Return the cached sequence, or build the plate and write one file per footage frame.

        Yields:
            :class:`PlateProgress` (build steps scaled to 0-0.9, then one per file written).
        """
        hit = _read_plate_manifest(self.folder)
        if hit is not None:
            log.info("plate %s: cache hit", self.folder.name)
            self._result = hit
            yield PlateProgress("done", hit.n_frames, hit.n_frames, 1.0)
            return
        build = PlateBuild(self.frames, self.masks, fps=self.footage.fps, options=self.options)
        for st in build.steps():
            yield PlateProgress(st.phase, st.done, st.total, 0.9 * st.fraction)
        self.plate = build.result
        with part_folder(self.root, self.footage.hash[:16], "plate cache") as tmp:
            yield from self._write(self.plate, tmp)

    def _write(self, plate: BackgroundPlate, tmp: Path) -> Iterator[PlateProgress]:
        opts = self.options
        n = self.footage.n_frames
        ext = opts.image_format
        feather = opts.feather_px * self.scale
        params = (
            [cv2.IMWRITE_JPEG_QUALITY, opts.jpeg_quality]
            if ext == "jpg"
            else [cv2.IMWRITE_PNG_COMPRESSION, 1]
        )
        frames_dir = tmp / "plate"
        try:
            frames_dir.mkdir()
            first_file: Path | None = None
            for i in range(1, n + 1):
                path = frames_dir / plate_frame_name(i, ext)
                if plate.static and first_file is not None and not opts.keep_footage:
                    _link_or_copy(first_file, path)  # one encoded image, hard-linked n times
                else:
                    img = plate.frame(i - 1)
                    if opts.keep_footage:
                        img = keep_footage_outside(self.frames[i - 1], img, self.masks[i - 1], feather)
                    ok, buf = cv2.imencode(f".{ext}", img, params)
                    if not ok:
                        raise FootageError(f"cannot encode plate frame {i} as {ext.upper()}")
                    path.write_bytes(buf.tobytes())
                    first_file = first_file or path
                yield PlateProgress("write", i, n, 0.9 + 0.1 * i / n)
            manifest = {
                "format_version": PLATE_FORMAT_VERSION,
                "footage_hash": self.footage.hash,
                "key": self.key,
                "n_frames": n,
                "width": self.size[0],
                "height": self.size[1],
                "footage_size": [int(self.footage.width), int(self.footage.height)],
                "image_format": ext,
                "seen_fraction": plate.seen_fraction,
                "inpainted_fraction": plate.inpainted_fraction,
                "camera": plate.camera.summary() if plate.camera is not None else None,
                "warnings": list(plate.warnings),
                "options": {k: (v.value if isinstance(v, Enum) else v) for k, v in asdict(opts).items()},
            }
            (frames_dir / PLATE_MANIFEST_NAME).write_text(json.dumps(manifest, indent=1), encoding="utf-8")
            os.rename(frames_dir, self.folder)
        except OSError:
            hit = _read_plate_manifest(self.folder)  # another build of the same plate finished first
            if hit is None:
                raise FootageError(
                    f"cannot write the plate sequence into the cache at {self.folder}"
                ) from None
            self._result = hit
        else:
            res = _read_plate_manifest(self.folder)
            if res is None:
                raise FootageError(f"the plate cache at {self.folder} is unreadable right after writing it")
            self._result = replace(res, cached=False)
        yield PlateProgress("done", n, n, 1.0)


def keep_footage_outside(
    frame: npt.ArrayLike, plate: npt.ArrayLike, mask: npt.ArrayLike, feather_px: float = 6.0
) -> UInt8Array:
    """The footage frame with the actor (``mask``) replaced by the plate, over a soft edge.

    Args:
        frame: (H, W, 3) uint8 BGR footage frame.
        plate: (H, W, 3) uint8 BGR plate for that frame.
        mask: (H, W) bool, True on the actor (already dilated).
        feather_px: Gaussian sigma of the edge, pixels; 0 for a hard edge.

    Returns:
        (H, W, 3) uint8 BGR: the plate where the mask is (fully inside it, by ``2 * feather_px``
        eroded first so the soft edge stays within the mask), the footage elsewhere.
    """
    f = check_frame(frame, 0, None)
    p = check_frame(plate, 0, f.shape)
    m = check_mask(mask, 0, f.shape[:2])
    if not m.any():
        return f.copy()
    a: Any = m.astype(np.float32)
    if feather_px > 0:
        r = max(1, round(2 * feather_px))
        a = cv2.erode(a, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
        a = cv2.GaussianBlur(a, (0, 0), float(feather_px))
        a = np.maximum(a, cv2.erode(m.astype(np.float32), np.ones((3, 3), np.float32), iterations=r + 2))
        a[~m] = 0.0  # the footage is exact outside the mask
    a3 = a[..., None]
    out = f.astype(np.float32) * (1.0 - a3) + p.astype(np.float32) * a3
    res: UInt8Array = np.clip(out + 0.5, 0, 255).astype(np.uint8)
    return res


def _link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)
