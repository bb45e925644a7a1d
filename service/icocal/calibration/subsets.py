"""A least-median start for small sample sets (face means).

With 20 face means and 6 parameters, plain LM can bend far enough towards a few
large outliers that the residuals no longer single them out, and no re-weighting
recovers. For small N the robust method therefore first fits many random
subsets of P + 3 samples and keeps the fit with the smallest median |eps| over
all samples (least median of squares, Rousseeuw 1984). With 3 outliers in 20,
a subset of 9 is outlier-free with probability 14.5 %, so 40 subsets miss with
probability 0.2 % (full model: see SUBSET_COUNT). The generator is seeded
locally: same data, same result.
"""

from __future__ import annotations

from functools import partial

import numpy as np
from numpy.typing import NDArray

from icocal.calibration.initial import algebraic_start
from icocal.calibration.lm import levenberg_marquardt
from icocal.calibration.models import FloatArray, ModelKind, parameter_count
from icocal.calibration.normal_equations import MomentSums, squared_norm_residuals

# Use the subset search up to this many samples (its cost does not grow with N,
# but above this the plain LM start already has enough redundancy).
SMALL_SAMPLE_LIMIT = 64
# Subsets per model: a 12-of-20 subset (full model) is outlier-free with 3 outliers
# in 20 at 4.9 %, so 80 subsets miss with 2 %; 9-of-20 (diagonal) at 14.5 %.
SUBSET_COUNT = {"diagonal": 40, "full": 80}
SUBSET_EXTRA = 3  # samples beyond the parameter count in each subset
ADOPT_RATIO = 0.2  # a subset fit must cut LM's median |eps| five-fold to replace it


def least_median_start(
    x: FloatArray, used: NDArray[np.bool_], kind: ModelKind, current: FloatArray
) -> FloatArray:
    """The subset fit with the smallest median |eps|, if it beats ``current`` clearly.

    Clearly: by the factor ``ADOPT_RATIO``. On clean data some subset fit always
    has a slightly smaller median residual than the full LM fit; adopting it
    would only add variance. Outliers that drag LM inflate its median residual
    several-fold, which is what this start is for.
    """
    index = np.flatnonzero(used)
    size = parameter_count(kind) + SUBSET_EXTRA
    if index.size < size + 2:
        return current
    rng = np.random.default_rng(20220601)  # local and fixed: reproducible fits

    def score(theta: FloatArray) -> float:
        return float(np.median(np.abs(squared_norm_residuals(x[index], theta, kind, 1.0))))

    best, best_score = current, ADOPT_RATIO * score(current)
    for _ in range(SUBSET_COUNT[kind]):
        chosen = rng.choice(index, size=size, replace=False)
        sums = MomentSums(x[chosen], np.ones(size))
        start = algebraic_start(sums.G, kind)
        if start is None:
            continue
        outcome = levenberg_marquardt(
            start,
            partial(sums.normal_equations, kind=kind, y=1.0),
            partial(sums.cost, kind=kind, y=1.0),
            max_iterations=15,
        )
        candidate = score(outcome.theta)
        if np.all(np.isfinite(outcome.theta)) and candidate < best_score:
            best, best_score = outcome.theta, candidate
    return best
