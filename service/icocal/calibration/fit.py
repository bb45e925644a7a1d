"""``fit``: LM, the paper's IWLMA and the robust default, with validation and a quality report.

The fit runs on normalised data x = (raw - c) / reference (c: per-axis median),
where the reference magnitude is 1 and every moment is O(1); the minimiser is
the same as in physical units because the cost only changes by a constant
factor. Back in physical units: K is unchanged and b = reference * b_n - c.
"""

from __future__ import annotations

import math
from collections.abc import Callable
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
from icocal.calibration.lm import LmOutcome, levenberg_marquardt
from icocal.calibration.models import (
    MODEL_KINDS,
    PARAMETER_NAMES,
    FloatArray,
    ModelKind,
    SensorModel,
    parameter_count,
    positive_root,
)
from icocal.calibration.normal_equations import (
    CHUNK_ROWS,
    MomentSums,
    NormalEquations,
    direct_normal_equations,
    jacobian_rows,
    squared_norm_residuals,
)
from icocal.calibration.quality import (
    OUTLIER_WEIGHT,
    QualityReport,
    equilibrated_condition,
    magnitude_errors,
    standard_errors,
)
from icocal.calibration.subsets import SMALL_SAMPLE_LIMIT, least_median_start
from icocal.calibration.weighting import paper_weights, robust_weights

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
    bad = ~np.isfinite(data).all(axis=1)
    if bad.any():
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


def _studentized(
    x: FloatArray, eps: FloatArray, outcome: LmOutcome, weights: FloatArray, model: ModelKind
) -> FloatArray:
    """eps_k / sqrt(1 - h_kk), h the leverage of sample k in the weighted fit.

    With 20 samples and 9 parameters the fit pulls high-leverage samples towards
    itself, so their raw residuals understate the noise and the MAD of all
    residuals is too small; dividing by sqrt(1 - h) puts all residuals on one
    scale. (With thousands of samples h ~ P / N and this changes nothing.)
    """
    _, J = jacobian_rows(x, outcome.theta, model)
    try:
        inv = np.linalg.inv(outcome.normal.gamma)
    except np.linalg.LinAlgError:
        return eps
    h = np.clip(np.einsum("ij,jk,ik->i", J, inv, J) * np.maximum(weights, 1e-12), 0.0, 0.95)
    result: FloatArray = eps / np.sqrt(1.0 - h)
    return result


def _check_not_planar(x: FloatArray) -> None:
    values = np.linalg.eigvalsh(np.cov(x.T))
    if not values[0] > PLANAR_COVARIANCE_RATIO * values[-1]:
        raise InsufficientPoseDiversityError(
            "samples lie close to one plane (covariance eigenvalue ratio "
            f"{max(values[0], 0.0) / values[-1]:.2g} < {PLANAR_COVARIANCE_RATIO:g}); "
            "add poses that tilt the sensor out of that plane"
        )


def _check_diversity(normal: NormalEquations, stage: str) -> float:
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
    (IWLMA, eq. 21-24, mean/std weights), ``robust`` (median/MAD, flat-topped
    kernel; see icocal.calibration.weighting). Outer iteration 1 is plain LM;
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

    centre = np.median(data[prior > 0], axis=0)
    x = (data - centre) / reference

    def solver(
        weights: FloatArray,
    ) -> tuple[Callable[[FloatArray], NormalEquations], Callable[[FloatArray], float]]:
        if accumulation == "moments":
            sums = MomentSums(x, weights, chunk_rows)
            return (
                lambda t: sums.normal_equations(t, model, 1.0),
                lambda t: sums.cost(t, model, 1.0),
            )
        return (
            lambda t: direct_normal_equations(x, weights, t, model, 1.0, chunk_rows=chunk_rows),
            lambda t: (
                direct_normal_equations(x, weights, t, model, 1.0, chunk_rows=chunk_rows).cost
            ),
        )

    def to_physical(theta: FloatArray) -> SensorModel:
        fitted = SensorModel.from_theta(theta, model)
        return SensorModel(positive_root(fitted.K), reference * fitted.b - centre, model)

    used = prior > 0
    all_used = bool(used.all())
    _check_not_planar(x if all_used else x[used])
    start_sums = MomentSums(x, prior, chunk_rows)
    evaluate: Callable[[FloatArray], NormalEquations]
    cost: Callable[[FloatArray], float]
    if accumulation == "moments":  # reuse the sums the starting point needs anyway

        def evaluate(t: FloatArray) -> NormalEquations:
            return start_sums.normal_equations(t, model, 1.0)

        def cost(t: FloatArray) -> float:
            return start_sums.cost(t, model, 1.0)
    else:
        evaluate, cost = solver(prior)
    start = algebraic_start(start_sums.G, model)
    if start is None:
        start = sphere_start(x if all_used else x[used], prior[used], model)
    outer_w = np.where(used, 1.0, 0.0)
    _check_diversity(evaluate(start), "at the starting point")

    def run_lm(
        theta0: FloatArray,
        ev: Callable[[FloatArray], NormalEquations],
        co: Callable[[FloatArray], float],
    ) -> LmOutcome:
        return levenberg_marquardt(theta0, ev, co, max_iterations=max_iterations)

    outcome = run_lm(start, evaluate, cost)
    lm_iterations = outcome.iterations
    small = int(used.sum()) <= SMALL_SAMPLE_LIMIT
    if method == "robust" and small:
        lms = least_median_start(x, used, model, outcome.theta)
        if lms is not outcome.theta:
            # Re-weight from the least-median fit, then carry on with the outer loop.
            eps0 = squared_norm_residuals(x, lms, model, 1.0, chunk_rows)
            outer_w = np.zeros_like(outer_w)
            outer_w[used] = robust_weights(eps0[used], kappa)
            evaluate, cost = solver(prior * outer_w)
            outcome = run_lm(lms, evaluate, cost)
            lm_iterations += outcome.iterations
    history: list[OuterIteration] = []
    rule = paper_weights if method == "paper" else robust_weights
    outer_iterations = 1
    settled = method == "lm"
    while True:
        eps = squared_norm_residuals(x, outcome.theta, model, 1.0, chunk_rows)
        if record_history:
            history.append(OuterIteration(to_physical(outcome.theta), eps * reference**2, outer_w))
        if method == "lm" or outer_iterations >= max_outer:
            break
        new_w = np.zeros_like(outer_w)
        if small and method == "robust":
            eps = _studentized(x, eps, outcome, prior * outer_w, model)
        new_w[used] = rule(eps[used], kappa)
        change = float(np.max(np.abs(new_w - outer_w)))
        if change <= weight_tol:
            settled = True
            break
        outer_w = new_w
        evaluate, cost = solver(prior * outer_w)
        outcome = run_lm(outcome.theta, evaluate, cost)
        lm_iterations += outcome.iterations
        outer_iterations += 1
    if not outcome.converged:
        _check_diversity(outcome.normal, "after the iteration limit")
        raise NoConvergenceError(
            f"Levenberg-Marquardt did not converge within {max_iterations} iterations "
            f"(outer iteration {outer_iterations}); the data may not lie on an ellipsoid"
        )
    final_w = prior * outer_w
    condition = _check_diversity(outcome.normal, "at the solution")
    fitted = to_physical(outcome.theta)
    se = standard_errors(outcome.normal, float(final_w.sum()))
    se[-3:] *= reference  # biases back to sensor units; scales are unit-free
    inlier = used & (outer_w >= OUTLIER_WEIGHT)
    residual_rms, rms_pct, max_pct = magnitude_errors(data, fitted, reference, final_w, inlier)
    total = float(final_w.sum())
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
