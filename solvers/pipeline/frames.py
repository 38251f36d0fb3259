"""The transfer's output size (no bpy)."""

from __future__ import annotations


def render_size(width: int, height: int, render_height: int) -> tuple[int, int]:
    """(w, h) of the output: ``render_height`` rows (at most the source's), the source aspect, even sizes.

    Args:
        width: the source footage's width, pixels.
        height: the source footage's height, pixels.
        render_height: the rows asked for, pixels.

    Returns:
        (width, height) in pixels, both even and at least 2.
    """
    h = min(int(render_height), int(height))
    h -= h % 2
    w = round(width * h / height / 2.0) * 2
    return max(w, 2), max(h, 2)


__all__ = ["render_size"]
