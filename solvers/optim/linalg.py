"""Structured solves of damped Gauss-Newton normal equations ``H h = rhs`` (symmetric positive definite).

No bpy. numpy's LAPACK for the dense structures: mixing in scipy.linalg's separate OpenBLAS makes both
thread pools spin against each other on small matrices.

Two structures of a window of F frames with n parameters each (frame-major vectors, ``x = (x_0, …)``):
    * :func:`solve_schur`: H block diagonal in each frame's local parameters, the first G (global) ones
      of each frame coupled to the next two frames' (a pentadiagonal band); the locals are eliminated
      frame by frame and the 6F-sized Schur complement solved densely;
    * :func:`solve_block_tridiagonal`: H block tridiagonal (consecutive frames coupled), block Cholesky.

Any sparse H (mesh regularisers, tied parameters): :func:`solve_sparse_damped` (SuperLU).
:class:`BlockLinearisation` and :class:`SparseLinearisation` hold normal equations for the LM core
(:class:`solvers.optim.lm.Linearisation`).
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy import sparse
from scipy.sparse import linalg as sparse_linalg

from ..arrays import BoolArray, FloatArray


def solve_schur(
    diag: FloatArray, off1: FloatArray, off2: FloatArray, rhs: FloatArray, n_global: int
) -> FloatArray:
    """Solve ``H h = rhs`` for block diagonal H with a banded coupling of the global parameters.

    Each frame's local parameters (all but the first G = ``n_global``) appear only in that frame's
    diagonal block, so they are eliminated frame by frame (one batched solve); the Schur complement on the
    global parameters is a GF × GF banded system, solved densely (a window has at most a few hundred
    frames). Then the local parameters are recovered (batched). Exact, with the cost linear in F for the
    per-frame part.

    Args:
        diag: (F, n, n) ``H[k, k]``, symmetric positive definite, n > G.
        off1: (F - 1, G, G) ``H[k, k + 1]`` on the global parameters (the rest of the block is zero).
        off2: (F - 2, G, G) ``H[k, k + 2]`` on the global parameters.
        rhs: (F * n,) right-hand side.
        n_global: G, the leading parameters of each frame that are coupled in time.

    Returns:
        (F * n,) float64 solution.

    Raises:
        numpy.linalg.LinAlgError: H is singular.
    """
    g = n_global
    f, n = diag.shape[:2]
    b = rhs.reshape(f, n)
    a_gg, a_gl, a_ll = diag[:, :g, :g], diag[:, :g, g:], diag[:, g:, g:]
    rhs_l = np.concatenate([a_gl.transpose(0, 2, 1), b[:, g:, None]], axis=2)  # (F, n - G, G + 1)
    sol = np.linalg.solve(a_ll, rhs_l)
    x_lg, x_lb = sol[..., :g], sol[..., g]
    s_diag = a_gg - a_gl @ x_lg  # (F, G, G)
    s_rhs = b[:, :g] - (a_gl @ x_lb[..., None])[..., 0]  # (F, G)
    big = np.zeros((f, g, f, g))
    k = np.arange(f)
    big[k, :, k, :] = s_diag
    if f > 1:
        big[k[:-1], :, k[:-1] + 1, :] = off1
        big[k[:-1] + 1, :, k[:-1], :] = off1.transpose(0, 2, 1)
    if f > 2:
        big[k[:-2], :, k[:-2] + 2, :] = off2
        big[k[:-2] + 2, :, k[:-2], :] = off2.transpose(0, 2, 1)
    h_g = np.linalg.solve(big.reshape(f * g, f * g), s_rhs.ravel()).reshape(f, g)
    h_l = x_lb - (x_lg @ h_g[..., None])[..., 0]
    out: FloatArray = np.concatenate([h_g, h_l], axis=1).ravel()
    return out


def solve_block_tridiagonal(diag: FloatArray, off: FloatArray, rhs: FloatArray) -> FloatArray:
    """Solve the SPD block-tridiagonal system (``H[k, k+1] = off[k]``) by block Cholesky, frame by frame.

    scipy.linalg's banded Cholesky is as fast alone but its separate OpenBLAS thread pool then fights
    numpy's (the caller's batched products slow down); SuperLU is slower.

    Args:
        diag: (F, m, m) ``H[k, k]``.
        off: (F - 1, m, m) ``H[k, k + 1]`` (``H[k + 1, k]`` is its transpose).
        rhs: (F * m,) right-hand side.

    Returns:
        (F * m,) float64 solution.

    Raises:
        numpy.linalg.LinAlgError: not positive definite.
    """
    n, m = diag.shape[:2]
    inv_l = np.empty_like(diag)  # L[k, k]^-1
    low = np.empty_like(off)  # L[k+1, k]
    y = rhs.reshape(n, m).copy()
    for k in range(n):
        a = diag[k]
        if k:
            c = off[k - 1].T @ inv_l[k - 1].T  # L[k, k-1] = H[k, k-1] L[k-1, k-1]^-T
            low[k - 1] = c
            a = a - c @ c.T
            y[k] -= c @ y[k - 1]
        inv_l[k] = np.linalg.inv(np.linalg.cholesky(a))
        y[k] = inv_l[k] @ y[k]
    for k in range(n - 1, -1, -1):
        if k < n - 1:
            y[k] -= low[k].T @ y[k + 1]
        y[k] = inv_l[k].T @ y[k]
    out: FloatArray = y.ravel()
    return out


def solve_sparse_damped(
    hessian: sparse.csr_matrix, gradient: FloatArray, damping: FloatArray, active: BoolArray | None = None
) -> FloatArray:
    """Step h (m,) of ``(H + diag(damping)) h = −g`` over the active parameters (0 elsewhere), by SuperLU.

    Args:
        hessian: (m, m) sparse H.
        gradient: (m,) g.
        damping: (m,) damping added to the diagonal.
        active: (m,) the parameters that move; None: all.

    Returns:
        (m,) float64 step.

    Raises:
        numpy.linalg.LinAlgError: the damped system is singular.
    """
    if active is None:
        a = hessian + sparse.diags(damping)
        rhs = -gradient
    else:
        idx = np.flatnonzero(active)
        a = hessian[idx][:, idx] + sparse.diags(damping[idx])
        rhs = -gradient[idx]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sparse_linalg.MatrixRankWarning)
        step: FloatArray = sparse_linalg.spsolve(a.tocsc(), rhs)
    if not np.all(np.isfinite(step)):
        raise np.linalg.LinAlgError("singular damped system")
    if active is None:
        return step
    out = np.zeros(gradient.size)
    out[idx] = step
    return out


class SparseLinearisation:
    """Sparse normal equations for the LM core, damped systems solved by :func:`solve_sparse_damped`.

    Attributes:
        hessian: (m, m) sparse H.
        gradient: (m,) float64 g.
        diagonal: (m,) float64 diag H.
        cost: the cost at the linearisation point under its data, or None (see the LM core).
        active: (m,) bool, the parameters that move (None: all).
    """

    def __init__(
        self,
        hessian: sparse.csr_matrix,
        gradient: FloatArray,
        cost: float | None = None,
        active: BoolArray | None = None,
    ) -> None:
        self.hessian = hessian
        self.gradient = gradient
        self.diagonal: FloatArray = hessian.diagonal()
        self.cost = cost
        self.active = active

    def solve(self, damping: FloatArray | float) -> FloatArray:
        """(m,) step of the damped system (a scalar damping is spread over the diagonal)."""
        return solve_sparse_damped(
            self.hessian, self.gradient, np.broadcast_to(damping, self.gradient.shape), self.active
        )

    def predicted_decrease(self, step: FloatArray, damping: FloatArray | float) -> float:
        """The damped quadratic model's decrease ``½ hᵀ(d h − g)`` for an (m,) step in the solved space."""
        return 0.5 * float(step @ (damping * step - self.gradient))


class BlockLinearisation:
    """Normal equations whose damping lands on (F, m, m) diagonal blocks; subclasses solve the system.

    Attributes:
        blocks: (F, m, m) float64 diagonal blocks ``H[k, k]``.
        gradient: (F * m,) float64 g.
        diagonal: (F * m,) float64 diag H.
        cost: None (the evaluated cost is kept).
    """

    cost: float | None = None

    def __init__(self, blocks: FloatArray, gradient: FloatArray) -> None:
        self.blocks = blocks
        self.gradient = gradient
        self._idx = np.arange(blocks.shape[1])
        self.diagonal: FloatArray = blocks[:, self._idx, self._idx].ravel()

    def damped_blocks(self, damping: FloatArray | float) -> FloatArray:
        """(F, m, m) copy of the blocks with the damping, scalar or (F * m,), added to their diagonals."""
        out = self.blocks.copy()
        idx = self._idx
        out[:, idx, idx] += damping if isinstance(damping, float) else damping.reshape(-1, idx.size)
        return out
