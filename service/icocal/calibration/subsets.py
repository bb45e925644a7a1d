"""Least-median search for small sample sets (face means), all subsets at once.

With 20 face means and 6-9 parameters, plain LM bends towards a few large
outliers so far that its residuals no longer single them out ("masking":
with 2-4 outliers in 20 faces the largest studentised LM residual is often
no larger than on clean data). So for small N the robust method also fits
many random minimal subsets (P samples: the ellipsoid through them) and
scores each by the h-th smallest distance of a sample from the ellipsoid
over all samples, h = (N + P + 1) // 2 (least median of squares, Rousseeuw
1984: up to N - h outliers cannot move that order statistic far).

Each subset fit is the algebraic quadric q(x) = x^T A x + g^T x = 1 through
its P samples, one batched P x P solve for all subsets. The distance is the
first-order one in raw (normalised) units, |1 - q(x)| / |grad q(x)|, not
|eps|: eps is relative to the ellipsoid's own size, so a huge, nearly flat
ellipsoid through a few samples would score near zero on every sample. No
per-subset LM or Python loop is needed.
A minimal subset of 9 of 20 faces is outlier-free with probability 14.5 %
for 3 outliers and 6.8 % for 4, so 60 subsets all miss with 8e-5 and 1.5 %
(diagonal: 6 of 20, 32 % and 21 %; 30 subsets: 1e-5 and 1e-3). The batched
solve costs about 1 us per subset, the bulk of the search.
The subsets come from a fixed seed: same data, same result.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from icocal.calibration import small_linalg
from icocal.calibration.initial import QUADRIC_TERMS
from icocal.calibration.models import FloatArray, parameter_count
from icocal.calibration.normal_equations import coefficients, geometric_residuals, monomials
from icocal.vocabulary import ModelKind

# Use the subset search up to this many samples (above, the residual tests in
# icocal.calibration.evidence have enough redundancy on their own).
SMALL_SAMPLE_LIMIT = 64
SUBSET_COUNT: dict[ModelKind, int] = {"diagonal": 30, "full": 60}
SUBSET_SEED = 20220601
BoolArray = NDArray[np.bool_]


@lru_cache(maxsize=16)
def subset_table(n: int, size: int, count: int) -> NDArray[np.intp]:
    """``count`` random ``size``-subsets of range(n), one per row (a pure function, memoised)."""
    rng = np.random.default_rng(SUBSET_SEED)
    table = np.argsort(rng.random((count, n)), axis=1)[:, :size]
    table.setflags(write=False)
    return table


def coverage_rank(n: int, n_params: int) -> int:
    """h of least median of squares: the order statistic that N - h outliers cannot reach."""
    return min(n, (n + n_params + 1) // 2)


def order_statistic(values: FloatArray, rank: int) -> FloatArray:
    """The rank-th smallest entry (1-based) along the last axis."""
    part = values.copy()  # (np.partition's own steps, without its Python wrapper)
    part.partition(rank - 1, axis=-1)
    statistic: FloatArray = part[..., rank - 1]
    return statistic


@lru_cache(maxsize=8)
def _unit_rhs(count: int, size: int) -> FloatArray:
    """The right-hand sides of _solve_all (all ones), built once per shape."""
    ones = np.ones((count, size, 1))
    ones.setflags(write=False)
    return ones


def _solve_all(lhs: FloatArray) -> FloatArray:
    """p with lhs[s] p[s] = 1 for every subset; exactly singular subsets get NaN."""
    return small_linalg.solve_stacked(lhs, _unit_rhs(*lhs.shape[:2]))[..., 0]


def _is_ellipsoid(p: list[float], kind: ModelKind) -> bool:
    """Whether one quadric's A is positive definite (Sylvester's criterion).

    Python floats: only the best-scoring quadrics are checked (least_median_fit),
    and for one set of 6 or 9 numbers an array operation costs more than its
    arithmetic. Every product and difference is the one the array form took."""
    a, b, c = p[0], p[1], p[2]
    if kind == "diagonal":
        return a > 0.0 and b > 0.0 and c > 0.0
    d, e, f = p[3] / 2.0, p[4] / 2.0, p[5] / 2.0
    minor = a * b - d * d
    det = a * (b * c - f * f) - d * (d * c - e * f) + e * (d * f - b * e)
    return a > 0.0 and minor > 0.0 and det > 0.0


def _gradient_tables(kind: ModelKind) -> tuple[NDArray[np.intp], FloatArray]:
    """Where each entry of [2 A | g] (3 x 4) sits in the quadric's p, and its factor.

    grad q(x) = 2 A x + g for q = x^T A x + g^T x, so with those tables every
    subset's gradient matrix is one gather of p and every sample's gradient one
    matrix product with (x, 1): no per-term arrays. The diagonal model's zero
    entries gather any term times a factor 0 (for a finite p exactly 0 or -0,
    which add nothing; a subset with a non-finite p scores non-finite either way)."""
    if kind == "diagonal":  # terms x^2, y^2, z^2, x, y, z
        index = [[0, 0, 0, 3], [0, 1, 0, 4], [0, 0, 2, 5]]
        factor = [[2.0, 0.0, 0.0, 1.0], [0.0, 2.0, 0.0, 1.0], [0.0, 0.0, 2.0, 1.0]]
    else:  # terms x^2, y^2, z^2, xy, xz, yz, x, y, z
        index = [[0, 3, 4, 6], [3, 1, 5, 7], [4, 5, 2, 8]]
        factor = [[2.0, 1.0, 1.0, 1.0], [1.0, 2.0, 1.0, 1.0], [1.0, 1.0, 2.0, 1.0]]
    return np.array(index), np.array(factor)


_GRADIENT_TABLES = {kind: _gradient_tables(kind) for kind in SUBSET_COUNT}
_TERM_COLUMNS = {kind: np.array(terms) for kind, terms in QUADRIC_TERMS.items()}


def distances(x: FloatArray, theta: FloatArray, kind: ModelKind) -> FloatArray:
    """|eps| / |grad f| per sample: first-order distance from the fitted ellipsoid."""
    distance = geometric_residuals(x, theta, kind)
    return np.abs(distance, out=distance)


class Search(NamedTuple):
    """least_median_fit's result."""

    quadric: FloatArray | None  # the best subset ellipsoid (None: no subset gave one)
    score: float  # its h-th smallest distance (inf without one)
    plain_score: float  # the same order statistic for the plain fit (inf if not asked)
    # The best quadric's squared distances of the samples (None without one): the
    # samples it explains best are those at or below score^2 (squared_score).
    squared_distances: FloatArray | None = None
    squared_score: float = math.inf


def _plain_quadric(a: FloatArray, kind: ModelKind) -> FloatArray | None:
    """The quadric p of the ellipsoid f(x) = |K (x + b)|^2 = 1 (None if the origin of the
    normalised samples lies outside it): f = a0 + a' . t(x) with a = a(theta), so
    p = a' / (1 - a0), and |1 - p . t| / |grad(p . t)| is f's first-order distance."""
    level = 1.0 - float(a[0])
    if not level > 0.0:
        return None
    p: FloatArray = a[_TERM_COLUMNS[kind]] / level
    return p


def least_median_fit(
    x: FloatArray,
    kind: ModelKind,
    m: FloatArray | None = None,
    plain: FloatArray | None = None,
    plain_coefficients: FloatArray | None = None,
) -> Search:
    """The best subset quadric by the h-th smallest distance, its score, and the plain fit's.

    p: coefficients of x^T A x + g^T x = 1 (icocal.calibration.initial.quadric_to_theta).

    x: the usable samples (normalised), at most SMALL_SAMPLE_LIMIT of them;
    m: their monomials if the caller has them; plain: the theta of the fit the search is
    compared with, whose distances and order statistic are then worked out in the same
    array operations as the subsets' (one more row; those are only compared, and the
    subsets' own rows come out as without it); plain_coefficients: a(plain) if the
    caller has it (its cost's cache), else it is computed.

    The distances are compared squared, (1 - q)^2 / |grad q|^2: the same order (the
    square is monotone on distances), two array operations fewer. Only decisions read
    the scores (the adopted quadric p is the solve's own), so their last bits may move.
    """
    n = x.shape[0]
    n_params = parameter_count(kind)
    if n < n_params + 2:
        return Search(None, math.inf, math.inf)
    terms = (monomials(x) if m is None else m)[:, _TERM_COLUMNS[kind]]  # (n, P)
    table = subset_table(n, n_params, SUBSET_COUNT[kind])
    p = _solve_all(terms[table])
    count = p.shape[0]
    if plain is not None and plain_coefficients is None:
        plain_coefficients = coefficients(plain, kind)
    plain_p = None if plain_coefficients is None else _plain_quadric(plain_coefficients, kind)
    rows = p if plain_p is None else np.concatenate((p, plain_p[None]))
    index, factor = _GRADIENT_TABLES[kind]
    affine = np.ones((4, n))  # (x, 1) per sample, one column each
    affine[:3] = x.T
    # grad q per subset and sample: one (3 subsets, 4) x (4, n) product, (subsets, 3, n)
    grad = ((rows[:, index] * factor).reshape(-1, 4) @ affine).reshape(rows.shape[0], 3, n)
    grad *= grad
    # |grad q|^2 as two adds (the order grad.sum(axis=1) takes, without its wrapper)
    grad2 = np.add(grad[:, 0], grad[:, 1])
    grad2 += grad[:, 2]
    dist2 = np.subtract(1.0, rows @ terms.T)
    dist2 *= dist2
    dist2 /= np.maximum(grad2, 1e-300)
    rank = coverage_rank(n, n_params)
    all_scores = order_statistic(dist2, rank)
    scores = all_scores[:count]
    plain_score = math.inf
    if plain is not None:
        if plain_p is None:  # (the slow way: the plain fit's own distances)
            plain_score = float(order_statistic(distances(x, plain, kind), rank))
        else:
            plain_score = math.sqrt(float(all_scores[count]))
    # The best finite score among the ellipsoids: candidates in order of score (ties
    # by index; NaN sorts last), the first ellipsoid wins. The best-scoring subset
    # nearly always is one, so argmin (the first smallest; the first NaN if any) is
    # asked first, and the whole order only when it is not a finite ellipsoid.
    first = int(scores.argmin())
    if math.isfinite(float(scores[first])) and _is_ellipsoid(p[first].tolist(), kind):
        order = [first]
    else:
        order = np.argsort(scores, kind="stable").tolist()
    for best in order:
        score2 = float(scores[best])
        if not math.isfinite(score2):
            break
        if _is_ellipsoid(p[best].tolist(), kind):
            return Search(p[best], math.sqrt(score2), plain_score, dist2[best], score2)
    return Search(None, math.inf, plain_score)
