"""Source-video import: probe and decode a video into a cached JPEG image sequence.

No bpy. OpenCV (FFmpeg backend) decodes the video once into ``cache_dir()/footage/<key>/`` where the key
is the SHA-256 of the file's bytes plus the decode options, so importing the same footage again (even
renamed or moved) is instant. The folder is built under a temporary name and renamed into place when
complete: an interrupted or cancelled import never leaves a half cache, and nothing is written outside
the cache.

Frames are ``frame_000001.jpg`` … ``frame_NNNNNN.jpg``, numbered from 1, upright (rotation metadata is
applied, so a portrait phone clip gives portrait frames and :attr:`FootageInfo.width` /
:attr:`FootageInfo.height` are the rotated size). Frame *i* of the footage is scene frame *i*.

Why JPEG: OpenCV writes and reads a quality-95 JPEG frame many times faster than a PNG (compression 1),
and the file is several times smaller. Pose estimation and the plate are not hurt by quality-95 JPEG.

Camera conventions (:func:`K_from_focal`): pixel coordinates with the origin at the top-left pixel's
corner, x right, y down; the principal point is the image centre; square pixels. The focal length is
the *35 mm-equivalent* one measured on the long side of the image (a 36 mm wide full-frame sensor), the
convention of Blender's ``sensor_fit`` AUTO/HORIZONTAL/VERTICAL with ``sensor_width = 36``.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import math
import os
import shutil
import tempfile
from collections.abc import Generator, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ..body.assets import cache_dir
from ..errors import FootageError, SolverInputError
from .cache_job import StepJob, part_folder

log = logging.getLogger(__name__)

#: Bump when the cache layout or the decoding changes; old cache folders are then ignored.
CACHE_FORMAT_VERSION = 1
#: File-browser filter and the extensions :func:`is_video_path` accepts (lower case, with the dot).
VIDEO_EXTENSIONS = (
    ".mp4", ".m4v", ".mov", ".avi", ".mkv", ".webm", ".mpg", ".mpeg", ".mts", ".m2ts", ".ts",
    ".wmv", ".flv", ".3gp", ".ogv", ".dv", ".mxf",
)  # fmt: skip
#: Default 35 mm-equivalent focal length (long side, 36 mm sensor), millimetres. Phone main cameras
#: (24-26 mm equivalent on the 4:3 diagonal, cropped a little for stabilised 16:9 video) and action
#: cams in their linear mode land at 26-30 mm; 28 mm is a horizontal field of view of 65.5°.
DEFAULT_FOCAL_MM = 28.0
#: Width of a full-frame sensor; with it the focal length is the 35 mm-equivalent one.
DEFAULT_SENSOR_WIDTH_MM = 36.0
#: Two frame intervals differing from the median by more than this fraction count as irregular.
VFR_INTERVAL_TOLERANCE = 0.25
#: Footage is variable-rate when more than this fraction of its intervals is irregular.
VFR_IRREGULAR_FRACTION = 0.02
MANIFEST_NAME = "footage.json"
FRAME_PREFIX = "frame_"
_HASH_CHUNK = 8 << 20


@functools.cache
def _decoder_digest() -> str:
    from .cache_key import code_digest, library_versions, stable_digest

    opencv = library_versions("opencv-contrib-python-headless")
    return stable_digest(code_digest("solvers/io/video.py"), opencv)[:8]


@dataclass(frozen=True)
class DecodeOptions:
    """How frames are written into the cache (part of the cache key).

    Attributes:
        jpeg_quality: 1-100, OpenCV's JPEG quality.
    """

    jpeg_quality: int = 95

    def tag(self) -> str:
        """The options and the decoder as a short, file-name-safe string, e.g. ``v1-jpg95-3f2a9c1b``.

        The last part digests this module's code (and what it imports) and the OpenCV version, so a
        change of the decoder never reuses frames decoded by the old one.
        """
        return f"v{CACHE_FORMAT_VERSION}-jpg{self.jpeg_quality}-{_decoder_digest()}"


@dataclass(frozen=True)
class FootageInfo:
    """A decoded source video.

    Attributes:
        path: the video file as given (absolute).
        hash: SHA-256 hex digest of the video file's bytes.
        width: frame width in pixels, after rotation.
        height: frame height in pixels, after rotation.
        fps: frame rate used, frames per second (the container's rate, or the mean rate when it is
            missing or the footage has a variable rate).
        n_frames: number of decoded frames (counted, not the header's estimate).
        frames_dir: the cache folder holding ``frame_000001.jpg`` … .
        first_frame: ``frames_dir / 'frame_000001.jpg'``.
        rotation: clockwise rotation applied to the stored frames, degrees: 0, 90, 180 or 270.
        vfr: True when the frame timestamps are irregular (variable frame rate).
        warnings: one-line messages for the user (variable rate, odd metadata), may be empty.
        cached: True when the frames came from the cache without decoding.
    """

    path: Path
    hash: str
    width: int
    height: int
    fps: float
    n_frames: int
    frames_dir: Path
    first_frame: Path
    rotation: int
    vfr: bool
    warnings: tuple[str, ...] = ()
    cached: bool = False

    @property
    def duration(self) -> float:
        """Length in seconds, ``n_frames / fps``."""
        return self.n_frames / self.fps

    def frame_path(self, i: int) -> Path:
        """Path of frame ``i`` (1-based)."""
        return self.frames_dir / frame_name(i)


@dataclass(frozen=True)
class ImportProgress:
    """One step of :meth:`FootageImport.steps`.

    Attributes:
        phase: ``'hash'``, ``'decode'`` or ``'done'``.
        done: bytes hashed or frames decoded so far.
        total: bytes to hash or the expected frames (the header's estimate, may be off), >= 1.
        fraction: overall progress in [0, 1] (hashing counts for the first 10 %).
    """

    phase: str
    done: int
    total: int
    fraction: float


def frame_name(i: int) -> str:
    """File name of frame ``i`` (1-based): ``frame_000001.jpg``."""
    return f"{FRAME_PREFIX}{i:06d}.jpg"


def is_video_path(path: str | os.PathLike[str]) -> bool:
    """True if the file name ends in one of :data:`VIDEO_EXTENSIONS` (case-insensitive)."""
    return Path(path).suffix.lower() in VIDEO_EXTENSIONS


def footage_cache_root() -> Path:
    """``cache_dir()/footage``, where decoded footage lives."""
    return cache_dir() / "footage"


# ------------------------------------------------------------------------------------------ helpers
def rotation_from_meta(meta_degrees: float) -> int:
    """Normalise OpenCV's ``CAP_PROP_ORIENTATION_META`` to a clockwise quarter turn.

    Args:
        meta_degrees: the container's display rotation, degrees clockwise (OpenCV's convention, the
            same as FFmpeg's ``rotate`` tag: 90 means "turn the stored frame 90° clockwise to show it").

    Returns:
        0, 90, 180 or 270 (the nearest quarter turn).
    """
    if not math.isfinite(meta_degrees):
        return 0
    return round(meta_degrees / 90.0) % 4 * 90


def rotate_frame(frame: npt.NDArray[np.uint8], rotation: int) -> npt.NDArray[np.uint8]:
    """Turn a stored frame upright.

    Args:
        frame: (H, W, C) uint8, as decoded (not yet rotated).
        rotation: clockwise degrees from :func:`rotation_from_meta` (0, 90, 180, 270).

    Returns:
        (H', W', C) uint8: (W, H, C) for 90 and 270, a contiguous copy unless ``rotation`` is 0.
    """
    if rotation == 0:
        return frame
    if rotation not in (90, 180, 270):
        raise SolverInputError(f"rotation must be 0, 90, 180 or 270 degrees, got {rotation}")
    # np.rot90 turns counter-clockwise for k > 0.
    return np.ascontiguousarray(np.rot90(frame, k=-(rotation // 90)))


def rotated_size(width: int, height: int, rotation: int) -> tuple[int, int]:
    """(width, height) after turning a ``width`` × ``height`` frame by ``rotation`` degrees."""
    return (height, width) if rotation in (90, 270) else (width, height)


def _snap_fps(fps: float) -> float:
    """Snap to the exact NTSC rate (24000/1001, 30000/1001, 60000/1001 …) when within 0.01."""
    for base in (24, 30, 48, 60, 120, 240):
        ntsc = base * 1000.0 / 1001.0
        if abs(fps - ntsc) < 0.01:
            return ntsc
        if abs(fps - base) < 0.01:
            return float(base)
    return fps


@dataclass(frozen=True)
class FrameRate:
    """The frame rate chosen from the container and the decoded timestamps.

    Attributes:
        fps: frames per second to use.
        vfr: True when the timestamps are irregular.
        warnings: what the user should know (variable rate, header disagreeing), one line each.
    """

    fps: float
    vfr: bool
    warnings: tuple[str, ...] = field(default=())


def choose_frame_rate(header_fps: float, timestamps_ms: npt.ArrayLike) -> FrameRate:
    """Pick the frame rate and detect variable frame rate.

    Args:
        header_fps: the container's rate (``CAP_PROP_FPS``), 0 or NaN if unknown.
        timestamps_ms: (N,) float, presentation time of each decoded frame (``CAP_PROP_POS_MSEC``),
            milliseconds, in decode order.

    Returns:
        The container's rate when it agrees with the timestamps; otherwise (variable rate, or no
        usable header) the mean rate ``(N - 1) / (t_last - t_first)``, so the footage keeps its length.
    """
    ts = np.asarray(timestamps_ms, dtype=np.float64).ravel()
    header_ok = math.isfinite(header_fps) and 0.5 < header_fps < 1000.0
    dt = np.diff(ts)
    usable = ts.size >= 3 and bool(np.all(np.isfinite(ts))) and bool(np.all(dt > 0))
    if not usable:
        if header_ok:
            return FrameRate(_snap_fps(header_fps), False)
        return FrameRate(30.0, False, ("no frame rate in the video and no usable timestamps: using 30 fps",))
    median = float(np.median(dt))
    irregular = np.abs(dt - median) > VFR_INTERVAL_TOLERANCE * median
    mean_fps = 1000.0 * (ts.size - 1) / float(ts[-1] - ts[0])
    if float(np.mean(irregular)) > VFR_IRREGULAR_FRACTION:
        fps = round(mean_fps, 3)
        return FrameRate(
            fps,
            True,
            (
                f"variable frame rate (frame intervals {dt.min():.1f}-{dt.max():.1f} ms): using the mean "
                f"{fps:.3f} fps, one scene frame per video frame, so timing may drift locally",
            ),
        )
    if not header_ok:
        return FrameRate(_snap_fps(1000.0 / median), False)
    if abs(1000.0 / median - header_fps) > 0.02 * header_fps:
        fps = _snap_fps(1000.0 / median)
        return FrameRate(
            fps,
            False,
            (f"the container says {header_fps:.3f} fps but frames come at {fps:.3f} fps: using that",),
        )
    return FrameRate(_snap_fps(header_fps), False)


def blender_fps(fps: float) -> tuple[int, float]:
    """Blender's ``(render.fps, render.fps_base)`` for a rate: ``fps == render.fps / render.fps_base``.

    29.97 (30000/1001) gives ``(30, 1.001)``; 25 gives ``(25, 1.0)``.
    """
    if not (math.isfinite(fps) and fps > 0):
        raise SolverInputError(f"frame rate must be positive, got {fps}")
    whole = max(1, round(fps))
    return whole, whole / fps


def K_from_focal(
    width: int,
    height: int,
    focal_mm: float | None = None,
    sensor_width_mm: float = DEFAULT_SENSOR_WIDTH_MM,
) -> npt.NDArray[np.float64]:
    """Pinhole intrinsics for footage of unknown calibration.

    Args:
        width: image width, pixels (after rotation).
        height: image height, pixels.
        focal_mm: focal length in mm on a sensor ``sensor_width_mm`` wide along the image's **long**
            side; None for :data:`DEFAULT_FOCAL_MM` (28 mm 35 mm-equivalent, typical of phones and
            action cams, horizontal field of view 65.5° on the long side).
        sensor_width_mm: the sensor's long side, mm; 36 (full frame) makes ``focal_mm`` the
            35 mm-equivalent focal length.

    Returns:
        (3, 3) float64 ``K``: ``fx = fy = focal_mm / sensor_width_mm * max(width, height)`` pixels,
        principal point ``(width / 2, height / 2)`` (pixel corners at integers, y down), zero skew.
        This is Blender's camera with ``lens = focal_mm``, ``sensor_width = sensor_height =
        sensor_width_mm``, ``sensor_fit`` HORIZONTAL for landscape / VERTICAL for portrait and zero
        shift (:func:`blender_camera_settings`).
    """
    if width < 1 or height < 1:
        raise SolverInputError(f"image size must be positive, got {width}x{height}")
    f_mm = DEFAULT_FOCAL_MM if focal_mm is None else float(focal_mm)
    if not (f_mm > 0 and sensor_width_mm > 0):
        raise SolverInputError(
            f"focal length and sensor width must be positive, got {f_mm}, {sensor_width_mm}"
        )
    f_px = f_mm / sensor_width_mm * max(width, height)
    return np.array([[f_px, 0.0, width / 2.0], [0.0, f_px, height / 2.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class BlenderCameraSettings:
    """Blender camera data values matching :func:`K_from_focal`.

    Attributes:
        lens: ``Camera.lens``, mm.
        sensor_width: ``Camera.sensor_width``, mm.
        sensor_height: ``Camera.sensor_height``, mm (used by the VERTICAL fit).
        sensor_fit: ``'HORIZONTAL'`` (width >= height) or ``'VERTICAL'``.
        shift_x: ``Camera.shift_x`` (0: principal point at the centre).
        shift_y: ``Camera.shift_y``.
    """

    lens: float
    sensor_width: float
    sensor_height: float
    sensor_fit: str
    shift_x: float = 0.0
    shift_y: float = 0.0


def blender_camera_settings(
    width: int, height: int, focal_mm: float | None = None, sensor_width_mm: float = DEFAULT_SENSOR_WIDTH_MM
) -> BlenderCameraSettings:
    """The Blender camera for :func:`K_from_focal` with the same arguments (render size = image size)."""
    K_from_focal(width, height, focal_mm, sensor_width_mm)  # validates
    return BlenderCameraSettings(
        lens=DEFAULT_FOCAL_MM if focal_mm is None else float(focal_mm),
        sensor_width=sensor_width_mm,
        sensor_height=sensor_width_mm,
        sensor_fit="HORIZONTAL" if width >= height else "VERTICAL",
    )


# ------------------------------------------------------------------------------------------ import
def _hash_file(path: Path, out: list[str]) -> Iterator[tuple[int, int]]:
    """Yield (bytes done, total) while hashing; the hex digest is appended to ``out``."""
    total = path.stat().st_size
    h = hashlib.sha256()
    done = 0
    with open(path, "rb") as fh:
        while chunk := fh.read(_HASH_CHUNK):
            h.update(chunk)
            done += len(chunk)
            yield done, total
    out.append(h.hexdigest())


def _open_capture(path: Path, link_dir: Path) -> Any:
    """Open with OpenCV's FFmpeg backend; for a non-ASCII path it cannot open, via a link in the cache."""
    import cv2

    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    if cap.isOpened() or str(path).isascii():
        return cap
    cap.release()
    # Some platforms' OpenCV builds cannot open non-ASCII paths (Windows): link the file under an ASCII
    # name inside the temporary cache folder (removed with it).
    link = link_dir / f"source{path.suffix.lower() if path.suffix.isascii() else '.video'}"
    try:
        os.symlink(path, link)
    except OSError:
        try:
            os.link(path, link)
        except OSError:
            shutil.copyfile(path, link)
    return cv2.VideoCapture(str(link), cv2.CAP_FFMPEG)


def probe_video(path: str | os.PathLike[str]) -> tuple[int, int, int]:
    """(width, height, frames) of a video as it plays, before any decoding (pins are checked on it).

    Width and height are the first frame's, rotation metadata applied (as the import stores them);
    frames is the container's count (an estimate for some formats; the import counts exactly).

    Raises:
        FootageError: the file cannot be read as a video.
    """
    import cv2

    src = validate_video_path(path)
    with tempfile.TemporaryDirectory(prefix="doasido-probe-") as tmp:
        cap = _open_capture(src, Path(tmp))
        try:
            cap.set(cv2.CAP_PROP_ORIENTATION_AUTO, 0)  # as the import: the rotation is applied below
            ok, frame = cap.read() if cap.isOpened() else (False, None)
            if not ok or frame is None:
                raise FootageError(
                    f"cannot read '{src.name}' as a video (unknown format or damaged file): "
                    "convert it to MP4 (H.264)"
                )
            rotation = rotation_from_meta(float(cap.get(cv2.CAP_PROP_ORIENTATION_META)))
            w, h = rotated_size(int(frame.shape[1]), int(frame.shape[0]), rotation)
            return w, h, max(int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), 1)
        finally:
            cap.release()


def _read_manifest(folder: Path, path: Path) -> FootageInfo | None:
    """The cached footage in ``folder``, or None if it is absent or incomplete."""
    try:
        data = json.loads((folder / MANIFEST_NAME).read_text(encoding="utf-8"))
        n = int(data["n_frames"])
        if not (folder / frame_name(1)).is_file() or not (folder / frame_name(n)).is_file():
            return None
        return FootageInfo(
            path=path,
            hash=str(data["hash"]),
            width=int(data["width"]),
            height=int(data["height"]),
            fps=float(data["fps"]),
            n_frames=n,
            frames_dir=folder,
            first_frame=folder / frame_name(1),
            rotation=int(data["rotation"]),
            vfr=bool(data["vfr"]),
            warnings=tuple(str(w) for w in data["warnings"]),
            cached=True,
        )
    except (OSError, ValueError, KeyError, TypeError):
        return None


def validate_video_path(path: str | os.PathLike[str]) -> Path:
    """Check that ``path`` names a non-empty file; return it absolute.

    Raises:
        FootageError: missing, a folder, or zero bytes; the message says what to do.
    """
    p = Path(os.fspath(path)).expanduser()
    if not os.fspath(path):
        raise FootageError("no video file given: choose a video file to import")
    if not p.exists():
        raise FootageError(f"video file not found: {p}")
    if p.is_dir():
        raise FootageError(f"{p} is a folder: choose a video file")
    if p.stat().st_size == 0:
        raise FootageError(f"video file '{p.name}' is empty (0 bytes): copy or export it again")
    return p.absolute()


class FootageImport(StepJob[FootageInfo]):
    """One import, as a generator of steps so that a UI can show progress and cancel.

    Usage::

        job = FootageImport(path)
        for step in job.steps():      # ImportProgress; stop iterating (or call job.cancel()) to cancel
            ...
        info = job.result

    Cancelling, or an error, removes the temporary folder: the cache only ever holds complete footage.
    """

    unfinished = "the footage import has not finished"

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        cache_root: str | os.PathLike[str] | None = None,
        options: DecodeOptions | None = None,
    ) -> None:
        """Validate the path (raises :class:`FootageError`); nothing is read or written yet."""
        self.path = validate_video_path(path)
        self.cache_root = Path(cache_root) if cache_root is not None else footage_cache_root()
        self.options = options or DecodeOptions()
        if not 1 <= self.options.jpeg_quality <= 100:
            raise SolverInputError(f"jpeg_quality must be 1-100, got {self.options.jpeg_quality}")
        self._result = None
        self._gen: Generator[ImportProgress, None, None] | None = None

    def cancel(self) -> None:
        """Stop a running import and remove its temporary folder."""
        if self._gen is not None:
            self._gen.close()

    def steps(self) -> Generator[ImportProgress, None, None]:
        """Hash the file, then (unless cached) decode it frame by frame.

        Yields:
            :class:`ImportProgress`, one per 8 MiB hashed and one per frame decoded.

        Raises:
            FootageError: the file is not a readable video, or has fewer than 2 frames.
        """
        self._gen = self._steps()
        return self._gen

    def _steps(self) -> Generator[ImportProgress, None, None]:
        digest: list[str] = []
        try:
            for done, total in _hash_file(self.path, digest):
                yield ImportProgress("hash", done, max(total, 1), 0.1 * done / max(total, 1))
        except OSError as err:
            raise FootageError(f"cannot read video file '{self.path.name}': {err.strerror or err}") from err
        sha = digest[0]
        final = self.cache_root / f"{sha}-{self.options.tag()}"
        hit = _read_manifest(final, self.path)
        if hit is not None:
            log.info("footage %s: cache hit %s", self.path.name, final)
            self._result = hit
            yield ImportProgress("done", hit.n_frames, hit.n_frames, 1.0)
            return
        with part_folder(self.cache_root, sha[:16], "footage cache") as tmp:
            yield from self._decode(sha, tmp, final)

    def _decode(self, sha: str, tmp: Path, final: Path) -> Generator[ImportProgress, None, None]:
        import cv2

        frames_dir = tmp / "frames"
        frames_dir.mkdir()
        cap = _open_capture(self.path, tmp)
        try:
            if not cap.isOpened():
                raise FootageError(
                    f"cannot read '{self.path.name}' as a video (unknown format or damaged file): "
                    "convert it to MP4 (H.264) and import again"
                )
            cap.set(cv2.CAP_PROP_ORIENTATION_AUTO, 0)  # we rotate ourselves, whatever the build's default
            rotation = rotation_from_meta(float(cap.get(cv2.CAP_PROP_ORIENTATION_META)))
            header_fps = float(cap.get(cv2.CAP_PROP_FPS))
            expected = max(int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), 1)
            params = [cv2.IMWRITE_JPEG_QUALITY, self.options.jpeg_quality]
            timestamps: list[float] = []
            warnings: list[str] = []
            size: tuple[int, int] | None = None
            n = 0
            while True:
                ok, frame = cap.read()
                if not ok or frame is None:
                    break
                timestamps.append(float(cap.get(cv2.CAP_PROP_POS_MSEC)))
                if frame.ndim == 2:
                    frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
                upright = rotate_frame(np.asarray(frame, dtype=np.uint8), rotation)
                if size is None:
                    size = (upright.shape[1], upright.shape[0])
                elif (upright.shape[1], upright.shape[0]) != size:
                    if not any("resolution changes" in w for w in warnings):
                        warnings.append(
                            f"the resolution changes mid-video: frames resized to the first frame's "
                            f"{size[0]}x{size[1]}"
                        )
                    upright = np.asarray(
                        cv2.resize(upright, size, interpolation=cv2.INTER_AREA), dtype=np.uint8
                    )
                ok, buf = cv2.imencode(".jpg", upright, params)
                if not ok:
                    raise FootageError(f"cannot encode frame {n + 1} of '{self.path.name}' as JPEG")
                n += 1
                # imencode + write_bytes: cv2.imwrite cannot write non-ASCII paths on every platform.
                (frames_dir / frame_name(n)).write_bytes(buf.tobytes())
                yield ImportProgress(
                    "decode", n, max(expected, n), 0.1 + 0.9 * min(n / max(expected, n), 1.0)
                )
        except OSError as err:
            raise FootageError(f"cannot write the footage cache {tmp}: {err.strerror or err}") from err
        finally:
            cap.release()
        if n == 0 or size is None:
            raise FootageError(
                f"'{self.path.name}' has no decodable video frames: "
                "convert it to MP4 (H.264) and import again"
            )
        if n == 1:
            raise FootageError(
                f"'{self.path.name}' has only 1 frame: need at least 2 frames (a video, not a still)"
            )
        rate = choose_frame_rate(header_fps, timestamps)
        warnings = list(rate.warnings) + warnings
        for w in warnings:
            log.warning("footage %s: %s", self.path.name, w)
        manifest = {
            "format_version": CACHE_FORMAT_VERSION,
            "hash": sha,
            "source_name": self.path.name,
            "width": size[0],
            "height": size[1],
            "fps": rate.fps,
            "header_fps": header_fps,
            "n_frames": n,
            "rotation": rotation,
            "vfr": rate.vfr,
            "warnings": warnings,
            "options": asdict(self.options),
        }
        try:
            (frames_dir / MANIFEST_NAME).write_text(json.dumps(manifest, indent=1), encoding="utf-8")
            os.rename(frames_dir, final)
        except OSError:
            # Another import of the same footage finished first: use its (complete) folder.
            hit = _read_manifest(final, self.path)
            if hit is None:
                raise FootageError(f"cannot move the decoded footage into the cache at {final}") from None
            self._result = hit
        else:
            info = _read_manifest(final, self.path)
            if info is None:
                raise FootageError(f"the footage cache at {final} is unreadable right after writing it")
            self._result = replace(info, cached=False)
        yield ImportProgress("done", n, n, 1.0)


def import_footage(
    path: str | os.PathLike[str],
    *,
    cache_root: str | os.PathLike[str] | None = None,
    options: DecodeOptions | None = None,
) -> FootageInfo:
    """Import synchronously: ``FootageImport(...).run()``.

    Args:
        path: the video file (any FFmpeg format; spaces and non-ASCII characters are fine).
        cache_root: where footage folders live; None for ``cache_dir()/footage``.
        options: decode options (part of the cache key); None for the defaults.

    Raises:
        FootageError: the file is missing, empty, not a readable video, or has fewer than 2 frames.
    """
    return FootageImport(path, cache_root=cache_root, options=options).run()
