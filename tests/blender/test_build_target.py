"""Build Target in Blender: videos of a person in, a shaped, textured Target body out; bad input refused."""

from pathlib import Path

import numpy as np
import pytest

from tests.helpers.clips import write_first_frames, write_grey_clip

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


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"height_m": 3.5}, "not a human standing height"),
        ({"calibration": "/nonexistent/Calib.qca.txt"}, "Calib.qca.txt does not exist"),
        ({"texture_size": 300}, "use 1024"),
    ],
)
def test_bad_settings_are_one_line_errors(doasido, tmp_path, kwargs, message):
    from doasido.doasido_addon.scene.target import BuildTargetJob
    from doasido.solvers.errors import FootageError, SolverInputError

    clip = write_grey_clip(tmp_path / "grey.avi")
    with pytest.raises(SolverInputError, match=message):
        BuildTargetJob([clip], **kwargs)
    with pytest.raises(FootageError, match="video file not found"):
        BuildTargetJob([tmp_path / "missing.mp4"])


def test_no_person_is_a_one_line_error(doasido, pose_models, empty_room_clip):
    clip = empty_room_clip

    def counts():
        return [len(c) for c in (bpy.data.objects, bpy.data.meshes, bpy.data.images, bpy.data.materials)]

    before = counts()
    with pytest.raises(RuntimeError, match=r"no person found in empty room\.avi: film the") as err:
        bpy.ops.doasido.build_target(filepath=str(clip))
    assert "pin" not in str(err.value)  # Build Target has no pin: the tracker's advice is not passed on
    assert counts() == before


# --------------------------------------------------------------------------------------------------
# Bad input (issue #5 §5): checked after tracking, before anything is fitted, baked or built.

W, H, FPS = 240, 320, 30.0  # synthetic views: image pixels, frames per second
SHIRTS = {"A": ((0, 0, 200), (160, 40, 20)), "B": ((40, 180, 40), (120, 120, 120))}  # BGR shirt, trousers


def _synthetic_view(folder, n, height_px, people="A" * 60):
    """Frames on disk and a PoseTrack of an upright person ``height_px`` tall; people[f] names who is seen."""
    import cv2
    from doasido.solvers.io.video import frame_name
    from doasido.solvers.source.pose_video import PoseTimings, PoseTrack

    folder.mkdir(parents=True)
    rng = np.random.default_rng(len(str(folder)))
    ys = {0: 0.0, 11: 0.17, 23: 0.52, 25: 0.74, 27: 0.95, 31: 1.0}
    kp = np.zeros((33, 2))
    for i in range(33):
        left = i if i % 2 else max(i - 1, 0)
        half = (0.12 if 11 <= left <= 22 else 0.07) * height_px if i else 0.0
        kp[i] = (W / 2 + (half if i % 2 else -half), 10 + ys.get(left, 0.3 if i > 10 else 0.03) * height_px)
    scale = 0.5
    masks = np.zeros((n, round(H * scale), round(W * scale)), np.uint8)
    x0, x1 = int(kp[12, 0]), int(kp[11, 0])
    y_sh, y_hip, y_ank = int(kp[11, 1]), int(kp[23, 1]), int(kp[27, 1])
    for f in range(n):
        img = rng.integers(90, 140, (H, W, 3)).astype(np.uint8)
        shirt, trousers = SHIRTS[people[f]]
        img[y_sh:y_hip, x0:x1] = shirt
        img[y_hip:y_ank, x0:x1] = trousers
        cv2.imwrite(str(folder / frame_name(f + 1)), img)
        masks[f, int(10 * scale) : int(y_ank * scale), int(x0 * scale) : int(x1 * scale)] = 255
    z, no = np.zeros(n), np.zeros(n, bool)
    return PoseTrack(
        keypoints_2d=np.repeat(kp[None], n, 0), visibility=np.full((n, 33), 0.9), presence=np.ones(n),
        world=np.zeros((n, 33, 3)), masks=masks, roi=np.zeros((n, 5)), detected=~no, tracked=no,
        interpolated=no, lost=no, fps=FPS, image_size=(W, H), mask_scale=scale, cache_key="synthetic",
        timings=PoseTimings(z, z, z, z.astype(int)),
    )  # fmt: skip


def _synthetic_job(tmp_path, monkeypatch, views, calibration=None):
    """A BuildTargetJob over synthetic views whose fit and bake only record what reaches them."""
    from types import SimpleNamespace

    from doasido.doasido_addon.scene import target

    infos, tracks = [], {}
    for name, n, height, people in views:
        folder = tmp_path / name
        tracks[str(folder)] = _synthetic_view(folder, n, height, people)
        (tmp_path / f"{name}.mp4").write_bytes(b"not decoded")
        infos.append(SimpleNamespace(path=tmp_path / f"{name}.mp4", frames_dir=folder, n_frames=n, fps=FPS,
                                     hash=name, width=W, height=H))  # fmt: skip
    monkeypatch.setattr(target, "pose_track", lambda frames_dir, *a, **k: tracks[str(frames_dir)])
    job = target.BuildTargetJob([i.path for i in infos], calibration=calibration)
    job._decode = lambda share: infos
    seen = {}

    def fit(infos_, tracks_):
        seen["fit"] = (infos_, tracks_, job._cameras(infos_))
        views_fit = [SimpleNamespace(frames=np.flatnonzero(~t.lost)) for t in tracks_]
        return SimpleNamespace(views=views_fit, warnings=()), None

    def bake(infos_, tracks_, fit_, views_):
        seen["bake"] = (infos_, tracks_)
        return SimpleNamespace(unseen_fraction=0.1), None, ["a bake warning"]

    job._fit, job._bake = fit, bake
    return job, infos, seen


def test_another_person_and_a_tiny_view_are_left_out_before_the_fit(doasido, tmp_path, monkeypatch):
    from types import SimpleNamespace

    from doasido.solvers.target import multiview

    calib = tmp_path / "Calib.qca.txt"
    calib.write_text("<qca/>")
    cam = dict(image_size=(W, H), R_cam_from_world=np.eye(3), distortion=None, t_cam_from_world=np.zeros(3))
    cams = [SimpleNamespace(name=f"cam{i}", k_matrix=np.eye(3) * (i + 1), **cam) for i in range(2)]
    monkeypatch.setattr(multiview, "parse_qca", lambda path: cams)
    views = [("tiny", 60, 60.0, "A" * 60), ("cam02", 60, 250.0, "A" * 40 + "B" * 20)]
    job, infos, seen = _synthetic_job(tmp_path, monkeypatch, views, calib)
    for _ in job.steps():
        pass
    build = job.result
    fit_infos, fit_tracks, fit_cams = seen["fit"]
    assert fit_infos == [infos[1]] and seen["bake"][0] == [infos[1]] and build.footage == [infos[1]]
    assert fit_cams[0][1] is cams[1]  # the calibration's second camera for the second video
    (track,) = fit_tracks
    assert track.lost[40:].all() and not track.lost[:40].any() and not track.masks[40:].any()
    assert seen["bake"][1][0] is track
    assert build.warnings == [
        "tiny.mp4: not used: the person is only 60 px tall (need at least 100 px, 200+ for a sharp texture): "
        "film closer or at a higher resolution",
        "cam02.mp4: frames 41–60 (1.33–2.00 s) show a different person; not used",
        "a bake warning",
    ]
    assert [v.used for v in build.checks.views] == [False, True] and build.unseen_fraction == 0.1
    assert "check_s" in build.timings


def test_bad_input_fails_before_the_fit(doasido, tmp_path, monkeypatch):
    from doasido.solvers.errors import TrackingError

    views = [("a", 30, 60.0, "A" * 30), ("b", 30, 70.0, "A" * 30)]
    job, _, seen = _synthetic_job(tmp_path, monkeypatch, views)
    with pytest.raises(TrackingError, match=r"^no usable video: a\.mp4: the person is only 60 px .*; b\.mp4"):
        for _ in job.steps():
            pass
    assert seen == {} and job.result is None
    job, _, seen = _synthetic_job(tmp_path / "2", monkeypatch, [("c", 60, 250.0, "A" * 30 + "B" * 30)])
    with pytest.raises(TrackingError, match=r"c\.mp4: 2 different people are tracked and none dominates"):
        for _ in job.steps():
            pass
    assert seen == {}


def _fake_build_job(warnings, unseen=0.55):
    """A BuildTargetJob stand-in whose steps produce a small finished build."""
    from types import SimpleNamespace

    from doasido.doasido_addon.scene import target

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
            self.result = target.TargetBuild(fit, tex, None, [object()], [], list(warnings), {"fit_s": 1.0})
            yield 1.0

    return FakeJob


def test_operator_reports_the_unseen_area_and_the_warnings(doasido, tmp_path, monkeypatch):
    from doasido.doasido_addon.scene import target
    from doasido.operators import build_target

    warnings = ["cam01.mp4: frames 81–121 (2.67–4.03 s) show a different person; not used", "55% unseen"]
    monkeypatch.setattr(target, "BuildTargetJob", _fake_build_job(warnings))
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

    from doasido.doasido_addon.scene import target

    monkeypatch.setattr(target, "BuildTargetJob", _fake_build_job(["55% of the body was never seen"]))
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

    from doasido.doasido_addon.scene import target
    from doasido.solvers.errors import TrackingError

    def nobody(*args, **kwargs):
        raise TrackingError("no person found in any of 6 frames; ... or pin the person with a point or box")

    monkeypatch.setattr(target, "pose_track", nobody)

    clip = empty_room_clip
    batch = runpy.run_path(str(Path(doasido.__file__).parent / "doasido_addon" / "batch.py"))
    blend = tmp_path / "out" / "target.blend"
    blend.parent.mkdir()
    capfd.readouterr()
    assert batch["main"](["batch.py", "--", "build-target", "--video", str(clip), "--out", str(blend)]) == 2
    err = [ln for ln in capfd.readouterr().err.splitlines() if ln.startswith("doasido:")]
    assert len(err) == 1 and err[0].startswith("doasido: error: no person found in empty room.avi"), err
    assert list(blend.parent.iterdir()) == []  # neither the .blend nor the texture PNG
