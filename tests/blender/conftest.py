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


@pytest.fixture()
def model(doasido):
    """The MakeHuman model the add-on uses."""
    from doasido.doasido_addon import body

    return body.get_model()
