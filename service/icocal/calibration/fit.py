"""``fit``: LM, the paper's IWLMA and the robust default, with validation and a quality report.

The fit runs on normalised data x = (raw - c) / reference (c: per-axis median),
where the reference magnitude is 1 and every moment is O(1); the minimiser is
the same as in physical units because the cost only changes by a constant
factor. Back in physical units: K is unchanged and b = reference * b_n - c.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from icocal.calibration.errors import (
    InsufficientPoseDiversityError,
    InvalidArgumentError,
    NoConvergenceError,
    NonFiniteInputError,
    TooFewPointsError,
)
from icocal.calibration.initial import algebraic_start, sphere_start
from icocal.calibration.lm import levenberg_marquardt
from icocal.calibration.models import (
    MODEL_KINDS,
    PARAMETER_NAMES,
    FloatArray,
    ModelKind,
    SensorModel,
    parameter_count,
    positive_root,
)
from icocal.calibration.normal_equations import CHUNK_ROWS, MomentSums, NormalEquations
from icocal.calibration.outer import LoopSettings, Problem, paper_loop
from icocal.calibration.quality import (
    OUTLIER_WEIGHT,
    QualityReport,
    condition_and_standard_errors,
    equilibrated_condition,
    magnitude_errors_from_residuals,
)
from icocal.calibration.robust import first_fit_iterations, robust_loop
from icocal.calibration.weighting import column_medians

Method = Literal["robust", "paper", "lm"]
Sensor = Literal["accel", "mag"]
METHODS: tuple[Method, ...] = ("robust", "paper", "lm")
SENSORS: tuple[Sensor, ...] = ("accel", "mag")

# Above this equilibrated condition number of J^T W J some parameter combination is
# not determined by the data. Measured with icocal.calibration.synthetic: a full
# sphere gives 2.6, 20 face means 2.5, the worst 12-of-20 face subset (full
# model) 450, a dense hemisphere 300-380, a 75-degree cap 1.6e3 at the start and
# 5e7 after LM has wandered off; the limit separates those.
DIVERSITY_CONDITION_LIMIT = 1e3
# Smallest / largest eigenvalue of the sample covariance below which the samples
# lie in one plane (a plane with 2 uT noise on 32 uT gives 4e-4, a 45-degree cap
# 0.03, a full sphere through scales 0.5..2 at least 0.03).
PLANAR_COVARIANCE_RATIO = 1e-2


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
) -> tuple[FloatArray, FloatArray]:
    try:
        data = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidArgumentError(f"raw samples are not numeric: {exc}") from exc
    if data.ndim != 2 or data.shape[1] != 3:
        raise InvalidArgumentError(f"raw samples must have shape (N, 3), got {data.shape}")
    if not np.isfinite(data).all():  # (all() over every cell: axis=1 costs 10x more)
        bad = ~np.isfinite(data).all(axis=1)
        first = int(np.argmax(bad))
        raise NonFiniteInputError(
            f"{int(bad.sum())} sample(s) contain NaN or infinity (first at row {first})"
        )
    if sample_weights is None:
        prior = np.ones(data.shape[0])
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
    return data, prior


def _check_not_planar(G: FloatArray) -> None:
    """From the moment sums: G[1:4, 1:4] = sum w x x^T, G[0, 1:4] = sum w x, G[0, 0] = sum w."""
    mean = G[0, 1:4] / G[0, 0]
    values = np.linalg.eigvalsh(G[1:4, 1:4] / G[0, 0] - np.outer(mean, mean))
    if not values[0] > PLANAR_COVARIANCE_RATIO * values[-1]:
        raise InsufficientPoseDiversityError(
            "samples lie close to one plane (covariance eigenvalue ratio "
            f"{max(values[0], 0.0) / values[-1]:.2g} < {PLANAR_COVARIANCE_RATIO:g}); "
            "add poses that tilt the sensor out of that plane"
        )


def _check_diversity(normal: NormalEquations, stage: str, cond: float | None = None) -> float:
    if cond is None:
        cond = equilibrated_condition(normal.gamma)
    if not cond <= DIVERSITY_CONDITION_LIMIT:
        raise InsufficientPoseDiversityError(
            f"samples do not determine every parameter ({stage}: condition number of J^T W J "
            f"{cond:.3g} > {DIVERSITY_CONDITION_LIMIT:.0e}); they cover too few orientations, "
            "e.g. one plane or one small cap; add poses that point the sensor in other directions"
        )
    return cond


def fit(
    raw: ArrayLike,
    *,
    sensor: Sensor,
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

    raw: (N, 3) samples in physical units. method: ``lm`` (plain LM), ``paper``
    (IWLMA, eq. 21-24, mean/std weights), ``robust`` (keeps LM's fit unless its
    residuals show outliers, then a robust start and median/MAD weights with a
    flat-topped kernel; see icocal.calibration.robust). Outer iteration 1 is plain LM;
    each further one re-weights from the previous fit's residuals, until no
    weight moves by more than ``weight_tol`` or ``max_outer`` fits were made.
    sample_weights: optional prior weights (e.g. samples per face mean), multiplied
    into the outer weights. ``accumulation="direct"`` uses the paper's per-row
    Gamma/Phi recursion instead of the (equivalent, faster) moment sums.
    """
    if sensor not in SENSORS:
        raise InvalidArgumentError(f"sensor must be one of {SENSORS}, got {sensor!r}")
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
    data, prior = _validated_input(raw, sample_weights, n_params)

    used = prior > 0
    all_used = bool(used.all())
    chosen = data if all_used else data[used]
    centre = column_medians(chosen)
    x = data - centre
    x /= reference

    def to_physical(theta: FloatArray) -> SensorModel:
        fitted = SensorModel.from_theta(theta, model)
        return SensorModel(positive_root(fitted.K), reference * fitted.b - centre, model)

    problem = Problem(x, prior, used, model, accumulation, chunk_rows, max_iterations)
    start_sums = MomentSums(x, prior, chunk_rows)
    _check_not_planar(start_sums.G)
    start = algebraic_start(start_sums.G, model)
    if start is None:
        start = sphere_start(x if all_used else x[used], prior[used], model)
    first_cost = problem.cost_for(prior, start_sums)
    normal0 = first_cost.evaluate(start)
    _check_diversity(normal0, "at the starting point")
    first_limit = max_iterations
    if method == "robust":
        first_limit = min(first_fit_iterations(int(used.sum())), max_iterations)
    first = levenberg_marquardt(
        start, first_cost.evaluate, first_cost.cost, max_iterations=first_limit, initial=normal0
    )
    if method == "lm":
        eps = problem.residuals(first.theta) if record_history else None
        ones = used.astype(np.float64)
        history_raw = [(first.theta, eps, ones)] if eps is not None else []
        outcome, outer_w, final_eps = first, ones, eps
        outer_iterations, lm_iterations, settled = 1, first.iterations, method == "lm"
    else:
        loop = robust_loop if method == "robust" else paper_loop
        settings = LoopSettings(kappa, max_outer, weight_tol, record_history)
        result = loop(problem, first, first_cost, settings)
        outcome, outer_w = result.outcome, result.weights
        outer_iterations, lm_iterations = result.outer_iterations, result.lm_iterations
        settled, history_raw = result.settled, result.history
        final_eps = result.residuals
    history = [
        OuterIteration(to_physical(theta), eps * reference**2, w)
        for theta, eps, w in history_raw
        if eps is not None
    ]
    if not outcome.converged:
        _check_diversity(outcome.normal, "after the iteration limit")
        raise NoConvergenceError(
            f"Levenberg-Marquardt did not converge within {max_iterations} iterations "
            f"(outer iteration {outer_iterations}); the data may not lie on an ellipsoid"
        )
    final_w = prior * outer_w
    total = float(final_w.sum())
    condition, se = condition_and_standard_errors(outcome.normal, total)
    _check_diversity(outcome.normal, "at the solution", condition)
    fitted = to_physical(outcome.theta)
    se[-3:] *= reference  # biases back to sensor units; scales are unit-free
    inlier = used & (outer_w >= OUTLIER_WEIGHT)
    if final_eps is None:
        final_eps = problem.residuals(outcome.theta)
    residual_rms, rms_pct, max_pct = magnitude_errors_from_residuals(
        final_eps, reference, final_w, inlier
    )
    quality = QualityReport(
        sensor=sensor,
        model=model,
        method=method,
        reference=float(reference),
        kappa=float(kappa),
        n_samples=int(data.shape[0]),
        residual_rms=residual_rms,
        magnitude_error_rms_pct=rms_pct,
        magnitude_error_max_pct=max_pct,
        outlier_fraction=float(np.count_nonzero(used & (outer_w < OUTLIER_WEIGHT)))
        / max(int(used.sum()), 1),
        effective_sample_count=total * total / float(final_w @ final_w),
        condition_number=condition,
        parameter_names=PARAMETER_NAMES[model],
        standard_errors=tuple(float(v) for v in se),
        outer_iterations=outer_iterations,
        lm_iterations=lm_iterations,
        weights_settled=settled,
        weights=outer_w,
    )
    return FitResult(fitted, quality, outer_w, tuple(history))
