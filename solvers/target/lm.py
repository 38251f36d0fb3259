"""The target shape fit's ICP-style Levenberg-Marquardt problem, with the pose blocks eliminated.

No bpy. :func:`fit_step` is the one entry point: it runs the shared core
(:func:`solvers.optim.lm.levenberg_marquardt`, ``"fixed"`` update rule) on the shape problem, whose
normal equations, Schur-complement step and sparse coupled step (held poses, temporal rows) are private
helpers here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse

from ..arrays import BoolArray, FloatArray, IntArray
from ..errors import Cancelled
from ..optim.linalg import SparseLinearisation
from ..optim.lm import SolveStatus, fixed_rule_options, levenberg_marquardt
from ..source.motion_problem import D
from .correspond import SolveContext, build_problem
from .problem import Evaluation, S, ShapeProblem, evaluate, robust_cost, temporal_residuals


def _normal_equations(
    ev: Evaluation, w: FloatArray, n_blocks: int
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """H_xx (B, 75, 75), H_xβ (B, 75, 6), H_ββ (6, 6), g_x (B, 75), g_β (6,) of the IRLS-weighted rows."""
    if ev.jx is None or ev.jb is None:
        raise RuntimeError("internal: normal equations need the Jacobian rows")
    sw = np.sqrt(w)
    jx, jb, r = ev.jx * sw[:, None], ev.jb * sw[:, None], ev.r * sw
    hxx = np.zeros((n_blocks, D, D))
    hxb = np.zeros((n_blocks, D, S))
    gx = np.zeros((n_blocks, D))
    order = np.argsort(ev.block, kind="stable")
    bounds = np.searchsorted(ev.block[order], np.arange(-1, n_blocks + 1))
    for b in range(n_blocks):
        rows = order[bounds[b + 1] : bounds[b + 2]]
        jxb = jx[rows]
        hxx[b] = jxb.T @ jxb
        hxb[b] = jxb.T @ jb[rows]
        gx[b] = jxb.T @ r[rows]
    return hxx, hxb, jb.T @ jb, gx, jb.T @ r


def _solve_step(
    hxx: FloatArray,
    hxb: FloatArray,
    hbb: FloatArray,
    gx: FloatArray,
    gb: FloatArray,
    damp_x: FloatArray,
    damp_b: FloatArray,
    free: BoolArray,
) -> tuple[FloatArray, FloatArray]:
    """Damped step (h_β (6,), h_x (B, 75)) by eliminating the pose blocks (Schur complement on β)."""
    n_blocks = hxx.shape[0]
    idx = np.arange(D)
    a = hxx.copy()
    a[:, idx, idx] += damp_x
    fi = np.flatnonzero(free)
    rhs = np.concatenate([hxb[:, :, fi], gx[..., None]], axis=2)  # (B, 75, S_free + 1)
    sol = np.linalg.solve(a, rhs)
    hb = np.zeros(S)
    if fi.size:
        xb, xg = sol[..., :-1], sol[..., -1]
        schur = hbb[np.ix_(fi, fi)] + np.diag(damp_b[fi]) - np.einsum("bds,bdt->st", hxb[:, :, fi], xb)
        rhs_b = -gb[fi] + np.einsum("bds,bd->s", hxb[:, :, fi], xg)
        hb[fi] = np.linalg.solve(schur, rhs_b)
        hx = -(xg + np.einsum("bds,s->bd", xb, hb[fi]))
    else:
        hx = -sol[..., -1]
    return hb, hx.reshape(n_blocks, D)


def _coupled_system(
    hxx: FloatArray,
    hxb: FloatArray,
    hbb: FloatArray,
    gx: FloatArray,
    gb: FloatArray,
    prob: ShapeProblem,
    x: FloatArray,
    tie: IntArray | None,
) -> tuple[sparse.csr_matrix, FloatArray, IntArray]:
    """Sparse normal equations of the block rows plus the temporal rows, in the reduced parameters.

    Returns H (Z, Z), g (Z,) over the Z reduced parameters (``x = z[tie]``; the identity map when tie is
    None), and the map used.
    """
    n_blocks = hxx.shape[0]
    n = S + D * n_blocks
    off = S + D * np.arange(n_blocks)
    loc = np.arange(D)
    ii = [
        np.broadcast_to(off[:, None, None] + loc[None, :, None], hxx.shape).ravel(),
        np.broadcast_to(off[:, None, None] + loc[None, :, None], hxb.shape).ravel(),
        np.broadcast_to(np.arange(S)[None, :, None], (n_blocks, S, D)).ravel(),
        np.repeat(np.arange(S), S),
    ]
    jj = [
        np.broadcast_to(off[:, None, None] + loc[None, None, :], hxx.shape).ravel(),
        np.broadcast_to(np.arange(S)[None, None, :], hxb.shape).ravel(),
        np.broadcast_to(off[:, None, None] + loc[None, None, :], (n_blocks, S, D)).ravel(),
        np.tile(np.arange(S), S),
    ]
    vv = [hxx.ravel(), hxb.ravel(), hxb.transpose(0, 2, 1).ravel(), hbb.ravel()]
    g = np.concatenate([gb, gx.ravel()])
    pa, pb, ps = prob.pair_a, prob.pair_b, prob.pair_scale
    if pa.size:
        w = ps**2
        ii += [pa, pb, pa, pb]
        jj += [pa, pb, pb, pa]
        vv += [w, w, -w, -w]
        rt = temporal_residuals(x, prob)
        np.add.at(g, pa, ps * rt)
        np.add.at(g, pb, -ps * rt)
    m = np.arange(n, dtype=np.int64) if tie is None else tie
    n_z = int(m.max()) + 1
    h = sparse.coo_matrix(
        (np.concatenate(vv), (m[np.concatenate(ii)], m[np.concatenate(jj)])), shape=(n_z, n_z)
    ).tocsr()
    gz: FloatArray = np.bincount(m, weights=g, minlength=n_z).astype(np.float64)
    return h, gz, m


def _clip(x: FloatArray, n_blocks: int, bounds: FloatArray | None) -> FloatArray:
    out = x.copy()
    out[:S] = np.clip(out[:S], 0.0, 1.0)
    if bounds is not None:
        blocks = out[S:].reshape(n_blocks, D)
        blocks[:, 3:] = np.clip(blocks[:, 3:], bounds[..., 0].ravel(), bounds[..., 1].ravel())
    return out


class _SchurLinearisation:
    """The block normal equations of one linearisation, damped steps by :func:`_solve_step`.

    Parameters are ordered as the shape vector x: β (S,), then the (B, 75) pose blocks.
    """

    def __init__(
        self,
        cost: float,
        blocks: tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray],
        free: BoolArray,
    ) -> None:
        hxx, _, hbb, gx, gb = blocks
        self.cost: float | None = cost
        self.blocks = blocks
        self.free = free
        self.gradient: FloatArray = np.concatenate([gb, gx.ravel()])
        idx = np.arange(D)
        self.diagonal: FloatArray = np.concatenate([np.diag(hbb), hxx[:, idx, idx].ravel()])

    def solve(self, damping: FloatArray | float) -> FloatArray:
        hxx, hxb, hbb, gx, gb = self.blocks
        d = np.broadcast_to(damping, self.gradient.shape)
        hb, hx = _solve_step(hxx, hxb, hbb, gx, gb, d[S:].reshape(hxx.shape[0], D), d[:S], self.free)
        return np.concatenate([hb, hx.ravel()])

    def predicted_decrease(self, step: FloatArray, damping: FloatArray | float) -> float:
        """The damped quadratic model's decrease ``½ hᵀ(d h − g)``."""
        return 0.5 * float(step @ (damping * step - self.gradient))


@dataclass
class _ShapeModel:
    """The shape fit for the LM core: every linearisation re-renders and re-matches (``problem``)."""

    ctx: SolveContext
    free: BoolArray
    use_silhouette: bool
    problem: ShapeProblem | None = None

    @property
    def coupled(self) -> bool:
        """Tied parameters or temporal rows: the sparse system instead of the Schur step."""
        pairs = self.ctx.pairs
        return self.ctx.tie is not None or (pairs is not None and pairs[0].size > 0)

    def evaluate(self, x: FloatArray) -> tuple[None, float]:
        """The robust cost with the current correspondences (infinite before the first linearisation)."""
        if self.problem is None:
            return None, float(np.inf)
        c, _ = robust_cost(evaluate(x, self.problem, jac=False))
        return None, c + 0.5 * float(np.sum(temporal_residuals(x, self.problem) ** 2))

    def linearise(self, x: FloatArray, state: None) -> _SchurLinearisation | SparseLinearisation:
        """Re-match at x, then the IRLS normal equations and the cost with the new correspondences.

        Raises:
            Cancelled: ``ctx.should_stop`` said so.
        """
        ctx = self.ctx
        if ctx.should_stop is not None and ctx.should_stop():
            raise Cancelled("the target shape fit was stopped")
        prob = build_problem(x, ctx, self.free, self.use_silhouette)
        self.problem = prob
        ev = evaluate(x, prob, jac=True)
        cost, w = robust_cost(ev)
        cost += 0.5 * float(np.sum(temporal_residuals(x, prob) ** 2))
        hxx, hxb, hbb, gx, gb = _normal_equations(ev, w, ctx.n_blocks)
        if not self.coupled:
            return _SchurLinearisation(cost, (hxx, hxb, hbb, gx, gb), self.free)
        h_z, g_z, tie = _coupled_system(hxx, hxb, hbb, gx, gb, prob, x, ctx.tie)
        active = np.ones(g_z.size, dtype=bool)
        active[tie[:S]] = self.free
        return SparseLinearisation(h_z, g_z, cost, active)

    def apply(self, x: FloatArray, step: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The trial point x + step (expanded through the tie map), clipped to the macro and pose bounds."""
        if self.problem is None:
            raise RuntimeError("internal: a step before the first linearisation")
        tie = self.ctx.tie
        full = step[tie] if self.coupled and tie is not None else step
        x_new = _clip(x + full, self.ctx.n_blocks, self.problem.pose_bounds)
        return x_new, x_new - x


def fit_step(
    x0: FloatArray, ctx: SolveContext, free: BoolArray, use_silhouette: bool, iterations: int
) -> tuple[FloatArray, int, SolveStatus, float]:
    """ICP-style Levenberg-Marquardt: re-render and re-match at every linearisation.

    Each linearisation freezes the correspondences (:func:`solvers.target.correspond.build_problem`), takes
    one damped step on the robust cost with those (the damping raised until the cost drops: λ × 4 per
    rejected try, at most 10, λ / 3 floored at 1e-9 on the accepted one), then re-matches. CONVERGED after
    two accepted steps in a row that move no macro by more than ``xtol`` and no pose entry by more than
    ``10 xtol``; STALLED when no step lowers the cost.

    Returns:
        x, linearisations, status, and the final robust cost.
    """
    xtol = ctx.st.xtol

    def small(step: FloatArray, x: FloatArray) -> bool:
        return bool(np.max(np.abs(step[:S])) < xtol and np.max(np.abs(step[S:])) < 10.0 * xtol)

    options = fixed_rule_options(iterations, "marquardt", small_steps=2)
    res = levenberg_marquardt(_ShapeModel(ctx, free, use_silhouette), x0, options, small_step=small)
    return res.x, res.n_linearisations, res.status, res.cost
