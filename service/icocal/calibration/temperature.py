"""The accelerometer bias's temperature coefficient, from the face means of one session.

Model: calibrated = K (raw + b0 + c (T - T0)), i.e. the paper's model (Peng et al.
2022, eq. 4-5) with a bias that moves linearly with the die temperature T. T0 is the
count-weighted mean temperature of the faces, so b0 is the bias where the session
spent its time, and c is d b / d T per axis (sensor units per degC).

How it is fitted, and why this way: alternately, (1) the one `fit` of the package
fits K and b0 on the face means moved to T0 (raw + c (T - T0)), and (2) c takes the
c-part of one Gauss-Newton step of the joint problem |K (raw + b + c dT)| = reference
in all of (K, b, c), made at the fit of (1). Because that step is joint, it accounts
for what K and b0 would absorb of a change of c, so the alternation converges to the
joint minimum in a few rounds (a naive second stage on the fixed fit's residual
would not: the paper fit has already soaked part of the drift into K and b). The
same Jacobian gives c's covariance with K and b free, from the residual scatter
(dof = faces - parameters), which is the standard error reported. No second
minimiser is written: K and b always come from `fit`.

Observability: the span of the faces' temperatures and the standard errors decide
(constants below); otherwise the coefficient is "not observable", with the reason,
and the plain fit on the raw face means stands.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from icocal.calibration.errors import CalibrationError
from icocal.calibration.fit import FitResult, fit
from icocal.calibration.models import K_ENTRIES, FloatArray, SensorModel
from icocal.units import STANDARD_GRAVITY
from icocal.vocabulary import Method, ModelKind

# MPU-9255 product specification rev 1.0, 3.2: accelerometer zero-g level change
# vs. temperature +-1.5 mg/degC. The two limits below are set against it.
DATASHEET_BIAS_DRIFT_MS2_PER_C = 1.5e-3 * STANDARD_GRAVITY
# A span under half a degree moves a datasheet-sized bias by under 0.75 mg (7e-3 m/s^2),
# about ten standard errors of a 3 s face mean at the chip's noise (DS 3.2): less than
# that and the coefficient is a guess whatever its formal error.
MIN_SPAN_C = 0.5
# A coefficient known to worse than a third of the datasheet's figure cannot tell a
# typical part from a flat one: it is reported as not observable.
MAX_STANDARD_ERROR_MS2_PER_C = DATASHEET_BIAS_DRIFT_MS2_PER_C / 3.0
# Residual degrees of freedom the covariance needs to mean anything (faces - parameters).
MIN_DOF = 3
# Alternation rounds; it stops earlier once c moves by less than STEP_TOL of its
# standard error (three or four rounds on simulated warm-ups).
MAX_ROUNDS = 10
STEP_TOL = 1e-3


@dataclass(frozen=True)
class BiasTemperature:
    """What a session says about the bias's temperature dependence.

    min_c/max_c/reference_c: the faces' temperature range and T0 (always known).
    coefficient and standard_error (3,) in sensor units per degC when observable,
    None with `reason` naming why not otherwise.
    """

    min_c: float
    max_c: float
    reference_c: float
    coefficient: FloatArray | None
    standard_error: FloatArray | None
    reason: str | None
    rounds: int = 0

    @property
    def observable(self) -> bool:
        return self.coefficient is not None


@dataclass(frozen=True)
class TemperatureFit:
    """The fit to report: on the face means moved to T0 when c is known, else on the raw."""

    result: FitResult
    samples: FloatArray  # the face means `result` was fitted on
    temperature: BiasTemperature


def joint_jacobian(
    samples: FloatArray, dt: FloatArray, model: SensorModel, c: FloatArray, reference: float
) -> tuple[FloatArray, FloatArray]:
    """Residuals |K (x + b + c dT)| - reference and their Jacobian in (K entries, b, c)."""
    v = samples + model.b + np.outer(dt, c)
    y = v @ model.K.T
    norm = np.linalg.norm(y, axis=1)
    u = y / norm[:, None]
    k_cols = [
        u[:, i] * v[:, i] if i == j else u[:, i] * v[:, j] + u[:, j] * v[:, i]
        for i, j in K_ENTRIES[model.kind]
    ]
    uk = u @ model.K  # d|y| / d v
    jac = np.column_stack([*k_cols, uk, uk * dt[:, None]])
    return norm - reference, jac


def _step_and_covariance(
    samples: FloatArray,
    dt: FloatArray,
    model: SensorModel,
    reference: float,
    weights: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """The c-part of the joint Gauss-Newton step from c = 0 on samples already moved
    to T0 by the current c, and c's covariance (3, 3)."""
    r, jac = joint_jacobian(samples, dt, model, np.zeros(3), reference)
    sw = np.sqrt(weights)
    a, rhs = jac * sw[:, None], -r * sw
    step, *_ = np.linalg.lstsq(a, rhs, rcond=None)
    # Weighted least squares: the unit-weight variance from the residuals, dof = F - p
    # over the faces that count (a face the robust fit rejected has weight 0).
    dof = max(int(np.count_nonzero(weights > 0)) - jac.shape[1], 1)
    sigma2 = float(np.sum(weights * r * r)) / dof
    cov: FloatArray = sigma2 * np.linalg.pinv(a.T @ a)
    c_step: FloatArray = np.asarray(step[-3:], dtype=np.float64)
    return c_step, cov[-3:, -3:]


def _not_observable(
    result: FitResult, samples: FloatArray, span: tuple[float, float, float], reason: str
) -> TemperatureFit:
    lo, hi, ref = span
    return TemperatureFit(result, samples, BiasTemperature(lo, hi, ref, None, None, reason))


def fit_bias_temperature(
    samples: FloatArray,
    temps: FloatArray,
    *,
    reference: float,
    model: ModelKind,
    method: Method,
    kappa: float,
    sample_weights: FloatArray,
) -> TemperatureFit:
    """Fit K, b0 and c on face means (F, 3) taken at temperatures temps (F,) in degC.

    Raises what `fit` raises for the plain fit; a session whose temperatures cannot
    show c gets the plain fit and a reason instead.
    """
    samples = np.asarray(samples, dtype=np.float64)
    temps = np.asarray(temps, dtype=np.float64).reshape(-1)
    weights = np.asarray(sample_weights, dtype=np.float64)
    if temps.shape[0] != samples.shape[0]:
        raise ValueError(f"{temps.shape[0]} face temperatures for {samples.shape[0]} face means")
    if not np.all(np.isfinite(temps)):
        raise ValueError("face temperatures must be finite")

    def refit(x: FloatArray) -> FitResult:
        return fit(
            x,
            sensor="accel",
            reference=reference,
            model=model,
            method=method,
            kappa=kappa,
            sample_weights=weights,
        )

    plain = refit(samples)
    t0 = float(np.sum(weights * temps) / np.sum(weights))
    span = (float(temps.min()), float(temps.max()), t0)
    width = span[1] - span[0]
    if width < MIN_SPAN_C:
        reason = f"temperature span {width:.2f} degC is below the {MIN_SPAN_C} degC needed"
        return _not_observable(plain, samples, span, reason)
    n_params = len(K_ENTRIES[model]) + 6
    if samples.shape[0] - n_params < MIN_DOF:
        reason = f"{samples.shape[0]} faces leave fewer than {MIN_DOF} degrees of freedom"
        return _not_observable(plain, samples, span, reason)

    dt = temps - t0
    c = np.zeros(3)
    result, moved = plain, samples
    cov = np.full((3, 3), np.inf)
    rounds = 0
    try:
        for rounds in range(1, MAX_ROUNDS + 1):  # noqa: B007 (rounds is reported)
            step, cov = _step_and_covariance(
                moved, dt, result.model, reference, weights * result.weights
            )
            c = c + step
            moved = samples + np.outer(dt, c)
            result = refit(moved)
            se = np.sqrt(np.maximum(np.diag(cov), 0.0))
            if np.all(np.abs(step) <= STEP_TOL * np.maximum(se, 1e-12)):
                break
    except CalibrationError as exc:
        # The plain fit stands; a coefficient that breaks the fit is no coefficient.
        reason = f"the fit with a temperature coefficient failed: {exc}"
        return _not_observable(plain, samples, span, reason)
    counted = int(np.count_nonzero(weights * result.weights > 0))
    if counted - n_params < MIN_DOF:
        reason = f"{counted} faces kept by the fit leave fewer than {MIN_DOF} degrees of freedom"
        return _not_observable(plain, samples, span, reason)
    # The covariance at the final fit (the last step was below tolerance, or not).
    _, cov = _step_and_covariance(moved, dt, result.model, reference, weights * result.weights)
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    worst = float(se.max())
    if not np.isfinite(worst) or worst > MAX_STANDARD_ERROR_MS2_PER_C:
        reason = (
            f"standard error {worst:.2e} m/s^2/degC exceeds {MAX_STANDARD_ERROR_MS2_PER_C:.2e}"
            f" (a third of the datasheet's drift) over {width:.2f} degC"
        )
        return _not_observable(plain, samples, span, reason)
    found = BiasTemperature(span[0], span[1], t0, c, se, None, rounds)
    return TemperatureFit(result, moved, found)


def calibrate_at(
    model: SensorModel, found: BiasTemperature, raw: FloatArray, temps: FloatArray
) -> FloatArray:
    """Calibrated readings of raw (N, 3) taken at temps (N,): K (raw + b + c (T - T0)).

    Without a coefficient (not observable) this is the plain model, whatever T is.
    """
    x = np.asarray(raw, dtype=np.float64)
    if found.coefficient is not None:
        dt = np.asarray(temps, dtype=np.float64).reshape(-1) - found.reference_c
        x = x + np.outer(dt, found.coefficient)
    return model.apply(x)
