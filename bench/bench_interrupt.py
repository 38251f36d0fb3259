"""How fast Ctrl-C stops a transfer (issue #12): seconds from SIGINT to the process's exit, as JSON.

Runs ``batch.py transfer`` twice in a subprocess: Ctrl-C 3 s after the render stage's progress line, then
(with a target height never used before, so the target stage runs) 3 s after the Build target line.

    .venv/bin/python bench/bench_interrupt.py --source SRC.mp4 --target PERSON.mp4 [--height 240]
"""

import argparse
import json
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BATCH = ROOT / "doasido_addon" / "batch.py"


def trial(args, trigger, delay_s=3.0):
    """Start the command, wait for ``trigger`` in its stderr, wait ``delay_s``, send SIGINT; the figures."""
    proc = subprocess.Popen(
        [sys.executable, str(BATCH), *args], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True
    )
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True)
    reader.start()
    while not any(trigger in ln for ln in lines) and proc.poll() is None:
        time.sleep(0.05)
    time.sleep(delay_s)
    t0 = time.perf_counter()
    proc.send_signal(signal.SIGINT)
    rc = proc.wait()
    stop_s = time.perf_counter() - t0
    reader.join(5.0)
    return {
        "exit_status": rc,
        "stop_s": round(stop_s, 3),
        "last_line": lines[-1].strip() if lines else "",
        "traceback": any("Traceback" in ln for ln in lines),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", required=True)
    ap.add_argument("--target", required=True)
    ap.add_argument("--height", default="240", help="output height (default 240)")
    a = ap.parse_args(argv)
    out = Path(tempfile.mkdtemp(prefix="doasido-bench-interrupt-"))
    base = ["transfer", "--source", a.source, "--target", a.target, "--height", a.height, "--overwrite"]
    render = trial([*base, "--samples", "64", "--out", str(out / "r.mp4"), "--report", str(out / "r.json")],
                   "Render")  # fmt: skip
    height = f"{random.uniform(1.6, 1.9):.4f}"  # a target key never built before: the stage runs
    target = trial([*base, "--target-height", height, "--out", str(out / "t.mp4"), "--report",
                    str(out / "t.json")], "Build target")  # fmt: skip
    json.dump({"render_stage": render, "target_stage": target, "cores": __import__("os").cpu_count()},
              sys.stdout, indent=2)  # fmt: skip
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
