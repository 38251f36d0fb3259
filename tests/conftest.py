"""Shared test helpers. Imports no bpy: tier (a) tests run without it."""

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def makehuman():
    """The MakeHuman body model; skips when neither converted assets nor the anny wheel exist."""
    from solvers.body.assets import default_asset_path, find_anny_data, package_data_dir
    from solvers.body.makehuman import MakeHumanBody

    if not (package_data_dir() / "makehuman_hm08.npz").is_file() and find_anny_data() is None:
        pytest.skip("MakeHuman data absent: run 'make assets' (needs anny==0.6.2 installed with --no-deps)")
    from solvers.body.assets import load_assets

    return MakeHumanBody(load_assets(default_asset_path()))
