"""A synthetic transfer report (the keys the report page reads), for the report-page tests (#16)."""

from __future__ import annotations

import numpy as np


def synthetic_report(n_frames=40, *, seed=0, warnings=("a warning with <b>markup</b> & an ampersand",)):
    """A report dict like ``report.json`` with ``per_frame``: known curves, two contacts, 9 stages."""
    from solvers.pipeline.report import joint_heights_record, per_frame_record
    from solvers.quality.limbs import LIMB_NAMES

    rng = np.random.default_rng(seed)
    n = n_frames
    t = np.arange(n)
    limbs = 10 + 5 * np.sin(t[:, None] / 4 + np.arange(len(LIMB_NAMES)))
    limbs[n // 2, 3] = 70.0  # one frame with a forearm 70° off
    limbs[:2] = np.nan  # the first two frames not compared
    lost = np.zeros(n, bool)
    lost[10:13] = True
    found = np.ones(n, bool)
    found[:2] = False
    ssim = 0.9 + 0.05 * np.cos(t[1:] / 3)
    missing = rng.integers(0, 5, n)
    missing[:2] = 33
    per_frame = per_frame_record(ssim, missing, found, lost, limbs, LIMB_NAMES)
    step = 0.5 * (1 + np.sin(t / 3))
    solved = np.stack([0.08 * step, 0.08 * (1 - step)], axis=1)
    naive = solved + 0.02
    per_frame["joint_height_m"] = joint_heights_record(solved, naive, ["left_ankle", "right_ankle"])
    stages = ("import", "estimate", "target", "contacts", "retarget", "plate", "render", "encode", "quality")
    return {
        "command": "transfer",
        "source": "/footage/source clip.mp4",
        "targets": ["/footage/target.mp4"],
        "out": "/renders/result.mp4",
        "frames": n,
        "fps": 30.0,
        "resolution": [1280, 720],
        "settings": {"samples": 8, "blend": "over", "pose_model": "full", "contacts": "auto"},
        "timings_s": {**{s: 1.0 + i for i, s in enumerate(stages)}, "total": 45.0},
        "render_s_per_frame": 1.3,
        "stages": {
            s: {"state": "done", "seconds": 1.0 + i, "summary": f"{s} ok"} for i, s in enumerate(stages)
        },
        "ssim_consecutive_mean": float(np.mean(ssim)),
        "ssim_consecutive_min": float(np.min(ssim)),
        "missed_detection_rate": float(np.mean(missing) / 33),
        "limb_agreement": {
            "visible_median_deg": 10.0,
            "occluded_median_deg": 14.0,
            "frames_with_limb_over_45deg": 1 / (n - 2),
            "frames_compared": n - 2,
        },
        "appearance": {
            "luminance_ratio_vs_source_actor": {"torso": 1.05, "legs": 0.93},
            "chroma_delta_vs_target": {"torso": 2.4, "legs": 6.1},
            "goals_met": {"luminance": True, "chroma": False, "blown": True, "all": False},
        },
        "constraint_residuals": [
            {
                "name": "Contact left_ankle",
                "joint": "left_ankle",
                "kind": "FIXED",
                "frames": [4, 12],
                "mean_mm": 1.5,
                "max_mm": 4.0,
            },
            {
                "name": "Contact right_ankle",
                "joint": "right_ankle",
                "kind": "FLOOR",
                "frames": [20, 30],
                "mean_mm": 0.8,
                "max_mm": 2.2,
            },
        ],
        "contact_residual_mean_mm": 1.15,
        "contact_residual_max_mm": 4.0,
        "foot_skate_mm_per_frame": 0.4,
        "per_frame": per_frame,
        "warnings": list(warnings),
    }
