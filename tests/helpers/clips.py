"""Synthetic video clips written with OpenCV, and clips read back into frames."""

from pathlib import Path

import numpy as np


def write_clip(path, n=12, size=(160, 96), fps=30.0, fourcc="mp4v"):
    """A synthetic clip: frame i is grey level 20 * i with a white 16 px square in the top-left corner.

    Args:
        path: the file to write (its suffix should suit ``fourcc``).
        n: frame count.
        size: (W, H) pixels.
        fps: frames per second.
        fourcc: the codec's four characters.

    Returns:
        ``path`` as a Path.
    """
    import cv2

    w, h = size
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h))
    assert vw.isOpened()
    for i in range(n):
        img = np.full((h, w, 3), (20 * i) % 250, np.uint8)
        img[:16, :16] = 255
        vw.write(img)
    vw.release()
    return Path(path)


def write_grey_clip(path, n=4, size=(64, 48), fourcc="MJPG", fps=30.0):
    """A tiny clip of flat grey frames (frame i at level 40 * i): no person in it.

    Returns:
        ``path`` as a Path (the file is not empty).
    """
    import cv2

    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, size)
    for i in range(n):
        out.write(np.full((size[1], size[0], 3), 40 * i, np.uint8))
    out.release()
    assert Path(path).stat().st_size > 0
    return Path(path)


def write_first_frames(source, path, n, fps=60.0):
    """The first ``n`` frames of ``source`` re-encoded as MJPG at ``fps`` into ``path`` (short: fast).

    Returns:
        ``path`` as a Path.
    """
    import cv2

    cap = cv2.VideoCapture(str(source))
    frames = [cap.read()[1] for _ in range(n)]
    cap.release()
    h, w = frames[0].shape[:2]
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    for f in frames:
        out.write(f)
    out.release()
    return Path(path)


def read_frames(path):
    """Every frame of a video file, decoded: a list of (H, W, 3) uint8 BGR arrays."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img)
    cap.release()
    return frames
