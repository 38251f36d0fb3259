"""The target shape fit's ICP-style Levenberg-Marquardt, with the pose blocks eliminated.

No bpy. :func:`levenberg_marquardt` is the one entry point; the normal equations, the Schur-complement
step and the sparse coupled step (held poses, temporal rows) are its private helpers.
"""

from __future__ import annotations

import logging
import warnings

import numpy as np
import numpy.typing as npt
from scipy import sparse
from scipy.sparse import linalg as sparse_linalg

from ..body.kinematics import FloatArray
from ..errors import Cancelled
from ..source.motion_problem import D
from .correspond import SolveContext, build_problem
from .problem import Evaluation, S, ShapeProblem, evaluate, robust_cost, temporal_residuals

log = logging.getLogger(__name__)

IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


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


def _solve_coupled(h: sparse.csr_matrix, g: FloatArray, damp: FloatArray, active: BoolArray) -> FloatArray:
    """Damped step (Z,) of the reduced system over the active parameters (0 elsewhere).

    Raises:
        np.linalg.LinAlgError: the damped system is singular.
    """
    idx = np.flatnonzero(active)
    a = h[idx][:, idx] + sparse.diags(damp[idx])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sparse_linalg.MatrixRankWarning)
        step = sparse_linalg.spsolve(a.tocsc(), -g[idx])
    if not np.all(np.isfinite(step)):
        raise np.linalg.LinAlgError("singular damped system")
    out = np.zeros(g.size)
    out[idx] = step
    return out


def _clip(x: FloatArray, n_blocks: int, bounds: FloatArray | None) -> FloatArray:
    out = x.copy()
    out[:S] = np.clip(out[:S], 0.0, 1.0)
    if bounds is not None:
        blocks = out[S:].reshape(n_blocks, D)
        blocks[:, 3:] = np.clip(blocks[:, 3:], bounds[..., 0].ravel(), bounds[..., 1].ravel())
    return out


def levenberg_marquardt(
    x0: FloatArray, ctx: SolveContext, free: BoolArray, use_silhouette: bool, iterations: int
) -> tuple[FloatArray, int, bool, float]:
    """ICP-style Levenberg-Marquardt: re-render and re-match at every linearisation.

    Each linearisation freezes the correspondences (:func:`solvers.target.correspond.build_problem`), takes
    one damped step on the robust cost with those (the damping raised until the cost drops), then re-matches.
    Converged after two accepted steps in a row that move no macro by more than ``xtol`` and no pose entry by
    more than ``10 xtol``, or when no step lowers the cost.

    Returns x, linearisations, converged, and the final robust cost.
    """
    n_blocks, st = ctx.n_blocks, ctx.st
    x = x0.copy()
    lam = 1e-3
    dmax_x = np.zeros((n_blocks, D))
    dmax_b = np.zeros(S)
    coupled = ctx.tie is not None or (ctx.pairs is not None and ctx.pairs[0].size > 0)
    dmax_z = np.zeros(0)
    cost = np.inf
    converged = False
    it = 0
    n_small = 0

    def total_cost(xx: FloatArray, prob: ShapeProblem) -> float:
        c, _ = robust_cost(evaluate(xx, prob, jac=False))
        return c + 0.5 * float(np.sum(temporal_residuals(xx, prob) ** 2))

    for it in range(1, iterations + 1):
        if ctx.should_stop is not None and ctx.should_stop():
            raise Cancelled("the target shape fit was stopped")
        prob = build_problem(x, ctx, free, use_silhouette)
        ev = evaluate(x, prob, jac=True)
        cost, w = robust_cost(ev)
        cost += 0.5 * float(np.sum(temporal_residuals(x, prob) ** 2))
        hxx, hxb, hbb, gx, gb = _normal_equations(ev, w, n_blocks)
        idx = np.arange(D)
        dmax_x = np.maximum(dmax_x, hxx[:, idx, idx])
        dmax_b = np.maximum(dmax_b, np.diag(hbb))
        if coupled:
            h_z, g_z, tie = _coupled_system(hxx, hxb, hbb, gx, gb, prob, x, ctx.tie)
            dmax_z = np.maximum(dmax_z, h_z.diagonal()) if dmax_z.size else h_z.diagonal()
            active = np.ones(g_z.size, dtype=bool)
            active[tie[:S]] = free
            floor = 1e-9 * max(float(dmax_z.max()), 1e-12)
        else:
            floor = 1e-9 * max(float(dmax_x.max()), float(dmax_b.max()), 1e-12)
        accepted = False
        for _ in range(10):
            try:
                if coupled:
                    full = _solve_coupled(h_z, g_z, lam * np.maximum(dmax_z, floor), active)[tie]
                else:
                    hb, hx = _solve_step(
                        hxx,
                        hxb,
                        hbb,
                        gx,
                        gb,
                        lam * np.maximum(dmax_x, floor),
                        lam * np.maximum(dmax_b, floor),
                        free,
                    )
                    full = np.concatenate([hb, hx.ravel()])
            except np.linalg.LinAlgError:
                lam *= 4.0
                continue
            x_new = _clip(x + full, n_blocks, prob.pose_bounds)
            cost_new = total_cost(x_new, prob)
            if np.isfinite(cost_new) and cost_new < cost:
                step = x_new - x
                x = x_new
                lam = max(lam / 3.0, 1e-9)
                accepted = True
                small = np.max(np.abs(step[:S])) < st.xtol and np.max(np.abs(step[S:])) < 10.0 * st.xtol
                n_small = n_small + 1 if small else 0
                log.debug(
                    "target shape it %d cost %.4g -> %.4g lam %.2g beta %s",
                    it,
                    cost,
                    cost_new,
                    lam,
                    x[:S].round(4),
                )
                cost = cost_new
                converged = n_small >= 2
                break
            lam *= 4.0
        if not accepted:
            converged = True
        if converged:
            break
    return x, it, converged, cost
