"""Tier (b): the bpy module. The checkout is loaded once as package ``doasido`` and registered."""

import importlib.util
import runpy
import sys
from pathlib import Path

import numpy as np
import pytest

REPO_ROOT = ROOT = Path(__file__).resolve().parents[2]

bpy = pytest.importorskip("bpy")


#: batch.py's loader: imports the checkout under the fixed name ``doasido`` (relative imports work).
_load = runpy.run_path(str(REPO_ROOT / "doasido_addon" / "batch.py"))["load_checkout"]


@pytest.fixture(scope="session")
def doasido():
    """The registered add-on package (skips if the MakeHuman body data is not available)."""
    pkg = _load()
    from doasido.solvers.body.assets import default_asset_path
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
    from doasido.solvers.source.pose_models import model_path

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
    from doasido.doasido_addon.scene import body

    return body.get_model()


# ---------------------------------------------------------------------- session footage for the transfer
#: The session clips: (width, height), source and target frame counts.
CLIP_SIZE = (320, 240)
SOURCE_FRAMES, TARGET_FRAMES = 24, 12


def bench_module(name):
    """bench/<name>.py as a module (bench/ is not a package)."""
    key = f"doasido_test_{name}"
    if key not in sys.modules:
        spec = importlib.util.spec_from_file_location(key, ROOT / "bench" / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[key] = mod
        spec.loader.exec_module(mod)
    return sys.modules[key]


def _render_clip(out_dir, motion, n):
    """A body doing ``motion`` over a checker floor, seen from the front (35 mm): ``out_dir/clip.avi``."""
    from doasido.doasido_addon.scene import body
    from doasido.solvers.body.skeleton import JOINT_NAMES
    from doasido.solvers.io import video

    bm = bench_module("bench_motion")
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    scene = bpy.context.scene
    model = body.get_model()
    objs = body.add_body(bpy.context, model.shape_default.copy(), name="Actor")
    body.apply_motion(objs.armature, motion, frame_start=1)
    bm.dress(objs.mesh, model.weights, JOINT_NAMES)  # skin, shirt, shorts, shoes
    height = float(model.rest(None).standing_height)
    box = np.array([[x, y, z] for x in (-0.9, 0.9) for y in (-0.4, 0.4) for z in (0.0, height + 0.25)])
    t_world_from_cam = bm.place_camera(box, CLIP_SIZE, 35.0, np.array([0.0, 1.0, 0.0]), height_m=1.0)
    bm._floor(scene, box.mean(axis=0), 8.0)
    bm._camera(scene, t_world_from_cam, CLIP_SIZE, 35.0, video.blender_camera_settings)
    bm._lights(scene)
    out_dir.mkdir(parents=True, exist_ok=True)
    clip, _seconds, written = bm.render_clip(scene, out_dir, n, CLIP_SIZE, 4)
    assert written == n
    return clip


@pytest.fixture(scope="session")
def clips(doasido, pose_models, tmp_path_factory, _cache_root):
    """(source clip, target clip): the demo motion, and an A-pose turnaround; rendered once per session."""
    from doasido.solvers.body import poses

    root = tmp_path_factory.mktemp("transfer clips")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("XDG_CACHE_HOME", str(_cache_root))
        source = _render_clip(root / "source", poses.demo_motion(SOURCE_FRAMES, fps=30.0), SOURCE_FRAMES)
        pose, trans = bench_module("bench_target").turnaround_pose(TARGET_FRAMES)
        turn = poses.Motion(pose, trans, 30.0)
        target = _render_clip(root / "target", turn, TARGET_FRAMES)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return source, target
