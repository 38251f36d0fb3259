"""The report to look at: ``X.html`` beside ``X.json`` (issue #16; no bpy).

One self-contained page (its figures and thumbnails embedded as data URIs) drawn from the report
itself (``report.json``, :func:`solvers.pipeline.report.transfer_report`) and its ``per_frame`` key:

==============  ===================================================================================
figure id       what it plots
==============  ===================================================================================
fig-limbs       per-frame limb agreement: each limb's angle to the source's, the 45° line, lost frames
fig-tracking    SSIM of consecutive output frames, and the landmarks the pose model missed per frame
fig-joints      ankle heights (and every constrained joint's) over time, naive start against the solved
                motion, the contacts as bands, the support surfaces as lines (the paper's Fig. 6)
fig-contacts    each contact's residual (mean and worst frame)
fig-timings     time per stage
fig-appearance  the character's luminance against the source actor's and its colour against the target
==============  ===================================================================================

then the best and the worst frames (source | output thumbnails, made by the glue), the stages, the
warnings and the settings. Plots with matplotlib (its object API, no pyplot: safe in a worker
thread), imported only here, when a report is written.
"""

from __future__ import annotations

import base64
import html
import io
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from ..errors import SolverInputError
from ..io.atomic import write_atomically
from ..quality.limbs import LIMB_OFF_DEG

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

UInt8Array = npt.NDArray[np.uint8]
FloatArray = npt.NDArray[np.float64]

#: Figure size, inches, at :data:`DPI` (1000 × 300 pixels).
FIG_SIZE = (10.0, 3.0)
DPI = 100
#: The luminance ratio and chroma goals drawn on fig-appearance (issue #15).
LUMINANCE_BAND = (0.9, 1.1)
CHROMA_GOAL = 5.0
_LIMB_COLOURS = {"upper_arm": "#1f77b4", "forearm": "#2ca02c", "thigh": "#d62728", "shank": "#9467bd"}


@dataclass(frozen=True)
class Thumbnail:
    """One frame to look at: source | output, side by side.

    Attributes:
        frame: the scene frame (1-based).
        caption: why it was chosen, e.g. ``"worst: left_forearm 72° off"``.
        image_bgr: (H, W, 3) uint8 BGR.
    """

    frame: int
    caption: str
    image_bgr: UInt8Array


@dataclass(frozen=True)
class ReportPage:
    """What :func:`write_report_page` wrote.

    Attributes:
        path: the HTML file.
        figures: the figure ids, in page order.
        thumbnails: the thumbnails' frames, in page order.
        size_bytes: the file's size.
        seconds: the time it took (plots, encoding, writing), s.
    """

    path: Path
    figures: tuple[str, ...]
    thumbnails: tuple[int, ...]
    size_bytes: int
    seconds: float


# -------------------------------------------------------------------------------------- data access
def _floats(values: Any) -> FloatArray:
    """A JSON list (None for unmeasured) as float64, NaN for None."""
    if values is None:
        return np.zeros(0)
    return np.array([math.nan if v is None else float(v) for v in values], dtype=np.float64)


def _per_frame(report: Mapping[str, Any]) -> Mapping[str, Any]:
    value = report.get("per_frame")
    return value if isinstance(value, Mapping) else {}


def _frames(report: Mapping[str, Any]) -> FloatArray:
    """The scene frames of the output (1-based)."""
    pf = _per_frame(report)
    if pf.get("scene_frames"):
        return _floats(pf["scene_frames"])
    return np.arange(1, int(report.get("frames") or 0) + 1, dtype=np.float64)


def _spans(mask: npt.ArrayLike, frames: FloatArray) -> list[tuple[float, float]]:
    """The runs of True in ``mask`` as (first, last) frame pairs, each widened by half a frame."""
    m = np.asarray(mask, dtype=bool)
    out = []
    i = 0
    while i < len(m):
        if m[i]:
            j = i
            while j + 1 < len(m) and m[j + 1]:
                j += 1
            out.append((float(frames[i]) - 0.5, float(frames[j]) + 0.5))
            i = j + 1
        else:
            i += 1
    return out


# ------------------------------------------------------------------------------------------- figures
def _figure(rows: int = 1, height: float | None = None) -> tuple[Figure, list[Axes]]:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(FIG_SIZE[0], height or FIG_SIZE[1] * rows), dpi=DPI, layout="constrained")
    axes = fig.subplots(rows, 1, squeeze=False, sharex=rows > 1)[:, 0]
    return fig, list(axes)


def _empty(ax: Axes, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="#555555")
    ax.set_xticks([])
    ax.set_yticks([])


def _lost_bands(ax: Axes, report: Mapping[str, Any], frames: FloatArray) -> bool:
    lost = _per_frame(report).get("source_lost")
    spans = _spans(lost, frames) if lost and len(lost) == len(frames) else []
    for k, (a, b) in enumerate(spans):
        ax.axvspan(a, b, color="#bbbbbb", alpha=0.5, lw=0, label="source person lost" if k == 0 else None)
    return bool(spans)


def fig_limbs(report: Mapping[str, Any]) -> Figure:
    """Per-frame limb agreement (``per_frame.limb_deg``): degrees off the source, per limb."""
    fig, (ax,) = _figure()
    frames = _frames(report)
    limbs = _per_frame(report).get("limb_deg") or {}
    drawn = False
    for name, values in limbs.items():
        y = _floats(values)
        if len(y) != len(frames) or not np.any(np.isfinite(y)):
            continue
        kind = name.split("_", 1)[1]
        ax.plot(frames, y, color=_LIMB_COLOURS.get(kind, "k"), ls="-" if name.startswith("left") else "--",
                lw=1.2, label=name.replace("_", " "))  # fmt: skip
        drawn = True
    if not drawn:
        _empty(ax, "limb agreement not measured (quality off, or the output person was never found)")
        return fig
    ax.axhline(LIMB_OFF_DEG, color="k", lw=0.8, ls=":", label="45°")
    _lost_bands(ax, report, frames)
    ax.set_ylim(0, max(90.0, float(np.nanmax([np.nanmax(_floats(v)) for v in limbs.values()] + [0.0]))))
    ax.set_xlabel("frame")
    ax.set_ylabel("degrees off the source")
    ax.set_title("Limb agreement per frame (image direction of each limb, output against source)")
    fig.legend(*ax.get_legend_handles_labels(), loc="outside right upper", fontsize=7, frameon=False)
    return fig


def fig_tracking(report: Mapping[str, Any]) -> Figure:
    """SSIM of consecutive frames (``per_frame.ssim_consecutive``) and missed landmarks per frame."""
    fig, (top, bottom) = _figure(rows=2, height=4.2)
    frames = _frames(report)
    pf = _per_frame(report)
    ssim = _floats(pf.get("ssim_consecutive"))
    if len(ssim) == len(frames) - 1 and len(ssim):
        top.plot(frames[1:], ssim, color="#1f77b4", lw=1.2)
        top.set_ylabel("SSIM (f−1, f)")
        top.set_title("Temporal stability: SSIM of consecutive output frames")
        _lost_bands(top, report, frames)
    else:
        _empty(top, "SSIM of consecutive frames not measured")
    missing = _floats(pf.get("missing_keypoints"))
    if len(missing) == len(frames) and len(missing):
        bottom.bar(frames, missing, width=1.0, color="#ff7f0e")
        bottom.set_ylim(0, 33)
        bottom.set_ylabel("missed of 33")
        bottom.set_xlabel("frame")
        bottom.set_title("Landmarks the pose model missed in each output frame")
    else:
        _empty(bottom, "missed keypoints not measured")
    return fig


def fig_joints(report: Mapping[str, Any]) -> Figure:
    """Joint heights over time (``per_frame.joint_height_m``): naive against solved, contacts as bands."""
    heights = _per_frame(report).get("joint_height_m") or {}
    names = list(heights)
    fig, axes = _figure(rows=max(1, len(names)), height=max(FIG_SIZE[1], 1.9 * len(names)))
    if not names:
        _empty(axes[0], "joint heights not measured (quality off)")
        return fig
    frames = _frames(report)
    contacts = report.get("constraint_residuals") or []
    levels = [float(v) for v in _per_frame(report).get("support_levels_m") or []]
    for ax, name in zip(axes, names, strict=True):
        series = heights[name]
        naive, solved = _floats(series.get("naive")), _floats(series.get("solved"))
        moved = np.abs(solved - naive) if len(naive) == len(solved) else np.zeros(0)
        shift = (
            f"; solved up to {100 * np.nanmax(moved):.1f} cm from naive" if np.any(np.isfinite(moved)) else ""
        )
        for k, level in enumerate(levels):
            ax.axhline(100 * level, color="#7f7f7f", lw=0.8, ls=":",
                       label="support surface (soles)" if k == 0 else None)  # fmt: skip
        if len(naive) == len(frames):
            ax.plot(frames, 100 * naive, ls="--", lw=1.3, label="naive (copied angles)")
        if len(solved) == len(frames):
            ax.plot(frames, 100 * solved, ls="-", lw=1.3, label="solved (eq. 4–6)")
        for k, c in enumerate(r for r in contacts if r.get("joint") == name):
            a, b = c["frames"]
            ax.axvspan(a - 0.5, b + 0.5, color="#2ca02c", alpha=0.18, lw=0,
                       label="contact" if k == 0 else None)  # fmt: skip
        ax.set_ylabel("cm")
        ax.set_title(f"{name.replace('_', ' ')}: height above the ground (z = 0){shift}", fontsize=9)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside upper center", ncol=4, fontsize=8, frameon=False)
    axes[-1].set_xlabel("frame")
    return fig


def fig_contacts(report: Mapping[str, Any]) -> Figure:
    """Each contact's residual (``constraint_residuals``): mean and worst frame, mm."""
    rows = report.get("constraint_residuals") or []
    fig, (ax,) = _figure(height=max(FIG_SIZE[1], 0.32 * len(rows) + 1.2))
    if not rows:
        _empty(ax, "no contacts")
        return fig
    y = np.arange(len(rows))
    ax.barh(y + 0.2, [r["max_mm"] for r in rows], height=0.4, color="#d62728", label="worst frame")
    ax.barh(y - 0.2, [r["mean_mm"] for r in rows], height=0.4, color="#1f77b4", label="mean")
    ax.set_yticks(y, [_contact_label(r) for r in rows], fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("distance of the joint from its contact, mm")
    ax.set_title("Contact residuals")
    ax.legend(fontsize=7)
    return fig


def _contact_label(row: Mapping[str, Any]) -> str:
    """The contact's name, with its joint and frames when the name does not say them."""
    name, (a, b) = str(row["name"]), row["frames"]
    extra = [] if row["joint"] in name else [str(row["joint"])]
    extra += [] if f"{a}-{b}" in name or f"{a}–{b}" in name else [f"frames {a}–{b}"]
    return f"{name} ({', '.join(extra)})" if extra else name


def fig_timings(report: Mapping[str, Any]) -> Figure:
    """Time per stage (``timings_s``), s."""
    t = {k: v for k, v in (report.get("timings_s") or {}).items() if k != "total" and v is not None}
    fig, (ax,) = _figure()
    if not t:
        _empty(ax, "no timings")
        return fig
    names = list(t)
    ax.barh(np.arange(len(names)), [float(t[n]) for n in names], color="#7f7f7f")
    ax.set_yticks(np.arange(len(names)), names, fontsize=8)
    ax.invert_yaxis()
    for i, n in enumerate(names):
        ax.text(float(t[n]), i, f" {float(t[n]):.1f} s", va="center", fontsize=7)
    total = (report.get("timings_s") or {}).get("total")
    ax.set_xlabel("seconds")
    ax.set_title("Time per stage" + (f" (total {float(total):.1f} s)" if total is not None else ""))
    return fig


def fig_appearance(report: Mapping[str, Any]) -> Figure:
    """The character's luminance against the source actor's and its colour against the target (#15)."""
    look = report.get("appearance") or {}
    lum = look.get("luminance_ratio_vs_source_actor") or {}
    chroma = look.get("chroma_delta_vs_target") or {}
    from matplotlib.figure import Figure

    fig = Figure(figsize=FIG_SIZE, dpi=DPI, layout="constrained")
    left, right = fig.subplots(1, 2)
    regions = ("torso", "legs")
    lv = [lum.get(r) for r in regions]
    cv = [chroma.get(r) for r in regions]
    if all(v is None for v in lv + cv):
        _empty(left, "appearance not measured")
        _empty(right, "")
        return fig
    x = np.arange(len(regions))
    left.axhspan(*LUMINANCE_BAND, color="#2ca02c", alpha=0.2, lw=0, label="goal ±10 %")
    left.bar(x, [math.nan if v is None else v for v in lv], color="#8c564b", width=0.5)
    left.set_xticks(x, regions)
    left.axhline(1.0, color="k", lw=0.8)
    left.set_ylabel("character / source actor")
    left.set_title("Luminance against the source actor", fontsize=9)
    left.legend(fontsize=7)
    right.bar(x, [math.nan if v is None else v for v in cv], color="#17becf", width=0.5)
    right.axhline(CHROMA_GOAL, color="#2ca02c", lw=1.2, ls="--", label=f"goal ΔE {CHROMA_GOAL:g}")
    right.set_xticks(x, regions)
    right.set_ylabel("ΔE a*b*")
    right.set_title("Colour against the target footage", fontsize=9)
    right.legend(fontsize=7)
    return fig


#: The page's figures: (id, title, caption, builder), in page order.
FIGURES: tuple[tuple[str, str, str, Callable[[Mapping[str, Any]], Figure]], ...] = (
    ("fig-limbs", "Limb agreement", "How far each output limb points from the source's, frame by frame; "
     "grey: the source person was lost (the motion is interpolated).", fig_limbs),
    ("fig-tracking", "Stability and detection", "Flicker shows as dips of the consecutive-frame SSIM; "
     "missed landmarks as bars.", fig_tracking),
    ("fig-joints", "Foot heights and contacts", "The joints' heights with the source's angles copied "
     "(naive) and after the space-time solve; green: the contacts it holds.", fig_joints),
    ("fig-contacts", "Contact residuals", "How far each constrained joint stays from its empty.",
     fig_contacts),
    ("fig-timings", "Time per stage", "Wall time of each stage of this run.", fig_timings),
    ("fig-appearance", "The character in the source's light", "Luminance per region against the source "
     "actor's, colour against the target footage (issue #15's goals shaded).", fig_appearance),
)  # fmt: skip


def figure_png(fig: Figure) -> bytes:
    """A figure as PNG bytes (no timestamp in the file: the same report draws the same bytes)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
    return buf.getvalue()


# --------------------------------------------------------------------------------------------- page
_CSS = """
body{font-family:system-ui,sans-serif;margin:24px auto;max-width:1060px;color:#222;background:#fff}
h1{font-size:22px;margin-bottom:4px} h2{font-size:17px;margin-top:28px;border-bottom:1px solid #ddd}
table{border-collapse:collapse;font-size:13px} td,th{padding:3px 10px;border-bottom:1px solid #eee;
text-align:left;vertical-align:top} .muted{color:#666;font-size:13px} figure{margin:12px 0}
figure img{max-width:100%;border:1px solid #eee} figcaption{font-size:13px;color:#555}
.thumbs{display:flex;flex-wrap:wrap;gap:12px} .thumbs figure{margin:0;width:512px}
.warn li{color:#8a4b00} video{max-width:100%}
"""


def _esc(value: Any) -> str:
    return html.escape("–" if value is None else str(value))


def _num(value: Any, fmt: str = "{:.3f}") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return fmt.format(value) if isinstance(value, int | float) else _esc(value)


def _table(rows: Sequence[tuple[str, str]]) -> str:
    body = "".join(f"<tr><th>{_esc(k)}</th><td>{v}</td></tr>" for k, v in rows)
    return f"<table>{body}</table>"


def _summary_rows(report: Mapping[str, Any]) -> list[tuple[str, str]]:
    limbs = report.get("limb_agreement") or {}
    look = report.get("appearance") or {}
    rows = [
        ("frames", f"{_num(report.get('frames'), '{}')} at {_num(report.get('fps'), '{:.2f}')} fps, "
         f"{'×'.join(str(v) for v in report.get('resolution') or []) or '–'}"),
        ("render", _num(report.get("render_s_per_frame"), "{:.2f} s/frame")
         if report.get("render_s_per_frame") is not None else "every frame from the render cache"),
        ("SSIM consecutive", f"{_num(report.get('ssim_consecutive_mean'))} "
         f"(min {_num(report.get('ssim_consecutive_min'))})"),
        ("missed detections", _num(report.get("missed_detection_rate"), "{:.2%}")),
        ("limbs off (median)", f"{_num(limbs.get('visible_median_deg'), '{:.1f}°')} visible, "
         f"{_num(limbs.get('occluded_median_deg'), '{:.1f}°')} occluded; "
         f"{_num(limbs.get('frames_with_limb_over_45deg'), '{:.1%}')} of "
         f"{_num(limbs.get('frames_compared'), '{}')} frames with a limb > 45°"),
        ("foot skate", _num(report.get("foot_skate_mm_per_frame"), "{:.2f} mm/frame")),
        ("contact residual", f"{_num(report.get('contact_residual_mean_mm'), '{:.1f} mm')} mean, "
         f"{_num(report.get('contact_residual_max_mm'), '{:.1f} mm')} worst"),
    ]  # fmt: skip
    if look:
        goals = look.get("goals_met") or {}
        rows.append(("appearance goals", _esc(", ".join(f"{k} {'met' if v else 'NOT met'}"
                                                         for k, v in goals.items()))))  # fmt: skip
    return rows


def _img(data: bytes, mime: str, fig_id: str, alt: str) -> str:
    uri = f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"
    return f'<img class="figure" id="{fig_id}" alt="{_esc(alt)}" src="{uri}">'


def write_report_page(
    report: Mapping[str, Any],
    html_path: str | Path,
    *,
    thumbnails: Sequence[Thumbnail] = (),
    overlay: str | Path | None = None,
) -> ReportPage:
    """Draw the report page and write it atomically (nothing half-written is left).

    Args:
        report: the transfer's report (``report.json``'s content).
        html_path: the ``.html`` to write.
        thumbnails: the best and worst frames (source | output), in page order.
        overlay: the overlay video beside the page (linked and embedded relative to the page), or None.

    Returns:
        :class:`ReportPage`.

    Raises:
        SolverInputError: ``html_path`` not ``.html``.
        OutputError: the folder is not writable.
    """
    import cv2

    t0 = time.perf_counter()
    path = Path(html_path)
    if path.suffix.lower() != ".html":
        raise SolverInputError(f"{path} is not an .html file: the report page is X.html beside X.json")
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>doasido report: {_esc(Path(str(report.get('out') or 'transfer')).name)}</title>",
        f"<style>{_CSS}</style></head><body>",
        f"<h1>Transfer report: {_esc(Path(str(report.get('out') or '')).name or 'transfer')}</h1>",
        f'<p class="muted">source {_esc(report.get("source"))}<br>targets '
        f"{_esc(', '.join(report.get('targets') or []) or 'the scene’s Target body')}</p>",
        "<h2>Summary</h2>",
        _table(_summary_rows(report)),
    ]
    if overlay is not None:
        rel = _esc(Path(overlay).name)
        parts += [
            "<h2>Overlay</h2>",
            f'<p class="muted">Source | output with the skeletons drawn; red: source person lost or a limb '
            f'more than 45° off. <a href="{rel}">{rel}</a></p>',
            f'<video controls muted preload="none" src="{rel}"></video>',
        ]
    figures = []
    for fig_id, title, caption, build in FIGURES:
        png = figure_png(build(report))
        figures.append(fig_id)
        img = _img(png, "image/png", fig_id, title)
        parts += [
            f"<h2>{_esc(title)}</h2>",
            f"<figure>{img}<figcaption>{_esc(caption)}</figcaption></figure>",
        ]
    if thumbnails:
        parts.append("<h2>Best and worst frames (source | output)</h2><div class='thumbs'>")
        for th in thumbnails:
            image = np.asarray(th.image_bgr, dtype=np.uint8)
            ok, jpg = (False, None)
            if image.ndim == 3 and image.shape[2] == 3 and image.size:
                ok, jpg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 85])
            if not ok or jpg is None:
                raise SolverInputError(f"thumbnail of frame {th.frame} is not an (H, W, 3) uint8 image")
            parts.append(
                f"<figure>{_img(jpg.tobytes(), 'image/jpeg', f'thumb-{th.frame}', th.caption)}"
                f"<figcaption>frame {th.frame}: {_esc(th.caption)}</figcaption></figure>"
            )
        parts.append("</div>")
    stages = report.get("stages") or {}
    stage_rows = [
        (name, f"{_esc(st.get('state'))}, {_num(st.get('seconds'), '{:.1f} s')}: {_esc(st.get('summary'))}")
        for name, st in stages.items()
    ]
    warnings = report.get("warnings") or []
    warned = "".join(f"<li>{_esc(w)}</li>" for w in warnings)
    parts += [
        "<h2>Stages</h2>",
        _table(stage_rows),
        "<h2>Warnings</h2>",
        f"<ul class='warn'>{warned}</ul>" if warnings else "<p class='muted'>none</p>",
        "<h2>Settings</h2>",
        _table([(k, _esc(v)) for k, v in (report.get("settings") or {}).items()]),
        "</body></html>",
    ]
    text = "\n".join(parts) + "\n"
    write_atomically(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    return ReportPage(
        path=path,
        figures=tuple(figures),
        thumbnails=tuple(int(t.frame) for t in thumbnails),
        size_bytes=len(text.encode("utf-8")),
        seconds=time.perf_counter() - t0,
    )


__all__ = [
    "FIGURES",
    "ReportPage",
    "Thumbnail",
    "fig_appearance",
    "fig_contacts",
    "fig_joints",
    "fig_limbs",
    "fig_timings",
    "fig_tracking",
    "figure_png",
    "write_report_page",
]
