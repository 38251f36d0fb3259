"""Install the extension zip into a fresh Blender user folder and use it, as a user would.

Run by test_install_zip.py in its own process: ``python install_zip_helper.py ZIP``.
Prints one line ``DOASIDO_RESULT {json}`` with what it found; the test asserts on it. Exits 0 even
when a check fails (the JSON says which), and non-zero only when the helper itself breaks.

The bpy module here runs inside the dev venv, which also has scipy, cv2, onnxruntime... installed.
Blender's own Python has none of them, so to prove the *bundled* wheels work, their top-level names
are hidden from the venv's site-packages: they can only come from the wheels that Blender extracts
into ``<user>/extensions/.local/lib/python3.11/site-packages``.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import json
import os
import shutil
import site
import sys
import tempfile
import time
import traceback
from pathlib import Path
from types import ModuleType

#: Import name -> the wheel that provides it (bundled in the zip, not in Blender's Python).
BUNDLED = {
    "cv2": "opencv-contrib-python-headless",
    "onnxruntime": "onnxruntime",
    "scipy": "scipy",
    "trimesh": "trimesh",
    "google": "protobuf",
    "flatbuffers": "flatbuffers",
    "packaging": "packaging",
    "matplotlib": "matplotlib",
    "contourpy": "contourpy",
    "cycler": "cycler",
    "fontTools": "fonttools",
    "kiwisolver": "kiwisolver",
    "PIL": "pillow",
    "pyparsing": "pyparsing",
    "dateutil": "python-dateutil",
    "tzdata": "tzdata",
}
MODULE = "bl_ext.user_default.doasido"
MARK = "DOASIDO_RESULT "


class HideVenvCopies(importlib.abc.MetaPathFinder):
    """Find the bundled packages everywhere on sys.path except in the venv's site-packages."""

    def __init__(self, names: set[str], hidden: set[str]):
        self.names = names
        self.hidden = hidden

    def find_spec(
        self, fullname: str, path: object = None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        if path is not None or fullname not in self.names:
            return None  # submodules follow their parent's __path__
        search = [p for p in sys.path if os.path.realpath(p or ".") not in self.hidden]
        spec = importlib.machinery.PathFinder.find_spec(fullname, search)
        if spec is None:
            raise ModuleNotFoundError(f"No module named {fullname!r} outside the venv", name=fullname)
        return spec


def inside(path: str | None, folder: Path) -> bool:
    return path is not None and Path(path).resolve().is_relative_to(folder.resolve())


def run(zip_path: Path, user_dir: Path) -> dict[str, object]:
    res: dict[str, object] = {"user_dir": str(user_dir)}
    os.environ["BLENDER_USER_RESOURCES"] = str(user_dir)  # before bpy is imported
    hidden = {os.path.realpath(p) for p in site.getsitepackages()}
    sys.meta_path.insert(0, HideVenvCopies(set(BUNDLED), hidden))
    already = sorted(n for n in BUNDLED if n in sys.modules)
    if already:
        res["preimported"] = already

    t0 = time.monotonic()
    import bpy

    res["bpy_version"] = bpy.app.version_string
    res["import_bpy_s"] = round(time.monotonic() - t0, 2)

    t0 = time.monotonic()
    ret = bpy.ops.extensions.package_install_files(
        filepath=str(zip_path), repo="user_default", enable_on_install=True
    )
    res["install"] = sorted(ret)
    res["install_s"] = round(time.monotonic() - t0, 2)

    mod = sys.modules.get(MODULE)
    res["enabled"] = mod is not None
    res["module_file"] = getattr(mod, "__file__", None)
    res["module_in_user_dir"] = inside(res["module_file"], user_dir)  # type: ignore[arg-type]

    wheels: dict[str, object] = {}
    for name in BUNDLED:
        try:
            m = importlib.import_module("google.protobuf" if name == "google" else name)
            f = getattr(m, "__file__", None)
            wheels[name] = {"ok": True, "file": f, "in_user_dir": inside(f, user_dir)}
        except Exception as ex:
            wheels[name] = {"ok": False, "error": f"{type(ex).__name__}: {ex}"}
    res["wheels"] = wheels
    # The report's plots (#16) from the bundled matplotlib, through the installed extension's own module.
    try:
        page = importlib.import_module(f"{MODULE}.solvers.pipeline.report_page")
        png = page.figure_png(page.fig_timings({"timings_s": {"render": 2.0, "total": 2.0}}))
        res["report_figure_png"] = {"ok": png[:8] == b"\x89PNG\r\n\x1a\n", "bytes": len(png)}
    except Exception as ex:
        res["report_figure_png"] = {"ok": False, "error": f"{type(ex).__name__}: {ex}"}

    # An empty scene (not read_factory_settings: that would reset the preferences, add-ons too).
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    try:
        ret = bpy.ops.doasido.add_body()
        res["add_body"] = sorted(ret)
    except Exception as ex:
        res["add_body"] = f"{type(ex).__name__}: {ex}"
    objects = list(bpy.data.objects)
    res["meshes"] = [o.name for o in objects if o.type == "MESH"]
    res["armatures"] = {o.name: len(o.data.bones) for o in objects if o.type == "ARMATURE"}
    return res


def main(argv: list[str]) -> int:
    zip_path = Path(argv[0]).resolve()
    keep = "--keep" in argv[1:]
    user_dir = Path(tempfile.mkdtemp(prefix="doasido-user-"))
    t0 = time.monotonic()
    try:
        res = run(zip_path, user_dir)
    except Exception:
        res = {"error": traceback.format_exc()}
    finally:
        if not keep:
            shutil.rmtree(user_dir, ignore_errors=True)
    res["total_s"] = round(time.monotonic() - t0, 2)
    sys.stdout.flush()
    print(MARK + json.dumps(res), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
