"""The optimisation core: LM on known-answer problems, every SolveStatus, structured solves, windows."""

from dataclasses import dataclass

import numpy as np
import pytest

from solvers.optim.linalg import (
    block_groups,
    solve_block_pentadiagonal,
    solve_block_tridiagonal,
    solve_blocks,
    solve_schur,
)
from solvers.optim.lm import (
    LMOptions,
    SolveStatus,
    batched_levenberg_marquardt,
    levenberg_marquardt,
)
from solvers.optim.robust import cauchy_loss, cauchy_weights
from solvers.optim.windows import crossfade_weights, stitch, window_starts

# Exponential decay y = a exp(-b t) + c sampled without noise: the least-squares minimum is (a, b, c), cost 0.
T = np.linspace(0.0, 4.0, 25)
TRUTH = np.array([2.5, 1.3, 0.4])


def _exp_residuals(p):
    return p[0] * np.exp(-p[1] * T) + p[2] - (TRUTH[0] * np.exp(-TRUTH[1] * T) + TRUTH[2])


def _exp_jacobian(p):
    e = np.exp(-p[1] * T)
    return np.stack([e, -p[0] * T * e, np.ones_like(T)], axis=1)


class _Dense:
    """Dense normal equations of a small problem (cost ``0.5 |r|²``); ``flip`` reports the wrong gradient."""

    cost = None

    def __init__(self, jac, r, flip=False, singular=False):
        self.h = jac.T @ jac
        self.gradient = (-1.0 if flip else 1.0) * (jac.T @ r)
        self.diagonal = np.diag(self.h).copy()
        self.singular = singular

    def solve(self, damping):
        if self.singular:
            raise np.linalg.LinAlgError("singular")
        return np.linalg.solve(
            self.h + np.diag(np.broadcast_to(damping, self.diagonal.shape)), -self.gradient
        )

    def predicted_decrease(self, step, damping):
        return 0.5 * float(step @ (damping * step - self.gradient))


@dataclass
class _Model:
    residuals: object
    jacobian: object
    flip: bool = False
    singular: bool = False
    lower: np.ndarray | None = None

    def evaluate(self, x):
        r = self.residuals(x)
        return r, 0.5 * float(r @ r)

    def linearise(self, x, r):
        return _Dense(self.jacobian(x), r, self.flip, self.singular)

    def apply(self, x, step):
        x_new = x + step if self.lower is None else np.maximum(x + step, self.lower)
        return x_new, x_new - x


@pytest.mark.parametrize("damping", ["identity", "marquardt"])
def test_lm_finds_the_known_minimum(damping):
    res = levenberg_marquardt(
        _Model(_exp_residuals, _exp_jacobian), np.array([1.0, 0.5, 0.0]), LMOptions(damping=damping)
    )
    assert res.status is SolveStatus.CONVERGED
    np.testing.assert_allclose(res.x, TRUTH, atol=1e-6)
    assert res.cost < 1e-12
    assert res.n_evaluations >= res.n_linearisations >= 2


def test_rosenbrock_minimum_and_bounds():
    """Rosenbrock as least squares, r = (10 (y − x²), 1 − x): minimum (1, 1); (1.2, 1.44) with x >= 1.2."""

    def r(p):
        return np.array([10.0 * (p[1] - p[0] ** 2), 1.0 - p[0]])

    def j(p):
        return np.array([[-20.0 * p[0], 10.0], [-1.0, 0.0]])

    free = levenberg_marquardt(_Model(r, j), np.array([-1.2, 1.0]), LMOptions(max_iterations=500))
    assert free.status is SolveStatus.CONVERGED
    np.testing.assert_allclose(free.x, [1.0, 1.0], atol=1e-5)
    box = levenberg_marquardt(
        _Model(r, j, lower=np.array([1.2, -np.inf])), np.array([2.0, 1.0]), LMOptions(max_iterations=500)
    )
    np.testing.assert_allclose(box.x, [1.2, 1.44], atol=1e-3)  # projected steps: slow along the bound


def test_status_max_iterations_stalled_and_failed():
    start = np.array([1.0, 0.5, 0.0])
    strict = LMOptions(max_iterations=2, ftol=0.0, xtol=0.0, gtol=0.0)
    assert levenberg_marquardt(_Model(_exp_residuals, _exp_jacobian), start, strict).status is (
        SolveStatus.MAX_ITERATIONS
    )
    # A gradient of the wrong sign: every step raises the cost, the damping runs away. Before the shared
    # core the retarget's LM called this CONVERGED.
    stalled = levenberg_marquardt(_Model(_exp_residuals, _exp_jacobian, flip=True), start, LMOptions())
    assert stalled.status is SolveStatus.STALLED
    np.testing.assert_array_equal(stalled.x, start)
    assert stalled.n_linearisations == 1 and stalled.n_evaluations > 10
    failed = levenberg_marquardt(_Model(_exp_residuals, _exp_jacobian, singular=True), start, LMOptions())
    assert failed.status is SolveStatus.FAILED
    np.testing.assert_array_equal(failed.x, start)


def test_fixed_update_rule_stalls_after_its_tries_and_converges_on_small_steps():
    """The target fits' rule: accept whenever the cost drops, λ / 3 or × 4, a try count, a step test."""
    start = np.array([1.0, 0.5, 0.0])
    fixed = LMOptions(ftol=0.0, xtol=0.0, gtol=0.0, update="fixed", max_tries=6, damping="shifted")
    stalled = levenberg_marquardt(_Model(_exp_residuals, _exp_jacobian, flip=True), start, fixed)
    assert stalled.status is SolveStatus.STALLED
    assert stalled.n_linearisations == 1 and stalled.n_evaluations == 1 + 6
    failed = levenberg_marquardt(_Model(_exp_residuals, _exp_jacobian, singular=True), start, fixed)
    assert failed.status is SolveStatus.STALLED and failed.n_evaluations == 1
    calls = []

    def small(step, x):
        calls.append(step)
        return bool(np.max(np.abs(step)) < 1e-9)

    def noisy(p):  # a minimum of nonzero cost: the steps shrink but the cost keeps dropping
        return _exp_residuals(p) + 0.01 * np.sin(7.0 * T)

    res = levenberg_marquardt(
        _Model(noisy, _exp_jacobian), start, fixed._replace(small_steps=2), small_step=small
    )
    assert res.status is SolveStatus.CONVERGED
    np.testing.assert_allclose(res.x, TRUTH, atol=0.05)
    assert all(np.max(np.abs(s)) < 1e-9 for s in calls[-2:]) and np.max(np.abs(calls[-3])) >= 1e-9


@dataclass
class _Batch:
    """B exponential fits, one per row of ``truth``; rows in ``flip`` report the wrong gradient."""

    truth: np.ndarray
    flip: np.ndarray

    def state(self, x):
        y = self.truth[:, :1] * np.exp(-self.truth[:, 1:2] * T) + self.truth[:, 2:]
        return x, x[:, :1] * np.exp(-x[:, 1:2] * T) + x[:, 2:] - y

    def costs(self, state):
        return 0.5 * np.sum(state[1] ** 2, axis=1)

    def normal_equations(self, state):
        x, r = state
        e = np.exp(-x[:, 1:2] * T)
        jac = np.stack([e, -x[:, :1] * T * e, np.ones_like(e)], axis=2)  # (B, R, 3)
        g = (jac.transpose(0, 2, 1) @ r[..., None])[..., 0]
        return jac.transpose(0, 2, 1) @ jac, np.where(self.flip[:, None], -g, g)

    def project(self, x):
        return x


def test_batched_lm_solves_each_problem_and_reports_stalled_ones():
    truth = np.array([TRUTH, [1.0, 0.7, -0.2], [3.0, 2.0, 1.0]])
    x0 = np.tile([1.0, 0.5, 0.0], (3, 1))
    ok = batched_levenberg_marquardt(_Batch(truth, np.zeros(3, bool)), x0, LMOptions(max_iterations=200))
    assert ok.status is SolveStatus.CONVERGED and ok.converged.all()
    np.testing.assert_allclose(ok.x, truth, atol=1e-6)
    one = batched_levenberg_marquardt(
        _Batch(truth, np.array([False, True, False])), x0, LMOptions(max_iterations=200)
    )
    assert one.status is SolveStatus.STALLED
    assert one.stalled.tolist() == [False, True, False]
    assert one.converged.tolist() == [True, False, True]
    np.testing.assert_array_equal(one.x[1], x0[1])
    np.testing.assert_allclose(one.x[[0, 2]], truth[[0, 2]], atol=1e-6)
    short = batched_levenberg_marquardt(
        _Batch(truth, np.zeros(3, bool)), x0, LMOptions(max_iterations=1, ftol=0.0, xtol=0.0, gtol=0.0)
    )
    assert short.status is SolveStatus.MAX_ITERATIONS


def _spd(rng, n):
    a = rng.normal(size=(n, n))
    return a @ a.T + n * np.eye(n)


def test_structured_solves_match_dense():
    rng = np.random.default_rng(0)
    f, n, g = 5, 7, 2
    diag = np.stack([_spd(rng, n) for _ in range(f)])
    off1 = 0.3 * rng.normal(size=(f - 1, g, g))
    off2 = 0.2 * rng.normal(size=(f - 2, g, g))
    h = np.zeros((f * n, f * n))
    for k in range(f):
        h[k * n : (k + 1) * n, k * n : (k + 1) * n] = diag[k]
        for dk, blocks in ((1, off1), (2, off2)):
            if k + dk < f:
                h[k * n : k * n + g, (k + dk) * n : (k + dk) * n + g] = blocks[k]
                h[(k + dk) * n : (k + dk) * n + g, k * n : k * n + g] = blocks[k].T
    rhs = rng.normal(size=f * n)
    np.testing.assert_allclose(solve_schur(diag, off1, off2, rhs, g), np.linalg.solve(h, rhs), atol=1e-10)
    off = 0.5 * rng.normal(size=(f - 1, n, n))
    t = np.zeros((f * n, f * n))
    for k in range(f):
        t[k * n : (k + 1) * n, k * n : (k + 1) * n] = diag[k]
        if k + 1 < f:
            t[k * n : (k + 1) * n, (k + 1) * n : (k + 2) * n] = off[k]
            t[(k + 1) * n : (k + 2) * n, k * n : (k + 1) * n] = off[k].T
    np.testing.assert_allclose(solve_block_tridiagonal(diag, off, rhs), np.linalg.solve(t, rhs), atol=1e-10)
    with pytest.raises(np.linalg.LinAlgError):
        solve_block_tridiagonal(-diag, off, rhs)


def test_cauchy_weight_is_the_loss_derivative():
    s = np.array([0.0, 1.0, 30.0, 400.0])
    c = 12.0
    d = (cauchy_loss(1.0, s + 1e-6, c) - cauchy_loss(1.0, s - 1e-6, c)) / 2e-6
    d[0] = (cauchy_loss(1.0, s[:1] + 1e-6, c)[0] - cauchy_loss(1.0, s[:1], c)[0]) / 1e-6
    np.testing.assert_allclose(cauchy_weights(s, c), d, rtol=1e-5)
    np.testing.assert_allclose(cauchy_loss(4.0, s, c), 4.0 * c**2 * np.log1p(s / c**2))


def test_window_starts_and_stitch():
    assert window_starts(120, 60, 15) == (0, 45, 90)
    assert window_starts(60, 60, 15) == (0,)
    assert window_starts(40, 60, 15) == (0,)
    np.testing.assert_allclose(crossfade_weights(3, "linear"), [0.25, 0.5, 0.75])
    np.testing.assert_allclose(crossfade_weights(3, "smoothstep"), [0.15625, 0.5, 0.84375])
    # Two windows of constant values 0 and 1 over frames 0-5 and 3-9: the overlap ramps 0 -> 1.
    a, b = np.zeros((6, 2)), np.ones((7, 2))
    (out,) = stitch([(0, (a,)), (3, (b,))], 10, "linear")
    np.testing.assert_allclose(out[:, 0], [0, 0, 0, 0.25, 0.5, 0.75, 1, 1, 1, 1])
    # Rotations: equal axis-angle vectors blend to themselves; q and -q are the same rotation.
    rot = np.tile([0.0, 0.0, 2.0], (6, 4, 1))
    (r,) = stitch([(0, (rot,)), (3, (rot[:5],))], 8, "linear", rotations=(True,))
    np.testing.assert_allclose(r, np.tile([0.0, 0.0, 2.0], (8, 4, 1)), atol=1e-12)


def test_block_groups_and_grouped_solves_match_dense():
    """Regression for #17: uncoupled blocks are found from the pattern and solved alone."""
    pattern = np.eye(7, dtype=bool)
    pattern[0, 3] = pattern[5, 1] = pattern[5, 6] = True
    groups = block_groups(pattern)
    assert [g.tolist() for g in groups] == [[[2], [4]], [[0, 3]], [[1, 5, 6]]]
    rng = np.random.default_rng(3)
    a = np.stack([_spd(rng, 7) for _ in range(4)]) * (pattern | pattern.T)
    rhs = rng.normal(size=(4, 7, 2))
    np.testing.assert_allclose(solve_blocks(a, rhs, groups), np.linalg.solve(a, rhs), atol=1e-12)
    np.testing.assert_allclose(solve_blocks(a, rhs, None), np.linalg.solve(a, rhs), atol=1e-12)


@pytest.mark.parametrize("f", [1, 2, 3, 4, 7])
def test_block_pentadiagonal_solve_matches_dense(f):
    rng = np.random.default_rng(f)
    m = 3
    h = _spd(rng, f * m) * np.kron(
        np.abs(np.subtract.outer(np.arange(f), np.arange(f))) <= 2, np.ones((m, m))
    )
    h += f * m * np.eye(f * m)
    blk = [[h[i * m : (i + 1) * m, j * m : (j + 1) * m] for j in range(f)] for i in range(f)]
    diag = np.stack([blk[k][k] for k in range(f)])
    off1 = np.stack([blk[k][k + 1] for k in range(f - 1)]) if f > 1 else np.zeros((0, m, m))
    off2 = np.stack([blk[k][k + 2] for k in range(f - 2)]) if f > 2 else np.zeros((0, m, m))
    rhs = rng.normal(size=f * m)
    np.testing.assert_allclose(
        solve_block_pentadiagonal(diag, off1, off2, rhs), np.linalg.solve(h, rhs), atol=1e-10
    )


def test_batched_lm_with_a_structured_solve_takes_the_same_steps():
    truth = np.array([TRUTH, [1.0, 0.7, -0.2], [3.0, 2.0, 1.0]])
    x0 = np.tile([1.0, 0.5, 0.0], (3, 1))
    calls = []

    def solve(a, rhs):
        calls.append(a.shape[0])
        return np.linalg.solve(a, rhs[..., None])[..., 0]

    opts = LMOptions(max_iterations=200)
    plain = batched_levenberg_marquardt(_Batch(truth, np.zeros(3, bool)), x0, opts)
    mine = batched_levenberg_marquardt(_Batch(truth, np.zeros(3, bool)), x0, opts, solve=solve)
    assert calls and mine.n_linearisations == plain.n_linearisations
    np.testing.assert_array_equal(mine.x, plain.x)
