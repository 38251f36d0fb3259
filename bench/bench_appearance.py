"""How the character looks against the source actor and the target person, measured on frames (issue #15).

Independent of the transfer's own report: every clip is measured the same way, BlazePose 'full' (the
pose cache) on the source footage, on each target video and on the output frames, the person's own
pixels (its BlazePose mask, eroded) cut into torso (shoulders to hips) and legs (hips to ankles), median
CIELAB over the clip (``solvers.quality.appearance``). Reports the ``report.json`` ``appearance`` keys
(luminance ratio of the output to the source actor per region, a*b* distance to the target footage per
region, blown shares) and the three measurements, plus the goals of #15 (luminance within ±10 %, chroma
within ΔE 5, blown share at most twice the target footage's).

Run: ``PYTHONPATH=. .venv/bin/python bench/bench_appearance.py --source S.mp4 --target T.mp4 [--target …]
--frames-dir OUTPUT_PNGS [--out report.json]``. The source is measured over as many frames as the output
has (a transfer with ``--frames N`` renders the first N).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import cv2

from solvers.io.video import FootageImport
from solvers.pipeline.pose_pass import pose_track
from solvers.pipeline.target_build import footage_appearance
from solvers.quality.appearance import appearance_of_track, appearance_record, compare_appearance
from solvers.source.blazepose import BlazePose
from solvers.source.pose_video import PoseVideoJob


def _footage(path: Path) -> Any:
    job = FootageImport(path)
    for _ in job.steps():
        pass
    return job.result


def _clip(path: Path, limit: int | None = None) -> Any:
    """The person's appearance in a video (its first ``limit`` frames), from the caches where possible."""
    info = _footage(path)
    track = pose_track(info.frames_dir, info.n_frames, info.hash, info.fps, "full")
    if track is None:
        raise SystemExit(f"{path}: no pose track")
    if limit is not None and limit < track.n_frames:
        from dataclasses import replace

        lost = track.lost.copy()
        lost[limit:] = True
        track = replace(track, lost=lost)
    return footage_appearance([info], [track])


def _output(frames_dir: Path, fps: float, every: int) -> tuple[Any, int]:
    pngs = sorted(frames_dir.glob("*.png"))
    if not pngs:
        raise SystemExit(f"no PNG frames in {frames_dir}")

    def frames() -> Any:
        for p in pngs:
            img = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if img is None:
                raise SystemExit(f"unreadable frame {p}")
            yield img

    track = PoseVideoJob(frames(), BlazePose.from_models("full"), fps=fps, cache_key="bench-appearance").run()
    return appearance_of_track(frames(), track, every=every), len(pngs)


def main(argv: list[str] | None = None) -> int:
    """Measure and print the JSON report."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", type=Path, required=True)
    ap.add_argument("--target", type=Path, action="append", required=True)
    ap.add_argument("--frames-dir", type=Path, required=True, help="the transfer's output PNGs (--png-dir)")
    ap.add_argument("--every", type=int, default=1, help="measure every N-th output frame")
    ap.add_argument("--out", type=Path, default=None, help="also write the report here")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    src_info = _footage(args.source)
    output, n = _output(args.frames_dir, src_info.fps, args.every)
    source = _clip(args.source, limit=n)
    targets = [_clip(t) for t in args.target]
    target = targets[0]
    if len(targets) > 1:  # several views: pooled as the transfer pools them
        infos = [_footage(t) for t in args.target]
        tracks = [pose_track(i.frames_dir, i.n_frames, i.hash, i.fps, "full") for i in infos]
        target = footage_appearance(infos, tracks)
    full = compare_appearance(output, source, target).as_full_report()
    report = {
        "command": "bench-appearance",
        "source": str(args.source),
        "targets": [str(t) for t in args.target],
        "frames_dir": str(args.frames_dir),
        "output_frames": n,
        **{k: v for k, v in full.items() if k in ("delta_e_vs_target", "goals_met")},
        "appearance": {k: v for k, v in full.items() if k not in ("delta_e_vs_target", "goals_met")},
        "output": appearance_record(output),
        "source_actor": appearance_record(source),
        "target": appearance_record(target),
        "wall_s": round(time.perf_counter() - t0, 1),
        "machine": "2-core VM",
    }
    text = json.dumps(report, indent=1)
    if args.out is not None:
        args.out.write_text(text + "\n", encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
