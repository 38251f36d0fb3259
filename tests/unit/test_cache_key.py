"""Cache keys that are the same on every machine and cover every file a result depends on (issue #12)."""

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pytest

from solvers.errors import SolverInputError
from solvers.io.cache_key import (
    PACKAGE_ROOT,
    code_digest,
    fmt_float,
    module_closure,
    quantised,
    stable_digest,
)


def test_negative_zero_and_zero_give_one_key():
    """Regression for #12: ``repr(round(-1e-6, 4))`` is '-0.0', so the render key differed between runs."""
    assert repr(round(-1e-6, 4)) == "-0.0"  # what the old key hashed
    assert stable_digest(round(-1e-6, 4)) == stable_digest(0.0) == stable_digest(-0.0)
    assert stable_digest(np.float32(-0.0)) == stable_digest(np.float32(0.0))
    assert stable_digest(np.array([-0.0, 1.5])) == stable_digest(np.array([0.0, 1.5]))
    assert stable_digest([(-0.0, "a")]) == stable_digest([(0.0, "a")])
    assert stable_digest(float("nan")) == stable_digest(-float("nan"))
    assert stable_digest(np.array([np.nan])) == stable_digest(np.array([-np.nan]))


def test_keys_tell_different_inputs_apart():
    assert stable_digest(0.1) != stable_digest(float(np.nextafter(0.1, 1.0)))  # exact bits
    assert stable_digest(1) != stable_digest(1.0) != stable_digest("1") != stable_digest(True)
    assert stable_digest("ab", "c") != stable_digest("a", "bc")  # length-prefixed, no separator games
    assert stable_digest([1, 2]) != stable_digest([[1], 2])
    assert stable_digest(None) != stable_digest("None") != stable_digest(0)
    a = np.arange(6.0)
    assert stable_digest(a) != stable_digest(a.reshape(2, 3)) != stable_digest(a.astype(np.float32))
    assert stable_digest(a.astype(">f8")) == stable_digest(a)  # byte order does not matter, values do
    assert stable_digest({"b": 1, "a": 2}) == stable_digest({"a": 2, "b": 1})
    assert stable_digest(Path("/x/y")) == stable_digest("/x/y")


def test_dataclasses_are_keyed_by_their_fields():
    @dataclasses.dataclass(frozen=True)
    class Light:
        strength: float
        direction: np.ndarray

    one = Light(-0.0, np.array([0.0, -0.0, 1.0]))
    assert stable_digest(one) == stable_digest(Light(0.0, np.array([0.0, 0.0, 1.0])))
    assert stable_digest(one) != stable_digest(Light(0.5, np.array([0.0, 0.0, 1.0])))


def test_no_repr_fallback_for_unknown_objects():
    with pytest.raises(SolverInputError, match="cannot be part of a cache key"):
        stable_digest(object())
    with pytest.raises(SolverInputError, match="object array"):
        stable_digest(np.array([object()]))


def test_quantised_values_ignore_last_bit_noise_and_sign_of_zero():
    assert quantised(-1e-6, 1e-4) == quantised(0.0, 1e-4) == 0
    assert str(quantised(-1e-6, 1e-4)) == "0"  # not "-0"
    q = quantised([0.30000000000000004, 0.3], 1e-4)
    assert q[0] == q[1] == 3000 and q.dtype == np.int64
    assert quantised([np.nan, np.inf], 1.0).tolist() == [0, 0]
    with pytest.raises(SolverInputError, match="step"):
        quantised(1.0, 0.0)
    assert fmt_float(-0.0) == "0" and fmt_float(2.5) == "2.5"


def _write(root, rel, text):
    p = root / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)


def _write_package(root, modules):
    """A package at ``root``: its ``__init__.py``, ``glue/__init__.py`` and ``modules`` (path: text)."""
    for rel, text in {"__init__.py": "", "glue/__init__.py": "", **modules}.items():
        _write(root, rel, text)


def test_code_digest_follows_imports_lazy_and_nested(tmp_path):
    """A module imported inside a function two packages away still changes the key."""
    _write_package(
        tmp_path,
        {
            "glue/job.py": "from . import helper\n\ndef run():\n    from ..core.fit import fit\n",
            "glue/helper.py": "X = 1\n",
            "core/__init__.py": "",
            "core/fit.py": "from .landmarks import names\n",
            "core/landmarks.py": "names = ['a']\n",
            "core/unused.py": "Y = 2\n",
        },
    )
    closure = module_closure(["glue/job.py"], root=tmp_path)
    assert closure == (
        "core/fit.py",
        "core/landmarks.py",
        "glue/__init__.py",
        "glue/helper.py",
        "glue/job.py",
    )
    before = code_digest("glue/job.py", root=tmp_path)
    _write(tmp_path, "core/unused.py", "Y = 3\n")
    assert code_digest("glue/job.py", root=tmp_path) == before  # not a dependency
    _write(tmp_path, "core/landmarks.py", "names = ['b']\n")
    assert code_digest("glue/job.py", root=tmp_path) != before
    with pytest.raises(SolverInputError, match="not a file"):
        module_closure(["glue/missing.py"], root=tmp_path)


def test_the_estimate_code_covers_landmarks_kinematics_and_camera():
    """Regression for #12: the estimate's key listed three solver files and reused stale results."""
    closure = set(module_closure(["doasido_addon/scene/motion.py"]))
    needed = {
        "solvers/body/landmarks.py", "solvers/body/kinematics.py", "solvers/body/camera.py",
        "solvers/source/motion_estimation.py", "solvers/source/motion_fit.py",
        "solvers/source/shape_estimation.py", "solvers/source/pose_video.py", "solvers/source/tracking.py",
        "solvers/source/blazepose.py", "solvers/body/makehuman.py",
        "solvers/io/video.py",
    }  # fmt: skip
    assert needed <= closure, needed - closure
    target = set(module_closure(["doasido_addon/scene/target.py"]))
    assert {
        "solvers/target/shape.py",
        "solvers/target/texture.py",
        "solvers/body/raster.py",
        "solvers/target/multiview.py",
    } <= target


def test_a_change_in_a_deep_solver_changes_the_estimate_digest(tmp_path):
    root = tmp_path / "pkg"
    for rel in module_closure(["doasido_addon/scene/motion.py"]):
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(PACKAGE_ROOT / rel, root / rel)
    before = code_digest("doasido_addon/scene/motion.py", root=root)
    with open(root / "solvers" / "body" / "camera.py", "a") as fh:
        fh.write("\n# changed\n")
    assert code_digest("doasido_addon/scene/motion.py", root=root) != before


def test_a_solver_subpackage_counts_as_a_whole(tmp_path):
    """Issue #14: one module of ``solvers/<pkg>/`` imported brings every module of that subpackage in."""
    _write_package(
        tmp_path,
        {
            "glue/job.py": "def run():\n    from ..solvers.body.fit import fit\n",
            "solvers/__init__.py": "",
            "solvers/errors.py": "class E(Exception): ...\n",
            "solvers/body/__init__.py": "",
            "solvers/body/fit.py": "X = 1\n",
            "solvers/body/unimported.py": "from ..io.video import read\n",
            "solvers/body/deep/more.py": "Z = 1\n",
            "solvers/io/__init__.py": "",
            "solvers/io/video.py": "read = None\n",
            "solvers/io/unused.py": "W = 1\n",
            "solvers/plate/build.py": "V = 1\n",
        },
    )
    closure = module_closure(["glue/job.py"], root=tmp_path)
    assert closure == (
        "glue/job.py",
        "solvers/body/__init__.py",
        "solvers/body/deep/more.py",
        "solvers/body/fit.py",
        "solvers/body/unimported.py",
        "solvers/io/__init__.py",
        "solvers/io/unused.py",
        "solvers/io/video.py",
    )  # what the subpackages' modules import is followed too; plate/ and errors.py are not reached
    before = code_digest("glue/job.py", root=tmp_path)
    _write(tmp_path, "solvers/body/unimported.py", "from ..io.video import read\nY = 2\n")
    assert code_digest("glue/job.py", root=tmp_path) != before
    assert "solvers/body/unimported.py" not in module_closure(["glue/job.py"], root=tmp_path, whole=())
    assert set(module_closure(["doasido_addon/scene/motion.py"])) >= {
        p.relative_to(PACKAGE_ROOT).as_posix() for p in (PACKAGE_ROOT / "solvers" / "source").rglob("*.py")
    }
