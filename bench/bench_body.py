"""Benchmark of the foundation: body shape, FK + LBS, keyframe writing, import-to-registered.

Run from the repository root: ``.venv/bin/python bench/bench_body.py [--out bench-body.json]``
(``make bench``). Prints one JSON object with median and p90 milliseconds and the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import runpy
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def stats(times_s):
    """Median and p90 in milliseconds of a list of seconds."""
    t = np.asarray(times_s) * 1000.0
    return {
        "median_ms": round(float(np.median(t)), 3),
        "p90_ms": round(float(np.percentile(t, 90)), 3),
        "n": len(t),
    }


def repeat(fn, n, warmup=1):
    """Time ``fn()`` n times after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def load_package():
    """The checkout as package ``doasido``, through batch.py's loader (not registered)."""
    return runpy.run_path(str(ROOT / "doasido_addon" / "batch.py"))["load_checkout"]()


IMPORT_PROBE = """
import time, sys, json, runpy
t0 = time.perf_counter()
import bpy
load_checkout = runpy.run_path(sys.argv[1] + "/doasido_addon/batch.py")["load_checkout"]
t1 = time.perf_counter()
mod = load_checkout()
mod.register()
t2 = time.perf_counter()
print(json.dumps({"bpy_import_s": t1 - t0, "import_to_registered_s": t2 - t1}))
"""


def bench_import(n=5):
    """Fresh processes: seconds from importing the package to register() returning (bpy import apart)."""
    runs = []
    for _ in range(n):
        r = subprocess.run(
            [sys.executable, "-c", IMPORT_PROBE, str(ROOT)], capture_output=True, text=True, check=True
        )
        runs.append(json.loads(r.stdout.strip().splitlines()[-1]))
    return {
        "import_to_registered": stats([r["import_to_registered_s"] for r in runs]),
        "bpy_import": stats([r["bpy_import_s"] for r in runs]),
    }


def main():
    """Run every benchmark and print the JSON report."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = ap.parse_args()
    import bpy

    pkg = load_package()
    from doasido.doasido_addon.scene import body, bridge
    from doasido.solvers.body.assets import default_asset_path, load_assets
    from doasido.solvers.body.kinematics import (
        forward_kinematics,
        linear_blend_skinning,
        rotvec_to_quaternion,
    )
    from doasido.solvers.body.makehuman import MakeHumanBody
    from doasido.solvers.body.skeleton import JOINT_NAMES, PARENTS

    report = {}
    t0 = time.perf_counter()
    assets = load_assets(default_asset_path())
    report["asset_load_ms"] = round((time.perf_counter() - t0) * 1000.0, 1)
    model = MakeHumanBody(assets)
    rng = np.random.default_rng(0)
    shapes = rng.random((30, 6))
    it = iter(np.tile(shapes, (10, 1)))
    report["shape_evaluation"] = stats(repeat(lambda: model.rest(next(it)), 30))
    report["shape_evaluation"]["what"] = (
        "MakeHumanBody.rest: macro targets + joints + A->T re-pose (13,380 vertices)"
    )
    report["height_solve"] = stats(repeat(lambda: model.solve_height(1.8, shapes[0]), 10))
    rest = model.rest()
    for n in (1, 1000):
        pose = rng.normal(0.0, 0.5, (n, 24, 3))
        trans = rng.normal(0.0, 0.5, (n, 3))

        def fk_lbs(pose=pose, trans=trans):
            fk = forward_kinematics(PARENTS, rest.joints, pose, trans)
            return linear_blend_skinning(rest.vertices, model.weights, fk.skinning)

        reps = 50 if n == 1 else 5
        report[f"fk_lbs_{n}_frames"] = stats(repeat(fk_lbs, reps))
        report[f"fk_only_{n}_frames"] = stats(
            repeat(lambda p=pose, t=trans: forward_kinematics(PARENTS, rest.joints, p, t), reps)
        )

    pkg.register()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    objs = body.add_body(bpy.context, None)
    quats = rotvec_to_quaternion(rng.normal(0.0, 0.5, (1000, 24, 3)))
    trans = rng.normal(0.0, 0.5, (1000, 3))
    report["keyframes_1000_frames_24_bones"] = stats(
        repeat(lambda: bridge.write_motion(objs.armature, JOINT_NAMES, quats, trans), 5)
    )
    report["keyframes_1000_frames_24_bones"]["what"] = (
        "bridge.write_motion: 24x4 quaternion + 3 location F-curves"
    )
    report["add_body"] = stats(repeat(lambda: body.add_body(bpy.context, None), 5))
    report["slider_rebuild"] = stats(repeat(lambda: body.rebuild_body(objs.armature), 10))
    report.update(bench_import())
    report["machine"] = {
        "cpu_cores": os.cpu_count(),
        "cpu": platform.processor() or platform.machine(),
        "gpu": None,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": __import__("scipy").__version__,
        "bpy": bpy.app.version_string,
    }
    text = json.dumps(report, indent=2)
    sys.stdout.write(text + "\n")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
