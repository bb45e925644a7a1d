"""The compiled fit engine (numba): the default engine of icocal.calibration.fit.

It runs the same algorithm as the numpy modules around it (fit, lm, outer,
robust, evidence, subsets, weighting, quality), which stay as its readable
reference and as the engine for the paper's direct accumulation and for
recorded histories; tests/calibration/test_compiled_engine.py holds the two
to the same fits. Why compiled: at 20 face means a fit is about 1300 small
numpy calls (about 1 ms), at N = 2000 with outliers still mostly call
overhead; one compiled call does the same arithmetic in a few tens of us.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from icocal.calibration.compiled import engine
from icocal.calibration.compiled.jit import CACHE_DIR
from icocal.calibration.engine_cache import mark_compiled
from icocal.calibration.evidence import SEQUENTIAL_STEPS, t_bound, z_bound
from icocal.calibration.initial import QUADRIC_TERMS
from icocal.calibration.models import FloatArray, ModelKind, parameter_count
from icocal.calibration.subsets import (
    SMALL_SAMPLE_LIMIT,
    SUBSET_COUNT,
    coverage_rank,
    subset_table,
)

METHOD_CODES = {"robust": engine.ROBUST, "paper": engine.PAPER, "lm": engine.LM}
KIND_CODES = {"diagonal": 0, "full": 1}
IntArray = NDArray[np.intp]


class EngineOutput(NamedTuple):
    status: int  # engine.OK or what stopped the fit
    detail: float  # the figure the error message quotes (ratio or condition number)
    K: FloatArray  # the positive root of K (status OK only)
    b: FloatArray  # bias in sensor units (status OK only)
    weights: FloatArray
    outer_iterations: int
    lm_iterations: int
    settled: bool
    condition: float
    standard_errors: FloatArray  # normalised units
    magnitude_rms: float  # weighted RMS of |cal| / ref - 1
    magnitude_max: float  # largest |...| among inliers
    outliers: int  # used samples with outer weight below OUTLIER_WEIGHT
    total_weight: float  # sum of prior x outer weights
    weight_squares: float  # sum of their squares


@lru_cache(maxsize=8)
def _all_rows(n: int) -> IntArray:
    # Shared between fits; the kernels only read it. (Not flagged read-only: that is
    # another array type for numba, a second compilation of every kernel.)
    return np.arange(n, dtype=np.intp)


@lru_cache(maxsize=64)
def _search_inputs(n: int, kind: ModelKind) -> tuple[IntArray, IntArray, int, FloatArray, float]:
    """(quadric terms, subset table, rank, t bounds per ESD round, z bound) for n used samples."""
    n_params = parameter_count(kind)
    terms = np.array(QUADRIC_TERMS[kind], dtype=np.intp)
    if n <= SMALL_SAMPLE_LIMIT and n >= n_params + 2:
        table = np.ascontiguousarray(subset_table(n, n_params, SUBSET_COUNT[kind]))
    else:
        table = np.zeros((0, n_params), dtype=np.intp)
    bounds = np.array([t_bound(n - r, n_params) for r in range(SEQUENTIAL_STEPS)])
    z_limit = z_bound(n) if n > SMALL_SAMPLE_LIMIT else math.inf
    return terms, table, coverage_rank(n, n_params), bounds, z_limit


def _as_kernel_array(values: FloatArray) -> FloatArray:
    """values as a C-contiguous, writable float64 array (a copy only where it is not one):
    another layout would be a new type for numba, compiled on the spot, not loaded."""
    flags = values.flags
    if values.dtype == np.float64 and flags.c_contiguous and flags.writeable:
        return values
    return np.array(values, dtype=np.float64, order="C")


def run(
    data: FloatArray,
    prior: FloatArray,
    n_used: int,
    reference: float,
    kind: ModelKind,
    method: str,
    kappa: float,
    max_outer: int,
    weight_tol: float,
    max_iterations: int,
    first_limit: int,
) -> EngineOutput:
    """One fit of raw samples data (N, 3) with prior weights (N,), n_used of them positive."""
    data = _as_kernel_array(data)
    prior = _as_kernel_array(prior)
    rows = _all_rows(n_used) if n_used == data.shape[0] else np.flatnonzero(prior > 0.0)
    terms, table, rank, bounds, z_limit = _search_inputs(n_used, kind)
    out = engine.run(
        data,
        prior,
        rows,
        float(reference),
        KIND_CODES[kind],
        METHOD_CODES[method],
        float(kappa),
        int(max_outer),
        float(weight_tol),
        int(max_iterations),
        int(first_limit),
        terms,
        table,
        rank,
        bounds,
        float(z_limit),
    )
    return EngineOutput._make(out)


def warm() -> float:
    """Compile (or load from the disk cache) every kernel a fit can reach; seconds taken.

    Runs one fit per model, method and sample-count regime on synthetic data
    (face means, the least-median search and the t-test below
    SMALL_SAMPLE_LIMIT; the median/MAD tests above it), so that no later fit
    waits for the compiler."""
    import time  # noqa: PLC0415  # only the warm-up needs a clock

    from icocal.calibration.robust import first_fit_iterations  # noqa: PLC0415
    from icocal.calibration.synthetic import random_model, sphere_set  # noqa: PLC0415

    started = time.perf_counter()
    rng = np.random.default_rng(0)
    kinds: tuple[ModelKind, ...] = ("diagonal", "full")
    for kind in kinds:
        truth = random_model(rng, kind, 1.0)
        for n in (20, 2 * SMALL_SAMPLE_LIMIT):
            data = sphere_set(truth, 1.0, n, 0.01, rng, outlier_fraction=0.15)
            raw = np.ascontiguousarray(data.raw)
            for method in METHOD_CODES:
                first = first_fit_iterations(n) if method == "robust" else 100
                run(raw, np.ones(n), n, 1.0, kind, method, 2.0, 20, 1e-3, 100, first)
    mark_compiled(CACHE_DIR)
    return time.perf_counter() - started
