"""Tier (b): the bpy module. The checkout is loaded once as package ``doasido`` and registered."""

import runpy
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]

bpy = pytest.importorskip("bpy")


#: batch.py's loader: imports the checkout under the fixed name ``doasido`` (relative imports work).
_load = runpy.run_path(str(REPO_ROOT / "doasido_addon" / "batch.py"))["load_checkout"]


@pytest.fixture(scope="session")
def doasido():
    """The registered add-on package (skips if the MakeHuman body data is not available)."""
    pkg = _load()
    from doasido.solvers.assets import default_asset_path
    from doasido.solvers.errors import ModelFileError

    try:
        default_asset_path()
    except ModelFileError as err:
        pytest.skip(str(err))
    pkg.register()
    yield pkg
    pkg.unregister()


@pytest.fixture(scope="session")
def _cache_root(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(autouse=True)
def private_cache(_cache_root, monkeypatch):
    """Footage and pose caches go to a temporary folder, not the user's (restored after each test)."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(_cache_root))


@pytest.fixture(autouse=True)
def factory_reset(doasido):
    """Each test starts from an empty factory scene (classes stay registered)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    yield


@pytest.fixture(scope="session")
def pose_models(doasido):
    """Skips the test when the BlazePose models are not installed ('make models')."""
    from doasido.solvers.errors import ModelFileError
    from doasido.solvers.pose_models import model_path

    try:
        model_path("pose_detection")
        model_path("pose_landmark_full")
    except ModelFileError as err:
        pytest.skip(str(err))


@pytest.fixture()
def empty_room_clip(tmp_path):
    """A 6-frame 160x120 MJPG clip of a blurred noise wall: no person in it."""
    import cv2
    import numpy as np

    rng = np.random.default_rng(0)
    clip = tmp_path / "empty room.avi"
    out = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (160, 120))
    base = cv2.GaussianBlur(rng.integers(0, 255, (120, 160, 3), dtype=np.uint8), (31, 31), 0)
    for _ in range(6):
        out.write(base)
    out.release()
    return clip


@pytest.fixture()
def model(doasido):
    """The MakeHuman model the add-on uses."""
    from doasido.doasido_addon import body

    return body.get_model()
