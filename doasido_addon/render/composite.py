"""Render bodies over the source footage and composite them in Blender's compositor (issue #6 §2).

The pieces, in the order a pipeline calls them::

    setup_render(scene, resolution=(1280, 720))           # Cycles CPU, film transparent, Standard view
    est = estimate_lighting(plate_rgb)                     # solvers.plate.lighting (no bpy)
    add_shadow_catcher(scene)                              # composite_lighting: floor at z = 0
    apply_lighting(scene, est)                             # composite_lighting: world colour/strength + a sun
    build_compositor(scene, first_png, n_frames, lighting=est)   # composite_nodes
    fit_render_border(scene, [body_mesh])                  # composite_border: per-frame render borders
    render_video(scene, "out.mp4", png_dir="out_png")      # H.264 MP4 (+ PNG frames), atomically
    poisson_blend(plate_bgr, render_rgba)                  # optional post-pass, solvers.plate.blend

This module holds the render settings and the video render loop; the lighting, the compositor tree and
the render borders are in :mod:`.composite_lighting`, :mod:`.composite_nodes` and
:mod:`.composite_border`; the bpy-free estimate of the plate's light and the Poisson post-pass in
``solvers/plate/lighting.py`` and ``solvers/plate/blend.py``.

Verified on bpy 5.0.1:

* OpenImageDenoise runs on the CPU (``_cycles.with_openimagedenoise``); ``cycles.denoiser``
  'OPENIMAGEDENOISE', ``denoising_quality`` HIGH/BALANCED/FAST, ``denoising_prefilter`` NONE/FAST/ACCURATE.
* FFmpeg: ``image_settings.media_type = 'VIDEO'`` before ``file_format = 'FFMPEG'``; ``ffmpeg.format``
  'MPEG4', ``codec`` 'H264', ``constant_rate_factor`` 'HIGH', ``ffmpeg_preset`` 'GOOD',
  ``audio_codec`` 'NONE'.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import bpy

from ...solvers.errors import OutputError, SceneError, SolverInputError
from .border import set_border, stored_frame_borders
from .encode import encode_png_sequence, ffmpeg_settings, written_video
from .lighting import scene_camera
from .nodes import final_socket, sync_region_mask
from .still import check_output

log = logging.getLogger(__name__)

VIEW_TRANSFORMS = ("Standard", "AgX")
DENOISE_QUALITIES = ("FAST", "BALANCED", "HIGH")
DENOISE_PREFILTERS = ("NONE", "FAST", "ACCURATE")


# ---------------------------------------------------------------------------------------------
# Render settings


def setup_render(
    scene,
    *,
    resolution=(1280, 720),
    samples=8,
    denoise=True,
    denoise_quality="FAST",
    adaptive_threshold=0.05,
    view_transform="Standard",
    max_bounces=4,
    persistent_data=True,
    seed=0,
    denoise_prefilter="FAST",
    threads=0,
):
    """Cycles CPU settings sized for speed, with a transparent film and plate-preserving colour.

    Light paths: ``max_bounces`` total, 2 diffuse, 1 glossy, 2 transmission, 0 volume, 4 transparent,
    no caustics, indirect clamp 10, glossy blur 1. Adaptive sampling stops pixels whose noise is under
    ``adaptive_threshold``. ``persistent_data`` keeps the BVH and shaders between the frames of an
    animation render (re-built only for what changed). Fixed ``seed``: the noise pattern does not crawl.

    The defaults (8 samples, OIDN FAST with the FAST prefilter, 4 bounces) are the fastest that keep the
    character clean, and are meant to be used with the per-frame borders of
    :func:`.composite_border.fit_render_border` (its default) and :func:`render_video`; their speed and
    quality against other settings (``bench/bench_render.py``) are in BENCHMARKS.md ("Render +
    composite"). ``threads`` stays "Auto"; a fixed count is for sharing the machine.

    Colour management: ``view_transform="Standard"`` (default) is the plain sRGB curve, so an sRGB plate
    read by the compositor (sRGB → linear) comes back out with its exact pixel values; the render is
    graded by the lighting estimate instead of a film curve. ``"AgX"`` gives a filmic roll-off of the
    character's highlights, but the view transform applies to the whole composite, so the plate's
    colours change too (sRGB 250 → 195, (220, 128, 40) → (194, 124, 54)): use it only for a stylised
    look. Look None, exposure 0, gamma 1, display sRGB, dithering off (plate pixels pass through
    bit-exactly).

    Args:
        scene: the ``bpy.types.Scene``.
        resolution: (width, height) pixels, rendered at 100 %.
        samples: Cycles samples per pixel (the adaptive maximum).
        denoise: use OpenImageDenoise (CPU, albedo + normal guides, fast prefilter) if this build has it.
        denoise_quality: OIDN quality, "FAST", "BALANCED" or "HIGH".
        adaptive_threshold: Cycles adaptive-sampling noise threshold (0.01 = Blender's default, 0.1 = coarse).
        view_transform: "Standard" or "AgX".
        max_bounces: total light bounces.
        persistent_data: keep render data between frames.
        seed: Cycles sampling seed.
        denoise_prefilter: OIDN prefilter of the albedo/normal guides, "NONE", "FAST" or "ACCURATE".
        threads: render threads; 0 = one per core (Blender's "Auto-Detect").

    Returns:
        True if the denoiser is on.

    Raises:
        SolverInputError: an argument is out of range.
    """
    if view_transform not in VIEW_TRANSFORMS:
        raise SolverInputError(f"view_transform {view_transform!r}: use one of {', '.join(VIEW_TRANSFORMS)}")
    w, h = (int(v) for v in resolution)
    if w < 4 or h < 4:
        raise SolverInputError(f"resolution {w}x{h}: use at least 4x4 pixels")
    if int(samples) < 1:
        raise SolverInputError(f"samples {samples}: use 1 or more")
    if denoise_prefilter not in DENOISE_PREFILTERS:
        raise SolverInputError(
            f"denoise_prefilter {denoise_prefilter!r}: use one of {', '.join(DENOISE_PREFILTERS)}"
        )
    if int(threads) < 0:
        raise SolverInputError(f"threads {threads}: use 0 (all cores) or more")
    if denoise_quality not in DENOISE_QUALITIES:
        raise SolverInputError(
            f"denoise_quality {denoise_quality!r}: use one of {', '.join(DENOISE_QUALITIES)}"
        )
    r = scene.render
    r.engine = "CYCLES"
    r.resolution_x, r.resolution_y = w, h
    r.resolution_percentage = 100
    r.film_transparent = True
    r.use_persistent_data = bool(persistent_data)
    r.dither_intensity = 0.0
    r.threads_mode = "FIXED" if int(threads) > 0 else "AUTO"
    if int(threads) > 0:
        r.threads = int(threads)
    c = scene.cycles
    c.device = "CPU"
    c.samples = int(samples)
    c.use_adaptive_sampling = True
    c.adaptive_threshold = float(adaptive_threshold)
    c.adaptive_min_samples = 0
    c.seed = int(seed)
    c.use_animated_seed = False
    c.max_bounces = int(max_bounces)
    c.diffuse_bounces = min(2, int(max_bounces))
    c.glossy_bounces = min(1, int(max_bounces))
    c.transmission_bounces = min(2, int(max_bounces))
    c.volume_bounces = 0
    c.transparent_max_bounces = 4
    c.caustics_reflective = False
    c.caustics_refractive = False
    c.sample_clamp_indirect = 10.0
    c.blur_glossy = 1.0
    use_denoise = bool(denoise) and _has_oidn()
    c.use_denoising = use_denoise
    if use_denoise:
        c.denoiser = "OPENIMAGEDENOISE"
        c.denoising_input_passes = "RGB_ALBEDO_NORMAL"
        c.denoising_prefilter = denoise_prefilter
        c.denoising_quality = denoise_quality
    vs = scene.view_settings
    scene.display_settings.display_device = "sRGB"
    vs.view_transform = view_transform
    vs.look = "None"
    vs.exposure = 0.0
    vs.gamma = 1.0
    vs.use_curve_mapping = False
    return use_denoise


def _has_oidn():
    try:
        import _cycles
    except ImportError:
        return False
    return bool(getattr(_cycles, "with_openimagedenoise", False))


# ---------------------------------------------------------------------------------------------
# Output


@dataclass(frozen=True)
class VideoResult:
    """What :func:`render_video` wrote and how long it took."""

    mp4: Path
    png_paths: tuple[Path, ...]
    n_frames: int
    seconds: float
    seconds_per_frame: float
    #: Seconds of the final H.264 pass from the PNG frames (frame by frame only; else 0: in the render).
    encode_seconds: float = 0.0
    #: True if the frames were rendered one by one with per-frame borders.
    frame_by_frame: bool = False


def _png_name(frame):
    return f"frame_{frame:04d}.png"


def render_video(
    scene,
    out_mp4,
    *,
    png_dir=None,
    overwrite=False,
    crf="HIGH",
    preset="GOOD",
    frame_borders=None,
    png_compression=15,
) -> VideoResult:
    """Render the scene's frame range through the compositor to an H.264 MP4 (and PNG frames).

    Two ways, chosen by ``frame_borders``:

    * **One animation render** (no per-frame borders): the MP4 comes from Blender's FFmpeg; the PNGs
      from a temporary File Output node on the same composite. The scene's static border (if any)
      holds for every frame.
    * **Frame by frame** (per-frame borders, by default those
      :func:`.composite_border.fit_render_border` stored): each frame is one
      ``render(write_still=True)`` with its own border, written as a PNG of the composite; then one
      sequencer pass encodes those PNGs to the MP4 (a temporary scene with an image strip; its cost is
      in BENCHMARKS.md). Persistent data carries over between the renders.

    Both give H.264 (MPEG-4 container, ``crf``, no audio) and 8-bit RGB PNGs named
    ``frame_0001.png``... by scene frame. Everything is written into hidden temporary folders beside
    ``out_mp4`` and ``png_dir`` and moved into place only when the whole range rendered; on failure
    nothing is left. With ``overwrite`` an existing MP4 and same-named PNGs are replaced (other files in
    ``png_dir`` stay).

    Args:
        scene: the scene, set up by :func:`setup_render` and :func:`.composite_nodes.build_compositor`.
        out_mp4: the .mp4 path.
        png_dir: folder for the PNG sequence, or None.
        overwrite: replace existing outputs.
        crf: ``ffmpeg.constant_rate_factor`` (LOSSLESS, PERC_LOSSLESS, HIGH, MEDIUM, LOW, ...).
        preset: ``ffmpeg.ffmpeg_preset`` (BEST, GOOD, REALTIME).
        frame_borders: {scene frame: :class:`.composite_border.RenderBorder` or None (whole frame)} to
            render frame by frame; None (default) for the borders
            :func:`.composite_border.fit_render_border` stored, used when they cover the whole range;
            ``{}`` forces one animation render.
        png_compression: PNG zlib level in percent (Blender's ``image_settings.compression``, 0..100).

    Returns:
        :class:`VideoResult`.

    Raises:
        OutputError: an output exists (without ``overwrite``), is unwritable, or the render wrote nothing.
        SceneError: no camera, no compositor tree, odd resolution (H.264 needs even sizes).
    """
    mp4, frames, pngs, tree = _check_video_outputs(scene, out_mp4, png_dir, overwrite, png_compression)
    frame_borders, by_frame = _frame_borders(scene, frames, frame_borders)
    final = final_socket(tree)
    sync_region_mask(scene, tree)
    r = scene.render

    tmp, tmp_png = _temp_folders(mp4, pngs)
    saved = _save_output_settings(scene)
    fo = None
    t0 = time.perf_counter()
    encode_seconds = 0.0
    try:
        if by_frame:
            frame_dir = tmp_png if tmp_png is not None else tmp
            _render_frame_by_frame(scene, frames, frame_borders, frame_dir, int(png_compression))
            got = [frame_dir / _png_name(f) for f in frames]
            t_enc = time.perf_counter()
            _encode_pngs(scene, got, tmp / "video_", crf, preset)
            encode_seconds = time.perf_counter() - t_enc
        else:
            if pngs:
                fo = tree.nodes.new("CompositorNodeOutputFile")
                fo.name = fo.label = "doasido PNG frames"
                fo.directory = str(tmp_png) + os.sep
                fo.file_name = "frame_"
                fo.format.media_type = "IMAGE"
                fo.format.file_format = "PNG"
                fo.format.color_mode = "RGB"
                fo.format.color_depth = "8"
                fo.format.compression = int(png_compression)
                fo.file_output_items.new("RGBA", "")
                tree.links.new(final, fo.inputs[0])
            ffmpeg_settings(scene, crf, preset)
            r.filepath = str(tmp / "video_")
            result = bpy.ops.render.render(animation=True, scene=scene.name)
            if "FINISHED" not in result:
                raise OutputError(f"Blender wrote no video for {mp4}")
            got = [tmp_png / _png_name(f) for f in frames] if pngs else []
        seconds = time.perf_counter() - t0
        video = written_video(tmp, mp4)
        if pngs:
            missing = [p for p in got if not p.is_file()]
            if missing:
                raise OutputError(f"Blender wrote no PNG {missing[0].name} for {png_dir}")
            pngs[0].parent.mkdir(parents=True, exist_ok=True)
            for src, dst in zip(got, pngs, strict=True):
                os.replace(src, dst)
        os.replace(video, mp4)
    finally:
        if fo is not None:
            tree.nodes.remove(fo)
        _restore_output_settings(scene, saved)
        shutil.rmtree(tmp, ignore_errors=True)
        if tmp_png is not None:
            shutil.rmtree(tmp_png, ignore_errors=True)
    n = len(frames)
    log.info("rendered %d frames to %s in %.1f s (%.2f s/frame)", n, mp4, seconds, seconds / max(n, 1))
    return VideoResult(
        mp4=mp4,
        png_paths=pngs,
        n_frames=n,
        seconds=seconds,
        seconds_per_frame=seconds / max(n, 1),
        encode_seconds=encode_seconds,
        frame_by_frame=by_frame,
    )


def _temp_folders(mp4, pngs):
    """Hidden temporary folders beside the MP4 and the PNG folder (None without PNGs), made now."""
    mp4.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{mp4.stem}.", suffix=".part", dir=mp4.parent))
    tmp_png = None
    if pngs:  # beside png_dir, so the final moves stay on one file system
        pngs[0].parent.parent.mkdir(parents=True, exist_ok=True)
        tmp_png = Path(
            tempfile.mkdtemp(prefix=f".{pngs[0].parent.name}.", suffix=".part", dir=pngs[0].parent.parent)
        )
    return tmp, tmp_png


def _check_video_outputs(scene, out_mp4, png_dir, overwrite, png_compression):
    """:func:`render_video`'s checks before any work: (mp4 path, scene frames, PNG paths, compositor tree).

    Raises:
        OutputError, SceneError, SolverInputError: as :func:`render_video` says.
    """
    mp4 = check_output(out_mp4, overwrite=overwrite, suffixes=(".mp4",))
    frames = range(scene.frame_start, scene.frame_end + 1)
    pngs: tuple[Path, ...] = ()
    if png_dir is not None:
        pdir = Path(png_dir)
        if pdir.exists() and not pdir.is_dir():
            raise OutputError(f"{pdir} is not a folder: pass a folder for the PNG frames")
        pngs = tuple(pdir / _png_name(f) for f in frames)
        clash = [p for p in pngs if p.exists()]
        if clash and not overwrite:
            raise OutputError(f"{clash[0]} exists ({len(clash)} frames): pass --overwrite to replace them")
    scene_camera(scene, None)
    tree = scene.compositing_node_group
    if tree is None:
        raise SceneError("the scene has no compositor: run build_compositor first")
    r = scene.render
    pct = r.resolution_percentage / 100.0
    w, h = int(r.resolution_x * pct), int(r.resolution_y * pct)
    if w % 2 or h % 2:
        raise SceneError(
            f"H.264 needs an even width and height, the render is {w}x{h}: change the resolution"
        )
    if r.use_border and r.use_crop_to_border:
        raise SceneError("the render border crops the frame: turn off 'Crop to Render Region'")
    if not 0 <= int(png_compression) <= 100:
        raise SolverInputError(f"png_compression {png_compression}: use 0..100 (percent)")
    return mp4, frames, pngs, tree


def _frame_borders(scene, frames, frame_borders):
    """(the per-frame borders to use, whether to render frame by frame); see :func:`render_video`."""
    if frame_borders is None:
        frame_borders = stored_frame_borders(scene)
    by_frame = bool(frame_borders) and all(f in frame_borders for f in frames)
    if frame_borders and not by_frame:
        log.warning(
            "the per-frame render borders cover frames %d-%d, not %d-%d: one animation render with the "
            "scene's border (run fit_render_border again)",
            min(frame_borders),
            max(frame_borders),
            frames.start,
            frames.stop - 1,
        )
    return frame_borders, by_frame


def _render_frame_by_frame(scene, frames, frame_borders, folder, png_compression):
    """Render each frame with its own border to ``folder/frame_NNNN.png`` (the composite, 8-bit RGB)."""
    r = scene.render
    keep_frame = scene.frame_current
    keep_border = (r.use_border, r.border_min_x, r.border_min_y, r.border_max_x, r.border_max_y)
    s = r.image_settings
    s.media_type = "IMAGE"
    s.file_format = "PNG"
    s.color_mode = "RGB"
    s.color_depth = "8"
    s.compression = png_compression
    r.use_file_extension = True
    try:
        for f in frames:
            scene.frame_set(f)
            set_border(scene, frame_borders.get(f))
            sync_region_mask(scene)
            r.filepath = str(folder / _png_name(f))
            result = bpy.ops.render.render(write_still=True, scene=scene.name)
            if "FINISHED" not in result or not (folder / _png_name(f)).is_file():
                raise OutputError(f"Blender wrote no frame {f}")
    finally:
        r.use_border, r.border_min_x, r.border_min_y, r.border_max_x, r.border_max_y = keep_border
        sync_region_mask(scene)
        scene.frame_set(keep_frame)


def _encode_pngs(scene, pngs, filepath, crf, preset):
    r = scene.render
    pct = r.resolution_percentage / 100.0
    encode_png_sequence(
        pngs, filepath, size=(int(r.resolution_x * pct), int(r.resolution_y * pct)), fps=(r.fps, r.fps_base),
        crf=crf, preset=preset, display_device=scene.display_settings.display_device,
    )  # fmt: skip


def _save_output_settings(scene):
    r = scene.render
    s = r.image_settings
    return (r.filepath, r.use_file_extension, s.media_type, s.file_format, s.color_mode)


def _restore_output_settings(scene, saved):
    r = scene.render
    s = r.image_settings
    r.filepath, r.use_file_extension = saved[0], saved[1]
    s.media_type = saved[2]
    s.file_format = saved[3]
    try:
        s.color_mode = saved[4]
    except TypeError:  # e.g. RGBA not offered by the restored format
        pass
