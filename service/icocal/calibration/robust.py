"""The robust default: test for outliers first, start robustly, then re-weight.

``robust`` differs from ``paper`` (Peng et al. 2022, eq. 21-24) in six ways:

1. it first asks whether the plain LM fit's residuals show outliers at all
   (icocal.calibration.evidence) and keeps LM's fit when they do not, so clean
   face means give LM's answer (except in the tests' false alarms; larger
   sets then only get step 5);
2. with evidence, for small N it starts from the least-median fit
   (icocal.calibration.subsets) refined by LM on the h samples it fits best,
   or from LM without the samples the sequential t-test flagged; for large N
   from a least-median fit of a seeded 64-sample draw, when that explains the
   bulk better than the plain fit (_subsample_start);
3. its weights use median/MAD and a flat-topped kernel
   (icocal.calibration.weighting) on residuals standardised for prior weight
   and, for small N, for leverage;
4. it is cheaper: the first LM fit stops early (first_fit_iterations) when it
   already shows outliers, and the outer loop runs capped LM steps
   (icocal.calibration.outer.iterate);
5. above SMALL_SAMPLE_LIMIT samples, clean or not, it ends at the minimum of
   Sampson's cost, the first-order geometric distance (geometric_refinement):
   the paper's cost counts directions of large scale more than the noise warrants;
6. before that step, also clean or not, it asks whether the offset moved over
   stretches of the recording, taking the samples in the order given as time
   order (icocal.calibration.moving_offset), and refits without the stretches
   that moved (without_moving_offsets): a drift looks like noise sample by
   sample, and only the order shows it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numpy._core.multiarray import c_einsum

from icocal.calibration import evidence, small_linalg
from icocal.calibration.initial import quadric_to_theta
from icocal.calibration.lm import LmOutcome, levenberg_marquardt
from icocal.calibration.models import FloatArray, parameter_count
from icocal.calibration.moving_offset import moving_offset_segment, segment_bounds
from icocal.calibration.normal_equations import (
    NormalEquations,
    geometric_residuals,
    gradient_coefficients,
    monomials,
    sampson_sums,
)
from icocal.calibration.outer import (
    INNER_ITERATIONS,
    BoolArray,
    LoopResult,
    LoopSettings,
    Problem,
    WeightedCost,
    iterate,
)
from icocal.calibration.quality import OUTLIER_WEIGHT, equilibrated_spectrum
from icocal.calibration.subsets import (
    SMALL_SAMPLE_LIMIT,
    coverage_rank,
    distances,
    least_median_fit,
    order_statistic,
)
from icocal.calibration.weighting import robust_weights

# A capped first fit counts as evidence only this far above the bound, and only
# if a Gauss-Newton step would remove less than SETTLED_GAIN of its cost: the
# residuals of an unfinished fit are larger than LM's.
STRONG_EVIDENCE = 2.0
SETTLED_GAIN = 0.05


def first_fit_iterations(n_used: int) -> int:
    """LM steps of the first (plain) fit before the outlier test.

    With outliers LM needs about 6 steps from the algebraic start, wasted since
    the re-weighting moves the fit anyway; clean data 3-4, and an unfinished
    fit that shows no outliers is finished before it is returned. Small N:
    none; the least-median search is compared with the algebraic start itself
    (as contaminated by outliers as LM), the t-test runs on the finished fit.
    """
    return 0 if n_used <= SMALL_SAMPLE_LIMIT else 3


def _studentized(
    problem: Problem, m: FloatArray, D: FloatArray, eps: FloatArray, w: FloatArray
) -> FloatArray:
    """sqrt(prior) eps / sd factor, using the leverage of the weighted fit (small N only).

    Noise variance sigma^2 / prior_k; for weight w_k in {0, 1} the residual's
    variance is (sigma^2 / prior_k) (1 + prior_k q_k (1 - 2 w_k)), q_k =
    j_k Gamma^-1 j_k^T: 1 - h_kk for a fitted sample, 1 + q for a left-out one
    (a prediction error). Fractional weights use the same formula. D: da/dtheta at the
    fit (WeightedCost.derivative), m: monomials of the used samples.
    """
    J = m @ D
    # Every prior weight 1: the scalar 1.0 gives the same products without the masked copies.
    prior: FloatArray | float = 1.0 if problem.plain else problem.prior[problem.used]
    w_used = problem.on_used(w)
    # (With every prior weight 1 the products by it are skipped: x 1.0 changes no bit.)
    omega = w_used if problem.plain else prior * w_used
    try:
        inverse = small_linalg.inv((J * omega[:, None]).T @ J)
    except np.linalg.LinAlgError:
        inverse = None
    if inverse is None:
        return _on_all(problem, np.sqrt(prior) * problem.on_used(eps))
    q = c_einsum("ij,jk,ik->i", J, inverse, J)  # (np.einsum's computation, no wrapper)
    spread = q if problem.plain else prior * q
    spread *= 1.0 - 2.0 * w_used
    factor = np.maximum(1.0 + spread, 0.05)  # (np.clip: 3x slower)
    return _on_all(problem, np.sqrt(prior / factor) * problem.on_used(eps))


def _on_all(problem: Problem, values: FloatArray) -> FloatArray:
    """Values of the used samples spread over all samples (0 for the unused)."""
    if problem.plain:
        return values
    spread = np.zeros(problem.used.shape[0])
    spread[problem.used] = values
    return spread


def _evidence(
    problem: Problem,
    first: LmOutcome,
    cost: WeightedCost,
    eps: FloatArray | None,
    *,
    search: bool,
    m: FloatArray,
) -> tuple[float, FloatArray | None, BoolArray | None, BoolArray | None]:
    """(strength, least-median start, samples to start without, samples the start
    explains best) for the plain fit ``first``.

    strength: the test statistic over its bound (above 1: outliers evident).
    Small N: ``search`` runs the least-median search (compared with ``first``;
    adopting it counts as infinitely strong; the last item is then the h samples
    nearest its ellipsoid, from the search's own distances); the sequential t-test
    needs a converged fit, runs only on one and names the samples it flagged. m: the
    monomials of the used samples (small N; robust_loop builds them once); cost: the
    one LM minimised for ``first`` (its coefficients and derivative at first.theta
    are at hand)."""
    used = problem.used
    prior = problem.prior
    n = problem.n_used
    kind = problem.model
    n_params = parameter_count(kind)
    if n > SMALL_SAMPLE_LIMIT:
        distance = geometric_residuals(problem.x, first.theta, kind, problem.chunk_rows)
        weights = None if problem.plain else prior
        z = evidence.max_robust_z(distance, weights, overwrite=True)
        return z / evidence.z_bound(n), None, None, None
    xu = problem.on_used(problem.x)
    if search:
        found = least_median_fit(xu, kind, m, first.theta, cost.coefficients(first.theta))
        quadric = found.quadric
        if quadric is not None and found.score < evidence.ADOPT_RATIO * found.plain_score:
            lms = quadric_to_theta(quadric, kind)
            if lms is not None:
                assert found.squared_distances is not None  # (given with every quadric)
                # The h samples nearest the ellipsoid (its score is their largest distance).
                nearest = found.squared_distances <= found.squared_score
                if not problem.plain:
                    keep = np.zeros(used.shape[0], dtype=bool)
                    keep[used] = nearest
                    nearest = keep
                return math.inf, lms, None, nearest
    if not first.converged:
        return 0.0, None, None, None
    assert eps is not None  # (robust_loop has the residuals of every converged first fit)
    # J = m D: f is linear in the monomials.
    J = m @ cost.derivative(first.theta)
    steps = min(evidence.SEQUENTIAL_STEPS, max(n - n_params - 2, 0))
    weights = None if problem.plain else problem.on_used(prior)
    # (J^T W J is LM's Gamma there; its spectrum is the report's when LM's fit stands)
    spectrum = equilibrated_spectrum(first.normal.gamma)
    whiten = None if spectrum is None else spectrum.inverse_factor()
    strength, flagged = evidence.sequential_t_excess(
        J, problem.on_used(eps), weights, n_params, steps, whiten=whiten
    )
    if not flagged:
        return strength, None, None, None
    drop = np.zeros(used.shape[0], dtype=bool)
    drop[np.flatnonzero(used)[flagged]] = True
    return strength, None, drop, None


# Samples on which a large set's least-median start is compared with the plain fit
# (design choice: the comparison's order statistic is then within about 1 % of the
# whole set's, at a fixed cost).
SCREEN_ROWS = 4096
SUBSAMPLE_SEED = 0


def _subsample_start(problem: Problem, theta: FloatArray) -> FloatArray | None:
    """A large set's robust start, or None when the plain fit ``theta`` explains it better.

    A few large outliers (1 % of samples at 1-3x the field, say) pull a plain
    squared-norm fit far enough that re-weighting from it cannot recover: their
    residuals grow with the square of their size. The least-median search
    (icocal.calibration.subsets) on SMALL_SAMPLE_LIMIT samples drawn with a fixed
    seed scores each subset fit by a median-like order statistic, which outliers
    move only if they fill half the draw; its 30 or 60 random subsets find a clean
    one with high probability (at 30 % contamination, 9-point subsets: 92 %), and
    its fit is taken only when its h-th smallest distance over SCREEN_ROWS samples
    beats the plain fit's, so an unlucky search costs nothing."""
    used = np.flatnonzero(problem.used)
    rng = np.random.default_rng(SUBSAMPLE_SEED)
    pick = np.sort(rng.choice(used.size, size=SMALL_SAMPLE_LIMIT, replace=False))
    quadric = least_median_fit(problem.x[used[pick]], problem.model).quadric
    if quadric is None:
        return None
    lms = quadric_to_theta(quadric, problem.model)
    if lms is None:
        return None
    screen = problem.x[
        used[np.sort(rng.choice(used.size, size=min(SCREEN_ROWS, used.size), replace=False))]
    ]
    rank = coverage_rank(screen.shape[0], parameter_count(problem.model))
    ours = order_statistic(distances(screen, lms, problem.model), rank)
    plain = order_statistic(distances(screen, theta, problem.model), rank)
    return lms if float(ours) < float(plain) else None


def _remaining_gain(outcome: LmOutcome) -> float:
    """Share of the cost a full Gauss-Newton step from ``outcome`` would still remove."""
    normal = outcome.normal
    try:
        gain = float(normal.phi @ small_linalg.solve(normal.gamma, normal.phi))
    except np.linalg.LinAlgError:
        return math.inf
    return gain / max(normal.cost, 1e-300)


def robust_loop(
    problem: Problem, first: LmOutcome, first_cost: WeightedCost, settings: LoopSettings
) -> LoopResult:
    used = problem.used
    ones = problem.ones()
    lm_iterations = first.iterations
    small = problem.n_used <= SMALL_SAMPLE_LIMIT
    # Residuals of the first fit. Small N starts from the unfinished algebraic fit,
    # whose residuals neither test reads (the search compares distances, the t-test
    # waits for the finished fit): they are only needed for the history then.
    eps = (
        problem.residuals(first.theta) if first.converged or not small or settings.record else None
    )
    # Monomials of the used samples, built once for the outlier tests and the weights (small N).
    # (The problem's monomial rows if it keeps them, transposed into a contiguous copy:
    # the same numbers as monomials() gives.)
    m = problem.x[:0]
    if small:
        rows = problem.rows
        if rows is None:
            m = monomials(problem.on_used(problem.x))
        else:
            m = np.ascontiguousarray(problem.on_used(rows.T))
    strength, lms, drop, nearest = 0.0, None, None, None
    if small or first.converged or _remaining_gain(first) <= SETTLED_GAIN:
        strength, lms, drop, nearest = _evidence(problem, first, first_cost, eps, search=True, m=m)
    if not (first.converged or strength > STRONG_EVIDENCE):
        # No clear sign of outliers in the capped first fit: finish it and ask again.
        first = problem.lm(first.theta, first_cost, problem.max_iterations, first.normal)
        lm_iterations += first.iterations
        # Small N: read by the t-test and, if no outliers show, the report, never by
        # LM's path (with outliers, the least-median start and the refit without the
        # flagged samples compute their own residuals after their fits); large N: the
        # re-weighting may start from them.
        eps = (
            problem.tested_residuals(first.theta, first_cost)
            if small
            else problem.residuals(first.theta)
        )
        strength, lms, drop, nearest = _evidence(problem, first, first_cost, eps, search=False, m=m)
    found = strength > 1.0
    result = LoopResult(first, ones, 1, lm_iterations, not found, residuals=eps)
    if settings.record and eps is not None:  # (always computed when recording)
        result.history.append((first.theta, eps, ones))
    if not found or settings.max_outer < 2:
        if found and not first.converged:  # capped, outliers found, no outer iteration left
            result.outcome = problem.lm(
                first.theta, first_cost, problem.max_iterations, first.normal
            )
            result.lm_iterations += result.outcome.iterations
            result.residuals = None
        result = without_moving_offsets(problem, result, settings, False)
        return geometric_refinement(problem, result, settings)
    cost = first_cost
    if not small:
        lms = _subsample_start(problem, first.theta)  # (once the evidence is final)
    if lms is not None and not small:
        # Large N: the re-weighting starts at the least-median fit itself, its first
        # weights from the residuals there, with the plain fit's moment sums (the
        # concentration step below would rebuild them twice: it keeps only half).
        # No fit is made here, so the history gains no entry.
        result.outcome = LmOutcome(lms, None, 0, False, first_cost.evaluate)
        eps = problem.residuals(lms, None if settings.record or eps is None else eps)
    elif lms is not None or drop is not None:
        if lms is not None:
            # Concentration step (small N): LM on the h samples the least-median fit
            # explains best (the search's own distances picked them).
            assert nearest is not None  # (given with every small-N least-median start)
            result.residuals = eps = None
            keep = nearest
            theta0 = lms
        else:
            keep = used & ~drop  # type: ignore[operator]  # LM without the flagged samples
            theta0 = first.theta
        result.weights = keep.astype(np.float64)
        cost = problem.cost_for(problem.prior_times(result.weights))
        result.outcome = problem.lm(theta0, cost, INNER_ITERATIONS)
        result.residuals = None
        result.outer_iterations += 1
        result.lm_iterations += result.outcome.iterations
        eps = problem.residuals(result.outcome.theta)
        if settings.record:
            result.history.append((result.outcome.theta, eps, result.weights))
    result.residuals = eps
    del eps  # (held by result alone: iterate frees it when it has the next residuals)

    def rule(
        theta: FloatArray, residuals: FloatArray, weights: FloatArray, fitted: WeightedCost
    ) -> FloatArray:
        if small:
            scaled = _studentized(problem, m, fitted.derivative(theta), residuals, weights)
        elif problem.plain:
            scaled = residuals
        else:
            scaled = np.sqrt(problem.prior) * residuals
        return robust_weights(problem.on_used(scaled), settings.kappa)

    result = iterate(problem, settings, result, cost=cost, rule=rule, capped=True)
    if small:
        if result.residuals is None:  # (the finishing fit came after them: the report's)
            result.residuals = problem.tested_residuals(result.outcome.theta, None)
        return result  # (the last two steps are for large N only)
    result = without_moving_offsets(problem, result, settings, True)
    return geometric_refinement(problem, result, settings)


def without_moving_offsets(
    problem: Problem, result: LoopResult, settings: LoopSettings, reweight: bool
) -> LoopResult:
    """Drop the stretches of samples whose offset moved (icocal.calibration.moving_offset)
    and refit without them.

    Round by round, the segment furthest above its bound gets weight 0 and LM refits
    from the last fit (the moment sums updated from that segment's rows alone),
    until no segment is above its bound. K is refitted each round: a drift that K
    partly absorbed (few orientations, as in a session's holds) then stops making
    the clean segments look shifted once its worst stretch is gone. With
    ``reweight`` (the loop found outliers) the re-weighting continues afterwards,
    the dropped samples kept at 0 and left out of the weights' median and MAD. At
    most a minority of the segments may go: if more would have to, the fit is not
    one that a few moved stretches explain (K is off, or outliers were kept), and
    ``result`` is returned as it came, as it is when a refit fails. Above
    SMALL_SAMPLE_LIMIT samples only, and only for a converged fit."""
    if problem.n_used <= SMALL_SAMPLE_LIMIT or not result.outcome.converged:
        return result
    bounds = segment_bounds(problem.x.shape[0])
    if bounds is None:
        return result
    most = (bounds.shape[0] - 2) // 2  # a minority of the segments
    outer = result.weights
    if float(outer.min()) < OUTLIER_WEIGHT:  # (as the Sampson step counts them)
        outer = np.where(outer >= OUTLIER_WEIGHT, outer, 0.0)
    tested = problem.prior_times(outer)
    del outer
    weights: FloatArray | None = None  # the outer weights, once a segment is dropped
    dropped = np.zeros(problem.x.shape[0], dtype=bool)
    gone = np.zeros(bounds.shape[0] - 1, dtype=bool)
    cost: WeightedCost | None = None
    outcome = result.outcome
    lm_iterations = 0
    segments = 0
    while True:
        segment = moving_offset_segment(problem.x, outcome.theta, problem.model, tested, gone)
        if segment is None:
            break
        if segments == most:
            return result
        gone[segment] = True
        rows = slice(int(bounds[segment]), int(bounds[segment + 1]))
        if weights is None:
            weights = np.array(result.weights)
            tested = np.array(tested)
            cost = problem.cost_for(problem.prior_times(weights))
        assert cost is not None
        moved = np.arange(rows.start, rows.stop)
        change = -problem.prior_times(weights)[rows]
        weights[rows] = 0.0
        tested[rows] = 0.0
        dropped[rows] = True
        cost = cost.reweighted(problem.prior_times(weights), moved, change)
        outcome = problem.lm(outcome.theta, cost, problem.max_iterations)
        lm_iterations += outcome.iterations
        segments += 1
        if not outcome.converged:
            return result
    if weights is None or cost is None:
        return result
    refit = dataclasses.replace(
        result,
        outcome=outcome,
        weights=weights,
        outer_iterations=result.outer_iterations + 1,
        lm_iterations=result.lm_iterations + lm_iterations,
        history=list(result.history),
        residuals=problem.residuals(outcome.theta),
    )
    if settings.record:
        assert refit.residuals is not None
        refit.history.append((outcome.theta, refit.residuals, weights))
    if not reweight:
        return refit
    kept = problem.on_used(~dropped)
    root_prior = None if problem.plain else np.sqrt(problem.on_used(problem.prior))

    def masked(
        theta: FloatArray, residuals: FloatArray, w: FloatArray, fitted: WeightedCost
    ) -> FloatArray:
        # robust_loop's rule for large N on the kept samples alone: the dropped ones
        # carry the moving offset and would widen the median and MAD.
        scaled = problem.on_used(residuals)[kept]
        if root_prior is not None:
            scaled *= root_prior[kept]
        out = np.zeros(kept.shape[0])
        out[kept] = robust_weights(scaled, settings.kappa)
        return out

    return iterate(problem, settings, refit, cost=cost, rule=masked, capped=True)


# Sampson steps at most, and the largest parameter change (normalised units: K is
# unit-free, b in reference magnitudes) below which no further step is taken. Each
# step moves the fit about a tenth of the way the previous one did (measured: 3.3e-3
# then 3e-4 at 0.6 uT on 32 uT, 3.9e-2 then 5.2e-4 with the paper's 2 uT), so after
# a step below 0.5 % about 0.05 % is left, under the error of any fit measured here
# (a second step at 0.6 uT changed the 200 000-sample error by 0.4 % of itself, and
# costs a pass over the samples); noisier sets take the second step.
SAMPSON_STEPS = 3
SAMPSON_TOL = 5e-3


class _SampsonCost:
    """sum W eps^2 - l . (theta - theta0): the cost with weights frozen at theta0, plus
    the linear term that gives it Sampson's gradient there (l = Q^T h, see below)."""

    def __init__(self, base: WeightedCost, linear: FloatArray, theta0: FloatArray) -> None:
        self.base, self.linear, self.theta0 = base, linear, theta0

    def evaluate(self, theta: FloatArray) -> NormalEquations:
        normal = self.base.evaluate(theta)
        shift = float(self.linear @ (theta - self.theta0))
        return NormalEquations(normal.gamma, normal.phi + 0.5 * self.linear, normal.cost - shift)

    def cost(self, theta: FloatArray) -> float:
        return self.base.cost(theta) - float(self.linear @ (theta - self.theta0))


def geometric_refinement(
    problem: Problem, result: LoopResult, settings: LoopSettings
) -> LoopResult:
    """Move the fit to the minimum of Sampson's cost (item 5 above; step 4 of the method
    in docs/calibration.md): S = sum_k w_k eps_k^2 / g_k, g_k = |grad f_k|^2 / 4.

    The squared-norm residual eps_k = 1 - f_k has a spread proportional to
    |grad f_k| = 2 |K K (x_k + b)|, which differs by direction when K is not a
    multiple of the identity; eps_k / |grad f_k| is the first-order geometric
    distance, whose sum of squares is the maximum-likelihood cost for isotropic
    noise on the raw readings. Its weights 1 / g_k depend on theta, so freezing
    them (a weighted fit of eps, as the refinement did before issue 16) stops short
    of S's minimum by a bias of the order of the noise: the gradient of S is
    -2 sum W eps grad f - sum (W eps^2 / g) grad g with W = w / g, and the second
    term is what a frozen-weight fit leaves out (measured: up to 2x the error of
    S's minimum at N = 20 000). g_k = q(theta) . m_k is a quadratic polynomial of
    the sample, so that term is Q^T h with Q = dq/dtheta (10 x P) and
    h = sum (W eps^2 / g) m, 10 numbers from the same pass as the weighted moment
    sums. The step takes W and h at the outer loop's fit and runs LM on the
    frozen-weight cost plus that linear term (a step of Kanatani's FNS scheme in
    this notation). A step is one pass over the samples; each moves the fit about
    a tenth of the previous one's way, and the steps end when one changes no
    parameter by more than SAMPSON_TOL (SAMPSON_STEPS at most). At 0.6 uT noise on
    32 uT the first step alone reaches S's minimum (an LM fit of the distances
    themselves) to four digits of the calibrated-magnitude error; with the paper's
    2 uT the second is needed (0.29 -> 0.276 % against 0.276 % at N = 20 000).
    Below SMALL_SAMPLE_LIMIT (face means: low noise, 1 % gain measured) it is
    skipped, as for a fit that did not converge; a step that does not converge
    within max_iterations ends the steps (the fit before it stands).
    """
    outcome = result.outcome
    if problem.n_used <= SMALL_SAMPLE_LIMIT or not outcome.converged:
        return result
    # Samples the loop rejected (outer weight below OUTLIER_WEIGHT) leave the cost: a
    # tail sample keeps a weight of a few % while its eps^2 is tens of noise
    # variances, and in the weights' gradient term that product outweighs the inliers
    # (measured against the oracle, benchmarks.fit: 1.39 -> 1.22x its error with 15 %
    # scattered outliers at N = 20 000, 1.41 -> 1.17x in the paper's region).
    outer = result.weights
    if float(outer.min()) < OUTLIER_WEIGHT:
        outer = np.where(outer >= OUTLIER_WEIGHT, outer, 0.0)
    weights = problem.prior_times(outer)
    theta = outcome.theta
    direct = problem.accumulation == "direct"
    sampson_weights = np.empty(problem.x.shape[0]) if direct else None
    refined: LmOutcome | None = None
    for _ in range(SAMPSON_STEPS):
        sums, h = sampson_sums(
            problem.x,
            theta,
            problem.model,
            weights,
            problem.chunk_rows,
            weights_out=sampson_weights,
        )
        _, Q = gradient_coefficients(theta, problem.model)
        frozen = (
            WeightedCost(problem, sampson_weights, None)
            if sampson_weights is not None
            else WeightedCost(problem, weights, sums)
        )
        cost = _SampsonCost(frozen, Q.T @ h, theta)
        step = levenberg_marquardt(
            theta, cost.evaluate, cost.cost, max_iterations=problem.max_iterations
        )
        result.lm_iterations += step.iterations
        if not step.converged:
            break
        moved = float(np.max(np.abs(step.theta - theta)))
        theta = step.theta
        # The Sampson cost's own normal equations at the new point (the surrogate's
        # carry its linear term in cost and phi): the report's standard errors use them.
        refined = LmOutcome(theta, frozen.evaluate(theta), step.iterations, True)
        if moved <= SAMPSON_TOL:
            break
    if refined is None:
        return result
    result.outcome = refined
    result.residuals = None
    if settings.record:
        result.history.append((refined.theta, problem.residuals(refined.theta), result.weights))
    return result
