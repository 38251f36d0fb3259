"""Left/right labels chosen by agreement across calibrated views (regression for #5)."""

from __future__ import annotations

import numpy as np
import pytest

from solvers.errors import SolverInputError
from solvers.target import label_agreement as la
from solvers.target import multiview as mv
from solvers.target.data import TargetSettings, TargetView
from solvers.target.label_swaps import FIRST_LOWER_LANDMARK, MIRROR_LANDMARKS, LabelSwaps
from solvers.target.prepare import fix_label_swaps
from tests.helpers.rigs import camera_rig

LOWER = np.arange(33) >= FIRST_LOWER_LANDMARK

#: A BlazePose-like skeleton in body space (metres; x the person's left, y up, z forward).
BODY_M = np.array(
    [
        [0.0, 1.62, 0.10],  # nose
        [0.02, 1.66, 0.08],  # left eye inner, eye, outer
        [0.035, 1.66, 0.075],
        [0.05, 1.66, 0.07],
        [-0.02, 1.66, 0.08],  # right eye inner, eye, outer
        [-0.035, 1.66, 0.075],
        [-0.05, 1.66, 0.07],
        [0.08, 1.63, 0.0],  # ears
        [-0.08, 1.63, 0.0],
        [0.03, 1.57, 0.09],  # mouth
        [-0.03, 1.57, 0.09],
        [0.19, 1.45, 0.0],  # shoulders
        [-0.19, 1.45, 0.0],
        [0.24, 1.17, -0.02],  # elbows
        [-0.24, 1.17, -0.02],
        [0.27, 0.92, 0.04],  # wrists
        [-0.27, 0.92, 0.04],
        [0.28, 0.85, 0.05],  # pinky
        [-0.28, 0.85, 0.05],
        [0.27, 0.84, 0.08],  # index
        [-0.27, 0.84, 0.08],
        [0.25, 0.88, 0.08],  # thumb
        [-0.25, 0.88, 0.08],
        [0.10, 0.95, 0.0],  # hips
        [-0.10, 0.95, 0.0],
        [0.11, 0.52, 0.03],  # knees
        [-0.11, 0.52, 0.03],
        [0.11, 0.09, -0.01],  # ankles
        [-0.11, 0.09, -0.01],
        [0.11, 0.03, -0.06],  # heels
        [-0.11, 0.03, -0.06],
        [0.12, 0.02, 0.15],  # foot index
        [-0.12, 0.02, 0.15],
    ]
)

#: Body space (x left, y up, z forward) -> the rig's world (Z up).
R_WORLD_FROM_BODY = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def _motion(n_frames: int, seed: int = 0) -> np.ndarray:
    """(F, 33, 3) world mm: the skeleton turning round (1.5 turns over the frames), arms swinging, walking."""
    rng = np.random.default_rng(seed)
    out = np.zeros((n_frames, 33, 3))
    for f in range(n_frames):
        body = BODY_M.copy()
        swing = 0.15 * np.sin(2 * np.pi * f / 12)
        body[[13, 15, 17, 19, 21], 2] += swing * np.array([0.5, 1, 1, 1, 1])  # left arm forward
        body[[14, 16, 18, 20, 22], 2] -= swing * np.array([0.5, 1, 1, 1, 1])
        body[[25, 27, 29, 31], 2] -= swing * np.array([0.5, 1, 1, 1])  # legs the other way
        body[[26, 28, 30, 32], 2] += swing * np.array([0.5, 1, 1, 1])
        yaw = 3 * np.pi * f / n_frames
        c, s = np.cos(yaw), np.sin(yaw)
        r_yaw = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        step = np.array([200.0 * np.sin(2 * np.pi * f / n_frames), 100.0 * f / n_frames, 0.0])
        out[f] = 1000.0 * body @ (r_yaw @ R_WORLD_FROM_BODY).T + step
    return out + rng.normal(0.0, 2.0, out.shape)


def _observe(
    cams: tuple[mv.CameraCalibration, ...], joints_mm: np.ndarray, seed: int = 1
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per camera (F, 33, 2) distorted pixels with 1 px noise and (F, 33) visibility."""
    rng = np.random.default_rng(seed)
    kp = [mv.project_points(c, joints_mm) + rng.normal(0.0, 1.0, (*joints_mm.shape[:2], 2)) for c in cams]
    vis = [np.clip(rng.uniform(0.7, 1.0, joints_mm.shape[:2]), 0, 1) for _ in cams]
    return kp, vis


def _swap(
    kp: np.ndarray, vis: np.ndarray, upper: np.ndarray, lower: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """BlazePose's label swap in the given frames and halves (LabelSwaps.apply is its own inverse)."""
    return LabelSwaps(upper, lower, np.zeros(upper.size), 0.0).apply(kp, vis)


def _cells(n_frames: int, frames: list[int] | range) -> np.ndarray:
    out = np.zeros(n_frames, dtype=bool)
    out[list(frames)] = True
    return out


def _resolve(cams, kp, vis, valid=None, **kw) -> la.LabelAgreement:
    return la.resolve_label_agreement(cams, kp, vis, valid, mirror=MIRROR_LANDMARKS, lower=LOWER, **kw)


@pytest.mark.parametrize("n_views", [3, 4])
def test_agreement_finds_the_swapped_cells(n_views: int) -> None:
    n_f = 40
    cams = camera_rig(n_views, height_mm=1700.0)
    kp, vis = _observe(cams, _motion(n_f))
    truth_u = [np.zeros(n_f, dtype=bool) for _ in cams]
    truth_l = [np.zeros(n_f, dtype=bool) for _ in cams]
    truth_u[1] = _cells(n_f, range(10, 18))  # a block of consecutive frames, whole body
    truth_l[1] = _cells(n_f, range(10, 18))
    truth_l[2] = _cells(n_f, [5, 22, 23])  # legs only
    truth_u[0] = _cells(n_f, [30])  # upper body only
    truth_u[2] |= _cells(n_f, [33])
    truth_l[2] |= _cells(n_f, [33])
    obs = [_swap(k, v, u, lo) for k, v, u, lo in zip(kp, vis, truth_u, truth_l, strict=True)]
    res = _resolve(cams, [o[0] for o in obs], [o[1] for o in obs])
    for v in range(n_views):
        np.testing.assert_array_equal(res.upper[v], truth_u[v], err_msg=f"view {v} upper")
        np.testing.assert_array_equal(res.lower[v], truth_l[v], err_msg=f"view {v} lower")
        assert res.decided_upper[v][truth_u[v]].all() and res.decided_lower[v][truth_l[v]].all()
    assert np.all(res.n_views == n_views)
    assert res.n_swapped[1] == 8


def test_agreement_without_swaps_finds_none() -> None:
    cams = camera_rig(4, height_mm=1700.0)
    kp, vis = _observe(cams, _motion(30, seed=3), seed=4)
    res = _resolve(cams, kp, vis)
    assert res.n_swapped == (0, 0, 0, 0)
    # nearly every cell is decided: only a view seeing a half side-on has too small a margin
    assert np.mean(np.concatenate(res.decided_upper + res.decided_lower)) > 0.8
    assert np.all(np.isfinite(res.cost)) and np.all(res.continuity > 1.0)


def test_agreement_two_views() -> None:
    n_f = 30
    cams = camera_rig(4, height_mm=1700.0)[:2]
    kp, vis = _observe(cams, _motion(n_f, seed=5), seed=6)
    truth_u = [np.zeros(n_f, dtype=bool), _cells(n_f, range(8, 13))]
    truth_l = [_cells(n_f, [20]), _cells(n_f, range(8, 13))]  # view 0: legs only
    obs = [_swap(k, v, u, lo) for k, v, u, lo in zip(kp, vis, truth_u, truth_l, strict=True)]
    res = _resolve(cams, [o[0] for o in obs], [o[1] for o in obs])
    for v in range(2):
        # two views tell only that they disagree; the frames where they agree tell which one is swapped
        np.testing.assert_array_equal(res.upper[v], truth_u[v] & res.decided_upper[v])
        np.testing.assert_array_equal(res.lower[v], truth_l[v] & res.decided_lower[v])
    # a pair along the epipolar lines of two views triangulates alike either way: such cells stay undecided
    assert res.lower[0][20] and res.upper[1][8:13].all() and res.lower[1][8:13].sum() >= 4
    assert np.mean(np.concatenate(res.decided_upper + res.decided_lower)) > 0.7


def test_agreement_common_frames_and_lost_frames() -> None:
    """Views of different lengths use their common frames; a lost frame is never judged."""
    n_f = 30
    cams = camera_rig(3, height_mm=1700.0)
    kp, vis = _observe(cams, _motion(n_f, seed=7), seed=8)
    swap = _cells(n_f, [12, 26])
    kp[1], vis[1] = _swap(kp[1], vis[1], swap, swap)
    kp[2], vis[2] = kp[2][:25], vis[2][:25]  # shorter
    valid = [np.ones(n_f, dtype=bool), ~_cells(n_f, [5]), None]
    kp[1][5] = np.nan
    res = _resolve(cams, kp, vis, valid)
    assert [u.shape for u in res.upper] == [(30,), (30,), (25,)]
    assert res.n_views.shape == (25, 2)
    assert not res.decided_upper[1][5] and not res.decided_upper[0][25:].any()
    # only the common frames (view 2 ends at 25) are decided: frame 26's swap in view 1 is left alone
    assert res.upper[1][12] and res.lower[1][12]
    assert not res.upper[1][26] and not res.decided_upper[1][25:].any()
    assert res.n_swapped == (0, 1, 0)


def test_agreement_bad_input() -> None:
    cams = camera_rig(2, height_mm=1700.0)
    kp, vis = _observe(cams, _motion(4))
    with pytest.raises(SolverInputError, match="2 to"):
        _resolve(cams[:1], kp[:1], vis[:1])
    with pytest.raises(SolverInputError, match="involution"):
        la.resolve_label_agreement(cams, kp, vis, mirror=np.zeros(33, dtype=int), lower=LOWER)
    with pytest.raises(SolverInputError, match="view 1"):
        _resolve(cams, [kp[0], kp[1][:, :20]], vis)


def _target_views(
    cams: tuple[mv.CameraCalibration, ...], kp: list[np.ndarray], vis: list[np.ndarray]
) -> tuple[TargetView, ...]:
    """TargetViews as BuildTargetJob makes them: undistorted keypoints, T_cam_from_world in metres."""
    out = []
    for c, k, v in zip(cams, kp, vis, strict=True):
        t = np.eye(4)
        t[:3, :3], t[:3, 3] = c.R_cam_from_world, c.t_cam_from_world / 1000.0
        n = k.shape[0]
        out.append(
            TargetView(
                k_matrix=c.k_matrix,
                T_cam_from_world=t,
                keypoints=mv.undistort_pixels(c, k),
                visibility=v,
                masks=np.zeros((n, 4, 4), dtype=np.uint8),
                mask_scale=0.25,
                image_size=c.image_size,
                valid=np.ones(n, dtype=bool),
            )
        )
    return tuple(out)


def test_fix_label_swaps_uses_the_calibrated_views() -> None:
    """Regression for #5: one view's labels swapped in most frames, which one view alone cannot tell."""
    n_f = 30
    cams = camera_rig(4, height_mm=1700.0)
    truth_kp, vis = _observe(cams, _motion(n_f, seed=9), seed=10)
    swap = _cells(n_f, [*range(4, 20), *range(21, 26, 2)])
    legs = _cells(n_f, [25])
    kp = list(truth_kp)
    kp[1], vis[1] = _swap(kp[1], vis[1], swap, swap | legs)
    views = _target_views(cams, kp, vis)
    fixed, found = fix_label_swaps(views, TargetSettings())
    sw = found[1]
    assert isinstance(sw, LabelSwaps)
    np.testing.assert_array_equal(sw.upper, swap)
    np.testing.assert_array_equal(sw.lower, swap | legs)
    assert all(f is not None and f.n_swapped == 0 for i, f in enumerate(found) if i != 1)
    np.testing.assert_allclose(fixed[1].keypoints, mv.undistort_pixels(cams[1], truth_kp[1]), atol=1e-9)
    assert np.all(sw.jitter < 0.5)  # the relabelled offsets are continuous again
    # off, or views that do not film the same moments: the single-view resolver alone
    for st, sync in ((TargetSettings(swap_cross_view=False), None), (TargetSettings(), False)):
        _, single = fix_label_swaps(views, st, sync)
        assert single[1] is not None and not np.array_equal(single[1].upper, swap)
