"""Space-time retargeting (paper §3.4, eq. 4-6): Jacobian, known answers, constraints, seams, bad input."""

import itertools

import numpy as np
import pytest

from solvers.body.kinematics import forward_kinematics
from solvers.body.poses import demo_motion
from solvers.body.skeleton import PARENTS, joint_index
from solvers.errors import SolverInputError
from solvers.optim.lm import SolveStatus
from solvers.optim.windows import window_starts
from solvers.retarget.constraint import Constraint
from solvers.retarget.spacetime import (
    RetargetSettings,
    iter_windows,
    naive_retarget,
    retarget_grounded,
    retarget_motion,
    scaled_source_joints,
    stitch,
    window_problem,
)
from solvers.retarget.spacetime_window import (
    block_tridiagonal_matrix,
    energy,
    jacobian,
    jacobian_sparsity,
    normal_equations,
    residuals,
)
from solvers.source.motion_problem import pack

FPS = 30.0
TALL = np.array([0.5, 0.5, 0.5, 0.5, 1.0, 0.0])  # height macro up, proportions down: s ≈ 1.5


@pytest.fixture(scope="module")
def bodies(makehuman):
    """(source rest joints, target rest joints), (24, 3) metres: MakeHuman's default and a taller body."""
    return makehuman.rest(np.full(6, 0.5)).joints, makehuman.rest(TALL).joints


def _walk(rest, n=90):
    """A walking-like motion whose feet are exactly planted in the source.

    The left foot is planted for frames 0..n/2, the right foot for n/2..n-1: the root translation is
    solved from the pose so that the planted foot stays put.
    """
    ph = 2.0 * np.pi * np.arange(n) / n
    pose = np.zeros((n, 24, 3))
    pose[:, joint_index("left_hip"), 0] = -0.35 * np.sin(ph)
    pose[:, joint_index("right_hip"), 0] = 0.35 * np.sin(ph)
    for side in ("left", "right"):
        pose[:, joint_index(f"{side}_knee"), 0] = 0.15 + 0.1 * (1.0 - np.cos(2.0 * ph))
        pose[:, joint_index(f"{side}_ankle"), 0] = -0.1 * (1.0 - np.cos(2.0 * ph))
        pose[:, joint_index(f"{side}_shoulder"), 1] = 0.3 * np.sin(ph)
    pose[:, 0, 1] = 0.15 * np.sin(ph)  # pelvis yaw and roll
    pose[:, 0, 2] = 0.05 * np.sin(ph)
    pose[:, joint_index("spine1"), 1] = -0.1 * np.sin(ph)
    pose[:, joint_index("left_shoulder"), 2] = -1.2
    pose[:, joint_index("right_shoulder"), 2] = 1.2
    rel = forward_kinematics(PARENTS, rest, pose).joints  # trans = 0
    lf, rf, h = joint_index("left_foot"), joint_index("right_foot"), n // 2
    trans = np.zeros((n, 3))
    trans[: h + 1] = rel[0, lf] - rel[: h + 1, lf]
    trans[h:] = trans[h] + rel[h, rf] - rel[h:, rf]
    return pose, trans


def _joints(rest, pose, trans):
    return forward_kinematics(PARENTS, rest, pose, trans).joints


def _skate_m(joints, joint, start, end):
    """Largest horizontal distance of a joint from its mean (x, z) over frames start..end, metres."""
    q = joints[start : end + 1, joint][:, [0, 2]]
    return float(np.linalg.norm(q - q.mean(axis=0), axis=1).max())


# ------------------------------------------------------------------------------------------- Jacobian


@pytest.mark.parametrize("first", [True, False])
def test_jacobian_matches_finite_differences(bodies, first):
    src, tgt = bodies
    rng = np.random.default_rng(3 if first else 4)
    n = 8
    motion = demo_motion(n, FPS)
    constraints = [
        Constraint("fixed", "left_hand", 1, 3, position=[0.5, 0.2, 0.1]),
        Constraint("moving", "right_wrist", 2, 5, position=rng.normal(0.0, 0.3, (4, 3))),
        Constraint("floor", "left_foot", 0, 7),
        Constraint("floor", "right_ankle", 4, 7, position=[-0.1, 0.05], height=0.07),
    ]
    start, stop = (0, 5) if first else (2, 6)
    previous = None if first else (rng.normal(0.0, 0.2, (24, 3)), rng.normal(0.0, 0.1, 3))
    problem = window_problem(
        src, motion.pose, motion.trans, tgt, constraints, start=start, stop=stop, previous=previous
    )
    assert (problem.anchor_trans is None) != first
    assert (problem.continuity_target is None) == first
    assert problem.constraint_frames.size == 12
    m = stop - start
    x0 = pack(rng.normal(0.0, 0.3, (m, 24, 3)), rng.normal(0.0, 0.2, (m, 3)))
    jac = jacobian(x0, problem).toarray()
    h = 1e-6

    def r(x):
        return residuals(x, problem)

    num = np.stack([(r(x0 + h * e) - r(x0 - h * e)) / (2 * h) for e in np.eye(x0.size)], axis=1)
    assert jac.shape == num.shape
    np.testing.assert_allclose(jac, num, atol=2e-6 * np.abs(num).max())
    pattern = jacobian_sparsity(problem).toarray() != 0
    assert not np.any((np.abs(num) > 1e-9) & ~pattern)
    assert pattern.sum() < 0.2 * pattern.size  # genuinely sparse: joints depend on their chain only


@pytest.mark.parametrize("first", [True, False])
def test_block_normal_equations_match_the_sparse_jacobian(bodies, first):
    """JᵀJ and Jᵀr from the batched dense blocks equal those of the FD-checked sparse J (all or some cols)."""
    from solvers.optim.linalg import solve_block_tridiagonal
    from solvers.retarget.spacetime_window import ACTIVE

    src, tgt = bodies
    rng = np.random.default_rng(7)
    motion = demo_motion(10, FPS)
    constraints = [
        Constraint("fixed", "left_hand", 1, 6, position=[0.5, 0.2, 0.1]),
        Constraint("floor", "left_foot", 0, 9),
        Constraint("floor", "right_foot", 3, 3),
    ]
    previous = None if first else (rng.normal(0.0, 0.2, (24, 3)), rng.normal(0.0, 0.1, 3))
    problem = window_problem(
        src, motion.pose, motion.trans, tgt, constraints, start=1, stop=9, previous=previous
    )
    x = pack(rng.normal(0.0, 0.2, (8, 24, 3)), rng.normal(0.0, 0.2, (8, 3)))
    jac = jacobian(x, problem).toarray()
    r = residuals(x, problem)
    eq = normal_equations(x, problem)
    jtj = jac.T @ jac
    np.testing.assert_allclose(block_tridiagonal_matrix(eq), jtj, atol=1e-12 * np.abs(jtj).max())
    np.testing.assert_allclose(eq.gradient, jac.T @ r, atol=1e-12 * np.abs(jac.T @ r).max())
    assert eq.energy == pytest.approx(r @ r, rel=1e-12)
    # The LM's reduced system: only the parameters that move a joint.
    cols = np.tile(ACTIVE, 8)
    red = normal_equations(x, problem, ACTIVE)
    np.testing.assert_allclose(
        block_tridiagonal_matrix(red), jtj[np.ix_(cols, cols)], atol=1e-12 * np.abs(jtj).max()
    )
    np.testing.assert_allclose(red.gradient, (jac.T @ r)[cols], atol=1e-12 * np.abs(jac.T @ r).max())
    # ... and its block Cholesky solve equals a dense solve.
    damped = red.diag + 1e-3 * np.eye(red.diag.shape[1])
    h = block_tridiagonal_matrix(red._replace(diag=damped))
    np.testing.assert_allclose(
        solve_block_tridiagonal(damped, red.off, red.gradient),
        np.linalg.solve(h, red.gradient),
        rtol=1e-8,
        atol=1e-12,
    )
    with pytest.raises(SolverInputError, match="translation columns"):
        normal_equations(x, problem, np.zeros(75, dtype=bool))


# ------------------------------------------------------------------------------------------- Known answers


@pytest.mark.parametrize(
    ("scaled", "scale_displacements", "solver"),
    list(itertools.product([False, True], [False, True], ["lm", "scipy"])),
)
def test_retargetable_motion_is_returned_unchanged(bodies, scaled, scale_displacements, solver):
    """Target == source (or a uniformly scaled source with scaled displacements): e = 0, cost 0."""
    src, _ = bodies
    tgt = src * 1.3 if scaled else src
    motion = demo_motion(75, FPS)
    settings = RetargetSettings(scale_displacements=scale_displacements, solver=solver)
    result = retarget_motion(src, motion.pose, motion.trans, tgt, FPS, (), settings)
    assert [(w.start, w.stop) for w in result.windows] == [(0, 60), (45, 75)]
    if scaled and not scale_displacements:  # a scaled body cannot follow unscaled displacements exactly
        assert result.windows[0].final_cost > 1e-6
        return
    np.testing.assert_allclose(result.pose, motion.pose, atol=1e-9)
    if scaled:
        assert result.scale == pytest.approx(1.3)
        ref = scaled_source_joints(src, motion.pose, motion.trans, 1.3)
        np.testing.assert_allclose(_joints(tgt, result.pose, result.trans), ref, atol=1e-9)
    else:
        assert result.scale == pytest.approx(1.0)
        np.testing.assert_allclose(result.trans, motion.trans, atol=1e-9)
    for w in result.windows:
        assert w.status is SolveStatus.CONVERGED
        assert w.final_cost < 1e-18
    # The generator and stitch give the same motion as retarget_motion.
    windows = list(iter_windows(src, motion.pose, motion.trans, tgt, FPS, (), settings))
    pose, trans = stitch(windows, motion.pose)
    np.testing.assert_allclose(pose, result.pose, atol=1e-12)
    np.testing.assert_allclose(trans, result.trans, atol=1e-12)


def test_floor_constraints_remove_foot_skate(bodies):
    src, tgt = bodies
    pose, trans = _walk(src)
    src_joints = _joints(src, pose, trans)
    lf, rf = joint_index("left_foot"), joint_index("right_foot")
    assert _skate_m(src_joints, lf, 0, 45) < 1e-12  # the source really plants its feet
    constraints = [Constraint("floor", lf, 0, 45), Constraint("floor", rf, 45, 89)]
    naive = naive_retarget(src, pose, trans, tgt, constraints)
    result = retarget_motion(src, pose, trans, tgt, FPS, constraints)
    assert result.scale == pytest.approx(1.51, abs=0.01)
    assert all(w.status is SolveStatus.CONVERGED for w in result.windows)
    for ours, base in zip(result.constraint_residuals, naive.constraint_residuals, strict=True):
        assert ours.max_m <= 0.010
        assert ours.frames == base.frames
        assert base.mean_m > 0.015  # the naive retarget misses the plant by centimetres
    joints_naive = _joints(tgt, naive.pose, naive.trans)
    joints_ours = _joints(tgt, result.pose, result.trans)
    for joint, a, b in ((lf, 0, 45), (rf, 45, 89)):
        skate_naive, skate_ours = _skate_m(joints_naive, joint, a, b), _skate_m(joints_ours, joint, a, b)
        assert skate_naive > 0.005
        assert skate_ours < 0.1 * skate_naive
    # Rotations only: every bone of the target keeps its rest length.
    rest_len = np.linalg.norm(tgt[1:] - tgt[PARENTS[1:]], axis=1)
    bone_len = np.linalg.norm(joints_ours[:, 1:] - joints_ours[:, PARENTS[1:]], axis=2)
    assert np.abs(bone_len - rest_len).max() <= 1e-9


def test_fixed_hand_is_met_and_windows_stitch_without_seams(bodies):
    src, tgt = bodies
    motion = demo_motion(90, FPS)
    lh = joint_index("left_hand")
    scale = naive_retarget(src, motion.pose, motion.trans, tgt).scale
    # The hand lands on a box at frame 30 and stays there while the source's arm keeps swinging down and
    # its knees bend (the source hand moves by decimetres over the interval).
    box = scaled_source_joints(src, motion.pose, motion.trans, scale)[30, lh]
    constraints = [
        Constraint("fixed", lh, 30, 75, position=box),
        Constraint("floor", "left_foot", 0, 89),
        Constraint("floor", "right_foot", 0, 89),
    ]
    result = retarget_motion(src, motion.pose, motion.trans, tgt, FPS, constraints)
    assert [(w.start, w.stop) for w in result.windows] == [(0, 60), (45, 90)]
    src_hand = _joints(src, motion.pose, motion.trans)[30:76, lh]
    assert np.linalg.norm(src_hand - src_hand[0], axis=1).max() > 0.1
    hand = result.constraint_residuals[0]
    assert hand.frames == 46
    assert hand.max_m <= 0.010
    # One window over the whole clip: no seam at all.
    whole = retarget_motion(
        src, motion.pose, motion.trans, tgt, FPS, constraints, RetargetSettings(window_s=3.0)
    )
    assert len(whole.windows) == 1
    p, q = _joints(tgt, result.pose, result.trans), _joints(tgt, whole.pose, whole.trans)
    assert np.linalg.norm(p - q, axis=2).max() < 0.02
    # Around the overlap (frames 45-59) the stitched motion moves and accelerates like the seamless one.
    jump_p = np.linalg.norm(np.diff(p, axis=0), axis=2).max(axis=1)  # (F - 1,) metres per frame
    jump_q = np.linalg.norm(np.diff(q, axis=0), axis=2).max(axis=1)
    acc_p = np.linalg.norm(np.diff(p, 2, axis=0), axis=2).max(axis=1)  # (F - 2,) metres per frame²
    acc_q = np.linalg.norm(np.diff(q, 2, axis=0), axis=2).max(axis=1)
    seam = slice(42, 62)
    assert np.abs(jump_p[seam] - jump_q[seam]).max() < 0.003
    assert np.abs(acc_p[seam] - acc_q[seam]).max() < 0.002  # a linear ramp: 4.2 mm/frame²
    assert jump_p[seam].max() <= jump_p.max()


# ------------------------------------------------------------------------------------------- Solvers


def test_own_solver_reaches_scipy_cost(bodies):
    src, tgt = bodies
    pose, trans = _walk(src, n=40)
    constraints = [Constraint("floor", "left_foot", 0, 20), Constraint("floor", "right_foot", 20, 39)]
    costs = {}
    for solver in ("lm", "scipy"):
        result = retarget_motion(src, pose, trans, tgt, FPS, constraints, RetargetSettings(solver=solver))
        (w,) = result.windows
        assert w.status is SolveStatus.CONVERGED
        assert w.final_cost < 0.01 * w.initial_cost
        costs[solver] = w.final_cost
    assert costs["lm"] <= costs["scipy"] * (1.0 + 1e-3)
    problem = window_problem(src, pose, trans, tgt, constraints)
    x0 = pack(np.zeros((40, 24, 3)), naive_retarget(src, pose, trans, tgt).trans)
    assert energy(x0, problem) == pytest.approx(w.initial_cost)


def test_a_solve_that_cannot_improve_reports_stalled(bodies):
    """With every tolerance 0 the LM only stops when no step lowers the energy: STALLED, not CONVERGED."""
    src, tgt = bodies
    motion = demo_motion(20, FPS)
    strict = RetargetSettings(ftol=0.0, xtol=0.0, gtol=0.0, max_iterations=200)
    (w,) = retarget_motion(src, motion.pose, motion.trans, tgt, FPS, (), strict).windows
    assert w.status is SolveStatus.STALLED
    assert w.iterations < 200
    assert w.final_cost < 0.5 * w.initial_cost  # it did minimise before the damping ran away
    (default,) = retarget_motion(src, motion.pose, motion.trans, tgt, FPS).windows
    assert default.status is SolveStatus.CONVERGED
    assert w.final_cost <= default.final_cost


def test_window_starts():
    assert window_starts(120, 60, 15) == (0, 45, 90)
    assert window_starts(60, 60, 15) == (0,)
    assert window_starts(40, 60, 15) == (0,)
    starts = window_starts(600, 60, 15)
    assert starts[-1] + 60 >= 600 > starts[-2] + 60


# ------------------------------------------------------------------------------------------- Bad input


def test_bad_input_raises_clear_errors(bodies):
    src, tgt = bodies
    m = demo_motion(20, FPS)

    def run(constraints=(), pose=m.pose, trans=m.trans, source=src, target=tgt, fps=FPS, **kw):
        return retarget_motion(source, pose, trans, target, fps, constraints, RetargetSettings(**kw))

    with pytest.raises(SolverInputError, match=r"ends after the clip's last frame 19; use frames 0-19"):
        run([Constraint("floor", "left_foot", 5, 20)])
    with pytest.raises(SolverInputError, match=r"unknown joint 'left_toe'; available: pelvis, "):
        Constraint("floor", "left_toe", 0, 5)
    with pytest.raises(SolverInputError, match=r"not an SMPL joint index \(0-23\)"):
        Constraint("floor", 24, 0, 5)
    with pytest.raises(SolverInputError, match=r"0 <= start <= end"):
        Constraint("floor", "left_foot", 6, 5)
    with pytest.raises(SolverInputError, match=r"unknown constraint kind 'glue'; available: fixed, moving"):
        Constraint("glue", "left_foot", 0, 5)  # type: ignore[arg-type]
    with pytest.raises(SolverInputError, match=r"needs a position of shape \(4, 3\), got \(5, 3\)"):
        Constraint("moving", "left_hand", 0, 3, position=np.zeros((5, 3)))
    with pytest.raises(SolverInputError, match=r"'fixed' constraint needs a position of shape \(3,\)"):
        Constraint("fixed", "left_hand", 0, 3)
    with pytest.raises(SolverInputError, match=r"weight must be a finite number > 0"):
        Constraint("floor", "left_foot", 0, 3, weight=0.0)
    with pytest.raises(SolverInputError, match=r"source_pose must have shape \(F, 24, 3\), got \(20, 23"):
        run(pose=m.pose[:, :23])
    with pytest.raises(SolverInputError, match=r"source_trans must have shape \(20, 3\), got \(19, 3\)"):
        run(trans=m.trans[:19])
    with pytest.raises(SolverInputError, match=r"target_rest must have shape \(24, 3\)"):
        run(target=tgt[:23])
    with pytest.raises(SolverInputError, match=r"finite"):
        run(pose=np.where(np.arange(20)[:, None, None] == 3, np.nan, m.pose))
    with pytest.raises(SolverInputError, match=r"fps must be a positive number"):
        run(fps=0.0)
    with pytest.raises(SolverInputError, match=r"overlap must be a fraction in \[0, 0.5\)"):
        run(overlap=0.5)
    with pytest.raises(SolverInputError, match=r"unknown solver 'ceres'; available: lm, scipy, scipy-fd"):
        run(solver="ceres")
    with pytest.raises(SolverInputError, match=r"list of Constraint objects"):
        run(constraints=Constraint("floor", "left_foot", 0, 3))


def test_grounding_keeps_the_feet_out_of_the_floor(bodies):
    """A source that sinks 6 cm into the floor mid-clip: plain eq. 6 follows it, grounding does not."""
    from solvers.retarget.spacetime import FOOT_JOINTS

    src, tgt = bodies
    pose, trans = _walk(src, n=60)
    trans = trans.copy()
    trans[20:40, 1] -= 0.06 * np.sin(np.linspace(0.0, np.pi, 20))
    floor = float(scaled_source_joints(src, pose, trans, 1.0)[:20, FOOT_JOINTS, 1].min())
    settings = RetargetSettings(scale_displacements=False)
    plain = retarget_motion(src, pose, trans, tgt, FPS, (), settings)
    grounded = retarget_grounded(src, pose, trans, tgt, FPS, (), settings, floor_height=floor)
    rest_foot = tgt[list(FOOT_JOINTS), 1].min()
    lowest = floor + tgt[list(FOOT_JOINTS), 1] - rest_foot  # each foot joint's allowed minimum

    def depth(res):
        y = _joints(tgt, res.pose, res.trans)[:, list(FOOT_JOINTS), 1]
        return float((lowest - y).max())

    assert depth(plain) > 0.03  # the plain solve sinks with the source
    assert depth(grounded) < 0.005  # within the 3 mm tolerance plus the solve's residual
    with pytest.raises(SolverInputError, match="tolerance_m"):
        retarget_grounded(src, pose, trans, tgt, FPS, tolerance_m=-1.0)
