"""The background plate: a masked temporal median of the footage, never-seen pixels inpainted.

No bpy; numpy and OpenCV. Images are (H, W, 3) uint8 **BGR**, masks (H, W) bool True on the actor,
frame ``t`` 0-based.

:func:`build_plate` (:class:`PlateBuild`, as steps) takes a per-pixel temporal median over the frames
where the pixel is not masked (static camera), exact (the lower middle sample), streamed over row bands
so memory stays under ``PlateOptions.memory_mb``; the per-pixel ``seen`` count says how many frames saw
the background. Optionally a sliding window (``window_s``) follows slow lighting changes; the default
is the global median (a window changes the plate little for several times the build time, see
BENCHMARKS.md). Pixels no frame ever saw are then filled once by spatial inpainting
(:func:`solvers.plate.inpaint.inpaint`), so every per-frame plate shares the same fill: temporally
consistent by construction. Camera motion is measured during the first pass
(:class:`solvers.plate.camera.MotionEstimator`). Costs are in BENCHMARKS.md (``bench/bench_plate.py``).

How the masked median is exact and fast: in each pixel, the k-th masked sample (k = 1, 2, … in time)
is replaced by 255 when k is odd and by 0 when k is even. Within any run of frames the substitutes are
then split evenly (to within one) between the bottom and the top of the sorted samples, so the median
of the valid samples sits within one rank of the middle of the run: one ``np.partition`` per block
with the same three ranks for every pixel, then a per-pixel pick from the known counts. ``np.partition``
releases the GIL, so blocks run on ``PlateOptions.threads`` threads.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, Int32Array, UInt8Array
from ..errors import FootageError, SolverInputError
from ..io.cache_job import StepJob
from .camera import CameraMotion, MotionEstimator
from .frames import FrameSequence, MaskSequence, check_frame, check_mask
from .inpaint import DEFAULT_INPAINT, InpaintMethod, inpaint
from .masks import ActorMasks

log = logging.getLogger(__name__)

_BLOCK_BYTES = 16 << 20


# ------------------------------------------------------------------------------------------ plate
@dataclass(frozen=True)
class PlateOptions:
    """How the background plate is built and written.

    All but ``threads`` and ``memory_mb`` are part of the cache key.

    Attributes:
        window_s: half-width of a sliding temporal window, seconds, so slow lighting changes follow;
            None for one global median (the default). Windowed medians are computed at keyframes
            every ``keyframe_s`` and blended linearly between them; a pixel its window never saw
            takes the global plate.
        keyframe_s: spacing of the windowed keyframes, seconds.
        min_seen: a pixel seen in fewer frames than this is inpainted.
        inpaint: the spatial inpainting method for never-seen pixels.
        patch_size: exemplar patch side, pixels (odd).
        search_radius: exemplar search half-window, pixels; None for the default of :func:`inpaint`.
        detect_camera: measure camera motion during the first pass.
        image_format: ``'jpg'`` (quality ``jpeg_quality``) or ``'png'`` (compression 1) for the
            written plates. JPEG is the default: far faster to write and smaller than PNG at a PSNR
            the plate does not notice (the footage frames are q95 JPEG already).
        jpeg_quality: 1-100.
        keep_footage: write each frame as the footage with only the actor replaced by the plate (the
            mask feathered over ``feather_px``), so the rest of the scene stays alive (leaves, passers-by,
            light changes); False writes the plate itself (a static plate is then one hard-linked file).
        feather_px: width of the soft edge between footage and plate, footage pixels (scaled with a
            plate built smaller than the footage; ``keep_footage`` only).
        memory_mb: budget for the band of samples held at once, MiB: the frames are read
            ``ceil(F * H * W * 3 / budget)`` times (each extra pass decodes every frame again).
        threads: worker threads for the median.
    """

    window_s: float | None = None
    keyframe_s: float = 1.0
    min_seen: int = 1
    inpaint: InpaintMethod = DEFAULT_INPAINT
    patch_size: int = 9
    search_radius: int | None = None
    detect_camera: bool = True
    image_format: str = "jpg"
    jpeg_quality: int = 95
    keep_footage: bool = False
    feather_px: float = 6.0
    memory_mb: int = 1024
    threads: int = 2

    def __post_init__(self) -> None:
        if self.window_s is not None and not (math.isfinite(self.window_s) and self.window_s > 0):
            raise SolverInputError(f"window_s must be > 0 seconds or None, got {self.window_s}")
        if not (math.isfinite(self.keyframe_s) and self.keyframe_s > 0):
            raise SolverInputError(f"keyframe_s must be > 0 seconds, got {self.keyframe_s}")
        if self.min_seen < 1:
            raise SolverInputError(f"min_seen must be >= 1 frame, got {self.min_seen}")
        try:
            InpaintMethod(self.inpaint)
        except ValueError:
            raise SolverInputError(
                f"unknown inpainting method {self.inpaint!r}; available: "
                f"{', '.join(m.value for m in InpaintMethod)}"
            ) from None
        if self.image_format not in ("jpg", "png"):
            raise SolverInputError(f"image_format must be 'jpg' or 'png', got {self.image_format!r}")
        if not 1 <= self.jpeg_quality <= 100:
            raise SolverInputError(f"jpeg_quality must be 1-100, got {self.jpeg_quality}")
        if self.memory_mb < 1 or self.threads < 1:
            raise SolverInputError(
                f"memory_mb and threads must be >= 1, got {self.memory_mb}, {self.threads}"
            )
        if self.patch_size < 3 or self.patch_size % 2 == 0:
            raise SolverInputError(f"patch_size must be odd and >= 3 pixels, got {self.patch_size}")

    def tag(self) -> str:
        """The result-changing options as a short string (part of the cache key)."""
        from ..io.cache_key import fmt_float as g

        win = "global" if self.window_s is None else f"w{g(self.window_s)}k{g(self.keyframe_s)}"
        fmt = f"jpg{self.jpeg_quality}" if self.image_format == "jpg" else "png"
        return (
            f"{win}-s{self.min_seen}-{InpaintMethod(self.inpaint).value}-p{self.patch_size}"
            f"-r{self.search_radius if self.search_radius is not None else 'auto'}-{fmt}"
            + (f"-keep{g(self.feather_px)}" if self.keep_footage else "")
        )


@dataclass(frozen=True)
class PlateProgress:
    """One step of :meth:`PlateBuild.steps` / :meth:`PlateSequenceJob.steps`.

    Attributes:
        phase: ``'read'`` (frames into the sample band), ``'median'``, ``'inpaint'``, ``'write'`` or
            ``'done'``.
        done: units done in this phase (frames, blocks).
        total: units in this phase, >= 1.
        fraction: overall progress in [0, 1].
    """

    phase: str
    done: int
    total: int
    fraction: float


@dataclass(frozen=True)
class BackgroundPlate:
    """The clean background of a clip.

    Attributes:
        plate: (H, W, 3) uint8 BGR, the global masked median, never-seen pixels inpainted.
        seen: (H, W) int32, frames in which each pixel was outside the actor mask, 0 … F.
        inpainted: (H, W) bool, pixels filled by spatial inpainting (``seen < min_seen``).
        n_frames: F.
        keyframes: (K,) int32 0-based frame indices of the windowed keyframes, ascending; empty for a
            global plate.
        key_plates: (K, H, W, 3) uint8 BGR windowed plates at ``keyframes`` (pixels their window
            never saw come from ``plate``), or None.
        camera: camera motion measured during the build, or None.
        warnings: one-line messages for the user.
        timings_s: seconds per phase (``read``, ``median``, ``inpaint``).
    """

    plate: UInt8Array
    seen: Int32Array
    inpainted: BoolArray
    n_frames: int
    keyframes: Int32Array
    key_plates: UInt8Array | None
    camera: CameraMotion | None
    warnings: tuple[str, ...] = ()
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def seen_fraction(self) -> float:
        """Fraction of pixels seen in at least one frame."""
        return float(np.mean(self.seen > 0))

    @property
    def inpainted_fraction(self) -> float:
        """Fraction of pixels filled by inpainting."""
        return float(np.mean(self.inpainted))

    @property
    def static(self) -> bool:
        """True when every frame's plate is :attr:`plate` (no windowed keyframes)."""
        return self.key_plates is None

    def frame(self, t: int) -> UInt8Array:
        """The plate for frame ``t`` (0-based), (H, W, 3) uint8 BGR."""
        if not 0 <= t < self.n_frames:
            raise SolverInputError(f"frame index {t} out of range 0-{self.n_frames - 1}")
        if self.key_plates is None:
            return np.asarray(self.plate)
        ks = self.keyframes
        j = int(np.searchsorted(ks, t, side="right")) - 1
        if j < 0:
            return np.asarray(self.key_plates[0])
        if j >= len(ks) - 1 or ks[j] == t:
            return np.asarray(self.key_plates[j])
        w = (t - int(ks[j])) / float(ks[j + 1] - ks[j])
        a = self.key_plates[j].astype(np.float32)
        b = self.key_plates[j + 1].astype(np.float32)
        blend: UInt8Array = np.clip(np.rint(a + w * (b - a)), 0, 255).astype(np.uint8)
        return blend


class PlateBuild(StepJob[BackgroundPlate]):
    """One plate build, as a generator of steps (house style section 10).

    Usage::

        job = PlateBuild(frames, masks, fps=30.0)
        for step in job.steps():   # PlateProgress
            ...
        plate = job.result
    """

    unfinished = "the plate build has not finished"

    def __init__(
        self,
        frames: FrameSequence,
        masks: MaskSequence,
        *,
        fps: float,
        options: PlateOptions | None = None,
    ) -> None:
        """Validate sizes and options (raises :class:`SolverInputError`); reads only frame 0."""
        self.frames = frames
        self.masks = masks
        self.options = options or PlateOptions()
        if not (math.isfinite(fps) and fps > 0):
            raise SolverInputError(f"frame rate must be positive, got {fps}")
        self.fps = float(fps)
        n = len(frames)
        if n < 1:
            raise SolverInputError("no frames: import the footage first")
        if len(masks) != n:
            raise SolverInputError(
                f"{len(masks)} actor masks for {n} frames: pass one mask per footage frame"
            )
        first = check_frame(frames[0], 0, None)
        self._first = first
        self.shape: tuple[int, int, int] = (first.shape[0], first.shape[1], 3)
        if isinstance(masks, ActorMasks):
            if masks.image_size != (first.shape[1], first.shape[0]):
                raise SolverInputError(
                    f"actor masks are for {masks.image_size[0]}x{masks.image_size[1]} footage but the "
                    f"frames are {first.shape[1]}x{first.shape[0]}"
                )
        else:
            check_mask(masks[0], 0, first.shape[:2])
        self._result = None

    def windows(self) -> tuple[Int32Array, list[tuple[int, int]]]:
        """Keyframe indices (K,) and their [start, end) frame windows; empty for a global plate."""
        n = len(self.frames)
        if self.options.window_s is None:
            return np.zeros(0, np.int32), []
        step = max(1, round(self.options.keyframe_s * self.fps))
        half = max(1, round(self.options.window_s * self.fps))
        keys = list(range(0, n, step))
        if keys[-1] != n - 1:
            keys.append(n - 1)
        wins = [(max(0, k - half), min(n, k + half + 1)) for k in keys]
        return np.asarray(keys, dtype=np.int32), wins

    def steps(self) -> Iterator[PlateProgress]:
        """Read the frames band by band, take the medians, inpaint the never-seen pixels.

        Yields:
            :class:`PlateProgress`, one per frame read and one per median block.

        Raises:
            FootageError: the actor covers every pixel in every frame (no background to show), or a
                footage frame is unreadable. SolverInputError: a frame or mask has the wrong size.
        """
        opts = self.options
        n = len(self.frames)
        h, w, _ = self.shape
        keys, wins = self.windows()
        all_wins = [(0, n), *wins]
        bounds = {b for win in all_wins for b in win}
        row_bytes = n * w * 3
        rows = int(max(1, min(h, (opts.memory_mb << 20) // row_bytes)))
        n_bands = math.ceil(h / rows)
        total_read = n_bands * n
        median = np.zeros((h, w, 3), np.uint8)
        seen = np.zeros((h, w), np.int32)
        key_med = np.zeros((len(keys), h, w, 3), np.uint8) if len(keys) else None
        key_seen = np.zeros((len(keys), h, w), np.int32) if len(keys) else None
        packed: list[UInt8Array] = []
        motion = MotionEstimator((w, h), None) if opts.detect_camera and n >= 2 else None
        timings = {"read": 0.0, "median": 0.0, "inpaint": 0.0}
        done = 0
        first = self._first
        for band in range(n_bands):
            r0, r1 = band * rows, min(h, (band + 1) * rows)
            t_read = time.perf_counter()
            buf = np.empty((n, r1 - r0, w, 3), np.uint8)
            counter = np.zeros((r1 - r0, w), np.uint32)
            snaps = {0: counter.copy()}
            for t in range(n):
                frame = first if t == 0 else check_frame(self.frames[t], t, self.shape)
                if band == 0:
                    mask = check_mask(self.masks[t], t, (h, w))
                    if n_bands > 1:
                        packed.append(np.packbits(mask, axis=1))
                    if motion is not None:
                        motion.add(frame, mask)
                    mb = mask[r0:r1]
                else:
                    mb = np.unpackbits(packed[t][r0:r1], axis=1, count=w).astype(bool)
                buf[t] = frame[r0:r1]
                ys, xs = np.nonzero(mb)
                if ys.size:
                    counter[ys, xs] += 1
                    # The k-th masked sample of a pixel becomes 255 for odd k, 0 for even k.
                    buf[t, ys, xs] = ((counter[ys, xs] & 1) * 255).astype(np.uint8)[:, None]
                if t + 1 in bounds:
                    snaps[t + 1] = counter.copy()
                done += 1
                yield PlateProgress("read", done, total_read, 0.8 * done / total_read)
            timings["read"] += time.perf_counter() - t_read
            t_med = time.perf_counter()
            flat = buf.reshape(n, -1)
            med, m = _window_median(flat, snaps[0], snaps[n], 0, n, opts.threads)
            median[r0:r1] = med.reshape(r1 - r0, w, 3)
            seen[r0:r1] = m
            if key_med is not None and key_seen is not None:
                for j, (s, e) in enumerate(wins):
                    med, m = _window_median(flat, snaps[s], snaps[e], s, e, opts.threads)
                    key_med[j, r0:r1] = med.reshape(r1 - r0, w, 3)
                    key_seen[j, r0:r1] = m
            del buf, flat
            timings["median"] += time.perf_counter() - t_med
            yield PlateProgress("median", band + 1, n_bands, 0.8 + 0.1 * (band + 1) / n_bands)
        hole = seen < opts.min_seen
        if hole.all():
            where = (
                "in every frame" if opts.min_seen == 1 else f"in all but at most {opts.min_seen - 1} frames"
            )
            raise FootageError(
                f"the actor mask covers every pixel {where} ({n} frames): no background to build a plate "
                "from; check the masks or lower the mask margin"
            )
        warnings: list[str] = []
        if float(np.mean(hole)) > 0.2:
            warnings.append(
                f"{100 * float(np.mean(hole)):.0f} % of the background is never visible behind the actor: "
                "the plate there is invented by inpainting"
            )
        t_inp = time.perf_counter()
        plate = median.copy()
        plate[hole] = 0
        if hole.any():
            plate = inpaint(
                plate, hole, opts.inpaint, patch_size=opts.patch_size, search_radius=opts.search_radius
            )
        if key_med is not None and key_seen is not None:
            for j in range(len(keys)):
                holes_j = key_seen[j] < opts.min_seen
                key_med[j][holes_j] = plate[holes_j]
        timings["inpaint"] = time.perf_counter() - t_inp
        camera = motion.result() if motion is not None else None
        if camera is not None and camera.warning:
            warnings.append(camera.warning)
        for msg in warnings:
            log.warning("plate: %s", msg)
        self._result = BackgroundPlate(
            plate=plate,
            seen=seen,
            inpainted=hole,
            n_frames=n,
            keyframes=keys,
            key_plates=key_med,
            camera=camera,
            warnings=tuple(warnings),
            timings_s=timings,
        )
        yield PlateProgress("inpaint", 1, 1, 1.0)


def _window_median(
    flat: UInt8Array,
    c_start: npt.NDArray[np.uint32],
    c_end: npt.NDArray[np.uint32],
    s: int,
    e: int,
    threads: int,
) -> tuple[UInt8Array, Int32Array]:
    """Lower median of the unmasked samples of frames [s, e) per pixel-channel.

    Args:
        flat: (F, P) uint8, P = rows * W * 3 pixel-channels; masked samples already replaced by the
            alternating 255 / 0 substitutes (see the module docstring).
        c_start: (rows, W) masked-sample count before frame ``s``.
        c_end: (rows, W) masked-sample count before frame ``e``.
        s: first frame.
        e: end frame (exclusive).
        threads: worker threads.

    Returns:
        (P,) uint8 medians (garbage where nothing was seen) and (rows, W) int32 seen counts.
    """
    length = e - s
    cs = c_start.astype(np.int64)
    ce = c_end.astype(np.int64)
    n_masked = ce - cs
    n_top = (ce + 1) // 2 - (cs + 1) // 2  # odd ranks were replaced by 255
    n_bottom = n_masked - n_top
    m = length - n_masked
    c = (length - 1) // 2
    pos = np.clip(n_bottom + (m - 1) // 2, 0, length - 1)
    pos3 = np.repeat(pos.reshape(-1), 3)
    kth = sorted({max(c - 1, 0), c, min(c + 1, length - 1)})
    p_total = flat.shape[1]
    cols = max(4096, _BLOCK_BYTES // max(length, 1))
    out = np.empty(p_total, np.uint8)

    def block(j0: int) -> None:
        j1 = min(p_total, j0 + cols)
        part = np.partition(flat[s:e, j0:j1], kth, axis=0)
        out[j0:j1] = part[pos3[j0:j1], np.arange(j1 - j0)]

    starts = range(0, p_total, cols)
    if threads > 1 and p_total > cols:
        with ThreadPoolExecutor(threads) as ex:
            list(ex.map(block, starts))
    else:
        for j0 in starts:
            block(j0)
    return out, m.astype(np.int32)


def build_plate(
    frames: FrameSequence,
    masks: MaskSequence,
    *,
    fps: float,
    options: PlateOptions | None = None,
) -> BackgroundPlate:
    """Build the clean background plate synchronously: ``PlateBuild(...).run()``.

    Args:
        frames: F frames, (H, W, 3) uint8 BGR each (an array, or :class:`FootageFrames`).
        masks: F actor masks, (H, W) bool each, True on the actor (an array, or :func:`actor_masks`).
        fps: frames per second (for the windowed keyframes).
        options: settings; None for the defaults.

    Returns:
        :class:`BackgroundPlate`.
    """
    return PlateBuild(frames, masks, fps=fps, options=options).run()
