"""The outer re-weighting loop around LM, and the paper's IWLMA on it.

Both methods start from a plain LM fit (outer iteration 1). Each further
outer iteration takes the previous fit's residuals eps = 1 - |K (x + b)|^2,
turns them into weights and refits from there (warm start), until no weight
moves by more than ``weight_tol`` or ``max_outer`` fits were made
(Peng et al. 2022, eq. 21-24). The robust method's additions are in
icocal.calibration.robust; it shares this loop with ``capped=True``: while
the weights still move by more than 10 x weight_tol, each outer iteration runs
only INNER_ITERATIONS LM steps (the next weights change the target anyway),
then LM runs to convergence, so the result is a converged weighted fit as in
the paper's loop. In both, the moment sums are updated from the samples whose
weight changed only (icocal.calibration.normal_equations.MomentSums.reweighted).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from icocal.calibration.lm import LmOutcome, levenberg_marquardt
from icocal.calibration.models import FloatArray
from icocal.calibration.normal_equations import (
    MomentSums,
    NormalEquations,
    coefficients,
    coefficients_and_derivative,
    direct_normal_equations,
    monomial_rows,
    squared_norm_residuals,
)
from icocal.calibration.weighting import paper_weights
from icocal.vocabulary import ModelKind

BoolArray = NDArray[np.bool_]
# LM steps per outer iteration while the weights still move (design choice:
# measured at N = 2000 with 15 % outliers: 1, 2 and 3 give the same fits, 1
# the fewest LM steps in total).
INNER_ITERATIONS = 1
# Rebuild the moment sums from scratch when more than this share of weights moved.
REBUILD_SHARE = 0.3


# Above this many samples a vector of unit weights is a read-only view of one
# number (np.broadcast_to: no (N,) array, for the memory target); below, a real
# array (the view's construction cost more than 20 ones, measured).
VIEW_ROWS = 4096


def unit_weights(n: int) -> FloatArray:
    """n weights of 1 (read-only when n > VIEW_ROWS)."""
    if n > VIEW_ROWS:
        return np.broadcast_to(np.float64(1.0), (n,))
    return np.ones(n)


class WeightedCost:
    """The weighted cost and its normal equations for one weight vector."""

    def __init__(self, problem: Problem, weights: FloatArray, sums: MomentSums | None) -> None:
        self.problem = problem
        self.weights = weights
        self.sums = sums

    def evaluate(self, theta: FloatArray) -> NormalEquations:
        p = self.problem
        if self.sums is not None:
            return self.sums.normal_equations(theta, p.model, 1.0)
        return direct_normal_equations(
            p.x, self.weights, theta, p.model, 1.0, chunk_rows=p.chunk_rows
        )

    def cost(self, theta: FloatArray) -> float:
        if self.sums is not None:
            return self.sums.cost(theta, self.problem.model, 1.0)
        return self.evaluate(theta).cost

    def coefficients(self, theta: FloatArray) -> FloatArray:
        """a(theta), reused from the moment sums' last evaluation at the same array."""
        if self.sums is not None:
            return self.sums.coefficients(theta, self.problem.model)
        return coefficients(theta, self.problem.model)

    def derivative(self, theta: FloatArray) -> FloatArray:
        """D = da/dtheta at theta (the Jacobian rows are m D), reused from the last
        normal equations at the same array when the moment sums have them."""
        if self.sums is not None:
            return self.sums.derivative(theta, self.problem.model)
        return coefficients_and_derivative(theta, self.problem.model)[1]

    def reweighted(
        self, weights: FloatArray, moved: NDArray[np.intp], change: FloatArray
    ) -> WeightedCost:
        """The cost for new weights, which differ from these at the samples ``moved`` by
        ``change`` (aligned with moved); moment sums are updated from those rows only."""
        p = self.problem
        if self.sums is None:
            return WeightedCost(p, weights, None)
        if moved.size > REBUILD_SHARE * weights.shape[0]:
            return WeightedCost(p, weights, MomentSums(p.x, weights, p.chunk_rows, p.rows))
        sums = self.sums.reweighted(p.x, change, moved, p.chunk_rows, p.rows)
        return WeightedCost(p, weights, sums)


@dataclass(frozen=True)
class Problem:
    x: FloatArray  # normalised samples (N, 3): reference magnitude 1
    prior: FloatArray  # prior sample weights (N,)
    used: BoolArray  # prior > 0
    model: ModelKind
    accumulation: Literal["moments", "direct"]
    chunk_rows: int
    max_iterations: int
    # Every prior weight 1 (the common case): masking and scaling copies are skipped.
    plain: bool = field(init=False)
    n_used: int = field(init=False)  # samples with prior weight > 0 (counted once)
    # monomial_rows(x), kept for small N (up to VIEW_ROWS samples): every weight set's
    # moment sums are then one product, not a rebuild of the same rows (None above).
    rows: FloatArray | None = field(init=False)

    def __post_init__(self) -> None:
        plain = bool(np.logical_and.reduce(self.prior == 1.0))
        object.__setattr__(self, "plain", plain)
        n_used = self.used.shape[0] if plain else int(np.count_nonzero(self.used))
        object.__setattr__(self, "n_used", n_used)
        small = self.x.shape[0] <= min(VIEW_ROWS, self.chunk_rows)
        object.__setattr__(self, "rows", monomial_rows(self.x) if small else None)

    def ones(self) -> FloatArray:
        """Outer weight 1 for every used sample, 0 for the rest.

        With every prior weight 1 it is a read-only view of one number (no (N,)
        array: the memory target); fit copies it before handing it out."""
        if self.plain:
            return unit_weights(self.used.shape[0])
        return self.used.astype(np.float64)

    def prior_times(self, w: FloatArray) -> FloatArray:
        return w if self.plain else self.prior * w

    def on_used(self, values: FloatArray) -> FloatArray:
        return values if self.plain else values[self.used]

    def cost_for(self, weights: FloatArray, sums: MomentSums | None = None) -> WeightedCost:
        if self.accumulation == "moments" and sums is None:
            sums = MomentSums(self.x, weights, self.chunk_rows, self.rows)
        return WeightedCost(self, weights, sums if self.accumulation == "moments" else None)

    def lm(
        self,
        theta: FloatArray,
        cost: WeightedCost,
        max_iterations: int,
        initial: NormalEquations | None = None,
    ) -> LmOutcome:
        return levenberg_marquardt(
            theta, cost.evaluate, cost.cost, max_iterations=max_iterations, initial=initial
        )

    def residuals(self, theta: FloatArray, out: FloatArray | None = None) -> FloatArray:
        return squared_norm_residuals(self.x, theta, self.model, 1.0, self.chunk_rows, out=out)

    def tested_residuals(self, theta: FloatArray, cost: WeightedCost | None) -> FloatArray:
        """eps at theta for readers that only decide or report (the outlier tests, the
        quality report), not for LM's path: with the monomial rows kept (small N) one
        product 1 - a . m per sample, a from the cost's cache, instead of a pass over
        the samples. f = a . m is the same polynomial as |K (x + b)|^2, so the two
        agree to rounding (about 1e-16 against f of about 1); the re-weighting reads
        residuals(), whose last bits LM's stop test would turn into fits moved by up
        to 1e-5 (docs/calibration.md, "Issue 12, sixth pass"). cost: the one whose
        fit gave theta (None: a(theta) is computed)."""
        if self.rows is None:
            return self.residuals(theta)
        a = coefficients(theta, self.model) if cost is None else cost.coefficients(theta)
        eps: FloatArray = np.subtract(1.0, a @ self.rows)
        return eps


@dataclass
class LoopResult:
    outcome: LmOutcome  # the final (converged unless LM failed) weighted fit
    weights: FloatArray  # outer weights per sample, in [0, 1]
    outer_iterations: int
    lm_iterations: int
    settled: bool
    history: list[tuple[FloatArray, FloatArray, FloatArray]] = field(default_factory=list)
    # Normalised residuals at outcome.theta when the loop has them (saves the
    # quality report a pass over the samples); None if the last fit came after them.
    residuals: FloatArray | None = None


@dataclass(frozen=True)
class LoopSettings:
    kappa: float
    max_outer: int
    weight_tol: float
    record: bool


# rule(theta, eps, weights, cost): cost is the one whose fit gave theta (for its cached
# derivative there).
WeightRule = Callable[[FloatArray, FloatArray, FloatArray, WeightedCost], FloatArray]


def paper_loop(
    problem: Problem, first: LmOutcome, first_cost: WeightedCost, settings: LoopSettings
) -> LoopResult:
    ones = problem.ones()
    eps = problem.residuals(first.theta)
    result = LoopResult(first, ones, 1, first.iterations, False, residuals=eps)
    if settings.record:
        result.history.append((first.theta, eps, ones))
    del eps  # (held by result alone: iterate frees it when it has the next residuals)

    def rule(theta: FloatArray, e: FloatArray, weights: FloatArray, _: WeightedCost) -> FloatArray:
        return paper_weights(problem.on_used(e), settings.kappa)

    return iterate(problem, settings, result, cost=first_cost, rule=rule, capped=False)


def iterate(
    problem: Problem,
    settings: LoopSettings,
    result: LoopResult,
    *,
    cost: WeightedCost,
    rule: WeightRule,
    capped: bool,
) -> LoopResult:
    """Re-weight and refit from result.outcome / result.weights / result.residuals
    (eps at result.outcome.theta) until the weights settle.

    rule(theta, eps, weights, cost) gives the new weights of the used samples.
    Only one residual vector is alive at a time (the memory target), so the
    caller must not keep its own reference to result.residuals.
    """
    used = problem.used
    outcome, w = result.outcome, result.weights
    assert result.residuals is not None
    eps = result.residuals
    result.residuals = None
    while result.outer_iterations < settings.max_outer:
        if problem.plain:
            new_w = rule(outcome.theta, eps, w, cost)
        else:
            new_w = np.zeros_like(w)
            new_w[used] = rule(outcome.theta, eps, w, cost)
        # Only the moved weights as arrays: the flat-topped kernels keep the bulk at
        # exactly its last weight, so no (N,) difference is built (the memory target).
        moved = np.flatnonzero(new_w != w)
        delta = new_w[moved] - w[moved]
        change = float(np.maximum.reduce(np.abs(delta))) if moved.size else 0.0
        if change <= settings.weight_tol:
            result.settled = True
            break
        if not problem.plain:
            delta *= problem.prior[moved]  # the cost's weights are prior x outer
        cost = cost.reweighted(problem.prior_times(new_w), moved, delta)
        del delta, moved
        w = new_w
        moving = change > 10.0 * settings.weight_tol
        limit = INNER_ITERATIONS if capped and moving else problem.max_iterations
        outcome = problem.lm(outcome.theta, cost, limit)
        result.outer_iterations += 1
        result.lm_iterations += outcome.iterations
        del new_w  # (w holds it)
        # The next residuals overwrite the last ones (no fresh (N,) buffer: memory and
        # page faults), unless the history keeps them.
        eps = problem.residuals(outcome.theta, None if settings.record else eps)
        if settings.record:
            result.history.append((outcome.theta, eps, w))
    result.residuals = eps
    if capped and not outcome.converged:
        # The last fit was cut short while weights moved: finish it with these weights.
        outcome = problem.lm(outcome.theta, cost, problem.max_iterations)
        result.lm_iterations += outcome.iterations
        result.residuals = None
    result.outcome = outcome
    result.weights = w
    return result
