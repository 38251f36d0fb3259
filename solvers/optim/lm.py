"""Levenberg-Marquardt with Nielsen's damping update, for one coupled system or many independent blocks.

No bpy. The caller owns the problem: it evaluates its cost, forms its Gauss-Newton normal equations
``H = JᵀJ``, ``g = Jᵀr`` in whatever structure it has and solves the damped system
``(H + diag(d)) h = −g`` (:mod:`.linalg` has the structured solvers). This module owns the loop: the
damping ``d = λ · scale`` (:func:`damping_scale`), the gain ratio ``ρ = actual / predicted decrease``,
Nielsen's update of λ (``λ ← λ max(1/3, 1 − (2ρ − 1)³)`` on an accepted step, ``λ ← λ ν, ν ← 2ν`` on a
rejected one), the stopping tests and the :class:`SolveStatus` they give.

Stopping tests, in the order they are checked:
    * ``max |g| < gtol`` at a linearisation: CONVERGED;
    * an accepted step with ``|h| <= xtol (|x| + xtol)`` or a cost decrease ``<= ftol · cost``: CONVERGED;
    * λ above ``max_damping`` after a rejected step: STALLED (no step lowers the cost; the point is not
      shown to be a minimum) — after a failed factorisation: FAILED;
    * ``max_iterations`` linearisations: MAX_ITERATIONS.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Literal, NamedTuple, Protocol, TypeVar

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
StateT = TypeVar("StateT")
DampingMode = Literal["identity", "marquardt"]


class SolveStatus(StrEnum):
    """How a solve ended (one window, one frame batch, one stage).

    CONVERGED: a stopping tolerance was met. MAX_ITERATIONS: the linearisation budget ran out first.
    STALLED: the damping ran away (above ``max_damping``) without a step that lowers the cost.
    FAILED: non-finite parameters or cost, or the damped system could not be factorised.
    """

    CONVERGED = "CONVERGED"
    MAX_ITERATIONS = "MAX_ITERATIONS"
    STALLED = "STALLED"
    FAILED = "FAILED"


class LMOptions(NamedTuple):
    """Stopping and damping settings of the core.

    Attributes:
        max_iterations: linearisations.
        ftol: stop when an accepted step lowers the cost by at most ``ftol`` times the cost.
        xtol: stop when an accepted step is at most ``xtol (|x| + xtol)`` long.
        gtol: stop when ``max |g|`` falls below this.
        damping0: initial λ (relative to the damping scale).
        damping: ``"identity"``: scale = ``max(diag H)`` (running maximum over linearisations, at least
            1e-12), a spherical trust region; ``"marquardt"``: scale = the running maximum of each
            diagonal entry, floored at 1e-9 of its largest.
        max_damping: λ above which the solve stops as STALLED (FAILED after a failed factorisation).
    """

    max_iterations: int = 100
    ftol: float = 1e-8
    xtol: float = 1e-8
    gtol: float = 1e-10
    damping0: float = 1e-3
    damping: DampingMode = "identity"
    max_damping: float = 1e16


@dataclass(frozen=True)
class LMResult:
    """The end of one solve.

    Attributes:
        x: (n,) float64 parameters at the last accepted step.
        status: how it ended.
        n_linearisations: normal-equation builds.
        n_evaluations: cost evaluations (the start included).
        cost: the cost at ``x``.
    """

    x: FloatArray
    status: SolveStatus
    n_linearisations: int
    n_evaluations: int
    cost: float


class Linearisation(Protocol):
    """The normal equations of one problem at one point, in the space the step is solved in.

    Attributes:
        gradient: (m,) float64 ``g = Jᵀr``.
        diagonal: (m,) float64 ``diag H`` (what the damping scale is taken from).
    """

    gradient: FloatArray
    diagonal: FloatArray

    def solve(self, damping: FloatArray | float) -> FloatArray:
        """(m,) step h of ``(H + diag(damping)) h = −g``; raises numpy.linalg.LinAlgError if singular."""
        ...

    def predicted_decrease(self, step: FloatArray, damping: FloatArray | float) -> float:
        """Cost decrease the damped quadratic model predicts for the taken (n,) ``step`` (cost's units)."""
        ...


class LMModel(Protocol[StateT]):
    """A least-squares problem for :func:`levenberg_marquardt`; ``StateT`` is whatever it caches per point."""

    def evaluate(self, x: FloatArray) -> tuple[StateT, float]:
        """The state and cost at (n,) x."""
        ...

    def linearise(self, x: FloatArray, state: StateT) -> Linearisation:
        """The normal equations at x (its state given)."""
        ...

    def apply(self, x: FloatArray, step: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The trial point of a solved (m,) step and the (n,) step taken (expanded, projected on bounds)."""
        ...


def damping_scale(dmax: FloatArray, mode: DampingMode) -> FloatArray | float:
    """The damping scale from the running maximum ``dmax`` (n,) of ``diag H`` (see :class:`LMOptions`)."""
    if mode == "marquardt":
        out: FloatArray = np.maximum(dmax, 1e-9 * max(float(dmax.max()), 1e-12))
        return out
    return max(float(dmax.max()), 1e-12)


def levenberg_marquardt(model: LMModel[StateT], x0: FloatArray, options: LMOptions) -> LMResult:
    """Minimise the model's cost from x0 (see the module docstring for the loop and its stopping tests).

    Args:
        model: the problem.
        x0: (n,) float64 start (copied).
        options: stopping and damping settings.

    Returns:
        LMResult; the caller marks non-finite results FAILED.
    """
    x = x0.copy()
    state, cost = model.evaluate(x)
    n_eval, n_lin = 1, 0
    lam, nu = options.damping0, 2.0
    dmax: FloatArray | None = None
    for _ in range(options.max_iterations):
        lin = model.linearise(x, state)
        n_lin += 1
        g = lin.gradient
        if float(np.max(np.abs(g), initial=0.0)) < options.gtol:
            return LMResult(x, SolveStatus.CONVERGED, n_lin, n_eval, cost)
        diagonal = lin.diagonal
        dmax = np.maximum(np.zeros(diagonal.size) if dmax is None else dmax, diagonal)
        scale = damping_scale(dmax, options.damping)
        while True:
            damping = lam * scale
            try:
                h = lin.solve(damping)
            except np.linalg.LinAlgError:  # not positive definite: damp more
                lam, nu = lam * nu, nu * 2.0
                if lam > options.max_damping:
                    return LMResult(x, SolveStatus.FAILED, n_lin, n_eval, cost)
                continue
            x_new, step = model.apply(x, h)
            state_new, cost_new = model.evaluate(x_new)
            n_eval += 1
            predicted = lin.predicted_decrease(step, damping)
            rho = (cost - cost_new) / predicted if predicted > 0.0 else -1.0
            if rho > 0.0 and np.isfinite(cost_new):
                small_step = np.linalg.norm(step) <= options.xtol * (np.linalg.norm(x) + options.xtol)
                small_gain = cost - cost_new <= options.ftol * cost
                x, state, cost = x_new, state_new, cost_new
                lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
                if small_step or small_gain:
                    return LMResult(x, SolveStatus.CONVERGED, n_lin, n_eval, cost)
                break
            lam, nu = lam * nu, nu * 2.0
            if lam > options.max_damping:
                return LMResult(x, SolveStatus.STALLED, n_lin, n_eval, cost)
    return LMResult(x, SolveStatus.MAX_ITERATIONS, n_lin, n_eval, cost)


# --------------------------------------------------------------------------------------------------
# Many independent problems at once (dense blocks, batched solves)
# --------------------------------------------------------------------------------------------------


class BatchModel(Protocol[StateT]):
    """B independent least-squares problems of n parameters each, for :func:`batched_levenberg_marquardt`."""

    def state(self, x: FloatArray) -> StateT:
        """The state at (B, n) x."""
        ...

    def costs(self, state: StateT) -> FloatArray:
        """(B,) cost of each problem."""
        ...

    def normal_equations(self, state: StateT) -> tuple[FloatArray, FloatArray]:
        """(B, n, n) H and (B, n) g of each problem."""
        ...

    def project(self, x: FloatArray) -> FloatArray:
        """(B, n) trial point onto the feasible set (the identity without bounds)."""
        ...


@dataclass(frozen=True)
class BatchResult:
    """The end of a batched solve.

    Attributes:
        x: (B, n) float64 parameters.
        n_linearisations: batched normal-equation builds.
        converged: (B,) bool, the problems that met a tolerance.
        stalled: (B,) bool, the problems whose damping ran away.
    """

    x: FloatArray
    n_linearisations: int
    converged: BoolArray
    stalled: BoolArray

    @property
    def status(self) -> SolveStatus:
        """MAX_ITERATIONS if any problem is unfinished, else STALLED if any stalled, else CONVERGED."""
        if not np.all(self.converged | self.stalled):
            return SolveStatus.MAX_ITERATIONS
        return SolveStatus.STALLED if self.stalled.any() else SolveStatus.CONVERGED


def batched_levenberg_marquardt(
    model: BatchModel[StateT], x0: FloatArray, options: LMOptions, *, max_tries: int = 8
) -> BatchResult:
    """Levenberg-Marquardt on B independent problems at once, each with its own damping.

    Every linearisation builds all unfinished problems' dense (n, n) normal equations together and
    solves them in one batched ``numpy.linalg.solve``; each problem accepts or rejects its own step,
    with up to ``max_tries`` damping increases per linearisation (all rejected problems together).

    Args:
        model: the problems.
        x0: (B, n) float64 start (copied).
        options: as :func:`levenberg_marquardt` (a failed factorisation only raises the damping).
        max_tries: damped solves per linearisation.

    Returns:
        BatchResult.
    """
    b, n = x0.shape
    x = x0.copy()
    state = model.state(x)
    cost = model.costs(state)
    lam = np.full(b, options.damping0)
    nu = np.full(b, 2.0)
    dmax = np.zeros((b, n))
    done = np.zeros(b, dtype=bool)
    stalled = np.zeros(b, dtype=bool)
    idx = np.arange(n)
    n_lin = 0
    for _ in range(options.max_iterations):
        if done.all():
            break
        n_lin += 1
        hess, g = model.normal_equations(state)
        done |= np.max(np.abs(g), axis=1) < options.gtol
        dmax = np.maximum(dmax, hess[:, idx, idx])
        if options.damping == "marquardt":
            scale = np.maximum(dmax, 1e-9 * np.maximum(dmax.max(axis=1, keepdims=True), 1e-12))
        else:
            scale = np.broadcast_to(np.maximum(dmax.max(axis=1, keepdims=True), 1e-12), (b, n))
        pending = ~done
        for _inner in range(max_tries):
            if not pending.any():
                break
            a = hess[pending].copy()
            a[:, idx, idx] += lam[pending, None] * scale[pending]
            try:
                h = np.linalg.solve(a, -g[pending][..., None])[..., 0]
            except np.linalg.LinAlgError:
                lam[pending] *= nu[pending]
                nu[pending] *= 2.0
                continue
            x_new = x.copy()
            x_new[pending] += h
            x_new = model.project(x_new)
            hh = (x_new - x)[pending]
            cost_new = model.costs(model.state(x_new))
            pred = 0.5 * np.sum(hh * (lam[pending, None] * scale[pending] * hh - g[pending]), axis=1)
            gain = cost[pending] - cost_new[pending]
            rho = np.where(pred > 0, gain / np.where(pred > 0, pred, 1.0), -1.0)
            ok = rho > 0
            rows = np.nonzero(pending)[0]
            acc = rows[ok]
            if acc.size:
                small_step = np.linalg.norm(hh[ok], axis=1) <= options.xtol * (
                    np.linalg.norm(x[acc], axis=1) + options.xtol
                )
                small_gain = gain[ok] <= options.ftol * cost[acc]
                x[acc] = x_new[acc]
                cost[acc] = cost_new[acc]
                lam[acc] *= np.maximum(1.0 / 3.0, 1.0 - (2.0 * rho[ok] - 1.0) ** 3)
                nu[acc] = 2.0
                done[acc] |= small_step | small_gain
            rej = rows[~ok]
            lam[rej] *= nu[rej]
            nu[rej] *= 2.0
            stalled[rej] |= ~done[rej] & (lam[rej] > options.max_damping)
            done[rej] |= lam[rej] > options.max_damping
            pending = np.zeros(b, dtype=bool)
            pending[rej] = ~done[rej]
            state = model.state(x) if acc.size else state
    return BatchResult(x, n_lin, done & ~stalled, stalled)
