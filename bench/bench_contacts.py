"""Foot-contact detection on real marker mocap, scored against force plates (``batch.py bench-contacts``).

Input: an OpenSim .trc marker file (lab frame, Y up) and its ground-reaction-force .mot file. The
heel and toe-tip markers of each foot (:data:`FOOT_MARKERS`) play the role of SMPL's ankle and toe
joints and go through the same detector, ``solvers.retarget.contacts.detect_point_contacts`` with
``FOOT_THRESHOLDS``; a foot is predicted in contact where either of its markers is. Ground truth: a
foot is in contact where its plate's vertical force (the ``<identifier>y`` column) is above
:data:`FORCE_THRESHOLD_N`, the force linearly interpolated at the TRC frame times. The plate of each
foot comes from the ``<mot stem>.xml`` ExternalLoads file beside the .mot when there is one (the force
applied to ``calcn_r`` / ``calcn_l``), else OpenSim's default names (``ground_force_v`` right,
``1_ground_force_v`` left).

Scores (``solvers.retarget.contacts.contact_scores``): frame-wise precision / recall / F1 at ±2 frames, per
foot
and pooled; also at ±0 frames, and the contact start / end timing errors (each true boundary inside the
clip against the nearest predicted boundary of the same kind and foot). The speeds are taken relative
to the ground's velocity, estimated from the feet (``estimate_ground_velocity``): on a treadmill the
planted feet move with the belt. The score with a fixed floor (velocity zero) is reported too.

Run: ``.venv/bin/python doasido_addon/batch.py bench-contacts --trc F.trc --grf F.mot --out DIR``, or
without bpy: ``PYTHONPATH=. .venv/bin/python bench/bench_contacts.py --trc F.trc --grf F.mot --out DIR``.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import os
import runpy
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np

#: bench/bench_common.py, taken by path (the benches load as single files).
_COMMON = runpy.run_path(str(Path(__file__).with_name("bench_common.py")))

#: Heel and toe-tip markers per foot (OpenSim gait2354 names).
FOOT_MARKERS = {"right": ("R.Heel", "R.Toe.Tip"), "left": ("L.Heel", "L.Toe.Tip")}
#: OpenSim's default force identifiers per foot, when no ExternalLoads .xml lies beside the .mot.
DEFAULT_FORCES = {"right": "ground_force_v", "left": "1_ground_force_v"}
FORCE_THRESHOLD_N = 20.0
TOLERANCE_FRAMES = 2
GOAL_F1 = 0.9
UP = "y"
REPEATS = 50


def _sub(pkg: Any, name: str) -> Any:
    """A submodule of the loaded package (batch.py), or of this checkout's ``solvers`` (standalone)."""
    return importlib.import_module(f"{pkg.__name__}.{name}" if pkg is not None else name)


def force_identifiers(grf: Path, columns: tuple[str, ...], errors: Any) -> tuple[dict[str, str], str]:
    """Force identifier per foot and where it came from (the ExternalLoads .xml or the defaults)."""
    xml = grf.with_suffix(".xml")
    found: dict[str, str] = {}
    source = "OpenSim default names"
    if xml.is_file():
        try:
            root = ET.parse(xml).getroot()
        except (ET.ParseError, OSError) as err:
            raise errors.SolverInputError(f"{xml}: unreadable ExternalLoads file ({err})") from None
        for force in root.iter("ExternalForce"):
            body = (force.findtext("applied_to_body") or "").strip().lower()
            ident = (force.findtext("force_identifier") or "").strip()
            side = {"calcn_r": "right", "calcn_l": "left"}.get(body)
            if side and ident:
                found[side] = ident
        source = str(xml)
    ids = {side: found.get(side, DEFAULT_FORCES[side]) for side in FOOT_MARKERS}
    lower = {c.lower() for c in columns}
    for side, ident in ids.items():
        if f"{ident}{UP}".lower() not in lower:
            raise errors.SolverInputError(
                f"{grf}: no vertical force column '{ident}{UP}' for the {side} foot; "
                f"available: {', '.join(columns)}"
            )
    return ids, source


def boundary_errors(pred: np.ndarray, true: np.ndarray, contacts: Any) -> dict[str, list[int]]:
    """Signed frame errors (predicted - true) of contact starts and ends inside the clip, one foot."""
    n = true.shape[0]
    t_iv, p_iv = contacts.mask_to_intervals(true), contacts.mask_to_intervals(pred)
    out: dict[str, list[int]] = {"start": [], "end": []}
    for key, pick, edge in (("start", 0, 0), ("end", 1, n - 1)):
        cand = np.array([iv[pick] for iv in p_iv if iv[pick] != edge])
        for iv in t_iv:
            if iv[pick] == edge or cand.size == 0:
                continue
            out[key].append(int(cand[np.argmin(np.abs(cand - iv[pick]))] - iv[pick]))
    return out


def _score_dict(s: Any) -> dict[str, Any]:
    return {
        "f1": round(s.f1, 4),
        "precision": round(s.precision, 4),
        "recall": round(s.recall, 4),
        "predicted_frames": s.predicted_frames,
        "true_frames": s.true_frames,
    }


def _machine() -> dict[str, Any]:
    return _COMMON["machine_info"](numpy=np.__version__)


def run(pkg: Any, args: argparse.Namespace) -> dict[str, Any]:
    """The ``bench-contacts`` command (see the module docstring); returns the report dict.

    Raises:
        DoAsIDoError subclasses: bad input or output path, before anything is written.
    """
    errors, contacts = _sub(pkg, "solvers.errors"), _sub(pkg, "solvers.retarget.contacts")
    opensim = _sub(pkg, "solvers.io.opensim")
    out_dir = Path(args.out)
    report_path = _COMMON["report_path"](out_dir, args.overwrite, errors)
    t0 = time.perf_counter()
    trc = opensim.read_trc(args.trc)
    grf = opensim.read_mot(args.grf)
    read_s = time.perf_counter() - t0
    ids, id_source = force_identifiers(Path(args.grf), grf.columns, errors)
    marker_idx = [trc.marker_index(m) for side in FOOT_MARKERS for m in FOOT_MARKERS[side]]
    t_grf = grf.column("time")
    keep = (trc.times_s >= t_grf[0] - 1e-9) & (trc.times_s <= t_grf[-1] + 1e-9)
    if keep.sum() < 2:
        raise errors.SolverInputError(
            f"{args.grf} covers {t_grf[0]:.3f}-{t_grf[-1]:.3f} s: fewer than 2 frames of {args.trc}"
        )
    times = trc.times_s[keep]
    points = trc.positions_m[keep][:, marker_idx]
    if not np.all(np.isfinite(points)):
        raise errors.SolverInputError(f"{args.trc}: the foot markers have gaps; fill them first")
    forces = {side: np.interp(times, t_grf, grf.column(f"{ids[side]}{UP}")) for side in FOOT_MARKERS}
    truth = np.stack([forces[side] > FORCE_THRESHOLD_N for side in FOOT_MARKERS], axis=1)
    thresholds = contacts.FOOT_THRESHOLDS

    def detect(ground_velocity: Any) -> Any:
        return contacts.detect_point_contacts(
            points, trc.fps, up=UP, thresholds=thresholds, ground_velocity=ground_velocity
        )

    ms = []
    for _ in range(REPEATS):
        t = time.perf_counter()
        found = detect("estimate")
        ms.append((time.perf_counter() - t) * 1000.0 / len(times))
    fixed = detect(None)

    def per_foot(mask: np.ndarray) -> np.ndarray:
        return np.stack([mask[:, 2 * i] | mask[:, 2 * i + 1] for i in range(len(FOOT_MARKERS))], axis=1)

    pred, pred_fixed = per_foot(found.mask), per_foot(fixed.mask)
    scores = contacts.contact_scores(pred, truth, TOLERANCE_FRAMES)
    exact = contacts.contact_scores(pred, truth, 0)
    scores_fixed = contacts.contact_scores(pred_fixed, truth, TOLERANCE_FRAMES)
    frame_ms = 1000.0 / trc.fps

    def seconds(mask: np.ndarray) -> list[list[float]]:
        return [
            [round(float(times[s]), 3), round(float(times[e]), 3)]
            for s, e in contacts.mask_to_intervals(mask)
        ]

    feet: dict[str, Any] = {}
    for i, side in enumerate(FOOT_MARKERS):
        err = boundary_errors(pred[:, i], truth[:, i], contacts)
        feet[side] = {
            **_score_dict(scores.per_column[i]),
            "f1_exact": round(exact.per_column[i].f1, 4),
            "predicted_s": seconds(pred[:, i]),
            "true_s": seconds(truth[:, i]),
            "start_error_frames": err["start"],
            "end_error_frames": err["end"],
            "markers": {
                m: [list(iv) for iv in found.intervals[2 * i + k]] for k, m in enumerate(FOOT_MARKERS[side])
            },
        }
    all_err = [abs(e) for f in feet.values() for e in f["start_error_frames"] + f["end_error_frames"]]
    report = {
        "command": "bench-contacts",
        "trc": str(Path(args.trc).resolve()),
        "grf": str(Path(args.grf).resolve()),
        "out_dir": str(out_dir.resolve()),
        "frames": len(times),
        "fps": trc.fps,
        "duration_s": round(float(times[-1] - times[0]), 4),
        "up": UP,
        "foot_markers": FOOT_MARKERS,
        "force_columns": {side: f"{ids[side]}{UP}" for side in FOOT_MARKERS},
        "force_columns_from": id_source,
        "force_threshold_n": FORCE_THRESHOLD_N,
        "tolerance_frames": TOLERANCE_FRAMES,
        "thresholds": dataclasses.asdict(thresholds),
        "floor_height_m": round(found.floor_height_m, 4),
        "standing_height_m": dict(
            zip(
                [m for side in FOOT_MARKERS for m in FOOT_MARKERS[side]],
                (round(float(x), 4) for x in found.standing_height_m),
                strict=True,
            )
        ),
        "ground_velocity_mps": [round(float(x), 4) for x in found.ground_velocity_mps],
        "f1": round(scores.f1, 4),
        "precision": round(scores.precision, 4),
        "recall": round(scores.recall, 4),
        "f1_exact": round(exact.f1, 4),
        "boundary_error_ms_mean_abs": round(float(np.mean(all_err)) * frame_ms, 1) if all_err else None,
        "boundary_error_ms_max_abs": round(float(np.max(all_err)) * frame_ms, 1) if all_err else None,
        "per_foot": feet,
        "fixed_floor": {
            "ground_velocity_mps": [0.0, 0.0, 0.0],
            "f1": round(scores_fixed.f1, 4),
            "precision": round(scores_fixed.precision, 4),
            "recall": round(scores_fixed.recall, 4),
        },
        "goal": {"f1": GOAL_F1, "met": bool(scores.f1 >= GOAL_F1)},
        "timings": {
            "read_s": round(read_s, 4),
            "detect_ms_per_frame_median": round(float(np.median(ms)), 5),
            "detect_ms_per_frame_p90": round(float(np.percentile(ms, 90)), 5),
            "repeats": REPEATS,
        },
        "machine": _machine(),
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    part = out_dir / ".report.part.json"
    try:
        part.write_text(json.dumps(report, indent=2) + "\n")
        os.replace(part, report_path)
    finally:
        if part.exists():
            part.unlink()
    return report


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The command's options (shared by batch.py and the standalone entry point)."""
    p.add_argument("--trc", required=True, type=Path, help="OpenSim .trc marker file (Y up)")
    p.add_argument("--grf", required=True, type=Path, help="ground reaction forces .mot (+ .xml beside it)")
    p.add_argument("--out", required=True, type=Path, help="output folder for report.json")
    p.add_argument("--overwrite", action="store_true", help="replace an existing report.json")


def main(argv: list[str] | None = None) -> int:
    """Standalone, bpy-free entry point (``PYTHONPATH=.``); same output and exit codes as batch.py."""
    ap = argparse.ArgumentParser(prog="bench_contacts.py", description=__doc__.splitlines()[0])
    add_arguments(ap)
    args = ap.parse_args(argv)
    return _COMMON["print_report"](lambda: run(None, args), _sub(None, "solvers.errors"), "doasido")


if __name__ == "__main__":
    sys.exit(main())
