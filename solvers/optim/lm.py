"""Levenberg-Marquardt for one coupled system or many independent blocks.

No bpy. The caller owns the problem: it evaluates its cost, forms its Gauss-Newton normal equations
``H = JᵀJ``, ``g = Jᵀr`` in whatever structure it has and solves the damped system
``(H + diag(d)) h = −g`` (:mod:`.linalg` has the structured solvers). This module owns the loop: the
damping ``d = λ · scale`` (:func:`damping_scale`), the acceptance of a step, the update of λ, the
stopping tests and the :class:`SolveStatus` they give.

Two update rules (:attr:`LMOptions.update`):
    * ``"nielsen"``: a step is accepted when the gain ratio ``ρ = actual / predicted decrease`` is
      positive; ``λ ← λ max(1/3, 1 − (2ρ − 1)³)`` on an accepted step, ``λ ← λ ν, ν ← 2ν`` on a rejected
      one or a failed factorisation;
    * ``"fixed"``: a step is accepted whenever the cost drops; ``λ ← max(λ / decrease, min_damping)`` on
      an accepted step, ``λ ← λ · increase`` on a rejected one or a failed factorisation, at most
      ``max_tries`` damped solves per linearisation.

A linearisation may carry its own cost (:attr:`Linearisation.cost`): problems that re-match their data
at every linearisation (ICP-style) measure the current point afresh, and the trial steps of that
linearisation are compared with it.

Stopping tests, in the order they are checked:
    * ``max |g| < gtol`` at a linearisation: CONVERGED;
    * an accepted step with a cost decrease ``<= ftol · cost``, or the ``small_steps``-th accepted small
      step in a row (``|h| <= xtol (|x| + xtol)``, or the caller's own test): CONVERGED;
    * no accepted step: STALLED (the point is not shown to be a minimum) — under ``"nielsen"`` when λ
      passes ``max_damping`` after a rejected step (after a failed factorisation: FAILED), under
      ``"fixed"`` when ``max_tries`` solves are spent;
    * ``max_iterations`` linearisations: MAX_ITERATIONS.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Literal, NamedTuple, Protocol, TypeVar

import numpy as np

from ..arrays import BoolArray, FloatArray

StateT = TypeVar("StateT")
DampingMode = Literal["identity", "marquardt", "shifted"]
UpdateRule = Literal["nielsen", "fixed"]
#: ``small_step(step, x)``: whether an accepted (n,) step from (n,) x counts as small.
SmallStepTest = Callable[[FloatArray, FloatArray], bool]
#: ``solve(a, rhs)``: (b, n) solutions of (b, n, n) damped systems with (b, n) right-hand sides.
BatchSolve = Callable[[FloatArray, FloatArray], FloatArray]

log = logging.getLogger(__name__)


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
            diagonal entry, floored at 1e-9 of its largest; ``"shifted"``: scale = this linearisation's
            ``diag H + 1`` (no running maximum).
        max_damping: ``"nielsen"``: λ above which the solve stops as STALLED (FAILED after a failed
            factorisation).
        update: ``"nielsen"`` or ``"fixed"`` (see the module docstring).
        decrease: ``"fixed"``: λ is divided by this on an accepted step.
        increase: ``"fixed"``: λ is multiplied by this on a rejected step or a failed factorisation.
        min_damping: ``"fixed"``: the smallest λ.
        max_tries: ``"fixed"``: damped solves per linearisation before the solve stops as STALLED.
        small_steps: accepted small steps in a row that stop the solve as CONVERGED.
    """

    max_iterations: int = 100
    ftol: float = 1e-8
    xtol: float = 1e-8
    gtol: float = 1e-10
    damping0: float = 1e-3
    damping: DampingMode = "identity"
    max_damping: float = 1e16
    update: UpdateRule = "nielsen"
    decrease: float = 3.0
    increase: float = 4.0
    min_damping: float = 1e-9
    max_tries: int = 10
    small_steps: int = 1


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
        cost: the cost at the linearisation point under this linearisation's data (it replaces the
            evaluated one), or None to keep the evaluated cost.
    """

    gradient: FloatArray
    diagonal: FloatArray
    cost: float | None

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


def fixed_rule_options(
    max_iterations: int,
    damping: DampingMode,
    *,
    min_damping: float = 1e-9,
    max_tries: int = 10,
    small_steps: int = 1,
) -> LMOptions:
    """Options of an ICP-style fit: the ``"fixed"`` rule and none of the core's tolerance tests.

    λ starts at 1e-3 (÷ 3 on an accepted step, × 4 on a rejected try); ftol = xtol = gtol = 0, so the
    solve ends on the caller's small-step test, a stall or the linearisation budget.
    """
    return LMOptions(
        max_iterations=max_iterations,
        ftol=0.0,
        xtol=0.0,
        gtol=0.0,
        damping0=1e-3,
        damping=damping,
        update="fixed",
        min_damping=min_damping,
        max_tries=max_tries,
        small_steps=small_steps,
    )


def damping_scale(dmax: FloatArray, mode: DampingMode) -> FloatArray | float:
    """The damping scale from the running maximum ``dmax`` (n,) of ``diag H`` (see :class:`LMOptions`)."""
    if mode == "marquardt":
        out: FloatArray = np.maximum(dmax, 1e-9 * max(float(dmax.max()), 1e-12))
        return out
    return max(float(dmax.max()), 1e-12)


class _Damping:
    """λ and Nielsen's ν of one solve."""

    def __init__(self, lam: float) -> None:
        self.lam = lam
        self.nu = 2.0

    def reject(self, options: LMOptions) -> None:
        if options.update == "fixed":
            self.lam *= options.increase
        else:
            self.lam, self.nu = self.lam * self.nu, self.nu * 2.0

    def accept(self, options: LMOptions, rho: float) -> None:
        if options.update == "fixed":
            self.lam = max(self.lam / options.decrease, options.min_damping)
        else:
            self.lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            self.nu = 2.0


def _try_steps(
    model: LMModel[StateT],
    lin: Linearisation,
    x: FloatArray,
    cost: float,
    scale: FloatArray | float,
    damp: _Damping,
    options: LMOptions,
) -> tuple[tuple[FloatArray, StateT, float, FloatArray] | None, SolveStatus, int]:
    """Damped solves at one linearisation until one is accepted or the update rule gives up.

    Returns:
        The accepted (x, state, cost, step taken) or None, the status the solve ends with when none
        was accepted, and the cost evaluations.
    """
    fixed = options.update == "fixed"
    n_eval = 0
    n_tries = 0
    while not fixed or n_tries < options.max_tries:
        n_tries += 1
        damping = damp.lam * scale
        try:
            h = lin.solve(damping)
        except np.linalg.LinAlgError:  # not positive definite: damp more
            damp.reject(options)
            if not fixed and damp.lam > options.max_damping:
                return None, SolveStatus.FAILED, n_eval
            continue
        x_new, step = model.apply(x, h)
        state_new, cost_new = model.evaluate(x_new)
        n_eval += 1
        if fixed:
            rho = 1.0 if np.isfinite(cost_new) and cost_new < cost else -1.0
        else:
            predicted = lin.predicted_decrease(step, damping)
            rho = (cost - cost_new) / predicted if predicted > 0.0 else -1.0
        if rho > 0.0 and np.isfinite(cost_new):
            damp.accept(options, rho)
            return (x_new, state_new, cost_new, step), SolveStatus.CONVERGED, n_eval
        damp.reject(options)
        if not fixed and damp.lam > options.max_damping:
            return None, SolveStatus.STALLED, n_eval
    return None, SolveStatus.STALLED, n_eval


def levenberg_marquardt(
    model: LMModel[StateT], x0: FloatArray, options: LMOptions, *, small_step: SmallStepTest | None = None
) -> LMResult:
    """Minimise the model's cost from x0 (see the module docstring for the loop and its stopping tests).

    Args:
        model: the problem.
        x0: (n,) float64 start (copied).
        options: stopping, damping and update settings.
        small_step: the test of a small accepted step (default: ``|h| <= xtol (|x| + xtol)``).

    Returns:
        LMResult; the caller marks non-finite results FAILED.
    """
    x = x0.copy()
    state, cost = model.evaluate(x)
    n_eval, n_lin, n_small = 1, 0, 0
    damp = _Damping(options.damping0)
    dmax: FloatArray | None = None
    for _ in range(options.max_iterations):
        lin = model.linearise(x, state)
        n_lin += 1
        if lin.cost is not None:
            cost = lin.cost
        if float(np.max(np.abs(lin.gradient), initial=0.0)) < options.gtol:
            return LMResult(x, SolveStatus.CONVERGED, n_lin, n_eval, cost)
        diagonal = lin.diagonal
        dmax = np.maximum(np.zeros(diagonal.size) if dmax is None else dmax, diagonal)
        scale = diagonal + 1.0 if options.damping == "shifted" else damping_scale(dmax, options.damping)
        accepted, status, n_trials = _try_steps(model, lin, x, cost, scale, damp, options)
        n_eval += n_trials
        if accepted is None:
            return LMResult(x, status, n_lin, n_eval, cost)
        x_new, state_new, cost_new, step = accepted
        if small_step is None:
            small = bool(np.linalg.norm(step) <= options.xtol * (np.linalg.norm(x) + options.xtol))
        else:
            small = small_step(step, x)
        n_small = n_small + 1 if small else 0
        small_gain = cost - cost_new <= options.ftol * cost
        log.debug("LM linearisation %d: cost %.6g -> %.6g, damping %.2g", n_lin, cost, cost_new, damp.lam)
        x, state, cost = x_new, state_new, cost_new
        if n_small >= options.small_steps or small_gain:
            return LMResult(x, SolveStatus.CONVERGED, n_lin, n_eval, cost)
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
    model: BatchModel[StateT],
    x0: FloatArray,
    options: LMOptions,
    *,
    max_tries: int = 8,
    solve: BatchSolve | None = None,
) -> BatchResult:
    """Levenberg-Marquardt on B independent problems at once, each with its own damping.

    Every linearisation builds all unfinished problems' dense (n, n) normal equations together and
    solves them in one batched ``numpy.linalg.solve`` (or the caller's structured ``solve``); each problem
    accepts or rejects its own step, with up to ``max_tries`` damping increases per linearisation (all
    rejected problems together).

    Args:
        model: the problems.
        x0: (B, n) float64 start (copied).
        options: as :func:`levenberg_marquardt` (a failed factorisation only raises the damping).
        max_tries: damped solves per linearisation.
        solve: ``solve(a, rhs)``: the (b, n) solutions of the damped (b, n, n) systems with (b, n)
            right-hand sides, raising numpy.linalg.LinAlgError when singular; None for
            ``numpy.linalg.solve``.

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
                if solve is None:
                    h = np.linalg.solve(a, -g[pending][..., None])[..., 0]
                else:
                    h = solve(a, -g[pending])
            except np.linalg.LinAlgError:
                lam[pending] *= nu[pending]
                nu[pending] *= 2.0
                continue
            x_new = x.copy()
            x_new[pending] += h
            x_new = model.project(x_new)
            hh = (x_new - x)[pending]
            state_new = model.state(x_new)
            cost_new = model.costs(state_new)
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
            if acc.size:  # the trial state is x's when no step was rejected (and projection kept x)
                state = state_new if np.array_equal(x, x_new) else model.state(x)
    return BatchResult(x, n_lin, done & ~stalled, stalled)
