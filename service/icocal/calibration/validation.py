"""Held-out validation: how a calibration does on orientations its fit did not see.

An in-sample residual flatters a fit: the parameters were chosen to make exactly
those residuals small, the more so the fewer samples per parameter (20 face means
for 9 parameters). Refitting without some samples and scoring the fit on them
measures what an operator gets at a new orientation: the calibration's own error
plus the reading's noise, which is what the calibrated sensor will show there.

- At most ``LEAVE_ONE_OUT_LIMIT`` samples (face means): leave one out, one refit per
  scored sample (20 small refits for 20 faces).
- More samples (magnetometer sets): ``K_FOLDS``-fold, the folds a seeded
  permutation (the same samples give the same figure on every run).

Each scored sample's error is ``|K (x + b)| / reference - 1`` under the refit that
did not see it. Samples the full fit rejected (outer weight below OUTLIER_WEIGHT)
are never scored, since a disturbed reading's error says nothing about the
calibration; they stay in the refits' training sets (all but their own fold's),
where the same method deals with them again. A refit that fails (too few samples
left, no convergence) is counted and skipped; the figure comes from the others.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from icocal.calibration.errors import CalibrationError, InvalidArgumentError
from icocal.calibration.fit import FitResult, fit
from icocal.calibration.models import FloatArray, SensorModel
from icocal.calibration.quality import OUTLIER_WEIGHT
from icocal.vocabulary import FieldSensor, Method, ModelKind

# Up to this many samples every scored one gets its own refit; the 20 face means
# of a session are the case this serves (design choice: 64 refits of at most 64
# samples cost about 0.1 s, a k-fold split of so few leaves folds too small).
LEAVE_ONE_OUT_LIMIT = 64
# Folds above that (design choice: the common 5, each refit sees 80 % of the set).
K_FOLDS = 5
FOLD_SEED = 0


@dataclass(frozen=True)
class HeldOutError:
    """The held-out figures of one fit, in % of the reference magnitude."""

    rms_pct: float  # RMS of the scored samples' held-out errors
    max_pct: float  # largest |held-out error|
    scheme: str  # "leave-one-out" or "5-fold"
    refits: int  # refits that succeeded
    failed_refits: int
    scored: int  # samples scored


def calibrated_magnitude_errors(
    model: SensorModel, raw: FloatArray, reference: float
) -> FloatArray:
    """|K (raw + b)| / reference - 1 per sample (a fraction)."""
    rel: FloatArray = np.linalg.norm(model.apply(raw), axis=1) / reference - 1.0
    return rel


def held_out_error(
    raw: ArrayLike,
    full: FitResult,
    *,
    sensor: FieldSensor,
    reference: float,
    model: ModelKind,
    method: Method = "robust",
    kappa: float = 2.0,
    sample_weights: ArrayLike | None = None,
    folds: int = K_FOLDS,
) -> HeldOutError | None:
    """Held-out error of the fit ``full`` of ``raw`` (the same arguments it was made with).

    None when no refit succeeded or no sample could be scored."""
    data = np.asarray(raw, dtype=np.float64)
    n = data.shape[0]
    if full.weights.shape[0] != n:
        raise InvalidArgumentError(
            f"the full fit has {full.weights.shape[0]} weights for {n} samples"
        )
    if folds < 2:
        raise InvalidArgumentError(f"folds must be at least 2, got {folds}")
    prior = None if sample_weights is None else np.asarray(sample_weights, dtype=np.float64)
    scorable = full.weights >= OUTLIER_WEIGHT
    if prior is not None:
        scorable &= prior > 0.0
    if n <= LEAVE_ONE_OUT_LIMIT:
        groups = [np.array([i]) for i in np.flatnonzero(scorable)]
        scheme = "leave-one-out"
    else:
        order = np.random.default_rng(FOLD_SEED).permutation(n)
        groups = [np.sort(part) for part in np.array_split(order, folds)]
        scheme = f"{folds}-fold"
    errors: list[FloatArray] = []
    failed = 0
    for held in groups:
        keep = np.ones(n, dtype=bool)
        keep[held] = False
        try:
            refit = fit(
                data[keep],
                sensor=sensor,
                reference=reference,
                model=model,
                method=method,
                kappa=kappa,
                sample_weights=None if prior is None else prior[keep],
            )
        except CalibrationError:
            failed += 1
            continue
        scored = held[scorable[held]]
        if scored.size:
            errors.append(calibrated_magnitude_errors(refit.model, data[scored], reference))
    if not errors:
        return None
    rel = np.concatenate(errors)
    return HeldOutError(
        rms_pct=100.0 * math.sqrt(float(rel @ rel) / rel.size),
        max_pct=100.0 * float(np.max(np.abs(rel))),
        scheme=scheme,
        refits=len(groups) - failed,
        failed_refits=failed,
        scored=int(rel.size),
    )
