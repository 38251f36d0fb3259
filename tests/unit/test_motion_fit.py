"""Eq. 1 window fit: Jacobian vs finite differences, sparsity, and a known-answer recovery."""

from dataclasses import replace

import numpy as np
import pytest

from solvers.body.camera import R_CAM_FROM_BODY, intrinsics, project
from solvers.body.kinematic_jacobian import AttachedPoints, attached_positions
from solvers.body.kinematics import forward_kinematics
from solvers.body.skeleton import JOINT_NAMES, PARENTS
from solvers.errors import SolverInputError
from solvers.optim.linalg import block_groups, solve_frames, solve_schur
from solvers.source.motion_fit import (
    fit_frames,
    fit_window,
    initial_translation,
    local_pattern,
    moving_pairs,
    normal_equations,
    normal_matrix,
    robust_cost,
)
from solvers.source.motion_problem import (
    D,
    FitWeights,
    G,
    WindowProblem,
    jacobian,
    jacobian_sparsity,
    pack,
    residuals,
)

BONES = np.array([[PARENTS[j], j] for j in range(1, 24)])


def _rest():
    """A plausible T-pose skeleton (metres): SMPL-like proportions, built from the parent table."""
    rng = np.random.default_rng(100)
    rest = np.zeros((24, 3))
    for j in range(1, 24):
        name = JOINT_NAMES[j]
        side = 1.0 if name.startswith("left") else -1.0 if name.startswith("right") else 0.0
        if "hip" in name:
            d = (0.09 * side, -0.08, 0.0)
        elif any(k in name for k in ("knee", "ankle")):
            d = (0.0, -0.4, 0.0)
        elif "foot" in name:
            d = (0.0, -0.05, 0.12)
        elif any(k in name for k in ("collar",)):
            d = (0.07 * side, 0.12, 0.0)
        elif any(k in name for k in ("shoulder", "elbow", "wrist", "hand")):
            d = (0.25 * side if "hand" not in name else 0.09 * side, 0.0, 0.0)
        else:  # spine, neck, head
            d = (0.0, 0.13, 0.0)
        rest[j] = rest[PARENTS[j]] + np.asarray(d) + rng.normal(0, 0.003, 3)
    return rest


def _scene(n_frames=12, seed=0, noise_px=0.0):
    rng = np.random.default_rng(seed)
    rest = _rest()
    t = np.linspace(0, 1, n_frames)[:, None]
    amp = rng.normal(0.0, 0.35, (1, 24, 3))
    phase = rng.uniform(0, 2 * np.pi, (1, 24, 3))
    pose = amp * np.sin(0.5 * np.pi * t[..., None] + phase)  # a quarter period over the window
    pose[:, 0] = [0.1, 0.4, 0.05] + 0.2 * t  # root orientation, turning slowly
    trans = np.concatenate([0.3 * t, 0.05 * np.sin(4 * t), -4.0 + 0.5 * t], axis=1)  # ~4 m in front
    pts = AttachedPoints.joint_centres(np.arange(24), JOINT_NAMES)
    fk = forward_kinematics(PARENTS, rest, pose, trans)
    cam = attached_positions(fk, pts) @ R_CAM_FROM_BODY.T
    k = intrinsics(1280, 720, 1000.0)
    kp = project(k, cam) + rng.normal(0, noise_px, (n_frames, 24, 2))
    dirs = cam[:, BONES[:, 1]] - cam[:, BONES[:, 0]]
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    vis = np.ones((n_frames, 24))
    vis[n_frames // 2, 5] = 0.0  # one unseen keypoint
    problem = WindowProblem(
        rest_joints=rest,
        points=pts,
        k_matrix=k,
        keypoints=kp,
        keypoint_weights=vis,
        bones=BONES,
        directions=dirs,
        direction_weights=np.ones((n_frames, 23)),
        prior_pose=np.zeros((n_frames, 24, 3)),
        weights=FitWeights(smoothness=0.01, pose_prior=1e-4),
    )
    return problem, pose, trans, cam


def test_jacobian_matches_finite_differences_and_sparsity():
    problem, pose, trans, _ = _scene(n_frames=4, seed=1)
    rng = np.random.default_rng(2)
    x = pack(pose + rng.normal(0, 0.1, pose.shape), trans + rng.normal(0, 0.05, trans.shape))
    jac = jacobian(x, problem).toarray()
    assert jac.shape == (residuals(x, problem).size, x.size)
    h = 1e-6
    num = np.empty_like(jac)
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        num[:, i] = (residuals(x + e, problem) - residuals(x - e, problem)) / (2 * h)
    np.testing.assert_allclose(jac, num, atol=1e-5 * max(1.0, np.abs(num).max()))
    pattern = jacobian_sparsity(problem).toarray() != 0
    assert not np.any((np.abs(num) > 1e-9) & ~pattern), "a nonzero derivative falls outside jac_sparsity"


def test_linear_translation_init_is_exact_for_the_true_pose():
    problem, pose, trans, _ = _scene(n_frames=5, seed=3)
    np.testing.assert_allclose(initial_translation(problem, pose), trans, atol=1e-9)


@pytest.mark.parametrize("solver", ["scipy", "lm"])
@pytest.mark.parametrize("noise_px", [0.0, 1.0])
def test_window_fit_recovers_the_motion(noise_px, solver):
    problem, pose, _trans, cam = _scene(n_frames=12, seed=4, noise_px=noise_px)
    if noise_px == 0.0:  # exact data: without the smoothness prior the truth is the unique optimum
        problem = replace(problem, weights=FitWeights(smoothness=0.0, pose_prior=1e-6))
    pose0 = np.zeros_like(pose)
    pose0[:, 0] = pose[:, 0] + 0.2  # a rough facing direction, as a detector would give
    result = fit_window(problem, pose0, initial_translation(problem, pose0), solver=solver)
    fk = forward_kinematics(PARENTS, problem.rest_joints, result.pose, result.trans)
    got = attached_positions(fk, problem.points) @ R_CAM_FROM_BODY.T
    err_mm = np.linalg.norm(got - cam, axis=-1) * 1000
    root_rel = np.linalg.norm((got - got[:, :1]) - (cam - cam[:, :1]), axis=-1) * 1000
    if noise_px == 0.0:
        assert err_mm.max() < 1.0 and result.reprojection_rms_px < 0.01
    else:
        assert np.median(root_rel) < 10.0 and result.reprojection_rms_px < 1.5
    assert result.status.value in {"CONVERGED", "MAX_ITERATIONS"}


@pytest.mark.parametrize("n_frames", [1, 2, 5])
def test_normal_equations_match_the_sparse_jacobian(n_frames):
    """JᵀJ and Jᵀr from the dense per-frame blocks equal those of the FD-checked sparse J."""
    problem, pose, trans, _ = _scene(n_frames=n_frames, seed=1)
    rng = np.random.default_rng(5)
    problem = replace(problem, robust=rng.uniform(0.1, 1.0, problem.keypoint_weights.shape))
    x = pack(pose + rng.normal(0, 0.1, pose.shape), trans + rng.normal(0, 0.05, trans.shape))
    jac = jacobian(x, problem).toarray()
    r = residuals(x, problem)
    eq = normal_equations(x, problem)
    jtj = jac.T @ jac
    np.testing.assert_allclose(normal_matrix(eq), jtj, rtol=0, atol=1e-10 * np.abs(jtj).max())
    np.testing.assert_allclose(eq.gradient, jac.T @ r, rtol=0, atol=1e-10 * np.abs(jac.T @ r).max())
    assert eq.cost == pytest.approx(0.5 * r @ r, rel=1e-12)
    assert robust_cost(x, problem, None) == pytest.approx(0.5 * r @ r, rel=1e-12)


@pytest.mark.parametrize("n_frames", [1, 2, 6])
def test_schur_solve_matches_dense(n_frames):
    problem, pose, trans, _ = _scene(n_frames=n_frames, seed=2)
    eq = normal_equations(pack(pose, trans), problem)
    damp = 1e-2 * np.eye(eq.diag.shape[1])
    h = normal_matrix(eq._replace(diag=eq.diag + damp))
    rhs = np.random.default_rng(0).normal(size=h.shape[0])
    got = solve_schur(eq.diag + damp, eq.off1, eq.off2, rhs, G)
    np.testing.assert_allclose(got, np.linalg.solve(h, rhs), atol=1e-9 * np.abs(got).max())


@pytest.mark.parametrize("n_frames", [1, 2, 6])
def test_local_groups_hold_every_nonzero_and_solve_as_dense(n_frames):
    """Regression for #17: H's local nonzeros lie in local_pattern, so the grouped solves are exact."""
    problem, pose, trans, _ = _scene(n_frames=n_frames, seed=2)
    rng = np.random.default_rng(7)
    x = pack(pose + rng.normal(0, 0.1, pose.shape), trans)
    eq = normal_equations(x, problem)
    pattern = local_pattern(problem)
    assert not np.any(np.any(eq.diag[:, G:, G:] != 0.0, axis=0) & ~pattern)
    groups = block_groups(pattern)
    sizes = sorted(s for idx in groups for s in [idx.shape[1]] * idx.shape[0])
    # joint centres: a leaf's rotation (feet, hands, head) moves no point; hip, knee, ankle per leg; the
    # upper body (spine, neck, collars, arms) coupled through the spine
    assert sizes == [1] * 15 + [9, 9, 36]
    damp = 1e-2 * np.eye(D)
    h = normal_matrix(eq._replace(diag=eq.diag + damp))
    rhs = rng.normal(size=h.shape[0])
    got = solve_schur(eq.diag + damp, eq.off1, eq.off2, rhs, G, groups)
    np.testing.assert_allclose(got, np.linalg.solve(h, rhs), atol=1e-9 * np.abs(got).max())
    per_frame = np.linalg.solve(eq.diag + damp, rhs.reshape(n_frames, D)[..., None])[..., 0]
    got = solve_frames(eq.diag + damp, rhs.reshape(n_frames, D), G, groups)
    np.testing.assert_allclose(got, per_frame, atol=1e-9 * np.abs(per_frame).max())


def test_moving_pairs_skip_a_point_at_its_own_joint_centre():
    points = AttachedPoints(
        joints=np.array([4, 4]), offsets=np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.05]]), names=("a", "b")
    )
    pp, aa = moving_pairs(points)
    assert aa[pp == 0].tolist() == [0, 1]  # pelvis, left hip: not the left knee it sits on
    assert aa[pp == 1].tolist() == [0, 1, 4]


def test_per_frame_fit_recovers_the_frames_and_lowers_the_cost():
    """The batched per-frame LM (no temporal term) reaches the noise-free truth from a rough start."""
    problem, pose, _trans, cam = _scene(n_frames=8, seed=3)
    pose0 = np.zeros_like(pose)
    pose0[:, 0] = pose[:, 0] + 0.2
    trans0 = initial_translation(problem, pose0)
    flat = replace(problem, weights=replace(problem.weights, smoothness=0.0))
    start = robust_cost(pack(pose0, trans0), flat, 12.0)
    res = fit_frames(problem, pose0, trans0)
    assert res.cost < 1e-3 * start
    fk = forward_kinematics(PARENTS, problem.rest_joints, res.pose, res.trans)
    got = attached_positions(fk, problem.points) @ R_CAM_FROM_BODY.T
    assert np.median(np.linalg.norm(got - cam, axis=-1)) < 0.01
    assert res.reprojection_rms_px < 0.5


def test_lm_reaches_at_least_the_scipy_optimum():
    """Both solvers minimise the same robust objective; the LM one converges to its IRLS fixed point."""
    problem, pose, _trans, _ = _scene(n_frames=12, seed=4, noise_px=1.0)
    pose0 = np.zeros_like(pose)
    pose0[:, 0] = pose[:, 0] + 0.2
    trans0 = initial_translation(problem, pose0)
    lm = fit_window(problem, pose0, trans0, solver="lm")
    ref = fit_window(problem, pose0, trans0, solver="scipy")
    assert lm.cost <= ref.cost * (1 + 1e-4)
    assert lm.cost == pytest.approx(robust_cost(pack(lm.pose, lm.trans), problem, 12.0))


def test_unknown_solver_is_named():
    problem, pose, trans, _ = _scene(n_frames=3)
    with pytest.raises(SolverInputError, match="available: 'scipy', 'lm'"):
        fit_window(problem, pose, trans, solver="newton")


def test_bad_shapes_are_named():
    problem, pose, trans, _ = _scene(n_frames=3)
    bad = replace(problem, keypoint_weights=np.ones((3, 5)))
    with pytest.raises(SolverInputError, match="keypoint_weights has shape"):
        fit_window(bad, pose, trans)


@pytest.mark.parametrize("solver", ["lm", "scipy"])
def test_joint_limits_hold_at_the_solution(solver):
    """The truth bends both knees backwards (hyperextension); with the hinge limits the fit may not."""
    from solvers.body.skeleton import joint_index, pose_bounds

    problem, pose, trans, _ = _scene(n_frames=6, seed=7)
    knees = [joint_index("left_knee"), joint_index("right_knee")]
    bent = pose.copy()
    bent[:, knees, 0] = -0.9
    fk = forward_kinematics(PARENTS, problem.rest_joints, bent, trans)
    cam = attached_positions(fk, problem.points) @ R_CAM_FROM_BODY.T
    dirs = cam[:, BONES[:, 1]] - cam[:, BONES[:, 0]]
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    bounded = replace(
        problem, keypoints=project(problem.k_matrix, cam), directions=dirs, pose_bounds=pose_bounds()
    )
    result = fit_window(bounded, pose, trans, solver=solver)
    b = pose_bounds()
    assert np.all(result.pose >= b[..., 0] - 1e-9) and np.all(result.pose <= b[..., 1] + 1e-9)
    assert np.all(result.pose[:, knees, 0] >= -0.2 - 1e-9)
    free = fit_window(replace(bounded, pose_bounds=None), pose, trans, solver=solver)
    assert np.all(free.pose[:, knees, 0] < -0.5)  # without limits the data pulls the knees back


def test_pose_bounds_table():
    from solvers.body.skeleton import HINGE_LIMITS, RANGE_LIMITS, pose_bounds

    b = pose_bounds()
    assert b.shape == (24, 3, 2)
    limited = {JOINT_NAMES.index(n) for n in (*HINGE_LIMITS, *RANGE_LIMITS)}
    assert {JOINT_NAMES[j] for j in set(range(24)) - limited} == {"pelvis", "left_shoulder", "right_shoulder"}
    for j in range(24):
        assert np.all(np.isfinite(b[j])) == (j in limited)
        assert np.all(b[j, :, 0] < 0) and np.all(b[j, :, 1] > 0)  # the rest pose is inside
    hinges = pose_bounds(hinges_only=True)
    assert {JOINT_NAMES[j] for j in range(24) if np.isfinite(hinges[j]).all()} == set(HINGE_LIMITS)
    with pytest.raises(SolverInputError, match="pose_bounds"):
        problem, pose, trans, _ = _scene(n_frames=3)
        fit_window(replace(problem, pose_bounds=np.zeros((24, 3, 2))), pose, trans)
