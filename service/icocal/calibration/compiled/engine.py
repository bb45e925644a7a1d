"""The compiled fit: start, first LM, outlier test, outer loop and the report's figures.

One call does what fit.py, outer.py and robust.py do with the moment sums
(same order, same decisions, same constants); see those modules for the why
of each step. rows: indices of the used samples (prior weight > 0); weights
arrays have one entry per sample, zero for unused ones.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from icocal.calibration.compiled.algebra import (
    DIAGONAL,
    MONOMIAL_COUNT,
    IntArray,
    add_moments,
    algebraic_start,
    coefficients_and_derivative,
    gradient_weights,
    moment_sums,
    moments_normal_equations,
    monomials,
    positive_root,
    quadric_to_theta,
    residuals,
    signed_distances,
    solve,
    sphere_start,
)
from icocal.calibration.compiled.jit import kernel
from icocal.calibration.compiled.lm import levenberg_marquardt, start_and_run
from icocal.calibration.compiled.weights import (
    NUMPY_MEDIAN_FROM,
    least_median_fit,
    max_robust_z,
    median,
    order_statistic,
    paper_weights,
    robust_weights,
    sequential_t_excess,
    studentized,
)
from icocal.calibration.evidence import ADOPT_RATIO
from icocal.calibration.limits import DIVERSITY_CONDITION_LIMIT, PLANAR_COVARIANCE_RATIO
from icocal.calibration.models import FloatArray
from icocal.calibration.outer import INNER_ITERATIONS, REBUILD_SHARE
from icocal.calibration.quality import OUTLIER_WEIGHT
from icocal.calibration.robust import SETTLED_GAIN, STRONG_EVIDENCE
from icocal.calibration.subsets import SMALL_SAMPLE_LIMIT
from icocal.calibration.weighting import median as reference_median

ROBUST, PAPER, LM = 0, 1, 2
# What stopped the fit (fit.py turns each into its typed error).
OK, PLANAR, DIVERSITY_AT_START, DIVERSITY_AFTER_LIMIT, NO_CONVERGENCE, DIVERSITY_AT_SOLUTION = (
    0,
    1,
    2,
    3,
    4,
    5,
)


@kernel
def _planar(G: FloatArray) -> tuple[bool, float]:
    """fit's planarity test: (planar, smallest / largest eigenvalue of the sample covariance)."""
    total = G[0, 0]
    cov = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            cov[i, j] = G[1 + i, 1 + j] / total - (G[0, 1 + i] / total) * (G[0, 1 + j] / total)
    values = np.linalg.eigvalsh(cov)
    planar = not values[0] > PLANAR_COVARIANCE_RATIO * values[2]
    return planar, max(values[0], 0.0) / values[2] if values[2] > 0.0 else 0.0


@kernel
def _scaled_eigen(gamma: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, bool]:
    """Eigen-decomposition of Gamma scaled to unit diagonal (quality.equilibrated_condition)."""
    n = gamma.shape[0]
    d = np.sqrt(np.maximum(np.diag(gamma).copy(), 0.0))
    if (d == 0.0).any():
        return d, d, gamma, False
    scaled = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            scaled[i, j] = gamma[i, j] / (d[i] * d[j])
    values, vectors = np.linalg.eigh(scaled)
    return d, values, vectors, True


@kernel
def condition(gamma: FloatArray) -> float:
    _, values, _, ok = _scaled_eigen(gamma)
    if not ok or values[0] <= 0.0:
        return math.inf
    return float(values[-1] / values[0])


@kernel
def condition_and_standard_errors(
    gamma: FloatArray, cost: float, total_weight: float
) -> tuple[float, FloatArray]:
    """quality.condition_and_standard_errors."""
    n = gamma.shape[0]
    se = np.full(n, np.nan)
    d, values, vectors, ok = _scaled_eigen(gamma)
    if not ok or values[0] <= 0.0:
        return math.inf, se
    cond = float(values[-1] / values[0])
    dof = total_weight - n
    if dof <= 0.0:
        return cond, se
    for i in range(n):
        total = 0.0
        for j in range(n):
            total += vectors[i, j] * vectors[i, j] / values[j]
        se[i] = math.sqrt(max(total / (d[i] * d[i]) * (cost / dof), 0.0))
    return cond, se


@kernel
def _reweighted(G: FloatArray, xt: FloatArray, old: FloatArray, new: FloatArray) -> FloatArray:
    """outer.WeightedCost.reweighted: update G from the changed rows, or rebuild."""
    change = new - old
    moved = np.flatnonzero(change)
    if moved.shape[0] > REBUILD_SHARE * new.shape[0]:
        return moment_sums(xt, new)
    updated = G.copy()
    add_moments(updated, xt, moved, change)
    return updated


# What the outlier tests need beyond the fit: monomials of the used samples, the
# quadric's terms, the subset table, the coverage rank, the t bounds per ESD round
# and the large-N z bound.
TestInputs = tuple[FloatArray, IntArray, IntArray, int, FloatArray, float]


@kernel
def _evidence(
    xt: FloatArray,
    prior: FloatArray,
    rows: IntArray,
    kind: int,
    theta: FloatArray,
    converged: bool,
    eps: FloatArray,
    search: bool,
    small: bool,
    tests: TestInputs,
) -> tuple[float, bool, FloatArray, FloatArray]:
    """robust._evidence: (strength, least-median start found, that start, samples to drop)."""
    m, terms, table, rank, t_bounds, z_limit = tests
    n_params = theta.shape[0]
    drop = np.zeros(xt.shape[1])
    if not small:
        r = signed_distances(xt, rows, theta, kind) * np.sqrt(prior[rows])
        return max_robust_z(r) / z_limit, False, theta, drop
    if search:
        lm_score = order_statistic(np.abs(signed_distances(xt, rows, theta, kind)), rank)
        quadric, score = least_median_fit(m, terms, table, kind, rank, ADOPT_RATIO * lm_score)
        if math.isfinite(score):
            lms, ok = quadric_to_theta(quadric, kind)
            if ok:
                return math.inf, True, lms, drop
    if not converged:
        return 0.0, False, theta, drop
    J = m @ coefficients_and_derivative(theta, kind)[1]
    n = rows.shape[0]
    steps = min(t_bounds.shape[0], max(n - n_params - 2, 0))
    strength, dropped, flagged = sequential_t_excess(
        J, eps[rows], prior[rows], n_params, t_bounds[:steps]
    )
    for i in range(flagged):
        drop[rows[dropped[i]]] = 1.0
    return strength, False, theta, drop


# (theta, Gamma, Phi, cost, converged, weights, eps or empty, outer its, LM its, settled, G,
#  weights G was built with)
LoopState = tuple[
    FloatArray,
    FloatArray,
    FloatArray,
    float,
    bool,
    FloatArray,
    FloatArray,
    int,
    int,
    bool,
    FloatArray,
    FloatArray,
]


@kernel
def _iterate(
    xt: FloatArray,
    prior: FloatArray,
    rows: IntArray,
    kind: int,
    robust: bool,
    small: bool,
    m: FloatArray,
    kappa: float,
    max_outer: int,
    weight_tol: float,
    max_iterations: int,
    state: LoopState,
) -> LoopState:
    """outer.iterate: re-weight and refit until no weight moves by more than weight_tol."""
    theta, gamma, phi, cost, converged, w, eps, outer, lm_its, settled, G, g_weights = state
    while outer < max_outer:
        eps_used = eps[rows]
        if not robust:
            rule = paper_weights(eps_used, kappa)
        elif small:
            J = m @ coefficients_and_derivative(theta, kind)[1]
            rule = robust_weights(studentized(J, eps_used, prior[rows], w[rows]), kappa)
        else:
            rule = robust_weights(np.sqrt(prior[rows]) * eps_used, kappa)
        new_w = np.zeros(xt.shape[1])
        new_w[rows] = rule
        change = np.abs(new_w - w).max()
        if change <= weight_tol:
            settled = True
            break
        target = prior * new_w
        G = _reweighted(G, xt, g_weights, target)
        g_weights = target
        w = new_w
        limit = INNER_ITERATIONS if robust and change > 10.0 * weight_tol else max_iterations
        theta, gamma, phi, cost, its, converged = start_and_run(G, theta, kind, limit)
        outer += 1
        lm_its += its
        eps = residuals(xt, theta, kind)
    if robust and not converged:
        # The last fit was cut short while weights moved: finish it with these weights.
        theta, gamma, phi, cost, its, converged = levenberg_marquardt(
            G, theta, kind, max_iterations, gamma, phi, cost
        )
        lm_its += its
        eps = residuals(xt, theta, kind)
    return theta, gamma, phi, cost, converged, w, eps, outer, lm_its, settled, G, g_weights


@kernel
def _robust_loop(
    xt: FloatArray,
    prior: FloatArray,
    rows: IntArray,
    kind: int,
    kappa: float,
    max_outer: int,
    weight_tol: float,
    max_iterations: int,
    terms: IntArray,
    table: IntArray,
    rank: int,
    t_bounds: FloatArray,
    z_limit: float,
    small: bool,
    state: LoopState,
) -> LoopState:
    """robust.robust_loop from the first (plain, possibly capped) fit in ``state``."""
    theta, gamma, phi, cost, converged, w, eps, outer, lm_its, settled, G, g_weights = state
    m = monomials(xt, rows) if small else np.zeros((0, MONOMIAL_COUNT))
    tests = (m, terms, table, rank, t_bounds, z_limit)
    strength, has_lms, lms, drop = 0.0, False, theta, np.zeros(xt.shape[1])
    remaining = math.inf
    if not (small or converged):
        gain_step, ok = solve(gamma, phi)
        if ok:
            remaining = float(phi @ gain_step) / max(cost, 1e-300)
    if small or converged or remaining <= SETTLED_GAIN:
        strength, has_lms, lms, drop = _evidence(
            xt, prior, rows, kind, theta, converged, eps, True, small, tests
        )
    if not (converged or strength > STRONG_EVIDENCE):
        # No clear sign of outliers in the capped first fit: finish it and ask again.
        theta, gamma, phi, cost, its, converged = levenberg_marquardt(
            G, theta, kind, max_iterations, gamma, phi, cost
        )
        lm_its += its
        eps = residuals(xt, theta, kind)
        strength, has_lms, lms, drop = _evidence(
            xt, prior, rows, kind, theta, converged, eps, False, small, tests
        )
    found = strength > 1.0
    settled = not found
    if not found or max_outer < 2:
        if found and not converged:  # capped, outliers found, no outer iteration left
            theta, gamma, phi, cost, its, converged = levenberg_marquardt(
                G, theta, kind, max_iterations, gamma, phi, cost
            )
            lm_its += its
            eps = residuals(xt, theta, kind)
        state = (theta, gamma, phi, cost, converged, w, eps, outer, lm_its, settled, G, g_weights)
        return _geometric_refinement(xt, prior, rows, kind, max_iterations, small, state)
    has_drop = drop.any()
    if has_lms or has_drop:
        keep = np.zeros(xt.shape[1])
        if has_lms:
            # Concentration step: LM on the h samples the least-median fit explains best.
            distance = np.abs(signed_distances(xt, rows, lms, kind))
            cut = order_statistic(distance, rank)
            for i in range(rows.shape[0]):
                if distance[i] <= cut:
                    keep[rows[i]] = 1.0
            start = lms
        else:
            keep[rows] = 1.0
            keep -= drop  # LM without the flagged samples
            start = theta
        w = keep
        g_weights = prior * w
        G = moment_sums(xt, g_weights)
        theta, gamma, phi, cost, its, converged = start_and_run(G, start, kind, INNER_ITERATIONS)
        outer += 1
        lm_its += its
        eps = residuals(xt, theta, kind)
    state = (theta, gamma, phi, cost, converged, w, eps, outer, lm_its, settled, G, g_weights)
    state = _iterate(
        xt, prior, rows, kind, True, small, m, kappa, max_outer, weight_tol, max_iterations, state
    )
    return _geometric_refinement(xt, prior, rows, kind, max_iterations, small, state)


@kernel
def _geometric_refinement(
    xt: FloatArray,
    prior: FloatArray,
    rows: IntArray,
    kind: int,
    max_iterations: int,
    small: bool,
    state: LoopState,
) -> LoopState:
    """robust.geometric_refinement: one refit with weights divided by |grad f|^2, kept if
    it converges."""
    theta, gamma, phi, cost, converged, w, eps, outer, lm_its, settled, G, g_weights = state
    if small or not converged:
        return state
    spread_weights = prior * w * gradient_weights(xt, rows, theta, kind)
    G_spread = moment_sums(xt, spread_weights)
    refined = start_and_run(G_spread, theta, kind, max_iterations)
    lm_its += refined[4]
    if not refined[5]:  # not converged: the fit before the refit stands
        return theta, gamma, phi, cost, converged, w, eps, outer, lm_its, settled, G, g_weights
    theta, gamma, phi, cost, _, converged = refined
    eps = residuals(xt, theta, kind)
    return (
        theta,
        gamma,
        phi,
        cost,
        converged,
        w,
        eps,
        outer,
        lm_its,
        settled,
        G_spread,
        spread_weights,
    )


# (status, detail, K root, b in sensor units, weights, outer its, LM its, settled,
#  condition, standard errors, RMS and max relative magnitude error, outliers,
#  sum of final weights, sum of their squares)
EngineResult = tuple[
    int, float, FloatArray, FloatArray, FloatArray, int, int, bool, float, FloatArray, float,
    float, int, float, float,
]  # fmt: skip


@kernel
def _stopped(
    status: int, detail: float, w: FloatArray, outer: int, lm_its: int, settled: bool
) -> EngineResult:
    """The result of a fit that ended in an error (fit.py raises it); detail is the
    figure its message quotes."""
    empty = np.zeros(0)
    return (status, detail, np.zeros((3, 3)), empty, w, outer, lm_its, settled, detail, empty,
            0.0, 0.0, 0, 0.0, 0.0)  # fmt: skip


@kernel
def normalised(data: FloatArray, rows: IntArray, reference: float) -> tuple[FloatArray, FloatArray]:
    """(x, c): x = (data - c) / reference as (3, N), one contiguous row per axis, and c the
    per-axis median of the used samples (fit.py's normalisation)."""
    n = data.shape[0]
    centre = np.empty(3)
    if rows.shape[0] >= NUMPY_MEDIAN_FROM:
        # numpy's partition on contiguous columns, one crossing into numpy for all three
        # (partitioning the (N, 3) array along axis 0 was measured 2x slower)
        with numba.objmode(centre="float64[::1]"):
            used = data if rows.shape[0] == n else data[rows]
            centre = np.array([reference_median(np.ascontiguousarray(c)) for c in used.T])
    else:
        column = np.empty(rows.shape[0])
        for i in range(3):
            for r in range(rows.shape[0]):
                column[r] = data[rows[r], i]
            centre[i] = median(column)
    xt = np.empty((3, n))
    for i in range(3):
        for k in range(n):
            xt[i, k] = (data[k, i] - centre[i]) / reference
    return xt, centre


@kernel
def run(
    data: FloatArray,
    prior: FloatArray,
    rows: IntArray,
    reference: float,
    kind: int,
    method: int,
    kappa: float,
    max_outer: int,
    weight_tol: float,
    max_iterations: int,
    first_limit: int,
    terms: IntArray,
    table: IntArray,
    rank: int,
    t_bounds: FloatArray,
    z_limit: float,
) -> EngineResult:
    """The whole fit of raw samples data (N, 3) with prior weights; rows: the samples whose
    prior weight is positive (the others are not used)."""
    n = data.shape[0]
    small = rows.shape[0] <= SMALL_SAMPLE_LIMIT
    xt, centre = normalised(data, rows, reference)
    w = np.zeros(n)
    w[rows] = 1.0
    G = moment_sums(xt, prior)
    planar, ratio = _planar(G)
    if planar:
        return _stopped(PLANAR, ratio, w, 0, 0, False)
    start, ok = algebraic_start(G, kind)
    if not ok:
        start = sphere_start(xt, rows, prior, kind)
    gamma, phi, cost = moments_normal_equations(G, start, kind)
    cond = condition(gamma)
    if not cond <= DIVERSITY_CONDITION_LIMIT:
        return _stopped(DIVERSITY_AT_START, cond, w, 0, 0, False)
    theta, gamma, phi, cost, its, converged = levenberg_marquardt(
        G, start, kind, first_limit, gamma, phi, cost
    )
    eps = residuals(xt, theta, kind)
    state = (theta, gamma, phi, cost, converged, w, eps, 1, its, method == LM, G, prior.copy())
    if method == ROBUST:
        state = _robust_loop(
            xt, prior, rows, kind, kappa, max_outer, weight_tol, max_iterations, terms, table,
            rank, t_bounds, z_limit, small, state,
        )  # fmt: skip
    elif method == PAPER:
        no_monomials = np.zeros((0, MONOMIAL_COUNT))
        state = _iterate(
            xt, prior, rows, kind, False, small, no_monomials, kappa, max_outer, weight_tol,
            max_iterations, state,
        )  # fmt: skip
    theta, gamma, phi, cost, converged, w, eps, outer, lm_its, settled, G, _ = state
    if not converged:
        cond = condition(gamma)
        status = NO_CONVERGENCE if cond <= DIVERSITY_CONDITION_LIMIT else DIVERSITY_AFTER_LIMIT
        return _stopped(status, cond, w, outer, lm_its, settled)
    final_w = prior * w
    total = final_w.sum()
    cond, se = condition_and_standard_errors(gamma, cost, total)
    if not cond <= DIVERSITY_CONDITION_LIMIT:
        return _stopped(DIVERSITY_AT_SOLUTION, cond, w, outer, lm_its, settled)
    # quality.magnitude_errors_from_residuals: |cal| / ref - 1 = -eps / (1 + sqrt(1 - eps)).
    square_sum = 0.0
    max_rel = 0.0
    outliers = 0
    for k in range(rows.shape[0]):
        i = rows[k]
        rel = eps[i] / (1.0 + math.sqrt(max(1.0 - eps[i], 0.0)))
        square_sum += final_w[i] * rel * rel
        if w[i] >= OUTLIER_WEIGHT:
            max_rel = max(max_rel, abs(rel))
        else:
            outliers += 1
    rms_rel = math.sqrt(square_sum / total) if total > 0.0 else math.nan
    n_k = 3 if kind == DIAGONAL else 6
    b = reference * theta[n_k:] - centre
    return (OK, 0.0, positive_root(theta, kind), b, w, outer, lm_its, settled, cond, se,
            rms_rel, max_rel, outliers, total, float(final_w @ final_w))  # fmt: skip
