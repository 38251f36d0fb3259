"""Cache keys that are the same on every machine, and that cover every file a result depends on.

No bpy. A key is the SHA-256 of a canonical byte encoding of its parts (:func:`stable_digest`), never of
``repr``: ``repr(-0.0)`` is ``'-0.0'`` and ``repr(0.0)`` is ``'0.0'``, so a height rounded to 0 on one run
and to a tiny negative number on the next gave two keys for one picture (issue #12). Here every float is
encoded by its exact bits after ``x + 0.0`` (which turns −0.0 into 0.0), NaNs all alike; arrays by dtype,
shape and little-endian bytes, likewise normalised. Quantise a measured float before it goes into a key
(:func:`quantised`) so that last-bit differences between machines do not change it either.

:func:`code_digest` hashes the source files a stage's result depends on: the given modules of this
package and, transitively, every module of the package they import (relative imports, function-level
ones included), so an edit in ``solvers/body/landmarks.py`` changes the key of every stage that uses it.
A solver subpackage counts as a whole (:data:`WHOLE_PACKAGES`): importing one module of ``solvers/body/``
brings every module of ``solvers/body/`` in, so a dependency the import scan cannot see (a name looked
up at run time, a module handed in as an argument) still changes the key.
:func:`file_digest` hashes data files (models, body assets) by content.
"""

from __future__ import annotations

import ast
import dataclasses
import enum
import hashlib
import math
import os
import struct
from collections.abc import Iterable, Mapping
from pathlib import Path, PurePath
from typing import Any

import numpy as np
import numpy.typing as npt

from ..errors import SolverInputError

#: The package root (the folder holding ``solvers/``, ``doasido_addon/``, ``__init__.py``).
PACKAGE_ROOT = Path(__file__).resolve().parents[2]
#: Folders (relative to the root) whose subpackages :func:`module_closure` takes whole: any module of
#: ``solvers/<pkg>/`` imported brings every ``.py`` under ``solvers/<pkg>/``.
WHOLE_PACKAGES = ("solvers",)


def _float_bytes(x: float) -> bytes:
    x = float(x) + 0.0  # -0.0 -> 0.0
    if math.isnan(x):
        return b"f:nan"
    return b"f:" + struct.pack("<d", x)


def _array_bytes(a: npt.NDArray[Any]) -> bytes:
    a = np.asarray(a)
    if a.dtype == object:
        raise SolverInputError("an object array cannot be part of a cache key: convert it to numbers")
    if a.dtype.kind == "f":
        a = a.astype(a.dtype.newbyteorder("<"), copy=True)
        a += 0.0  # -0.0 -> 0.0
        a[np.isnan(a)] = np.nan  # one NaN bit pattern
    elif a.dtype.kind == "c":
        return _array_bytes(a.real) + _array_bytes(a.imag)
    elif a.dtype.byteorder not in ("<", "=", "|"):
        a = a.astype(a.dtype.newbyteorder("<"))
    a = np.ascontiguousarray(a)
    head = f"a:{a.dtype.kind}{a.dtype.itemsize}:{','.join(str(int(n)) for n in a.shape)}:".encode()
    return head + a.tobytes()


def _encode(part: Any, out: list[bytes]) -> None:
    """Append the canonical bytes of ``part`` (type-tagged, length-prefixed) to ``out``."""
    if part is None:
        out.append(b"N")
    elif isinstance(part, bool | np.bool_):
        out.append(b"b1" if part else b"b0")
    elif isinstance(part, enum.Enum):
        _encode(part.value, out)
    elif isinstance(part, int | np.integer):
        out.append(b"i:" + str(int(part)).encode())
    elif isinstance(part, float | np.floating):
        out.append(_float_bytes(float(part)))
    elif isinstance(part, str):
        raw = part.encode("utf-8")
        out.append(b"s%d:" % len(raw) + raw)
    elif isinstance(part, bytes | bytearray | memoryview):
        raw = bytes(part)
        out.append(b"y%d:" % len(raw) + raw)
    elif isinstance(part, PurePath):
        _encode(os.fspath(part), out)
    elif isinstance(part, np.ndarray):
        out.append(_array_bytes(part))
    elif dataclasses.is_dataclass(part) and not isinstance(part, type):
        out.append(b"D" + type(part).__name__.encode() + b"{")
        for f in dataclasses.fields(part):
            _encode(f.name, out)
            _encode(getattr(part, f.name), out)
        out.append(b"}")
    elif isinstance(part, Mapping):
        items = sorted(part.items(), key=lambda kv: str(kv[0]))
        out.append(b"M%d{" % len(items))
        for k, v in items:
            _encode(k, out)
            _encode(v, out)
        out.append(b"}")
    elif isinstance(part, list | tuple):
        out.append(b"L%d[" % len(part))
        for p in part:
            _encode(p, out)
        out.append(b"]")
    else:
        raise SolverInputError(
            f"a {type(part).__name__} cannot be part of a cache key: pass numbers, strings, arrays, "
            "dataclasses or sequences of them"
        )


def stable_digest(*parts: Any) -> str:
    """SHA-256 (hex) of the canonical encoding of ``parts``; the same on every machine and run.

    Args:
        parts: None, bool, int, float, str, bytes, paths, enums, numpy arrays (any shape, numeric),
            dataclasses, and lists, tuples or mappings of these. Floats: exact bits, −0.0 equal to 0.0,
            all NaNs equal; quantise measured values first (:func:`quantised`).

    Raises:
        SolverInputError: a part of another type (no ``repr`` fallback: it is not canonical).
    """
    out: list[bytes] = [b"doasido-key-1"]
    for p in parts:
        _encode(p, out)
    h = hashlib.sha256()
    for chunk in out:
        h.update(struct.pack("<Q", len(chunk)))
        h.update(chunk)
    return h.hexdigest()


def quantised(values: npt.ArrayLike, step: float) -> npt.NDArray[np.int64]:
    """``values`` as integer multiples of ``step`` (same shape), so nearly equal inputs share a key.

    Args:
        values: any shape, float, in the unit of ``step``.
        step: the quantum, > 0 (e.g. 1e-4 m).
    """
    if not step > 0:
        raise SolverInputError(f"quantisation step must be > 0, got {step}")
    q = np.round(np.asarray(values, dtype=np.float64) / step)
    return np.where(np.isfinite(q), q, 0).astype(np.int64)


def fmt_float(x: float, digits: int = 6) -> str:
    """``x`` as a short text for file names and tags: ``digits`` significant digits, never ``-0``."""
    return f"{float(x) + 0.0:.{int(digits)}g}"  # + 0.0: -0.0 becomes 0.0


# ---------------------------------------------------------------------------------------- code files
def _module_file(root: Path, dotted: str) -> Path | None:
    """``root/a/b.py`` or ``root/a/b/__init__.py`` for ``a.b`` ("" = the root package), or None."""
    base = root.joinpath(*dotted.split(".")) if dotted else root
    if dotted and base.with_suffix(".py").is_file():
        return base.with_suffix(".py")
    if (base / "__init__.py").is_file():
        return base / "__init__.py"
    return None


def _package_of(root: Path, path: Path) -> str:
    rel = path.relative_to(root).with_suffix("")
    parts = list(rel.parts)
    if parts and parts[-1] == "__init__":
        parts.pop()
    else:
        parts = parts[:-1]
    return ".".join(parts)


def _imports_of(root: Path, path: Path) -> set[Path]:
    """Files of the package that ``path`` imports (relative imports, any depth, lazy ones too)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    pkg = _package_of(root, path)
    found: set[Path] = set()
    for node in ast.walk(tree):
        if not isinstance(node, ast.ImportFrom) or node.level == 0:
            continue
        parts = pkg.split(".") if pkg else []
        up = node.level - 1
        if up > len(parts):
            continue
        base_parts = parts[: len(parts) - up] if up else parts
        base = ".".join([*base_parts, *(node.module.split(".") if node.module else [])])
        target = _module_file(root, base)
        if target is not None:
            found.add(target)
        for alias in node.names:  # ``from . import body``: the names may be modules themselves
            sub = _module_file(root, f"{base}.{alias.name}" if base else alias.name)
            if sub is not None:
                found.add(sub)
    return found


def _subpackage_files(root: Path, path: Path, whole: tuple[str, ...]) -> list[Path]:
    """Every ``.py`` of the subpackage ``path`` lies in when that is ``<w>/<pkg>/`` for ``w`` in ``whole``."""
    parts = path.relative_to(root).parts
    for w in whole:
        top = PurePath(w).parts
        if len(parts) > len(top) + 1 and parts[: len(top)] == top:
            return sorted(q.resolve() for q in root.joinpath(*parts[: len(top) + 1]).rglob("*.py"))
    return []


def module_closure(
    entries: Iterable[str], *, root: Path | None = None, whole: Iterable[str] = WHOLE_PACKAGES
) -> tuple[str, ...]:
    """The package files that ``entries`` need: themselves and every module they import, transitively.

    Args:
        entries: files relative to the package root, e.g. ``"doasido_addon/scene/motion.py"``.
        root: the package root (default: this package's).
        whole: folders whose subpackages count as a whole (default :data:`WHOLE_PACKAGES`): a module
            of ``<folder>/<pkg>/`` reached brings every ``.py`` under ``<folder>/<pkg>/`` (and what
            those import).

    Returns:
        Sorted relative POSIX paths, the entries included. A package's ``__init__.py`` counts as a
        module only when it is imported as one (``from .solvers import x`` does) or belongs to a
        subpackage taken whole.

    Raises:
        SolverInputError: an entry does not exist.
    """
    root = (PACKAGE_ROOT if root is None else Path(root)).resolve()
    whole = tuple(whole)
    todo: list[Path] = []
    for e in entries:
        p = root / e
        if not p.is_file():
            raise SolverInputError(f"cache key: {e} is not a file of the package at {root}")
        todo.append(p.resolve())
    seen: set[Path] = set()
    while todo:
        p = todo.pop()
        if p in seen:
            continue
        seen.add(p)
        found = [q.resolve() for q in _imports_of(root, p)] + _subpackage_files(root, p, whole)
        todo.extend(q for q in found if q not in seen)
    return tuple(sorted(p.relative_to(root).as_posix() for p in seen))


_FILE_DIGESTS: dict[tuple[str, int, int], str] = {}


def file_digest(path: str | os.PathLike[str]) -> str:
    """SHA-256 (hex) of a file's bytes (memoised on path, size and mtime).

    Raises:
        SolverInputError: the file does not exist.
    """
    p = Path(path)
    try:
        st = p.stat()
    except OSError:
        raise SolverInputError(f"cache key: {p} does not exist") from None
    memo = (str(p.resolve()), st.st_size, st.st_mtime_ns)
    if memo not in _FILE_DIGESTS:
        h = hashlib.sha256()
        with open(p, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
        _FILE_DIGESTS[memo] = h.hexdigest()
    return _FILE_DIGESTS[memo]


def code_digest(*entries: str, shallow: Iterable[str] = (), root: Path | None = None) -> str:
    """Digest of the source of ``entries`` and everything they import, plus ``shallow`` files alone.

    Args:
        entries: module files relative to the package root, followed through their imports (a solver
            subpackage reached counts as a whole: :func:`module_closure`).
        shallow: files hashed by content only, their imports not followed (a driver module that
            lazily imports the whole pipeline, of which only its own code matters for the result).
        root: the package root (default: this package's).

    Returns:
        24 hex digits, covering each file's relative path and bytes.
    """
    root = PACKAGE_ROOT if root is None else Path(root)
    files = sorted(set(module_closure(entries, root=root)) | set(shallow))
    return stable_digest("code", [(f, file_digest(root / f)) for f in files])[:24]


def library_versions(*names: str) -> dict[str, str]:
    """``{name: version}`` of installed distributions (``"absent"`` if missing), for keys."""
    from importlib import metadata

    out: dict[str, str] = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "absent"
    return out


__all__ = [
    "PACKAGE_ROOT",
    "WHOLE_PACKAGES",
    "code_digest",
    "file_digest",
    "fmt_float",
    "library_versions",
    "module_closure",
    "quantised",
    "stable_digest",
]
