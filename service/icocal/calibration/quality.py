"""The quality report attached to every fit."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import lapack

from icocal.calibration import small_linalg
from icocal.calibration.models import FloatArray
from icocal.calibration.normal_equations import NormalEquations

BoolArray = NDArray[np.bool_]

# A sample counts as an outlier when its outer-loop weight is below this (issue 2).
OUTLIER_WEIGHT = 0.5


@dataclass(frozen=True)
class QualityReport:
    """How well the model explains the data. Units: the sensor's (m/s^2 or uT)."""

    sensor: str
    model: str
    method: str
    reference: float
    kappa: float
    n_samples: int
    residual_rms: float  # weighted RMS of |calibrated| - reference
    magnitude_error_rms_pct: float  # weighted RMS of |calibrated| / reference - 1, in %
    magnitude_error_max_pct: float  # largest |...| among inliers (weight >= 0.5), in %
    outlier_fraction: float  # share of samples with weight < 0.5
    effective_sample_count: float  # Kish: (sum w)^2 / sum w^2
    condition_number: float  # of J^T W J after scaling it to unit diagonal
    parameter_names: tuple[str, ...]
    standard_errors: tuple[float, ...]  # sqrt(diag((J^T W J)^-1) * residual variance)
    outer_iterations: int
    lm_iterations: int
    weights_settled: bool
    weights: FloatArray = field(repr=False)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary; no per-sample arrays, non-finite numbers become None."""

        def clean(value: float) -> float | None:
            return float(value) if math.isfinite(value) else None

        return {
            "sensor": self.sensor,
            "model": self.model,
            "method": self.method,
            "reference": self.reference,
            "kappa": self.kappa,
            "n_samples": self.n_samples,
            "residual_rms": clean(self.residual_rms),
            "magnitude_error_rms_pct": clean(self.magnitude_error_rms_pct),
            "magnitude_error_max_pct": clean(self.magnitude_error_max_pct),
            "outlier_fraction": self.outlier_fraction,
            "effective_sample_count": clean(self.effective_sample_count),
            "condition_number": clean(self.condition_number),
            "standard_errors": {
                name: clean(se)
                for name, se in zip(self.parameter_names, self.standard_errors, strict=True)
            },
            "outer_iterations": self.outer_iterations,
            "lm_iterations": self.lm_iterations,
            "weights_settled": self.weights_settled,
        }


@lru_cache(maxsize=4)
def _shift(p: int, limit: float) -> FloatArray:
    """tau I with tau = p (1 + 1e-6) / limit (read-only; see condition_within)."""
    shift = np.eye(p) * (p * (1.0 + 1e-6) / limit)
    shift.setflags(write=False)
    return shift


_MIN = np.minimum.reduce


def condition_within(gamma: FloatArray, limit: float) -> bool:
    """True only if equilibrated_condition(gamma) <= limit, decided without eigenvalues;
    False means "not shown": the caller then computes the condition number.

    S = Gamma scaled to unit diagonal has l_max <= trace S = p. If S - tau I has a
    Cholesky factor, l_min > tau - e with e the factorisation's backward error (about
    p^2 1e-16 for entries of order 1), so l_max / l_min < p / (tau - e) < limit for
    tau = p (1 + 1e-6) / limit: the eigenvalue route, whose own rounding is below
    1e-12 of the condition number there, decides the same. One LAPACK call instead of
    an eigen-decomposition (dpotrf reports a non-positive or NaN pivot as info > 0).
    With Gamma = D S D, D = diag(Gamma)^1/2, S - tau I = D^-1 (Gamma - tau D^2) D^-1,
    so the factor is taken of Gamma - tau diag(Gamma) without scaling: Cholesky's
    backward error is bounded entrywise by about p 1e-16 (Gamma_ii Gamma_jj)^1/2, which
    is e in S's units again, so the proof holds as stated (and where it fails, the
    caller's eigenvalues decide, as before)."""
    diagonal = gamma.diagonal()
    if not float(_MIN(diagonal)) > 0.0:  # (NaN fails too)
        return False
    shifted = gamma - _shift(gamma.shape[0], limit) * diagonal
    factor, info = lapack.dpotrf(shifted, lower=1, clean=0, overwrite_a=1)
    # (a NaN off the diagonal reaches a later pivot, which the factor's diagonal shows)
    return info == 0 and math.isfinite(float(np.add.reduce(factor.diagonal())))


def equilibrated_condition(gamma: FloatArray) -> float:
    """Condition number of Gamma scaled to unit diagonal (unit-free, unlike the raw one)."""
    # (methods and ufuncs rather than np.diag / np.clip / np.any: their Python
    # wrappers cost more than the 6 x 6 arithmetic; NaN propagates the same way)
    d = np.sqrt(np.maximum(gamma.diagonal(), 0.0))
    if (d == 0.0).any():
        return math.inf
    scaled = gamma / (d[:, None] * d)  # (np.outer's products, without its call overhead)
    values = small_linalg.eigvalsh(scaled)
    if values[0] <= 0.0:
        return math.inf
    return float(values[-1] / values[0])


# The last spectrum computed (equilibrated_spectrum), keyed on its Gamma array (held here,
# so its id cannot be reused): the robust method's t-test and the report both need the one
# at LM's solution, which for clean data is the final fit. (One tuple, replaced whole.)
_last_spectrum: tuple[FloatArray, Spectrum | None] | None = None


class Spectrum(NamedTuple):
    """Gamma = diag(d) S diag(d), S = V diag(values) V^T (unit diagonal, values ascending)."""

    d: FloatArray
    values: FloatArray
    vectors: FloatArray

    def inverse_factor(self) -> FloatArray:
        """C with C C^T = Gamma^-1: C = diag(1 / d) V diag(values^-1/2)."""
        factor: FloatArray = self.vectors / (self.d[:, None] * np.sqrt(self.values))
        return factor


def equilibrated_spectrum(gamma: FloatArray) -> Spectrum | None:
    """The eigen-decomposition of Gamma scaled to unit diagonal, or None when Gamma is
    singular (a zero diagonal entry or an eigenvalue <= 0). Gamma is never written to
    after it is built (NormalEquations), so the last one is kept (see _last_spectrum)."""
    global _last_spectrum  # noqa: PLW0603  (a one-entry cache, see above)
    last = _last_spectrum
    if last is not None and last[0] is gamma:
        return last[1]
    d = np.sqrt(np.maximum(gamma.diagonal(), 0.0))
    spectrum: Spectrum | None = None
    if not np.logical_or.reduce(d == 0.0):
        values, vectors = small_linalg.eigh(gamma / (d[:, None] * d))
        if values[0] > 0.0:
            spectrum = Spectrum(d, values, vectors)
    _last_spectrum = (gamma, spectrum)
    return spectrum


def condition_and_standard_errors(
    normal: NormalEquations, total_weight: float
) -> tuple[float, FloatArray]:
    """equilibrated_condition and standard_errors from one eigendecomposition.

    With Gamma = D S D (S unit-diagonal, S = V diag(l) V^T), Gamma^-1 has the
    diagonal sum_j V_ij^2 / l_j / d_i^2: no separate inverse."""
    gamma = normal.gamma
    p = gamma.shape[0]
    spectrum = equilibrated_spectrum(gamma)
    if spectrum is None:
        return math.inf, np.full(p, math.nan)
    d, values, vectors = spectrum
    condition = float(values[-1] / values[0])
    dof = total_weight - p
    if dof <= 0.0:
        return condition, np.full(p, math.nan)
    inverse_diagonal = ((vectors * vectors) @ (1.0 / values)) / (d * d)
    se: FloatArray = np.sqrt(np.maximum(inverse_diagonal * (normal.cost / dof), 0.0))
    return condition, se


def magnitude_errors_from_residuals(
    eps: FloatArray, reference: float, weights: FloatArray, inlier: BoolArray
) -> tuple[float, float, float]:
    """magnitude_errors from the fit's normalised residuals eps = 1 - |K (x + b)|^2.

    |calibrated| / reference = sqrt(1 - eps), so the relative error is
    sqrt(1 - eps) - 1 = -eps / (1 + sqrt(1 - eps)) (the form without
    cancellation): no second pass calibrating every raw sample.
    """
    # One (N,) buffer for every step: the memory target (peak under 3x the input).
    rel = np.subtract(1.0, eps)
    np.maximum(rel, 0.0, out=rel)  # (np.clip's wrapper cost 3x the ufunc at N = 20)
    np.sqrt(rel, out=rel)
    rel += 1.0
    np.divide(eps, rel, out=rel)  # sign dropped: only squares and |.| are used
    total = float(np.add.reduce(weights))
    if np.logical_and.reduce(
        inlier
    ):  # (every sample an inlier, the common case: plain max and min)
        max_rel = max(float(np.maximum.reduce(rel)), -float(np.minimum.reduce(rel)))
    elif inlier.any():  # max |rel| over the inliers, without a masked copy
        high = float(rel.max(where=inlier, initial=-math.inf))
        low = float(rel.min(where=inlier, initial=math.inf))
        max_rel = max(high, -low)
    else:
        max_rel = 0.0
    np.multiply(rel, rel, out=rel)
    rms_rel = math.sqrt(float(weights @ rel) / total) if total > 0 else math.nan
    return rms_rel * reference, 100.0 * rms_rel, 100.0 * max_rel
