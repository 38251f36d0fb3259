"""Structured solves of damped Gauss-Newton normal equations ``H h = rhs`` (symmetric positive definite).

No bpy. numpy's LAPACK for the dense structures: mixing in scipy.linalg's separate OpenBLAS makes both
thread pools spin against each other on small matrices.

Structures of a window of F frames with n parameters each (frame-major vectors, ``x = (x_0, …)``):
    * :func:`solve_schur`: H block diagonal in each frame's local parameters, the first G (global) ones
      of each frame coupled to the next two frames' (a pentadiagonal band); the locals are eliminated
      frame by frame and the GF-sized Schur complement, block pentadiagonal, solved by block Cholesky
      (:func:`solve_block_pentadiagonal`);
    * :func:`solve_frames`: the same without coupling between frames (F independent systems);
    * :func:`solve_block_tridiagonal`: H block tridiagonal (consecutive frames coupled), block Cholesky.

A frame's local parameters may split further into groups that no residual couples (a body's legs, arms and
head, given the root): :func:`block_groups` finds them from the sparsity pattern and both Schur solvers
then solve each group's block alone (batched over frames and over groups of one size).

Any sparse H (mesh regularisers, tied parameters): :func:`solve_sparse_damped` (SuperLU).
:class:`BlockLinearisation` and :class:`SparseLinearisation` hold normal equations for the LM core
(:class:`solvers.optim.lm.Linearisation`).
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph
from scipy.sparse import linalg as sparse_linalg

from ..arrays import BoolArray, FloatArray, IntArray

#: Index groups of :func:`block_groups`: one (C, s) int64 array per block size s, C blocks of that size.
BlockGroups = tuple[IntArray, ...]


def block_groups(pattern: BoolArray) -> BlockGroups:
    """The diagonal blocks of a symmetric matrix that no entry couples, from its sparsity pattern.

    The connected components of the pattern's graph (parameter i linked to j where ``pattern[i, j]``),
    grouped by size so that the blocks of one size are solved in one batched call.

    Args:
        pattern: (m, m) bool, True wherever the matrix may be nonzero (made symmetric here).

    Returns:
        One (C, s) int64 array per distinct block size s (ascending), each row a block's indices, ascending.
    """
    p = np.asarray(pattern, dtype=bool)
    _, labels = csgraph.connected_components(sparse.csr_matrix(p | p.T), directed=False)
    sizes = np.bincount(labels)
    order = np.argsort(labels, kind="stable")  # indices ascending within each component
    members = np.split(order, np.cumsum(sizes)[:-1])
    return tuple(
        np.stack([members[c] for c in np.flatnonzero(sizes == s)]).astype(np.int64) for s in np.unique(sizes)
    )


def solve_blocks(a: FloatArray, rhs: FloatArray, groups: BlockGroups | None) -> FloatArray:
    """Solve the batched systems ``a x = rhs`` whose matrices are block diagonal under ``groups``.

    Args:
        a: (F, m, m) matrices; entries outside the groups' blocks are taken as zero (never read).
        rhs: (F, m, r) right-hand sides.
        groups: :func:`block_groups` of the pattern of ``a``; None solves the full (m, m) systems.

    Returns:
        (F, m, r) float64 solutions.

    Raises:
        numpy.linalg.LinAlgError: a block is singular.
    """
    if groups is None:
        full: FloatArray = np.linalg.solve(a, rhs)
        return full
    out = np.empty(rhs.shape)
    for idx in groups:
        out[:, idx] = np.linalg.solve(a[:, idx[:, :, None], idx[:, None, :]], rhs[:, idx])
    return out


def _eliminate_locals(
    diag: FloatArray, b: FloatArray, g: int, groups: BlockGroups | None
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Per-frame elimination of the local parameters of (F, n, n) blocks and (F, n) right-hand sides.

    Returns:
        ``A_ll⁻¹ A_lg`` (F, n - G, G), ``A_ll⁻¹ b_l`` (F, n - G), the Schur complements (F, G, G) and their
        right-hand sides (F, G).
    """
    a_gg, a_gl, a_ll = diag[:, :g, :g], diag[:, :g, g:], diag[:, g:, g:]
    rhs_l = np.concatenate([a_gl.transpose(0, 2, 1), b[:, g:, None]], axis=2)  # (F, n - G, G + 1)
    sol = solve_blocks(a_ll, rhs_l, groups)
    x_lg, x_lb = sol[..., :g], sol[..., g]
    s_diag = a_gg - a_gl @ x_lg  # (F, G, G)
    s_rhs = b[:, :g] - (a_gl @ x_lb[..., None])[..., 0]  # (F, G)
    return x_lg, x_lb, s_diag, s_rhs


def solve_schur(
    diag: FloatArray,
    off1: FloatArray,
    off2: FloatArray,
    rhs: FloatArray,
    n_global: int,
    groups: BlockGroups | None = None,
) -> FloatArray:
    """Solve ``H h = rhs`` for block diagonal H with a banded coupling of the global parameters.

    Each frame's local parameters (all but the first G = ``n_global``) appear only in that frame's
    diagonal block, so they are eliminated frame by frame (batched solves, one per block size of
    ``groups``); the Schur complement on the global parameters is a GF × GF block pentadiagonal system,
    solved by :func:`solve_block_pentadiagonal`. Then the local parameters are recovered (batched). Exact,
    with the cost linear in F.

    Args:
        diag: (F, n, n) ``H[k, k]``, symmetric positive definite, n > G.
        off1: (F - 1, G, G) ``H[k, k + 1]`` on the global parameters (the rest of the block is zero).
        off2: (F - 2, G, G) ``H[k, k + 2]`` on the global parameters.
        rhs: (F * n,) right-hand side.
        n_global: G, the leading parameters of each frame that are coupled in time.
        groups: :func:`block_groups` of the local (n - G, n - G) block's pattern; None: one dense block.

    Returns:
        (F * n,) float64 solution.

    Raises:
        numpy.linalg.LinAlgError: H is singular (or its Schur complement not positive definite).
    """
    g = n_global
    f, n = diag.shape[:2]
    x_lg, x_lb, s_diag, s_rhs = _eliminate_locals(diag, rhs.reshape(f, n), g, groups)
    h_g = solve_block_pentadiagonal(s_diag, off1, off2, s_rhs.ravel()).reshape(f, g)
    h_l = x_lb - (x_lg @ h_g[..., None])[..., 0]
    out: FloatArray = np.concatenate([h_g, h_l], axis=1).ravel()
    return out


def solve_frames(diag: FloatArray, rhs: FloatArray, n_global: int, groups: BlockGroups | None) -> FloatArray:
    """Solve F independent systems ``diag[k] h_k = rhs_k`` by eliminating each frame's local groups.

    :func:`solve_schur` without coupling between frames: the locals of each (n, n) block are eliminated
    group by group, then the (G, G) Schur complements are solved (batched).

    Args:
        diag: (F, n, n) matrices, symmetric positive definite, n > G.
        rhs: (F, n) right-hand sides.
        n_global: G, the leading parameters of each block, coupled to every group.
        groups: :func:`block_groups` of the local (n - G, n - G) block's pattern; None: one dense block.

    Returns:
        (F, n) float64 solutions.

    Raises:
        numpy.linalg.LinAlgError: a block is singular.
    """
    x_lg, x_lb, s_diag, s_rhs = _eliminate_locals(diag, rhs, n_global, groups)
    h_g = np.linalg.solve(s_diag, s_rhs[..., None])[..., 0]
    h_l = x_lb - (x_lg @ h_g[..., None])[..., 0]
    out: FloatArray = np.concatenate([h_g, h_l], axis=1)
    return out


def solve_block_pentadiagonal(
    diag: FloatArray, off1: FloatArray, off2: FloatArray, rhs: FloatArray
) -> FloatArray:
    """Solve the SPD block-pentadiagonal system (``H[k, k+1] = off1[k]``, ``H[k, k+2] = off2[k]``).

    Pairs of consecutive frames make it block tridiagonal in (2m, 2m) blocks (an odd F is padded with an
    uncoupled identity block), solved by :func:`solve_block_tridiagonal`.

    Args:
        diag: (F, m, m) ``H[k, k]``.
        off1: (F - 1, m, m) ``H[k, k + 1]``.
        off2: (F - 2, m, m) ``H[k, k + 2]`` (``H[k + d, k]`` are the transposes).
        rhs: (F * m,) right-hand side.

    Returns:
        (F * m,) float64 solution.

    Raises:
        numpy.linalg.LinAlgError: not positive definite.
    """
    f, m = diag.shape[:2]
    if f == 1:
        one: FloatArray = np.linalg.solve(diag[0], rhs)
        return one
    n = (f + 1) // 2
    d = np.zeros((2 * n, m, m))
    d[:f] = diag
    d[f:] = np.eye(m)
    o1 = np.zeros((2 * n - 1, m, m))
    o1[: f - 1] = off1
    o2 = np.zeros((max(2 * n - 2, 0), m, m))
    o2[: max(f - 2, 0)] = off2
    pair = np.zeros((n, 2, m, 2, m))  # H over frames (2k, 2k + 1)
    pair[:, 0, :, 0] = d[0::2]
    pair[:, 1, :, 1] = d[1::2]
    pair[:, 0, :, 1] = o1[0::2]
    pair[:, 1, :, 0] = o1[0::2].transpose(0, 2, 1)
    cross = np.zeros((max(n - 1, 0), 2, m, 2, m))  # H[(2k, 2k + 1), (2k + 2, 2k + 3)]
    cross[:, 0, :, 0] = o2[0::2]
    cross[:, 1, :, 0] = o1[1::2]
    cross[:, 1, :, 1] = o2[1::2]
    b = np.zeros(2 * n * m)
    b[: f * m] = rhs
    x = solve_block_tridiagonal(pair.reshape(n, 2 * m, 2 * m), cross.reshape(-1, 2 * m, 2 * m), b)
    out: FloatArray = x[: f * m]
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
