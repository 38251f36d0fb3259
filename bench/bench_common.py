"""What the bench scripts share: the machine description in each report.

The benches are loaded as single files (``batch.py``'s bench loader, tests, ``python bench/x.py``), so
they take this module by path: ``runpy.run_path(str(Path(__file__).with_name("bench_common.py")))``.
"""

from __future__ import annotations

import os
import platform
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
