"""solvers.pipeline.source_motion without bpy: the job's steps, known answer, cancel, shape from the track."""

import threading
from pathlib import Path

import numpy as np
import pytest

from solvers.body.kinematics import forward_kinematics
from solvers.body.landmarks import makehuman_correspondence
from solvers.body.skeleton import PARENTS
from solvers.io.video import K_from_focal
from solvers.pipeline import source_motion
from solvers.pipeline.source_motion import FootageRef, SourceMotion, SourceMotionJob
from solvers.source.motion_estimation import EstimateSettings, estimate_motion
from solvers.source.pose_video import PoseTimings, PoseTrack
from solvers.source.shape_estimation import estimate_shape
from tests.helpers.motions import FOCAL_PX, HEIGHT, WIDTH, synthetic_clip

N_FRAMES = 24


def _track(obs):
    """A PoseTrack carrying the synthetic observations (every frame detected)."""
    n = obs.keypoints.shape[0]
    z, no = np.zeros(n), np.zeros(n, bool)
    return PoseTrack(
        keypoints_2d=obs.keypoints, visibility=obs.visibility, presence=np.ones(n), world=obs.world,
        masks=np.zeros((n, 4, 4), np.uint8), roi=np.zeros((n, 5)), detected=~no, tracked=no,
        interpolated=no, lost=~obs.valid, fps=obs.fps, image_size=(WIDTH, HEIGHT), mask_scale=1.0,
        cache_key="synthetic", timings=PoseTimings(z, z, z, z.astype(int)),
    )  # fmt: skip


@pytest.fixture
def clip(makehuman, monkeypatch):
    _, _, k, obs, fk, _, _ = synthetic_clip(makehuman, n_frames=N_FRAMES)
    track = _track(obs)
    calls = []

    def fake_pose_track(frames_dir, n_frames, footage_hash, fps, pose_model, **kw):
        calls.append((frames_dir, n_frames, footage_hash, fps, pose_model, kw["pin"]))
        kw["progress"](1.0)
        return None if kw["cancelled"].is_set() else track

    monkeypatch.setattr(source_motion, "pose_track", fake_pose_track)
    focal_mm = FOCAL_PX / WIDTH * 36.0  # the 35 mm-equivalent focal length of the synthetic camera
    ref = FootageRef(Path("/frames"), N_FRAMES, WIDTH, HEIGHT, obs.fps, focal_mm, "abc")
    return ref, track, obs, fk, calls, k


def test_the_job_fits_the_tracked_motion_with_the_footage_camera(makehuman, clip):
    ref, track, obs, fk_true, calls, k = clip
    np.testing.assert_allclose(K_from_focal(WIDTH, HEIGHT, ref.focal_mm), k)
    job = SourceMotionJob(ref, makehuman, makehuman.shape_default, "lite", pin=(0, 10.0, 20.0))
    progress = list(job.steps())
    assert progress == [0.7, 1.0] and job.progress == 1.0 and job.stage == "fitting the motion"
    assert calls == [(Path("/frames"), N_FRAMES, "abc", obs.fps, "lite", (0, 10.0, 20.0))]
    assert isinstance(job.result, SourceMotion) and job.result.track is track and job.shape_estimate is None
    assert set(job.timings) == {"pose_s", "fit_s"}
    # The same numbers as eq. 1 and eq. 3 called directly on the track, and they recover the motion.
    rest = makehuman.rest(makehuman.shape_default)
    direct = estimate_motion(obs, makehuman_correspondence(makehuman, rest), rest, k, EstimateSettings())
    est = job.result.estimate
    np.testing.assert_array_equal(est.pose, direct.pose)
    np.testing.assert_array_equal(est.trans, direct.trans)
    fk = forward_kinematics(PARENTS, rest.joints, est.pose, est.trans)
    err = np.linalg.norm((fk.joints - fk.joints[:, :1]) - (fk_true.joints - fk_true.joints[:, :1]), axis=-1)
    assert np.median(err) < 0.03, np.median(err)  # root-aligned, metres


def test_a_cancelled_job_has_no_result(makehuman, clip):
    ref = clip[0]
    job = SourceMotionJob(ref, makehuman, makehuman.shape_default)
    job.cancelled.set()
    assert list(job.steps()) == [0.7] and job.result is None and job.timings == {}


def test_fit_shape_takes_the_shape_from_the_track(makehuman, clip):
    ref, track = clip[:2]
    start = np.full(6, 0.5)
    job = SourceMotionJob(ref, makehuman, start, fit_shape=True)
    thread = job.run_in_thread()
    thread.join(timeout=300)
    assert not thread.is_alive() and job.error is None and thread.name == "doasido-source-motion"
    want = estimate_shape(makehuman, track.world, track.visibility, ~track.lost, shape0=start)
    assert job.shape_estimate.height_m == want.height_m and job.shape_estimate.frames_used == N_FRAMES
    np.testing.assert_array_equal(job.shape, want.shape)
    assert not np.array_equal(job.shape, start)


def test_an_error_in_the_worker_thread_is_handed_over(makehuman, clip, monkeypatch):
    from solvers.errors import TrackingError

    def nobody(*args, **kwargs):
        raise TrackingError("no person found")

    monkeypatch.setattr(source_motion, "pose_track", nobody)
    job = SourceMotionJob(clip[0], makehuman, makehuman.shape_default)
    job.run_in_thread().join(timeout=60)
    assert isinstance(job.error, TrackingError) and job.result is None
    assert isinstance(job.cancelled, threading.Event)
