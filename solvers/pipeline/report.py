"""The transfer's report (``report.json``), its warnings and its one-line summaries (no bpy).

The stages record their state, time, summary and numbers (``doasido_addon.transfer.job.StageStatus``);
:func:`transfer_report` gathers them, with the inputs, outputs and settings, into the report whose keys
the README documents.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

#: The report's "lpips" entry: the learned perceptual measure cannot be computed here.
LPIPS_UNAVAILABLE = "unavailable: LPIPS needs learned network weights that no package ships"
#: Output frames per target-video pixel below which the texture will look soft (warned about).
SOFT_TEXTURE_RATIO = 1.5


class StageRecord(Protocol):
    """What the report reads of one stage (``doasido_addon.transfer.job.StageStatus``)."""

    state: str
    seconds: float
    summary: str
    numbers: dict[str, Any]


class ReportSettings(Protocol):
    """The settings the report lists (``doasido_addon.transfer.job.TransferSettings``)."""

    target_height_m: float | None
    contacts: str
    foot_lock: str
    samples: int
    denoise: bool
    blend: str
    pose_model: str


class Track(Protocol):
    """What the report reads of a person's track (``solvers.source.pose_video.PoseTrack``)."""

    keypoints_2d: npt.NDArray[np.float64]
    visibility: npt.NDArray[np.float64]
    lost: npt.NDArray[np.bool_]


@dataclass(frozen=True)
class ReportFiles:
    """The files a transfer's report is made of, all beside ``--report X.json``.

    Attributes:
        json: ``X.json``, the numbers.
        html: ``X.html``, the page to look at (figures and thumbnails embedded).
        overlay: ``X_overlay.mp4``, source | output side by side with the skeletons drawn.
    """

    json: Path
    html: Path
    overlay: Path


def report_files(report_json: str | Path) -> ReportFiles:
    """The files beside ``report_json``: ``report.json`` → ``report.html``, ``report_overlay.mp4``."""
    path = Path(report_json)
    return ReportFiles(
        json=path, html=path.with_suffix(".html"), overlay=path.with_name(f"{path.stem}_overlay.mp4")
    )


def _resolved(path: str | Path | None) -> str | None:
    return None if path is None else str(Path(path).resolve())


def transfer_report(
    *,
    source: Path,
    targets: Sequence[Path],
    outputs: Mapping[str, str | Path | None],
    settings: ReportSettings,
    stages: Mapping[str, StageRecord],
    total_s: float,
    fps: float,
    render: dict[str, Any],
    warnings: Sequence[str],
) -> dict[str, Any]:
    """The report of a finished transfer.

    Args:
        source: the source video.
        targets: the target videos (empty when the scene's Target was used).
        outputs: ``{"out": mp4, "blend": .blend, "report": .json}``, each a path or None.
        settings: the run's settings.
        stages: every stage's record by name, in the stages' order.
        total_s: wall time of the whole run, s.
        fps: the source's frames per second.
        render: the render stage's numbers (empty when it did not run).
        warnings: the run's warnings, in order (repeats are dropped).

    Returns:
        The report (JSON-able): the keys the README's transfer section lists.
    """
    q = stages["quality"].numbers
    src = stages["estimate"].numbers
    timings = {name: round(st.seconds, 3) for name, st in stages.items()}
    timings["total"] = round(total_s, 3)
    return {
        "command": "transfer",
        "source": str(source.resolve()),
        "targets": [str(t.resolve()) for t in targets],
        "out": _resolved(outputs.get("out")),
        "blend": _resolved(outputs.get("blend")),
        "report": _resolved(outputs.get("report")),
        "frames": render.get("frames"),
        "fps": round(fps, 3),
        "resolution": render.get("resolution"),
        "settings": {
            "target_height_m": settings.target_height_m,
            "contacts": str(settings.contacts),
            "foot_lock": settings.foot_lock,
            "samples": settings.samples,
            "denoise": settings.denoise,
            "blend": settings.blend,
            "pose_model": settings.pose_model,
        },
        "timings_s": timings,
        "render_s_per_frame": render.get("s_per_frame"),
        "stages": {
            name: {"state": st.state, "seconds": round(st.seconds, 3), "summary": st.summary}
            for name, st in stages.items()
        },
        "ssim_consecutive_mean": q.get("ssim_consecutive_mean"),
        "ssim_consecutive_min": q.get("ssim_consecutive_min"),
        "missed_detection_rate": q.get("missed_detection_rate"),
        "frames_without_person": q.get("frames_without_person"),
        "mean_missing_keypoints": q.get("mean_missing_keypoints"),
        "limb_agreement": q.get("limb_agreement"),
        "appearance": q.get("appearance"),
        "lpips": LPIPS_UNAVAILABLE,
        "constraint_residuals": q.get("constraint_residuals"),
        "contact_residual_mean_mm": q.get("contact_residual_mean_mm"),
        "contact_residual_max_mm": q.get("contact_residual_max_mm"),
        "foot_skate_mm_per_frame": q.get("foot_skate_mm_per_frame"),
        "per_frame": q.get("per_frame"),
        "coverage": round(src.get("coverage", float("nan")), 5) if src else None,
        "source_motion": src,
        "target": stages["target"].numbers,
        "retarget": stages["retarget"].numbers,
        "plate": stages["plate"].numbers,
        "render": render,
        "warnings": list(dict.fromkeys(warnings)),
    }


def _rounded_list(values: npt.ArrayLike, digits: int) -> list[float | None]:
    """Floats rounded to ``digits``, None where not finite (JSON has no NaN)."""
    a = np.asarray(values, dtype=np.float64).ravel()
    return [round(float(v), digits) + 0.0 if np.isfinite(v) else None for v in a]  # + 0.0: no -0.0


def per_frame_record(
    ssim_per_pair: npt.ArrayLike,
    missing_keypoints: npt.ArrayLike,
    output_found: npt.ArrayLike,
    source_lost: npt.ArrayLike,
    limb_deg: npt.ArrayLike,
    limb_names: Sequence[str],
) -> dict[str, Any]:
    """The report's ``per_frame`` key: what the report page plots, one value per output frame.

    Output frame i (from 0) is scene frame i + 1 and source frame i.

    Args:
        ssim_per_pair: (F-1,) float, SSIM of output frames (i, i+1) at index i.
        missing_keypoints: (F,) int, BlazePose landmarks missing in each output frame, 0..33.
        output_found: (F,) bool, the output person was followed there.
        source_lost: (F,) bool, the source person was lost there (the motion is interpolated).
        limb_deg: (F, L) float, degrees, each limb's angle to the source's; NaN where not compared.
        limb_names: the L limb names, the columns of ``limb_deg``.

    Returns:
        JSON-able: ``scene_frames``, ``ssim_consecutive`` (F-1), ``missing_keypoints``, ``output_found``,
        ``source_lost``, ``limb_deg`` ({limb: F values, None where not compared}, degrees to 0.1),
        ``limb_max_deg`` (the worst limb per frame).

    Raises:
        SolverInputError: lengths that disagree.
    """
    from ..errors import SolverInputError

    missing = np.asarray(missing_keypoints, dtype=np.int64).ravel()
    n = len(missing)
    angles = np.asarray(limb_deg, dtype=np.float64)
    found = np.asarray(output_found, dtype=bool).ravel()
    lost = np.asarray(source_lost, dtype=bool).ravel()
    ssim = np.asarray(ssim_per_pair, dtype=np.float64).ravel()
    shapes_ok = angles.shape == (n, len(limb_names)) and found.shape == lost.shape == (n,)
    if not shapes_ok or len(ssim) != n - 1:
        raise SolverInputError(
            f"per-frame arrays of {n} frames disagree: limbs {angles.shape}, found {found.shape}, lost "
            f"{lost.shape}, SSIM pairs {ssim.shape}"
        )
    finite = np.isfinite(angles)
    worst = np.where(finite.any(axis=1), np.max(np.where(finite, angles, -np.inf), axis=1), np.nan)
    return {
        "scene_frames": list(range(1, n + 1)),
        "ssim_consecutive": _rounded_list(ssim, 5),
        "missing_keypoints": [int(v) for v in missing],
        "output_found": [bool(v) for v in found],
        "source_lost": [bool(v) for v in lost],
        "limb_deg": {name: _rounded_list(angles[:, k], 1) for k, name in enumerate(limb_names)},
        "limb_max_deg": _rounded_list(worst, 1),
    }


def joint_heights_record(
    solved_z: npt.ArrayLike, naive_z: npt.ArrayLike | None, joints: Sequence[str]
) -> dict[str, dict[str, list[float | None]]]:
    """The report's ``per_frame.joint_height_m``: each joint's height over the output frames.

    Args:
        solved_z: (F, J) float, metres above the floor (world Z), the retargeted motion; NaN where the
            motion has no frame.
        naive_z: (F, J) float, the same for the naive start (copied angles), or None.
        joints: the J joint names.

    Returns:
        ``{joint: {"solved": F values, "naive": F values}}``, metres to 1 mm, None where NaN.
    """
    solved = np.asarray(solved_z, dtype=np.float64)
    naive = None if naive_z is None else np.asarray(naive_z, dtype=np.float64)
    out: dict[str, dict[str, list[float | None]]] = {}
    for k, name in enumerate(joints):
        out[name] = {"solved": _rounded_list(solved[:, k], 3)}
        if naive is not None:
            out[name]["naive"] = _rounded_list(naive[:, k], 3)
    return out


def person_height_px(track: Track) -> float:
    """Median over tracked frames of the keypoints' vertical extent, image pixels (0 if never tracked)."""
    from ..target.checks import person_height_px as extent

    return round(extent(track.keypoints_2d, track.visibility, ~np.asarray(track.lost)), 1)


def resolution_warnings(
    target_numbers: Mapping[str, Any],
    source_track: Track | None,
    render: Mapping[str, Any],
    footage_height: int,
) -> list[str]:
    """A warning when the target was filmed much smaller than it appears in the output.

    Args:
        target_numbers: the target stage's numbers (``person_height_px``: per target video, pixels).
        source_track: the source person's track, or None.
        render: the render stage's numbers (``resolution``: output (w, h), pixels), or empty.
        footage_height: the source footage's height, pixels.

    Returns:
        One warning when output pixels per target-video pixel exceed :data:`SOFT_TEXTURE_RATIO`, else none.
    """
    heights = [h for h in target_numbers.get("person_height_px", []) if h]
    if not heights or source_track is None or not render:
        return []
    src_px = person_height_px(source_track)
    if not src_px:
        return []
    h = render["resolution"][1]
    out_px = src_px * h / footage_height
    ratio = out_px / max(heights)
    if ratio > SOFT_TEXTURE_RATIO:
        return [
            f"the target is {max(heights):.0f} px tall in its video but {out_px:.0f} px in the output: "
            "its "
            "texture will look soft (film the target closer or at a higher resolution)"
        ]
    return []


def limbs_summary(limbs: Mapping[str, Any]) -> str:
    """The limb agreement (``LimbAgreement.as_report()``) in a few words, for the quality summary."""
    if not limbs["frames_compared"]:
        return "limb agreement: no frame compared"

    def deg(value: float | None) -> str:
        return "–" if value is None else f"{value:.1f}°"

    return (
        f"limbs off {deg(limbs['visible_median_deg'])} visible / {deg(limbs['occluded_median_deg'])} "
        f"occluded, {100 * limbs['frames_with_limb_over_45deg']:.1f}% of frames with one > 45°"
    )


def quality_summary(numbers: Mapping[str, Any]) -> str:
    """The quality stage's one line: SSIM, missed detections, limb agreement, foot skate."""
    return (
        f"SSIM consecutive {numbers['ssim_consecutive_mean']:.3f} "
        f"(min {numbers['ssim_consecutive_min']:.3f}), "
        f"missed detections {100 * numbers['missed_detection_rate']:.1f}%, "
        f"{limbs_summary(numbers['limb_agreement'])}, "
        f"foot skate {numbers['foot_skate_mm_per_frame']:.2f} mm/frame"
    )


__all__ = [
    "LPIPS_UNAVAILABLE",
    "SOFT_TEXTURE_RATIO",
    "ReportFiles",
    "ReportSettings",
    "StageRecord",
    "Track",
    "joint_heights_record",
    "limbs_summary",
    "per_frame_record",
    "person_height_px",
    "quality_summary",
    "report_files",
    "resolution_warnings",
    "transfer_report",
]
