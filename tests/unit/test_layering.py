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


def _climbs(root):
    """``path:line`` of every relative import under ``root`` that climbs above ``root`` itself."""
    bad = []
    for path in sorted(root.rglob("*.py")):
        depth = len(path.relative_to(root).parts)  # root/x.py: 1, root/body/x.py: 2
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.level > depth:
                bad.append(f"{path.relative_to(root).as_posix()}:{node.lineno}")
    return bad


def test_solvers_never_climb_above_solvers():
    """A relative import that leaves solvers/ would break importing it as a top-level package under pytest."""
    assert not _climbs(REPO_ROOT / "solvers")


def test_the_climb_check_on_a_synthetic_tree(tmp_path):
    """Level 2 inside a subpackage stays in the package; level 2 (or 3 in a subpackage) leaves it."""
    (tmp_path / "body").mkdir()
    (tmp_path / "body" / "ok.py").write_text("from ..errors import E\nfrom . import sibling\n")
    (tmp_path / "body" / "bad.py").write_text("import os\n\n\ndef f():\n    from ...elsewhere import x\n")
    (tmp_path / "top.py").write_text("from ..elsewhere import x\n")
    assert _climbs(tmp_path) == ["body/bad.py:5", "top.py:1"]
