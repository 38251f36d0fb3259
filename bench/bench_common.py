"""What the bench scripts share: the machine description, the input and output checks, the standalone end.

The benches are loaded as single files (``batch.py``'s bench loader, tests, ``python bench/x.py``), so
they take this module by path: ``runpy.run_path(str(Path(__file__).with_name("bench_common.py")))``.
"""

from __future__ import annotations

import json
import os
import platform
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any


def cpu_name() -> str:
    """The CPU model from /proc/cpuinfo (``platform.processor()`` where that is unreadable)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def machine_info(**versions: Any) -> dict[str, Any]:
    """Cores, CPU, GPU (none), Python, then ``versions`` in the order given (package -> version)."""
    return {
        "cpu_cores": os.cpu_count(),
        "cpu": cpu_name(),
        "gpu": None,
        "python": platform.python_version(),
        **versions,
    }


def report_path(out: Any, overwrite: bool, errors: Any) -> Path:
    """``<out>/report.json``, checked before any work: ``out`` is a folder, no silent overwrite.

    Raises:
        errors.OutputError: ``out`` is a file, or the report exists without ``overwrite``.
    """
    out_dir = Path(out)
    path = out_dir / "report.json"
    if out_dir.exists() and not out_dir.is_dir():
        raise errors.OutputError(f"{out_dir} is a file: --out takes a folder")
    if path.exists() and not overwrite:
        raise errors.OutputError(f"{path} exists: pass --overwrite to replace it")
    return path


def bvh_path(motion: Any, errors: Any) -> Path:
    """``--motion`` as a path, checked: an existing .bvh file.

    Raises:
        errors.SolverInputError: no such file, or not a .bvh.
    """
    path = Path(motion)
    if not path.is_file():
        raise errors.SolverInputError(f"BVH file {path} does not exist")
    if path.suffix.lower() != ".bvh":
        raise errors.SolverInputError(f"{path}: the motion must be a .bvh file")
    return path


def print_report(compute: Callable[[], Any], errors: Any, prog: str) -> int:
    """A standalone bench's ending: ``compute()``'s JSON on stdout (exit code 0), or its error on stderr.

    Returns:
        0, or 2 after writing ``<prog>: error: <message>`` for an ``errors.DoAsIDoError``.
    """
    try:
        report = compute()
    except errors.DoAsIDoError as err:
        sys.stderr.write(f"{prog}: error: {err}\n")
        return 2
    sys.stdout.write(json.dumps(report, indent=2) + "\n")
    return 0
