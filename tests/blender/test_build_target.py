"""Build Target in Blender: videos of a person in, a shaped, textured Target body out; bad input refused."""

from pathlib import Path

import numpy as np
import pytest

from tests.helpers.clips import write_first_frames

bpy = pytest.importorskip("bpy")
CLIP = (
    Path(__file__).resolve().parents[3] / "shared" / "data" / "video" / "pose2sim_single_person" / "cam01.mp4"
)


@pytest.mark.slow
def test_build_target_from_real_footage(doasido, pose_models, tmp_path):
    if not CLIP.is_file():
        pytest.skip(f"real footage not available ({CLIP}); it lives in ../shared/data")
    short = write_first_frames(CLIP, tmp_path / "target first 30 é.avi", 30)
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


def test_no_person_is_a_one_line_error(doasido, pose_models, empty_room_clip):
    clip = empty_room_clip

    def counts():
        return [len(c) for c in (bpy.data.objects, bpy.data.meshes, bpy.data.images, bpy.data.materials)]

    before = counts()
    with pytest.raises(RuntimeError, match=r"no person found in empty room\.avi: film the") as err:
        bpy.ops.doasido.build_target(filepath=str(clip))
    assert "pin" not in str(err.value)  # Build Target has no pin: the tracker's advice is not passed on
    assert counts() == before


def _fake_build_job(warnings, unseen=0.55):
    """A BuildTargetJob stand-in whose steps produce a small finished build."""
    from types import SimpleNamespace

    from doasido.solvers.pipeline import target_build

    class FakeJob:
        def __init__(self, videos, **kwargs):
            self.videos = videos
            self.cancelled, self.stage = __import__("threading").Event(), "starting"

        def steps(self):
            views = [SimpleNamespace(frames=[0, 1, 2], silhouette_iou=0.9, keypoint_rms_px=2.0)]
            fit = SimpleNamespace(shape=np.full(6, 0.5), height_m=1.7, silhouette_iou=0.9,
                                  keypoint_rms_px=2.0, views=views, offsets=None, timings_s={},
                                  height_source="given", warnings=())  # fmt: skip
            tex = SimpleNamespace(image=np.full((64, 64, 3), 128, np.uint8), unseen_fraction=unseen)
            build = target_build.TargetBuild(fit, tex, None, [object()], [], list(warnings), {"fit_s": 1.0})
            self.result = build
            yield 1.0

    return FakeJob


def test_operator_reports_the_unseen_area_and_the_warnings(doasido, tmp_path, monkeypatch):
    from doasido.operators import build_target
    from doasido.solvers.pipeline import target_build

    warnings = ["cam01.mp4: frames 81–121 (2.67–4.03 s) show a different person; not used", "55% unseen"]
    monkeypatch.setattr(target_build, "BuildTargetJob", _fake_build_job(warnings))
    cls = build_target.DOASIDO_OT_build_target
    names = ("execute", "_job", "_finish", "_videos")
    op = type("FakeOp", (), {n: getattr(cls, n) for n in names})()
    op.filepath, op.files, op.directory, op.height, op.calibration = str(tmp_path / "a.mp4"), [], "", 0.0, ""
    op.texture_size, op.face_model, op.face_enhance, op.offsets, op.reports = "1024", "", False, False, []
    op.report = lambda kind, msg: op.reports.append((next(iter(kind)), msg))
    assert op.execute(bpy.context) == {"FINISHED"}
    assert op.reports[0][0] == "INFO" and "(45% seen)" in op.reports[0][1]
    assert op.reports[1:] == [("WARNING", w) for w in warnings]


def test_cli_prints_the_warnings_and_the_unseen_fraction(doasido, tmp_path, monkeypatch, capfd):
    import runpy

    from doasido.solvers.pipeline import target_build

    monkeypatch.setattr(target_build, "BuildTargetJob", _fake_build_job(["55% of the body was never seen"]))
    batch = runpy.run_path(str(Path(doasido.__file__).parent / "doasido_addon" / "batch.py"))
    out = tmp_path / "t.blend"
    argv = ["batch.py", "--", "build-target", "--video", str(tmp_path / "a.mp4"), "--out", str(out)]
    assert batch["main"](argv) == 0
    cap = capfd.readouterr()
    report = __import__("json").loads(cap.out[cap.out.index("{") :])
    assert report["texture_unseen_fraction"] == 0.55
    assert report["warnings"] == ["55% of the body was never seen"]
    assert "doasido: warning: 55% of the body was never seen" in cap.err
    assert out.is_file() and (tmp_path / "t_texture.png").is_file()


def test_cli_no_person_is_one_line_and_writes_nothing(doasido, tmp_path, monkeypatch, capfd, empty_room_clip):
    """The batch command's side (the real tracker finding nobody: test_no_person_is_a_one_line_error)."""
    import runpy

    from doasido.solvers.errors import TrackingError
    from doasido.solvers.pipeline import target_build

    def nobody(*args, **kwargs):
        raise TrackingError("no person found in any of 6 frames; ... or pin the person with a point or box")

    monkeypatch.setattr(target_build, "pose_track", nobody)

    clip = empty_room_clip
    batch = runpy.run_path(str(Path(doasido.__file__).parent / "doasido_addon" / "batch.py"))
    blend = tmp_path / "out" / "target.blend"
    blend.parent.mkdir()
    capfd.readouterr()
    assert batch["main"](["batch.py", "--", "build-target", "--video", str(clip), "--out", str(blend)]) == 2
    err = [ln for ln in capfd.readouterr().err.splitlines() if ln.startswith("doasido:")]
    assert len(err) == 1 and err[0].startswith("doasido: error: no person found in empty room.avi"), err
    assert list(blend.parent.iterdir()) == []  # neither the .blend nor the texture PNG
