"""solvers/ stays free of Blender modules (the same rule ruff's TID251 enforces in `make test`)."""

import ast
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]

BANNED = {"bpy", "mathutils", "bmesh", "gpu"}


def test_solvers_never_import_blender_modules():
    offenders = []
    for path in sorted((REPO_ROOT / "solvers").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            offenders += [f"{path.name}:{node.lineno} {n}" for n in names if n.split(".")[0] in BANNED]
    assert not offenders, offenders


def test_solvers_use_only_internal_relative_imports():
    """`from .. import` would break importing solvers as a top-level package under pytest."""
    bad = []
    for path in sorted((REPO_ROOT / "solvers").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.level > 1:
                bad.append(f"{path.name}:{node.lineno}")
    assert not bad, bad
