"""solvers.pipeline.target_build without bpy: bad settings refused; the input checks run before the fit."""

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from solvers.errors import FootageError, SolverInputError, TrackingError
from solvers.io.video import frame_name
from solvers.pipeline import target_build
from solvers.pipeline.target_build import BuildTargetJob
from solvers.source.pose_video import PoseTimings, PoseTrack
from tests.helpers.clips import write_grey_clip


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"height_m": 3.5}, "not a human standing height"),
        ({"calibration": "/nonexistent/Calib.qca.txt"}, "Calib.qca.txt does not exist"),
        ({"texture_size": 300}, "use 1024"),
    ],
)
def test_bad_settings_are_one_line_errors(tmp_path, kwargs, message):
    clip = write_grey_clip(tmp_path / "grey.avi")
    with pytest.raises(SolverInputError, match=message):
        BuildTargetJob([clip], model=None, **kwargs)
    with pytest.raises(FootageError, match="video file not found"):
        BuildTargetJob([tmp_path / "missing.mp4"], model=None)


# --------------------------------------------------------------------------------------------------
# Bad input (issue #5 §5): checked after tracking, before anything is fitted, baked or built.

W, H, FPS = 240, 320, 30.0  # synthetic views: image pixels, frames per second
SHIRTS = {"A": ((0, 0, 200), (160, 40, 20)), "B": ((40, 180, 40), (120, 120, 120))}  # BGR shirt, trousers


def _synthetic_view(folder, n, height_px, people="A" * 60):
    """Frames on disk and a PoseTrack of an upright person ``height_px`` tall; people[f] names who is seen."""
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
    infos, tracks = [], {}
    for name, n, height, people in views:
        folder = tmp_path / name
        tracks[str(folder)] = _synthetic_view(folder, n, height, people)
        (tmp_path / f"{name}.mp4").write_bytes(b"not decoded")
        infos.append(SimpleNamespace(path=tmp_path / f"{name}.mp4", frames_dir=folder, n_frames=n, fps=FPS,
                                     hash=name, width=W, height=H))  # fmt: skip
    monkeypatch.setattr(target_build, "pose_track", lambda frames_dir, *a, **k: tracks[str(frames_dir)])
    job = target_build.BuildTargetJob(
        [i.path for i in infos], model=None, calibration=calibration
    )  # fit, bake replaced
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


def test_another_person_and_a_tiny_view_are_left_out_before_the_fit(tmp_path, monkeypatch):
    calib = tmp_path / "Calib.qca.txt"
    calib.write_text("<qca/>")
    cam = dict(image_size=(W, H), R_cam_from_world=np.eye(3), distortion=None, t_cam_from_world=np.zeros(3))
    cams = [SimpleNamespace(name=f"cam{i}", k_matrix=np.eye(3) * (i + 1), **cam) for i in range(2)]
    monkeypatch.setattr(target_build, "parse_qca", lambda path: cams)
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


def test_bad_input_fails_before_the_fit(tmp_path, monkeypatch):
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
