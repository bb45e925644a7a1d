"""Compiled outer-loop weights and outlier tests (references: calibration.weighting,
calibration.evidence, calibration.subsets and robust._studentized).

Constants come from the reference modules. What needs scipy's special
functions (the t and Gaussian bounds) or a random generator (the subset table)
is computed by the caller in Python and passed in.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from icocal.calibration.compiled.algebra import DIAGONAL, IntArray, inverse, solve_in_place
from icocal.calibration.compiled.jit import kernel
from icocal.calibration.models import FloatArray
from icocal.calibration.weighting import (
    INLIER_HALF_WIDTH,
    MAD_TO_SIGMA,
    SMALL_SAMPLE_COUNT,
    SMALL_SAMPLE_HALF_WIDTH,
)
from icocal.calibration.weighting import median as reference_median


@kernel
def paper_weights(eps: FloatArray, kappa: float) -> FloatArray:
    """weighting.paper_weights (eq. 23-24): Gaussian weights about the mean, std scale."""
    mu = np.mean(eps)
    sigma = np.std(eps)
    if sigma <= 0.0:
        return np.ones_like(eps)
    w: FloatArray = np.exp(-((np.abs(eps - mu) / (kappa * sigma)) ** 2))
    return w


# From this many values on, medians use numpy's vectorised partition (through
# objmode, about 3 us a call): numba's quickselect, branchy, was 6x slower at
# N = 20 000 (measured: 167 against 30 us). Below, quickselect in place wins.
NUMPY_MEDIAN_FROM = 1024


@kernel
def _quickselect(values: FloatArray, count: int, k: int) -> float:
    """The k-th smallest (0-based) of values[:count]; reorders that part so that the
    entries before k are no larger."""
    lo, hi = 0, count - 1
    while lo < hi:
        pivot = values[(lo + hi) // 2]
        i, j = lo, hi
        while i <= j:
            while values[i] < pivot:
                i += 1
            while values[j] > pivot:
                j -= 1
            if i <= j:
                values[i], values[j] = values[j], values[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            break
    return float(values[k])


@kernel
def median(values: FloatArray) -> float:
    """weighting.median: the middle value, or the mean of the two middle values
    (the lower one is the largest entry left of the upper one after partitioning)."""
    n = values.shape[0]
    k = n // 2
    if n >= NUMPY_MEDIAN_FROM:
        with numba.objmode(result="float64"):
            result = reference_median(values)
        return result
    scratch = values.copy()
    upper = _quickselect(scratch, n, k)
    if n % 2:
        return upper
    return 0.5 * (float(scratch[:k].max()) + upper)


@kernel
def median_and_deviations(values: FloatArray) -> tuple[float, float, FloatArray]:
    """(median m, median of |values - m|, |values - m|): both medians of a MAD in one
    step, so large inputs cross into numpy (objmode) once rather than twice."""
    if values.shape[0] >= NUMPY_MEDIAN_FROM:
        with numba.objmode(centre="float64", spread="float64", deviation="float64[::1]"):
            centre = reference_median(values)
            deviation = np.abs(values - centre)
            spread = reference_median(deviation)
        return centre, spread, deviation
    centre = median(values)
    deviation = np.abs(values - centre)
    return centre, median(deviation), deviation


@kernel
def robust_weights(eps: FloatArray, kappa: float) -> FloatArray:
    """weighting.robust_weights: median/MAD scale, flat top, the paper's Gaussian beyond."""
    _, spread, deviation = median_and_deviations(eps)
    sigma = MAD_TO_SIGMA * spread
    largest = max(eps.max(), -eps.min())
    sigma = max(sigma, 1e-12 * max(largest, 1e-300))
    c = SMALL_SAMPLE_HALF_WIDTH if eps.shape[0] <= SMALL_SAMPLE_COUNT else INLIER_HALF_WIDTH
    w = np.ones_like(eps)
    for k in range(eps.shape[0]):
        if deviation[k] > c * sigma:
            w[k] = math.exp(-(((deviation[k] / sigma - c) / kappa) ** 2))
    return w


@kernel
def max_robust_z(r: FloatArray) -> float:
    """evidence.max_robust_z on residuals already scaled by sqrt(prior weight)."""
    _, spread, deviation = median_and_deviations(r)
    sigma = MAD_TO_SIGMA * spread
    largest = deviation.max()
    if not sigma > 0.0:
        return math.inf if largest > 0.0 else 0.0
    return float(largest / sigma)


@kernel
def order_statistic(values: FloatArray, rank: int) -> float:
    """The rank-th smallest value (1-based), as subsets.order_statistic."""
    return float(np.partition(values, rank - 1)[rank - 1])


@kernel
def leverage_quadratic(J: FloatArray, inv: FloatArray) -> FloatArray:
    """q_k = j_k inv j_k^T for every row of J."""
    n, p = J.shape
    q = np.zeros(n)
    for k in range(n):
        total = 0.0
        for i in range(p):
            row = 0.0
            for j in range(p):
                row += inv[i, j] * J[k, j]
            total += J[k, i] * row
        q[k] = total
    return q


@kernel
def weighted_gram(J: FloatArray, weights: FloatArray) -> FloatArray:
    """J^T diag(weights) J."""
    n, p = J.shape
    out = np.zeros((p, p))
    for k in range(n):
        w = weights[k]
        if w == 0.0:
            continue
        for i in range(p):
            wi = w * J[k, i]
            for j in range(i, p):
                out[i, j] += wi * J[k, j]
    for i in range(p):
        for j in range(i + 1, p):
            out[j, i] = out[i, j]
    return out


@kernel
def studentized(
    J: FloatArray, eps_used: FloatArray, prior_used: FloatArray, w_used: FloatArray
) -> FloatArray:
    """robust._studentized on the used samples: sqrt(prior / factor) eps with the
    leverage of the weighted fit (factor 1 + prior q (1 - 2 w), at least 0.05)."""
    inv, ok = inverse(weighted_gram(J, prior_used * w_used))
    if not ok:
        return np.sqrt(prior_used) * eps_used
    q = leverage_quadratic(J, inv)
    factor = np.maximum(1.0 + prior_used * q * (1.0 - 2.0 * w_used), 0.05)
    return np.sqrt(prior_used / factor) * eps_used


@kernel
def sequential_t_excess(
    J: FloatArray, eps_used: FloatArray, prior_used: FloatArray, n_params: int, bounds: FloatArray
) -> tuple[float, IntArray, int]:
    """evidence.sequential_t_excess on the used samples: (worst excess, dropped order,
    how many of them are flagged). bounds[r]: the t bound with n - r samples left
    (evidence.t_bound); its length is the number of rounds."""
    n_all = J.shape[0]
    p = J.shape[1]
    root = np.sqrt(prior_used)
    Jw = J * root.reshape(n_all, 1)
    r = eps_used * root
    dropped = np.zeros(bounds.shape[0], dtype=np.int64)
    inv, ok = inverse(weighted_gram(Jw, np.ones(n_all)))
    if not ok:
        return 0.0, dropped, 0
    # r - Jw inv Jw^T r (zero change at LM's solution: J^T W eps = 0)
    jr = Jw.T.copy() @ r
    coef = inv @ jr
    r = r - Jw @ coef
    h = leverage_quadratic(Jw, inv)
    active = np.ones(n_all, dtype=np.bool_)
    worst = 0.0
    flagged = 0
    for step in range(bounds.shape[0]):
        n = n_all - step
        bound = bounds[step]
        if not math.isfinite(bound):
            break
        one_minus_h = np.ones(n_all)
        rss = 0.0
        for k in range(n_all):
            if active[k]:
                one_minus_h[k] = max(1.0 - h[k], 1e-12)
                rss += r[k] * r[k]
        best_k = 0
        best_t = -math.inf
        for k in range(n_all):
            if active[k]:
                scale2 = max(
                    (rss - r[k] * r[k] / one_minus_h[k]) / (n - n_params - 1), 1e-300 + 1e-30 * rss
                )
                t = abs(r[k]) / math.sqrt(scale2 * one_minus_h[k])
            else:
                t = -1.0
            if t > best_t:
                best_t = t
                best_k = k
        excess = best_t / bound
        worst = max(worst, excess)
        active[best_k] = False
        dropped[step] = best_k
        if excess > 1.0:
            flagged = step + 1
        # Drop the sample (Sherman-Morrison): its influence leaves fit, residuals, leverages.
        v = inv @ Jw[best_k].copy()
        Jv = Jw @ v
        c = 1.0 / one_minus_h[best_k]
        r = r + Jv * (r[best_k] * c)
        h = h + Jv * Jv * c
        for i in range(p):
            for j in range(p):
                inv[i, j] += v[i] * v[j] * c
    return worst, dropped, flagged


@kernel
def _is_ellipsoid(p: FloatArray, kind: int) -> bool:
    """subsets._is_ellipsoid for one quadric (Sylvester's criterion on A)."""
    if kind == DIAGONAL:
        return bool(p[0] > 0.0 and p[1] > 0.0 and p[2] > 0.0)
    a, b, c = p[0], p[1], p[2]
    d, e, f = p[3] / 2.0, p[4] / 2.0, p[5] / 2.0
    det = a * (b * c - f * f) - d * (d * c - e * f) + e * (d * f - b * e)
    return bool(a > 0.0 and a * b - d * d > 0.0 and det > 0.0)


@kernel
def least_median_fit(
    m: FloatArray, terms: IntArray, table: IntArray, kind: int, rank: int, below: float
) -> tuple[FloatArray, float]:
    """subsets.least_median_fit among the subsets scoring below ``below``: the subset
    quadric with the smallest rank-th distance, score inf if none qualifies.

    The caller only adopts a subset that cuts LM's score ADOPT_RATIO-fold, so it passes
    that as ``below``: the same decision as a full search, but on clean data almost
    every subset is abandoned after a handful of samples.
    m: monomials of the used samples; terms: the quadric's monomial columns
    (initial.QUADRIC_TERMS); table: one subset of sample indices per row."""
    n = m.shape[0]
    n_p = terms.shape[0]
    t = np.empty((n, n_p))
    for k in range(n):
        for j in range(n_p):
            t[k, j] = m[k, terms[j]]
    # Squared distances throughout (same order, no square roots); a subset is abandoned
    # as soon as n - rank + 1 of its distances reach the best score so far, since its
    # rank-th smallest can then no longer beat it (most random subsets stop early).
    best_square = below * below
    best = np.zeros(n_p)
    lhs = np.empty((n_p, n_p))
    p = np.empty(n_p)
    square = np.empty(n)
    enough = n - rank + 1
    for s in range(table.shape[0]):
        for i in range(n_p):
            lhs[i] = t[table[s, i]]
        p[:] = 1.0
        if not solve_in_place(lhs, p) or not _is_ellipsoid(p, kind):
            continue
        beaten = 0
        for k in range(n):
            X, Y, Z = m[k, 1], m[k, 2], m[k, 3]
            q = 0.0
            for j in range(n_p):
                q += p[j] * t[k, j]
            if kind == DIAGONAL:  # terms x^2, y^2, z^2, x, y, z
                gx = 2.0 * p[0] * X + p[3]
                gy = 2.0 * p[1] * Y + p[4]
                gz = 2.0 * p[2] * Z + p[5]
            else:  # terms x^2, y^2, z^2, xy, xz, yz, x, y, z
                gx = 2.0 * p[0] * X + p[3] * Y + p[4] * Z + p[6]
                gy = 2.0 * p[1] * Y + p[3] * X + p[5] * Z + p[7]
                gz = 2.0 * p[2] * Z + p[4] * X + p[5] * Y + p[8]
            square[k] = (1.0 - q) ** 2 / max(gx * gx + gy * gy + gz * gz, 1e-300)
            if square[k] >= best_square:
                beaten += 1
                if beaten >= enough:
                    break
        if beaten >= enough:
            continue
        score = _quickselect(square, n, rank - 1)
        if math.isfinite(score) and score < best_square:
            best_square = score
            best[:] = p
    if best_square >= below * below:
        return best, math.inf
    return best, math.sqrt(best_square)
