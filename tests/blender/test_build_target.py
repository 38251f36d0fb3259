"""Build Target in Blender: videos of a person in, a shaped, textured Target body out; bad input refused."""

from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
CLIP = (
    Path(__file__).resolve().parents[3] / "shared" / "data" / "video" / "pose2sim_single_person" / "cam01.mp4"
)


def _models_or_skip():
    from doasido.solvers.errors import ModelFileError
    from doasido.solvers.pose_models import model_path

    try:
        model_path("pose_landmark_full")
        model_path("pose_detection")
    except ModelFileError as err:
        pytest.skip(str(err))


@pytest.mark.slow
def test_build_target_from_real_footage(doasido, tmp_path):
    if not CLIP.is_file():
        pytest.skip(f"real footage not available ({CLIP}); it lives in ../shared/data")
    _models_or_skip()
    import cv2

    cap = cv2.VideoCapture(str(CLIP))
    frames = [cap.read()[1] for _ in range(30)]
    cap.release()
    short = tmp_path / "target first 30 é.avi"
    h, w = frames[0].shape[:2]
    out = cv2.VideoWriter(str(short), cv2.VideoWriter_fourcc(*"MJPG"), 60.0, (w, h))
    for f in frames:
        out.write(f)
    out.release()
    assert bpy.ops.doasido.build_target(filepath=str(short), height=1.75) == {"FINISHED"}
    arm = bpy.data.objects["Target"]
    assert abs(arm.doasido.standing_height - 1.75) < 0.005
    assert "silhouette IoU" in arm.doasido.status
    mat = arm.doasido.mesh.data.materials[0]
    img = next(n.image for n in mat.node_tree.nodes if n.type == "TEX_IMAGE")
    assert img.size[0] == 1024 and img.packed_file is not None  # packed: the .blend is not saved yet
    px = np.empty(4 * 1024 * 1024, np.float32)
    img.pixels.foreach_get(px)
    assert px.reshape(-1, 4)[:, :3].std() > 0.05  # a real texture, not a flat colour
    assert bpy.context.scene.doasido.retarget_target == arm
    # The shape sliders still edit it.
    arm.doasido.height = 0.2
    assert arm.doasido.standing_height < 1.7


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"height_m": 3.5}, "not a human standing height"),
        ({"calibration": "/nonexistent/Calib.qca.txt"}, "Calib.qca.txt does not exist"),
        ({"texture_size": 300}, "use 1024"),
    ],
)
def test_bad_settings_are_one_line_errors(doasido, tmp_path, kwargs, message):
    import cv2
    from doasido.doasido_addon.target import BuildTargetJob
    from doasido.solvers.errors import FootageError, SolverInputError

    clip = tmp_path / "grey.avi"
    out = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (64, 48))
    for i in range(4):
        out.write(np.full((48, 64, 3), 40 * i, np.uint8))
    out.release()
    with pytest.raises(SolverInputError, match=message):
        BuildTargetJob([clip], **kwargs)
    with pytest.raises(FootageError, match="video file not found"):
        BuildTargetJob([tmp_path / "missing.mp4"])


def test_no_person_is_a_one_line_error(doasido, tmp_path):
    _models_or_skip()
    import cv2

    rng = np.random.default_rng(0)
    clip = tmp_path / "empty room.avi"
    out = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (160, 120))
    base = cv2.GaussianBlur(rng.integers(0, 255, (120, 160, 3), dtype=np.uint8), (31, 31), 0)
    for _ in range(6):
        out.write(base)
    out.release()
    n_objects = len(bpy.data.objects)
    with pytest.raises(RuntimeError, match="no person found"):
        bpy.ops.doasido.build_target(filepath=str(clip))
    assert len(bpy.data.objects) == n_objects
