"""Held-out validation: how a calibration does on orientations its fit did not see.

An in-sample residual flatters a fit: the parameters were chosen to make exactly
those residuals small, the more so the fewer samples per parameter (20 face means
for 9 parameters). Refitting without some orientations and scoring the refit there
measures what an operator gets at a new orientation.

- At most ``LEAVE_ONE_OUT_LIMIT`` samples (face means): leave one out, one refit per
  scored sample (20 small refits for 20 faces); each face mean is scored.
- More samples (magnetometer sets): the samples are grouped into ``DIRECTION_CELLS``
  cells by the direction the full fit calibrates them to (the nearest of the
  icosahedron's 20 face normals), the cells dealt into ``K_FOLDS`` folds with a
  fixed seed, and each fold's cells refitted without and scored by their mean
  error less that mean's noise (s^2 / n from the cell's own scatter). Whole
  cells, because a magnetometer set is a dense sweep: a random split leaves each
  held-out sample's neighbours in the training set, which tests nothing new;
  noise-corrected cell means, because one sample's noise (1-2 % of the field)
  would otherwise be all the figure shows. So for the magnetometer the figure is
  the calibration's own error at new orientations; for face means, the error of
  a new face mean (whose noise is small: 10 s of samples).

A score is ``|K (x + b)| / reference - 1`` under the refit that did not see it (for
cells, its mean over the cell). Samples the full fit rejected (outer weight below
OUTLIER_WEIGHT) are never scored, since a disturbed reading says nothing about the
calibration; they stay in the other refits' training sets, where the same method
deals with them again. A refit that fails (too few samples left, no convergence) is
counted and skipped; the figure comes from the others.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icocal.calibration.directions import direction_cells
from icocal.calibration.errors import CalibrationError, InvalidArgumentError
from icocal.calibration.fit import FitResult, fit
from icocal.calibration.models import FloatArray, SensorModel
from icocal.calibration.quality import OUTLIER_WEIGHT
from icocal.vocabulary import FACE_COUNT, FieldSensor, Method, ModelKind

# Up to this many samples every scored one gets its own refit; the 20 face means
# of a session are the case this serves (design choice: 64 refits of at most 64
# samples cost about 0.1 s, a k-fold split of so few leaves folds too small).
LEAVE_ONE_OUT_LIMIT = 64
# Folds above that (design choice: the common 5, each refit sees 80 % of the set),
# made of whole direction cells (the icosahedron's 20 faces: 4 cells a fold).
K_FOLDS = 5
DIRECTION_CELLS = FACE_COUNT
FOLD_SEED = 0


@dataclass(frozen=True)
class HeldOutError:
    """The held-out figures of one fit, in % of the reference magnitude."""

    rms_pct: float  # RMS of the held-out scores (face means, or direction cells' means)
    max_pct: float  # largest |score|
    scheme: Literal["leave-one-out", "cell-fold"]
    refits: int  # refits that succeeded
    failed_refits: int
    scored: int  # scores: face means, or direction cells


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
    scheme: Literal["leave-one-out", "cell-fold"]
    if n <= LEAVE_ONE_OUT_LIMIT:
        groups = [np.array([i]) for i in np.flatnonzero(scorable)]
        cells = np.arange(n)  # (each sample its own cell)
        scheme = "leave-one-out"
    else:
        # The calibrated direction of each sample under the full fit picks its cell.
        cells = direction_cells(full.model.apply(data))
        order = np.random.default_rng(FOLD_SEED).permutation(DIRECTION_CELLS)
        groups = [np.flatnonzero(np.isin(cells, part)) for part in np.array_split(order, folds)]
        scheme = "cell-fold"
    errors: list[FloatArray] = []
    failed = 0
    for held in groups:
        if held.size == 0:
            continue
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
            rel = calibrated_magnitude_errors(refit.model, data[scored], reference)
            errors.append(_squared_cell_scores(rel, cells[scored]))
    if not errors:
        return None
    squares = np.concatenate(errors)
    return HeldOutError(
        rms_pct=100.0 * math.sqrt(max(float(squares.mean()), 0.0)),
        max_pct=100.0 * math.sqrt(max(float(squares.max()), 0.0)),
        scheme=scheme,
        refits=sum(1 for g in groups if g.size) - failed,
        failed_refits=failed,
        scored=int(squares.size),
    )


def _squared_cell_scores(rel: FloatArray, cells: NDArray[np.intp]) -> FloatArray:
    """Per cell, the squared mean error less its noise: mean^2 - s^2 / n.

    The mean of n noisy readings carries s^2 / n of noise variance on top of the
    calibration's own squared error; taking it off leaves an unbiased estimate of
    the latter (it may come out negative for a cell, which the RMS over cells
    averages out). A cell of one reading (a face mean) is scored as it is."""
    _, index, counts = np.unique(cells, return_inverse=True, return_counts=True)
    means = np.bincount(index, weights=rel) / counts
    squares = means * means
    deviations = rel - means[index]
    spread = np.bincount(index, weights=deviations * deviations)
    several = counts > 1
    squares[several] -= spread[several] / (counts[several] - 1) / counts[several]
    return squares
