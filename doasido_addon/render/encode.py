"""PNG frames → H.264 MP4 through Blender's FFmpeg, atomically: the one encoder of the add-on.

The transfer (:func:`encode_mp4`) and the compositor's frame-by-frame render
(``composite.render_video``) both encode with :func:`encode_png_sequence`, a sequencer pass in a
temporary scene, into a hidden folder beside the MP4, and move the one file FFmpeg wrote
(:func:`written_video`) onto the MP4 only when it is complete.

Verified on bpy 5.0.1: ``image_settings.media_type = 'VIDEO'`` before ``file_format = 'FFMPEG'``;
``ffmpeg.format`` 'MPEG4', ``codec`` 'H264', ``constant_rate_factor`` 'HIGH', ``ffmpeg_preset`` 'GOOD',
``audio_codec`` 'NONE'.
"""

from __future__ import annotations

import os
from pathlib import Path

import bpy

from ...solvers.errors import FootageError, OutputError, SolverInputError
from ...solvers.io.atomic import temporary_folder_beside


def ffmpeg_settings(scene, crf, preset):
    """Set ``scene``'s output to H.264 in an MPEG-4 container, no audio.

    Args:
        scene: the scene that renders the video.
        crf: ``ffmpeg.constant_rate_factor`` (LOSSLESS, PERC_LOSSLESS, HIGH, MEDIUM, LOW, ...).
        preset: ``ffmpeg.ffmpeg_preset`` (BEST, GOOD, REALTIME).
    """
    r = scene.render
    s = r.image_settings
    s.media_type = "VIDEO"
    s.file_format = "FFMPEG"
    s.color_mode = "RGB"
    ff = r.ffmpeg
    ff.format = "MPEG4"
    ff.codec = "H264"
    ff.constant_rate_factor = crf
    ff.ffmpeg_preset = preset
    ff.audio_codec = "NONE"
    r.use_file_extension = True


def encode_png_sequence(pngs, filepath, *, size, fps, crf="HIGH", preset="GOOD", display_device="sRGB"):
    """Encode PNG frames of one folder to H.264 with the sequencer of a temporary scene.

    Args:
        pngs: the frame files in order, all in one folder, all ``size``.
        filepath: Blender's output path prefix (``.../video_``; FFmpeg appends the frame range + .mp4).
        size: (width, height) pixels, even.
        fps: (render.fps, render.fps_base).
        crf: ``ffmpeg.constant_rate_factor``.
        preset: ``ffmpeg.ffmpeg_preset``.
        display_device: the display the frames were written for ("sRGB": pixel values pass unchanged).

    Raises:
        OutputError: the sequencer encoded nothing.
    """
    pngs = [Path(p) for p in pngs]
    enc = bpy.data.scenes.new("doasido encode")
    try:
        r = enc.render
        r.resolution_x, r.resolution_y, r.resolution_percentage = int(size[0]), int(size[1]), 100
        r.fps, r.fps_base = int(fps[0]), float(fps[1])
        r.use_sequencer, r.use_compositing = True, False
        r.dither_intensity = 0.0
        enc.display_settings.display_device = display_device
        enc.view_settings.view_transform = "Standard"
        enc.view_settings.look = "None"
        enc.view_settings.exposure, enc.view_settings.gamma = 0.0, 1.0
        enc.sequencer_colorspace_settings.name = "sRGB"
        ed = enc.sequence_editor_create()
        strip = ed.strips.new_image("frames", str(pngs[0]), 1, 1)
        for p in pngs[1:]:
            strip.elements.append(p.name)
        strip.colorspace_settings.name = "sRGB"
        enc.frame_start, enc.frame_end = 1, len(pngs)
        ffmpeg_settings(enc, crf, preset)
        r.filepath = str(filepath)
        result = bpy.ops.render.render(animation=True, scene=enc.name)
        if "FINISHED" not in result:
            raise OutputError("Blender's sequencer encoded no video")
    finally:
        bpy.data.scenes.remove(enc)


def written_video(folder, out_mp4):
    """The one .mp4 Blender's FFmpeg wrote into ``folder`` (it names the file by the frame range).

    Raises:
        OutputError: none (or several) there, naming ``out_mp4``.
    """
    made = sorted(Path(folder).glob("*.mp4"))
    if len(made) != 1:
        raise OutputError(f"Blender wrote no video for {out_mp4}")
    return made[0]


def encode_mp4(pngs, fps, out_mp4, *, overwrite=False, crf="HIGH", preset="GOOD"):
    """Encode a PNG sequence to H.264 MP4 with Blender's FFmpeg (a temporary sequencer scene), atomically.

    Args:
        pngs: the frames in order (same size, even width and height), in any folders.
        fps: frames per second.
        out_mp4: the .mp4 path.
        overwrite: replace an existing file.
        crf: ``ffmpeg.constant_rate_factor`` ("HIGH", "MEDIUM", ...).
        preset: ``ffmpeg.ffmpeg_preset`` ("GOOD", "BEST", "REALTIME").

    Returns:
        The path written.

    Raises:
        OutputError: the file exists (without ``overwrite``), or FFmpeg wrote nothing.
        SolverInputError: no frames, or an odd size.
    """
    import cv2

    from ...solvers.io.video import blender_fps
    from .still import check_output

    out = check_output(out_mp4, overwrite=overwrite, suffixes=(".mp4",))
    pngs = [Path(p) for p in pngs]
    if not pngs:
        raise SolverInputError("no frames to encode")
    first = cv2.imread(str(pngs[0]), cv2.IMREAD_UNCHANGED)
    if first is None:
        raise FootageError(f"frame {pngs[0]} is unreadable")
    h, w = first.shape[:2]
    if w % 2 or h % 2:
        raise SolverInputError(f"H.264 needs an even width and height, the frames are {w}x{h}")
    with temporary_folder_beside(out) as tmp:
        link = tmp / "frames"
        link.mkdir()
        for i, p in enumerate(pngs, start=1):  # the sequencer wants one folder of names
            os.symlink(p.resolve(), link / f"f_{i:06d}.png")
        encode_png_sequence(
            sorted(link.iterdir()), tmp / "video_", size=(w, h), fps=blender_fps(fps), crf=crf, preset=preset
        )
        os.replace(written_video(tmp, out), out)
    return out


__all__ = ["encode_mp4", "encode_png_sequence", "ffmpeg_settings", "written_video"]
