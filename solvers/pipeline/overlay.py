"""The report's overlay frames: source | output side by side, both skeletons drawn (issue #16; no bpy).

Each frame of ``X_overlay.mp4`` is the source frame (scaled to the output's height) beside the output
frame, the source person's tracked 2D skeleton drawn on the left and the output's BlazePose skeleton
on the right, the frame number written on it, and a red band with the reason on the frames a viewer
should look at: the source person was lost there, or a limb of the output points more than
``LIMB_OFF_DEG`` away from the source's. The glue encodes the frames (``doasido_addon.render.encode``).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ..errors import SolverInputError
from ..quality.limbs import LIMB_NAMES, LIMB_OFF_DEG

UInt8Array = npt.NDArray[np.uint8]
FloatArray = npt.NDArray[np.float64]

#: BlazePose's 33-landmark skeleton, the body's edges (face and hands left out), as landmark pairs.
BODY_EDGES: tuple[tuple[int, int], ...] = (
    (11, 12), (11, 13), (13, 15), (12, 14), (14, 16), (11, 23), (12, 24), (23, 24),
    (23, 25), (25, 27), (27, 29), (29, 31), (27, 31), (24, 26), (26, 28), (28, 30), (30, 32), (28, 32),
    (0, 11), (0, 12),
)  # fmt: skip
#: Landmarks below this visibility are not drawn.
MIN_VISIBILITY = 0.5
#: BGR colours: the source's skeleton, the output's, the marked frames' band.
SOURCE_COLOUR = (255, 200, 0)
OUTPUT_COLOUR = (0, 220, 255)
MARK_COLOUR = (40, 40, 230)
#: BGR colour of the source's skeleton where the person was lost (the track's interpolation).
LOST_COLOUR = (170, 170, 170)
#: The overlay's largest width, pixels (a 1080p screen; both halves scale down to fit it).
MAX_WIDTH = 1920


@dataclass(frozen=True)
class FrameMarks:
    """Why a viewer should look at one frame (empty: nothing to mark).

    Attributes:
        source_lost: the source person was lost (the motion was interpolated there).
        limbs_off: the limbs more than ``LIMB_OFF_DEG`` off, with their angles (degrees), worst first.
        output_missing: the pose model found nobody in the output frame.
    """

    source_lost: bool = False
    limbs_off: tuple[tuple[str, float], ...] = ()
    output_missing: bool = False

    @property
    def marked(self) -> bool:
        """Whether the frame gets the red band."""
        return self.source_lost or bool(self.limbs_off)

    def text(self) -> str:
        """The band's words, e.g. ``"left_forearm 62 deg off"`` (ASCII: cv2's fonts have no °)."""
        parts = []
        if self.source_lost:
            parts.append("source person lost")
        if self.limbs_off:
            parts.append(", ".join(f"{name} {deg:.0f} deg off" for name, deg in self.limbs_off[:2]))
        if self.output_missing:
            parts.append("nobody found in the output")
        return "; ".join(parts)


def frame_marks(
    limb_deg: npt.ArrayLike, source_lost: npt.ArrayLike, output_found: npt.ArrayLike
) -> list[FrameMarks]:
    """The marks of every frame.

    Args:
        limb_deg: (F, 8) float, degrees, the limb agreement's angles (``LimbAgreement.angle_deg``,
            columns ``LIMB_NAMES``); NaN where not compared.
        source_lost: (F,) bool, the source person was lost.
        output_found: (F,) bool, the output's pose pass found the person.

    Returns:
        One :class:`FrameMarks` per frame.

    Raises:
        SolverInputError: shapes that disagree.
    """
    angles = np.asarray(limb_deg, dtype=np.float64)
    lost = np.asarray(source_lost, dtype=bool)
    found = np.asarray(output_found, dtype=bool)
    n = len(angles)
    if angles.ndim != 2 or angles.shape[1] != len(LIMB_NAMES) or lost.shape != (n,) or found.shape != (n,):
        raise SolverInputError(
            f"limb_deg must be (F, {len(LIMB_NAMES)}) and source_lost, output_found (F,), got "
            f"{angles.shape}, {lost.shape}, {found.shape}"
        )
    out = []
    for f in range(len(angles)):
        row = angles[f]
        off = [(LIMB_NAMES[k], float(row[k])) for k in np.argsort(-np.nan_to_num(row, nan=-1.0))]
        off = [(n, d) for n, d in off if np.isfinite(d) and d > LIMB_OFF_DEG]
        out.append(FrameMarks(bool(lost[f]), tuple(off), not bool(found[f])))
    return out


def draw_skeleton(
    image: UInt8Array, keypoints: npt.ArrayLike, visibility: npt.ArrayLike, colour: tuple[int, int, int]
) -> None:
    """Draw BlazePose's body skeleton on ``image`` in place.

    Args:
        image: (H, W, 3) uint8 BGR.
        keypoints: (33, 2) float, image pixels of ``image`` (x right, y down); NaN where unknown.
        visibility: (33,) float in [0, 1]; below :data:`MIN_VISIBILITY` a landmark is not drawn.
        colour: BGR.
    """
    import cv2

    kp = np.asarray(keypoints, dtype=np.float64)
    vis = np.asarray(visibility, dtype=np.float64)
    ok = np.all(np.isfinite(kp), axis=1) & (np.nan_to_num(vis) >= MIN_VISIBILITY)
    thick = max(2, round(image.shape[0] / 240))
    pts = np.round(np.nan_to_num(kp)).astype(np.int64)
    for a, b in BODY_EDGES:
        if ok[a] and ok[b]:
            cv2.line(image, tuple(map(int, pts[a])), tuple(map(int, pts[b])), colour, thick, cv2.LINE_AA)
    for i in np.flatnonzero(ok):
        if i == 0 or i >= 11:
            cv2.circle(image, tuple(map(int, pts[i])), thick + 1, colour, -1, cv2.LINE_AA)


def overlay_frame(
    source_bgr: npt.ArrayLike,
    output_bgr: npt.ArrayLike,
    source_keypoints: npt.ArrayLike,
    source_visibility: npt.ArrayLike,
    output_keypoints: npt.ArrayLike,
    output_visibility: npt.ArrayLike,
    marks: FrameMarks,
    frame_number: int,
    *,
    max_width: int = MAX_WIDTH,
) -> UInt8Array:
    """One overlay frame: source | output at one height, skeletons, frame number, marks.

    Args:
        source_bgr: (Hs, Ws, 3) uint8, the source frame.
        output_bgr: (H, W, 3) uint8, the output frame.
        source_keypoints: (33, 2) float, source image pixels; NaN where unknown.
        source_visibility: (33,) float in [0, 1].
        output_keypoints: (33, 2) float, output image pixels; NaN where nobody was followed.
        output_visibility: (33,) float in [0, 1].
        marks: the frame's :class:`FrameMarks`.
        frame_number: the scene frame (1-based), written on the frame.
        max_width: the pair's largest width, pixels (both are scaled down to fit it).

    Returns:
        (h, W2, 3) uint8 BGR, h ≤ H and W2 ≤ ``max_width`` both even: the source, then the output, at h.
    """
    import cv2

    src = np.asarray(source_bgr, dtype=np.uint8)
    out = np.array(output_bgr, dtype=np.uint8)
    if src.ndim != 3 or out.ndim != 3:
        raise SolverInputError(f"frames must be (H, W, 3) uint8, got {src.shape} and {out.shape}")
    # Both at one height h, even, small enough that the pair is at most max_width wide.
    pair = src.shape[1] * out.shape[0] / src.shape[0] + out.shape[1]
    h = 2 * int(min(out.shape[0], out.shape[0] * max_width / pair) // 2)
    w_out = round(out.shape[1] * h / out.shape[0])
    w_src = round(src.shape[1] * h / src.shape[0])
    w_src += (w_src + w_out) % 2  # an even width for H.264
    left = np.asarray(cv2.resize(src, (w_src, h), interpolation=cv2.INTER_AREA), dtype=np.uint8)
    right = np.asarray(cv2.resize(out, (w_out, h), interpolation=cv2.INTER_AREA), dtype=np.uint8)
    # The source's landmarks where the person was lost are the track's interpolation: drawn grey.
    colour = LOST_COLOUR if marks.source_lost else SOURCE_COLOUR
    src_scale = [w_src / src.shape[1], h / src.shape[0]]
    draw_skeleton(left, np.asarray(source_keypoints, dtype=np.float64) * src_scale, source_visibility, colour)
    out_scale = [w_out / out.shape[1], h / out.shape[0]]
    draw_skeleton(right, np.asarray(output_keypoints, dtype=np.float64) * out_scale, output_visibility,
                  OUTPUT_COLOUR)  # fmt: skip
    img: UInt8Array = np.concatenate([left, right], axis=1)
    font, size = cv2.FONT_HERSHEY_SIMPLEX, max(0.5, h / 720)
    thick = max(1, round(h / 360))
    band = round(34 * size)
    labels = ((8, "source (tracked)"), (w_src + 8, "output (BlazePose)"))
    if marks.marked:
        cv2.rectangle(img, (0, h - band), (img.shape[1] - 1, h - 1), MARK_COLOUR, -1)
        cv2.putText(img, marks.text(), (8, h - band // 3), font, size, (255, 255, 255), thick, cv2.LINE_AA)
        cv2.rectangle(img, (0, 0), (img.shape[1] - 1, h - 1), MARK_COLOUR, 2 * thick)
    for x, text in labels:
        _text(img, text, (x, band), size, thick)
    _text(img, f"frame {int(frame_number)}", (img.shape[1] - int(190 * size), band), size, thick)
    return img


def _text(img: UInt8Array, text: str, org: tuple[int, int], size: float, thick: int) -> None:
    import cv2

    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.putText(img, text, org, font, size, (0, 0, 0), thick + 2, cv2.LINE_AA)
    cv2.putText(img, text, org, font, size, (255, 255, 255), thick, cv2.LINE_AA)


@dataclass(frozen=True)
class OverlayFrames:
    """What :func:`write_overlay_frames` wrote.

    Attributes:
        pngs: the overlay frames in order, one per output frame.
        size: (width, height) pixels of every frame (even, for H.264).
        marked: the scene frames that carry the red band.
        thumbnails: scene frame → (h, w, 3) uint8 BGR, that overlay frame scaled to the thumbnail
            height, for the frames asked for.
    """

    pngs: tuple[Path, ...]
    size: tuple[int, int]
    marked: tuple[int, ...]
    thumbnails: dict[int, UInt8Array]


def write_overlay_frames(
    folder: str | os.PathLike[str],
    source_frames: Iterable[npt.ArrayLike],
    output_pngs: Sequence[str | os.PathLike[str]],
    source_keypoints: npt.ArrayLike,
    source_visibility: npt.ArrayLike,
    output_keypoints: npt.ArrayLike,
    output_visibility: npt.ArrayLike,
    marks: Sequence[FrameMarks],
    *,
    thumbnail_frames: Sequence[int] = (),
    thumbnail_height: int = 256,
    cancelled: threading.Event | None = None,
) -> OverlayFrames | None:
    """Write one overlay PNG per output frame into ``folder`` (``overlay_00001.png`` ...).

    Args:
        folder: an existing folder (a temporary one: the glue encodes and removes it).
        source_frames: the F source frames in order, (Hs, Ws, 3) uint8 BGR.
        output_pngs: the F output frames (PNG files), scene frames 1..F.
        source_keypoints: (≥F, 33, 2) float, the source track's landmarks, source image pixels.
        source_visibility: (≥F, 33) float in [0, 1].
        output_keypoints: (F, 33, 2) float, the output pose pass's landmarks, output image pixels.
        output_visibility: (F, 33) float in [0, 1].
        marks: F :class:`FrameMarks`.
        thumbnail_frames: scene frames (1-based) whose overlay is also kept small, for the page.
        thumbnail_height: their height, pixels.
        cancelled: stops early (returns None) when set.

    Returns:
        :class:`OverlayFrames`, or None when cancelled.

    Raises:
        FootageError: an output frame is unreadable, or fewer source frames than output frames.
    """
    import cv2

    from ..errors import FootageError
    from .records import write_image

    out_dir = Path(folder)
    n = len(output_pngs)
    if len(marks) != n:
        raise SolverInputError(f"{len(marks)} frame marks for {n} output frames")
    src_kp = np.asarray(source_keypoints, dtype=np.float64)
    src_vis = np.asarray(source_visibility, dtype=np.float64)
    out_kp = np.asarray(output_keypoints, dtype=np.float64)
    out_vis = np.asarray(output_visibility, dtype=np.float64)
    wanted = {int(f) for f in thumbnail_frames}
    pngs: list[Path] = []
    thumbs: dict[int, UInt8Array] = {}
    size = (0, 0)
    sources = iter(source_frames)
    for i, out_png in enumerate(output_pngs):
        if cancelled is not None and cancelled.is_set():
            return None
        src = next(sources, None)
        if src is None:
            raise FootageError(f"the source has fewer frames than the output's {n}: import the video again")
        out = cv2.imread(str(out_png), cv2.IMREAD_COLOR)
        if out is None:
            raise FootageError(f"output frame {out_png} is unreadable: run the transfer again")
        img = overlay_frame(src, out, src_kp[i], src_vis[i], out_kp[i], out_vis[i], marks[i], i + 1)
        size = (img.shape[1], img.shape[0])
        path = out_dir / f"overlay_{i + 1:05d}.png"
        write_image(path, img)
        pngs.append(path)
        if i + 1 in wanted:
            w = max(2, round(img.shape[1] * thumbnail_height / img.shape[0]))
            thumbs[i + 1] = np.asarray(
                cv2.resize(img, (w, thumbnail_height), interpolation=cv2.INTER_AREA), dtype=np.uint8
            )
    marked = tuple(i + 1 for i, m in enumerate(marks) if m.marked)
    return OverlayFrames(tuple(pngs), size, marked, thumbs)


def pick_thumbnails(limb_max_deg: npt.ArrayLike, count: int = 3) -> list[tuple[int, str]]:
    """The worst and the best frames by their worst limb: (scene frame, caption), worst first.

    Args:
        limb_max_deg: (F,) float, degrees, each frame's worst limb angle; NaN where not compared.
        count: how many of each.

    Returns:
        Up to ``count`` worst then up to ``count`` best frames (no frame twice); with no compared frame,
        the first, middle and last frames captioned "not compared".
    """
    worst = np.asarray(limb_max_deg, dtype=np.float64).ravel()
    ok = np.flatnonzero(np.isfinite(worst))
    if ok.size == 0:
        n = len(worst)
        picks = sorted({0, n // 2, n - 1}) if n else []
        return [(int(f) + 1, "not compared (the output person was not found)") for f in picks]
    order = ok[np.argsort(worst[ok], kind="stable")]
    bad = [int(f) for f in order[::-1][:count]]
    good = [int(f) for f in order if int(f) not in bad][:count]
    return [(f + 1, f"worst: a limb {worst[f]:.0f}° off") for f in bad] + [
        (f + 1, f"best: every limb within {worst[f]:.0f}°") for f in good
    ]


def side_by_side(images: Sequence[npt.ArrayLike], height: int) -> UInt8Array:
    """Images scaled to ``height`` pixels and put side by side ((height, ΣW, 3) uint8 BGR)."""
    import cv2

    parts = []
    for im in images:
        a = np.asarray(im, dtype=np.uint8)
        w = max(1, round(a.shape[1] * height / a.shape[0]))
        parts.append(cv2.resize(a, (w, height), interpolation=cv2.INTER_AREA))
    return np.asarray(np.concatenate(parts, axis=1), dtype=np.uint8)


__all__ = [
    "BODY_EDGES",
    "FrameMarks",
    "OverlayFrames",
    "draw_skeleton",
    "frame_marks",
    "overlay_frame",
    "pick_thumbnails",
    "side_by_side",
    "write_overlay_frames",
]
