"""OpenSim motion-capture files: .trc marker trajectories and .mot/.sto storage tables (force plates).

No bpy; numpy only. :func:`read_trc` reads marker trajectories in metres (the file's lab frame, OpenSim:
Y up); :func:`read_mot` reads a storage table (e.g. ground reaction forces) in the file's units. They
are the ground truth of the contact detector's benchmark (``bench-contacts``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..arrays import FloatArray
from ..errors import SolverInputError


class MarkerTrajectories(NamedTuple):
    """Marker trajectories read from a .trc file (:func:`read_trc`).

    Attributes:
        names: the M marker names, in file order.
        positions_m: (F, M, 3) float64, metres, the file's lab frame (OpenSim: Y up); NaN where missing.
        fps: the file's ``DataRate``, frames per second.
        times_s: (F,) float64 the file's Time column, seconds.
    """

    names: tuple[str, ...]
    positions_m: FloatArray
    fps: float
    times_s: FloatArray

    def marker_index(self, name: str) -> int:
        """Index of a marker by name (case-insensitive).

        Raises:
            SolverInputError: no such marker; the message lists the available names.
        """
        return _find_name(self.names, name, "marker")


class StorageTable(NamedTuple):
    """An OpenSim storage (.mot/.sto) table (:func:`read_mot`).

    Attributes:
        columns: the C column names (the first is usually ``time``).
        data: (N, C) float64 rows, in the file's units.
        header: the ``key=value`` lines of the header.
    """

    columns: tuple[str, ...]
    data: FloatArray
    header: dict[str, str]

    def column(self, name: str) -> FloatArray:
        """(N,) float64 values of one column (case-insensitive name).

        Raises:
            SolverInputError: no such column; the message lists the available names.
        """
        return np.asarray(self.data[:, _find_name(self.columns, name, "column")], dtype=np.float64)


def _find_name(names: tuple[str, ...], name: str, what: str) -> int:
    lower = [n.lower() for n in names]
    if name.lower() not in lower:
        raise SolverInputError(f"{what} '{name}' not found; available: {', '.join(names)}")
    return lower.index(name.lower())


def _read_text(path: str | Path, suffixes: tuple[str, ...]) -> tuple[Path, list[str]]:
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise SolverInputError(f"{p}: expected a {' or '.join(suffixes)} file")
    if not p.is_file():
        raise SolverInputError(f"{p} does not exist or is not a file")
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except OSError as err:
        raise SolverInputError(f"cannot read {p}: {err.strerror or err}") from None
    return p, text.splitlines()


def _float(text: str) -> float:
    s = text.strip()
    return float(s) if s else math.nan


def _numbers(fields: list[str], convert: Callable[[str], float], where: str) -> list[float]:
    """``convert`` applied to every field of one row; ``where`` names the row in the error."""
    try:
        return [convert(x) for x in fields]
    except ValueError:
        raise SolverInputError(f"{where} has a non-numeric value") from None


_TRC_UNITS = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}


def read_trc(path: str | Path) -> MarkerTrajectories:
    """Read an OpenSim / Motion Analysis .trc marker file.

    Layout (tab-separated): line 1 ``PathFileType``; line 2 the header keys (``DataRate``,
    ``NumFrames``, ``NumMarkers``, ``Units`` …) and line 3 their values; line 4 ``Frame#``, ``Time`` and
    the marker names (one per X/Y/Z triple); line 5 the ``X1 Y1 Z1 …`` labels; then one row per frame
    (blank lines skipped; an empty field is a missing marker, read as NaN).

    Args:
        path: the .trc file.

    Returns:
        MarkerTrajectories in metres (units mm, cm or m converted), the file's frame (OpenSim: Y up).

    Raises:
        SolverInputError: missing file, wrong extension, malformed header or rows, unknown units.
    """
    p, lines = _read_text(path, (".trc",))
    if len(lines) < 6 or not lines[0].startswith("PathFileType"):
        raise SolverInputError(f"{p}: not a .trc marker file (no 'PathFileType' header)")
    keys = [k.strip() for k in lines[1].split("\t")]
    values = [v.strip() for v in lines[2].split("\t")]
    head = dict(zip(keys, values, strict=False))
    try:
        fps = float(head["DataRate"])
        n_markers = int(head["NumMarkers"])
        units = head["Units"].lower()
    except (KeyError, ValueError):
        raise SolverInputError(f"{p}: header needs DataRate, NumMarkers and Units values on line 3") from None
    if units not in _TRC_UNITS:
        raise SolverInputError(f"{p}: units '{units}' not supported; use mm, cm or m")
    if not math.isfinite(fps) or fps <= 0:
        raise SolverInputError(f"{p}: DataRate must be positive, got {fps}")
    names = tuple(n.strip() for n in lines[3].split("\t")[2:] if n.strip())
    if len(names) != n_markers or n_markers == 0:
        raise SolverInputError(f"{p}: header says {n_markers} markers but line 4 names {len(names)}")
    width = 2 + 3 * n_markers
    rows: list[list[float]] = []
    for i, line in enumerate(lines[5:], start=6):
        if not line.strip():
            continue
        fields = line.split("\t")
        if len(fields) < 2:
            raise SolverInputError(f"{p}: line {i} has no Frame#/Time fields")
        fields = (fields + [""] * width)[:width]
        rows.append(_numbers(fields, _float, f"{p}: line {i}"))
    if not rows:
        raise SolverInputError(f"{p}: no frames")
    data = np.asarray(rows, dtype=np.float64)
    xyz = data[:, 2:].reshape(len(rows), n_markers, 3) * _TRC_UNITS[units]
    times = data[:, 1]
    if np.isnan(times).any():
        times = np.arange(len(rows)) / fps
    return MarkerTrajectories(names=names, positions_m=xyz, fps=fps, times_s=times)


def read_mot(path: str | Path) -> StorageTable:
    """Read an OpenSim storage file (.mot or .sto): header lines up to ``endheader``, then columns.

    The header's ``key=value`` lines (``nRows``, ``nColumns``, ``inDegrees`` …) are kept; the first
    non-empty line after ``endheader`` names the columns (tab- or space-separated), and every further
    non-empty line is one row of numbers.

    Args:
        path: the .mot/.sto file.

    Returns:
        StorageTable with the columns and the (N, C) data, in the file's units.

    Raises:
        SolverInputError: missing file, wrong extension, no ``endheader``, ragged or non-numeric rows.
    """
    p, lines = _read_text(path, (".mot", ".sto"))
    try:
        end = next(i for i, line in enumerate(lines) if line.strip().lower() == "endheader")
    except StopIteration:
        raise SolverInputError(f"{p}: no 'endheader' line: not an OpenSim storage file") from None
    header: dict[str, str] = {}
    for line in lines[:end]:
        if "=" in line:
            key, value = line.split("=", 1)
            header[key.strip()] = value.strip()
    body = [line for line in lines[end + 1 :] if line.strip()]
    if not body:
        raise SolverInputError(f"{p}: no column names after 'endheader'")
    columns = tuple(body[0].split())
    rows: list[list[float]] = []
    for i, line in enumerate(body[1:], start=2):
        fields = line.split()
        if len(fields) != len(columns):
            raise SolverInputError(
                f"{p}: data row {i - 1} has {len(fields)} values for {len(columns)} columns"
            )
        rows.append(_numbers(fields, float, f"{p}: data row {i - 1}"))
    if not rows:
        raise SolverInputError(f"{p}: no data rows")
    return StorageTable(columns=columns, data=np.asarray(rows, dtype=np.float64), header=header)
