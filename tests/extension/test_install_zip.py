"""The built extension zip (``make extension``): its listing, and installing it as a user would."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
HELPER = Path(__file__).with_name("install_zip_helper.py")
MARK = "DOASIDO_RESULT "


def _zip_path() -> Path:
    with (ROOT / "blender_manifest.toml").open("rb") as fh:
        manifest = tomllib.load(fh)
    return ROOT / "dist" / f"{manifest['id']}-{manifest['version']}-linux_x64.zip"


def _manifest_wheels() -> list[str]:
    with (ROOT / "blender_manifest.toml").open("rb") as fh:
        return [w.removeprefix("./") for w in tomllib.load(fh)["wheels"]]


@pytest.fixture(scope="module")
def zip_path() -> Path:
    path = _zip_path()
    if not path.exists():
        pytest.skip(f"{path.relative_to(ROOT)} is missing: run `make extension`")
    return path


@pytest.mark.extension
def test_zip_listing(zip_path: Path) -> None:
    with zipfile.ZipFile(zip_path) as zf:
        names = zf.namelist()
    for dev in ("tests/", ".venv/", "scripts/", "bench/", ".git/", ".ci/", "requirements/", "dist/", "out/"):
        assert not [n for n in names if n.startswith(dev)], f"{dev} is in the zip"
    assert not [n for n in names if "__pycache__/" in n or n.endswith(".pyc")]
    for top in ("Makefile", "pyproject.toml", "constraints.txt", ".gitignore", "BENCHMARKS.md"):
        assert top not in names
    for needed in ("blender_manifest.toml", "__init__.py", "data/makehuman_hm08.npz"):
        assert needed in names
    # Pose models (make models): the detector and full landmark model, with their licence and notice.
    for needed in (
        "data/models/pose_detection.onnx",
        "data/models/pose_landmark_full.onnx",
        "data/models/LICENSE-Apache-2.0.txt",
        "data/models/NOTICE",
        "data/models/manifest.json",
    ):
        assert needed in names, f"{needed} is not in the zip: run `make models`"
    wheels = _manifest_wheels()
    assert wheels, "the manifest bundles no wheels"
    assert sorted(n for n in names if n.startswith("wheels/")) == sorted(wheels)
    assert not [w for w in wheels if w.startswith("wheels/numpy-")], "numpy must not be bundled"


@pytest.mark.extension
@pytest.mark.slow
def test_install_zip_and_add_body(zip_path: Path, tmp_path: Path) -> None:
    if importlib.util.find_spec("bpy") is None:
        pytest.skip("bpy is not importable: run `make venv` and use .venv/bin/python")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "BLENDER_USER_RESOURCES")}
    proc = subprocess.run(
        [sys.executable, str(HELPER), str(zip_path)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    lines = [line for line in proc.stdout.splitlines() if line.startswith(MARK)]
    log = f"rc={proc.returncode}\n--- stdout\n{proc.stdout[-4000:]}\n--- stderr\n{proc.stderr[-4000:]}"
    assert proc.returncode == 0 and lines, log
    res = json.loads(lines[-1][len(MARK) :])
    assert "error" not in res, res["error"]

    assert res["install"] == ["FINISHED"], log
    assert res["enabled"], f"bl_ext.user_default.doasido not in sys.modules\n{log}"
    assert res["module_in_user_dir"], f"add-on loaded from {res['module_file']}, not the user folder"
    for name, info in res["wheels"].items():
        assert info["ok"], f"import {name} failed: {info.get('error')}"
        assert info["in_user_dir"], f"{name} imported from {info['file']}, not from the bundled wheel"
    assert res["report_figure_png"]["ok"], (
        f"the report's plot from the bundled matplotlib: {res['report_figure_png']}"
    )

    assert res["add_body"] == ["FINISHED"], f"doasido.add_body: {res['add_body']}\n{log}"
    assert res["meshes"], "add_body made no mesh object"
    assert 24 in res["armatures"].values(), f"no armature with 24 bones: {res['armatures']}"
