"""``fit``: LM, the paper's IWLMA and the robust default, with validation and a quality report.

The fit runs on normalised data x = (raw - c) / reference (c: per-axis median),
where the reference magnitude is 1 and every moment is O(1); the minimiser is
the same as in physical units because the cost only changes by a constant
factor. Back in physical units: K is unchanged and b = reference * b_n - c.

One implementation, in numpy: the daemon, `icocal fit` and the benchmarks all
call `fit`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from icocal.calibration import small_linalg
from icocal.calibration.errors import (
    InsufficientPoseDiversityError,
    InvalidArgumentError,
    NoConvergenceError,
    NonFiniteInputError,
    TooFewPointsError,
)
from icocal.calibration.initial import algebraic_start, sphere_start
from icocal.calibration.limits import DIVERSITY_CONDITION_LIMIT, PLANAR_COVARIANCE_RATIO
from icocal.calibration.lm import levenberg_marquardt
from icocal.calibration.models import (
    K_ENTRIES,
    PARAMETER_NAMES,
    FloatArray,
    SensorModel,
    k_from_theta,
    parameter_count,
    positive_root,
)
from icocal.calibration.normal_equations import CHUNK_ROWS, MomentSums, NormalEquations
from icocal.calibration.outer import LoopSettings, Problem, paper_loop, unit_weights
from icocal.calibration.quality import (
    OUTLIER_WEIGHT,
    QualityReport,
    condition_and_standard_errors,
    condition_within,
    equilibrated_condition,
    magnitude_errors_from_residuals,
)
from icocal.calibration.robust import first_fit_iterations, robust_loop
from icocal.calibration.weighting import column_medians
from icocal.vocabulary import (
    FIELD_SENSORS,
    METHODS,
    MODEL_KINDS,
    FieldSensor,  # fit() fits only these two
    Method,
    ModelKind,
)

# Samples further than this many reference magnitudes from the origin are not readings
# of that reference (wrong units or reference); their squares would overflow first.
MAX_SAMPLE_TO_REFERENCE = 1e4
# The reductions themselves (ndarray.max and .min add a Python wrapper around them).
_MAX = np.maximum.reduce
_MIN = np.minimum.reduce


@dataclass(frozen=True)
class OuterIteration:
    """One pass of the outer loop: the fit, its residuals eps (units^2) and the weights it used."""

    model: SensorModel
    residuals: FloatArray
    weights: FloatArray


@dataclass(frozen=True)
class FitResult:
    model: SensorModel
    quality: QualityReport
    weights: FloatArray  # outer-loop weight per sample (1 for `lm`), in [0, 1]
    history: tuple[OuterIteration, ...] = ()


def _validated_input(
    raw: ArrayLike, sample_weights: ArrayLike | None, n_params: int
) -> tuple[FloatArray, FloatArray, int, float]:
    """(samples, prior weights, how many samples have a positive weight, the largest
    |sample| coordinate), or a typed error."""
    try:
        data = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidArgumentError(f"raw samples are not numeric: {exc}") from exc
    if data.ndim != 2 or data.shape[1] != 3:
        raise InvalidArgumentError(f"raw samples must have shape (N, 3), got {data.shape}")
    # max |x| without an (N, 3) copy; NaN or infinite exactly when some sample is not finite
    # (max and min both propagate NaN), so one pair of reductions serves both checks.
    largest = max(float(_MAX(data, axis=None)), -float(_MIN(data, axis=None))) if data.size else 0.0
    if not math.isfinite(largest):
        bad = ~np.isfinite(data).all(axis=1)
        first = int(np.argmax(bad))
        raise NonFiniteInputError(
            f"{int(bad.sum())} sample(s) contain NaN or infinity (first at row {first})"
        )
    if sample_weights is None:
        # Every prior weight 1: a read-only view of one number, not N of them (the
        # memory target is a peak under 3x the input; an (N,) array costs 1/3 of it).
        prior = unit_weights(data.shape[0])
        used = data.shape[0]  # (no count over the weights needed)
    else:
        prior = np.asarray(sample_weights, dtype=np.float64).reshape(-1)
        if prior.shape[0] != data.shape[0]:
            raise InvalidArgumentError(
                f"sample_weights has {prior.shape[0]} entries for {data.shape[0]} samples"
            )
        if not np.isfinite(prior).all():
            raise NonFiniteInputError("sample_weights contain NaN or infinity")
        if (prior < 0).any():
            raise InvalidArgumentError("sample_weights must be non-negative")
        used = int(np.count_nonzero(prior > 0))
    if used < n_params:
        raise TooFewPointsError(
            f"{used} usable sample(s) for {n_params} parameters; need at least {n_params}"
        )
    return data, prior, used, largest


def _planar_error(ratio: float, normal: FloatArray) -> InsufficientPoseDiversityError:
    return InsufficientPoseDiversityError(
        "samples lie close to one plane (covariance eigenvalue ratio "
        f"{ratio:.2g} < {PLANAR_COVARIANCE_RATIO:g}); {_missing_orientations(normal)}; "
        "add poses that tilt the sensor out of that plane"
    )


_AXES = ("x", "y", "z")
# A plane normal within about 25 degrees of a sensor axis is named as that axis
# (cos 25 deg = 0.906): the operator's instruction is then "turn that axis".
_NAMED_AXIS_COSINE = 0.9


def _missing_orientations(normal: FloatArray) -> str:
    """Which orientations a nearly planar set lacks, in the sensor's own axes.

    Samples in one plane all have about the same component along its normal n: the
    sensor was turned about n only, so no sample has the measured field (or gravity)
    along +n or -n, or anywhere between those and the plane's circle."""
    n = normal / float(np.linalg.norm(normal))
    largest = int(np.argmax(np.abs(n)))
    if n[largest] < 0:
        n = -n
    direction = f"({n[0]:+.2f}, {n[1]:+.2f}, {n[2]:+.2f}) in the sensor's axes"
    if abs(float(n[largest])) >= _NAMED_AXIS_COSINE:
        axis = _AXES[largest]
        return (
            f"the sensor was turned about its {axis} axis only (plane normal {direction}): "
            f"missing are orientations with the {axis} axis pointing along or against "
            "the measured field or gravity"
        )
    return (
        f"the sensor was turned about one axis only, plane normal {direction}: missing are "
        "orientations with that direction pointing along or against the measured field "
        "or gravity"
    )


def _covariance(G: FloatArray) -> FloatArray:
    """The samples' covariance from the moment sums (see _check_not_planar)."""
    mean = G[0, 1:4] / G[0, 0]
    cov: FloatArray = G[1:4, 1:4] / G[0, 0] - mean[:, None] * mean
    return cov


# A set whose covariance ratio is below this, but above the planar limit, is named as
# nearly planar when the conditioning test refuses it (design choice: twice the limit;
# a 45-degree cap gives 0.03 and is not a plane, see PLANAR_COVARIANCE_RATIO).
_NEARLY_PLANAR_RATIO = 2 * PLANAR_COVARIANCE_RATIO


def _nearly_planar_hint(G: FloatArray) -> str | None:
    """The missing orientations of a nearly planar set, or None if it is not one."""
    values, vectors = small_linalg.eigh(_covariance(G))
    if values[-1] > 0.0 and values[0] < _NEARLY_PLANAR_RATIO * values[-1]:
        ratio = max(float(values[0]), 0.0) / float(values[-1])
        return (
            f"the samples are close to one plane (covariance eigenvalue ratio {ratio:.2g}): "
            + _missing_orientations(vectors[:, 0])
        )
    return None


def _diversity_error(stage: str, cond: float) -> InsufficientPoseDiversityError:
    return InsufficientPoseDiversityError(
        f"samples do not determine every parameter ({stage}: condition number of J^T W J "
        f"{cond:.3g} > {DIVERSITY_CONDITION_LIMIT:.0e}); they cover too few orientations, "
        "e.g. one plane or one small cap; add poses that point the sensor in other directions"
    )


def _no_convergence_error(max_iterations: int, outer_iterations: int) -> NoConvergenceError:
    return NoConvergenceError(
        f"Levenberg-Marquardt did not converge within {max_iterations} iterations "
        f"(outer iteration {outer_iterations}); the data may not lie on an ellipsoid"
    )


# Relative margin on the planarity bound below: det and trace in floats round by about
# 1e-15, the eigenvalues LAPACK would give by about 1e-16 of the largest.
_BOUND_MARGIN = 1e-9


def _check_not_planar(G: FloatArray) -> None:
    """From the moment sums: G[1:4, 1:4] = sum w x x^T, G[0, 1:4] = sum w x, G[0, 0] = sum w.

    The test is l_min > PLANAR_COVARIANCE_RATIO l_max on the covariance C. Since
    l_min = det C / (l_mid l_max) >= det C / l_max^2 and l_max <= trace C, the ratio
    is at least det C / (trace C)^3; when that bound passes with a margin (a sphere's
    or the icosahedron's samples: about 1/27 against 1e-2) the outcome is decided
    and no eigen-decomposition is needed; otherwise it decides as before."""
    cov = _covariance(G)
    (a, d, e), (_, b, f), (_, _, c) = cov.tolist()  # (upper triangle: C is symmetric)
    trace = a + b + c
    det = a * (b * c - f * f) - d * (d * c - e * f) + e * (d * f - b * e)
    if trace > 0.0 and det > PLANAR_COVARIANCE_RATIO * (1.0 + _BOUND_MARGIN) * trace**3:
        return
    values, vectors = small_linalg.eigh(cov)
    if not values[0] > PLANAR_COVARIANCE_RATIO * values[-1]:
        # (all samples equal: every eigenvalue 0, ratio 0 rather than 0 / 0)
        ratio = max(values[0], 0.0) / values[-1] if values[-1] > 0.0 else 0.0
        raise _planar_error(ratio, vectors[:, 0])


def _check_diversity(
    normal: NormalEquations, stage: str, G: FloatArray, cond: float | None = None
) -> None:
    """The refusal if the condition number (``cond``, or computed) is above the limit;
    G: the start's moment sums, for naming the missing orientations of a nearly planar set."""
    if cond is None:
        if condition_within(normal.gamma, DIVERSITY_CONDITION_LIMIT):
            return  # (the pass is proven, and no caller reports the number)
        cond = equilibrated_condition(normal.gamma)
    if not cond <= DIVERSITY_CONDITION_LIMIT:
        error = _diversity_error(stage, cond)
        hint = _nearly_planar_hint(G)
        if hint is not None:
            error = InsufficientPoseDiversityError(f"{error}; {hint}")
        raise error


class _Request(NamedTuple):  # (a named tuple: cheaper to build than a dataclass)
    """One fit's validated samples and settings."""

    data: FloatArray  # raw samples (N, 3), physical units
    prior: FloatArray
    n_used: int  # samples with prior weight > 0
    reference: float
    model: ModelKind
    method: Method
    settings: LoopSettings
    max_iterations: int
    accumulation: Literal["moments", "direct"]
    chunk_rows: int

    def first_limit(self) -> int:
        """LM steps of the first fit: capped for robust (robust.first_fit_iterations)."""
        if self.method != "robust":
            return self.max_iterations
        return min(first_fit_iterations(self.n_used), self.max_iterations)


class _Core(NamedTuple):
    """The fit in sensor units and the report's figures."""

    model: SensorModel
    weights: FloatArray  # outer weights per sample
    outer_iterations: int
    lm_iterations: int
    settled: bool
    condition: float
    standard_errors: FloatArray  # normalised units
    magnitude_rms: float  # weighted RMS of |cal| / ref - 1
    magnitude_max: float  # largest among inliers
    outliers: int  # used samples with outer weight below OUTLIER_WEIGHT
    total_weight: float  # sum of prior x outer weights
    weight_squares: float  # sum of their squares
    history: tuple[OuterIteration, ...] = ()


def _writable(w: FloatArray) -> FloatArray:
    """w itself, or a copy if it is the loop's read-only view of ones (Problem.ones)."""
    return w if w.flags.writeable else np.array(w)


def _numpy_core(req: _Request) -> _Core:
    data, prior, model, settings = req.data, req.prior, req.model, req.settings
    reference, max_iterations = req.reference, req.max_iterations
    used = prior > 0
    all_used = req.n_used == data.shape[0]
    centre = column_medians(data if all_used else data[used])
    x = data - centre
    x /= reference

    n_k = len(K_ENTRIES[model])

    def to_physical(theta: FloatArray) -> SensorModel:
        K = k_from_theta(theta[:n_k], model)
        # (a diagonal K's positive root is |K|, what positive_root returns for one)
        K = np.abs(K) if model == "diagonal" else positive_root(K)
        return SensorModel(K, reference * theta[n_k:] - centre, model)

    problem = Problem(x, prior, used, model, req.accumulation, req.chunk_rows, max_iterations)
    start_sums = MomentSums(x, prior, req.chunk_rows, problem.rows)
    _check_not_planar(start_sums.G)
    start = algebraic_start(start_sums.G, model)
    if start is None:
        start = sphere_start(x if all_used else x[used], prior[used], model)
    first_cost = problem.cost_for(prior, start_sums)
    normal0 = first_cost.evaluate(start)
    _check_diversity(normal0, "at the starting point", start_sums.G)
    first = levenberg_marquardt(
        start,
        first_cost.evaluate,
        first_cost.cost,
        max_iterations=req.first_limit(),
        initial=normal0,
    )
    if req.method == "lm":
        eps = problem.residuals(first.theta) if settings.record else None
        ones = problem.ones()
        history_raw = [(first.theta, eps, ones)] if eps is not None else []
        outcome, outer_w, final_eps = first, ones, eps
        outer_iterations, lm_iterations, settled = 1, first.iterations, True
    else:
        loop = robust_loop if req.method == "robust" else paper_loop
        result = loop(problem, first, first_cost, settings)
        outcome, outer_w = result.outcome, result.weights
        outer_iterations, lm_iterations = result.outer_iterations, result.lm_iterations
        settled, history_raw = result.settled, result.history
        final_eps = result.residuals
    if not outcome.converged:
        _check_diversity(outcome.normal, "after the iteration limit", start_sums.G)
        raise _no_convergence_error(max_iterations, outer_iterations)
    # (a real array: dot products over a stride-0 view sum in another order)
    final_w = _writable(problem.prior_times(outer_w))
    total = float(np.add.reduce(final_w))
    condition, se = condition_and_standard_errors(outcome.normal, total)
    _check_diversity(outcome.normal, "at the solution", start_sums.G, condition)
    if final_eps is None:
        final_eps = problem.residuals(outcome.theta)
    inlier = used & (outer_w >= OUTLIER_WEIGHT)
    rms_rel, _, max_pct = magnitude_errors_from_residuals(final_eps, 1.0, final_w, inlier)
    del final_eps, inlier
    history = tuple(
        OuterIteration(to_physical(theta), eps * reference**2, _writable(w))
        for theta, eps, w in history_raw
        if eps is not None
    )
    return _Core(
        to_physical(outcome.theta),
        _writable(outer_w),
        outer_iterations,
        lm_iterations,
        settled,
        condition,
        se,
        rms_rel,
        max_pct / 100.0,
        int(np.count_nonzero(used & (outer_w < OUTLIER_WEIGHT))),
        total,
        float(final_w @ final_w),
        history,
    )


def fit(
    raw: ArrayLike,
    *,
    sensor: FieldSensor,
    reference: float,
    model: ModelKind = "diagonal",
    method: Method = "robust",
    kappa: float = 2.0,
    sample_weights: ArrayLike | None = None,
    max_outer: int = 20,
    weight_tol: float = 1e-3,
    max_iterations: int = 100,
    accumulation: Literal["moments", "direct"] = "moments",
    record_history: bool = False,
    chunk_rows: int = CHUNK_ROWS,
) -> FitResult:
    """Fit calibrated = K (raw + b) so that |calibrated| = reference for every sample.

    raw: (N, 3) samples in physical units, in time order where there is one (the
    robust method tests consecutive stretches for a moving offset; samples in no
    particular order only leave that test nothing to find). method: ``lm`` (plain LM), ``paper``
    (IWLMA, eq. 21-24, mean/std weights), ``robust`` (keeps LM's fit unless its
    residuals show outliers, then a robust start and median/MAD weights with a
    flat-topped kernel; see icocal.calibration.robust). Outer iteration 1 is plain LM;
    each further one re-weights from the previous fit's residuals, until no
    weight moves by more than ``weight_tol`` or ``max_outer`` fits were made.
    sample_weights: optional prior weights (e.g. samples per face mean), multiplied
    into the outer weights. ``accumulation="direct"`` uses the paper's per-row
    Gamma/Phi recursion instead of the (equivalent, faster) moment sums.
    """
    if sensor not in FIELD_SENSORS:
        raise InvalidArgumentError(f"sensor must be one of {FIELD_SENSORS}, got {sensor!r}")
    if model not in MODEL_KINDS:
        raise InvalidArgumentError(f"model must be one of {MODEL_KINDS}, got {model!r}")
    if method not in METHODS:
        raise InvalidArgumentError(f"method must be one of {METHODS}, got {method!r}")
    if not (math.isfinite(reference) and reference > 0):
        raise InvalidArgumentError(f"reference must be a positive finite number, got {reference}")
    if not (math.isfinite(kappa) and kappa > 0):
        raise InvalidArgumentError(f"kappa must be a positive finite number, got {kappa}")
    if max_outer < 1 or max_iterations < 1:
        raise InvalidArgumentError("max_outer and max_iterations must be at least 1")
    n_params = parameter_count(model)
    data, prior, n_used, largest = _validated_input(raw, sample_weights, n_params)
    if not largest <= MAX_SAMPLE_TO_REFERENCE * reference:
        raise InvalidArgumentError(
            f"raw samples reach {largest:.3g}, {largest / reference:.3g} times the reference "
            f"magnitude {reference:g}; check their units and the reference"
        )
    settings = LoopSettings(kappa, max_outer, weight_tol, record_history)
    req = _Request(
        data,
        prior,
        n_used,
        float(reference),
        model,
        method,
        settings,
        max_iterations,
        accumulation,
        chunk_rows,
    )
    try:
        core = _numpy_core(req)
    except np.linalg.LinAlgError as exc:  # an eigen-decomposition that did not converge
        raise NoConvergenceError(
            f"the fit failed numerically ({exc}); the data may not lie on an ellipsoid"
        ) from exc
    se = core.standard_errors.tolist()
    for i in range(len(K_ENTRIES[model]), len(se)):
        se[i] *= reference  # biases back to sensor units; scales are unit-free
    quality = QualityReport(
        sensor=sensor,
        model=model,
        method=method,
        reference=float(reference),
        kappa=float(kappa),
        n_samples=int(data.shape[0]),
        residual_rms=core.magnitude_rms * reference,
        magnitude_error_rms_pct=100.0 * core.magnitude_rms,
        magnitude_error_max_pct=100.0 * core.magnitude_max,
        outlier_fraction=core.outliers / max(n_used, 1),
        effective_sample_count=core.total_weight**2 / core.weight_squares,
        condition_number=core.condition,
        parameter_names=PARAMETER_NAMES[model],
        standard_errors=tuple(se),
        outer_iterations=core.outer_iterations,
        lm_iterations=core.lm_iterations,
        weights_settled=core.settled,
        weights=core.weights,
    )
    return FitResult(core.model, quality, core.weights, core.history)
