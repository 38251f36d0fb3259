"""The batch entry point (doasido_addon/batch.py) run as pipelines run it: a subprocess."""

import os
import subprocess
import sys
from pathlib import Path

#: doasido_addon/batch.py of this checkout.
BATCH = Path(__file__).resolve().parents[2] / "doasido_addon" / "batch.py"


def batch_env(cache=None):
    """This process's environment without PYTHONPATH; ``XDG_CACHE_HOME`` set to ``cache`` when given."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    if cache is not None:
        env["XDG_CACHE_HOME"] = str(cache)
    return env


def run_batch(*args, cwd=None, cache=None, timeout=600):
    """``python batch.py ARGS...`` to completion: the CompletedProcess, stdout and stderr as text."""
    return subprocess.run(
        [sys.executable, str(BATCH), *map(str, args)], capture_output=True, text=True, timeout=timeout,
        cwd=cwd, env=batch_env(cache),
    )  # fmt: skip


def one_error_line(result):
    """The one non-blank stderr line of a failed batch command, checked to be ``doasido: error: ...``."""
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("doasido: error: "), result.stderr
    return lines[0]
