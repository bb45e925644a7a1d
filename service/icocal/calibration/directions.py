"""Magnetometer residuals against direction: where on the sphere a calibration is off.

The samples are grouped into the icosahedron's 20 direction cells by the direction
the calibration maps them to (the nearest face normal), and each cell reports the
mean and RMS of ``|calibrated| / reference - 1`` over its inliers. A soft-iron
distortion the model cannot follow, or a region of poses near a disturbance, shows
as a few cells off together, which one RMS over all samples hides. The same cells
are the held-out folds of icocal.calibration.validation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icocal.calibration.models import FloatArray, SensorModel
from icocal.geometry import Icosahedron

_CELL_NORMALS = Icosahedron().normals  # (20, 3), cell k is face k + 1's normal


def direction_cells(calibrated: FloatArray) -> NDArray[np.intp]:
    """The cell (0-based) of each calibrated vector: its nearest icosahedron face normal."""
    cells: NDArray[np.intp] = np.argmax(calibrated @ _CELL_NORMALS.T, axis=1)
    return cells


@dataclass(frozen=True)
class DirectionResidual:
    """One cell: its number (1..20), centre direction, samples, mean and RMS error in %."""

    cell: int
    direction: tuple[float, float, float]
    samples: int
    mean_error_pct: float
    rms_error_pct: float


def direction_residuals(
    raw: FloatArray, model: SensorModel, reference: float, inlier: NDArray[np.bool_]
) -> tuple[DirectionResidual, ...]:
    """Per cell with at least one inlier, in cell order."""
    calibrated = model.apply(np.asarray(raw, dtype=np.float64)[inlier])
    rel = np.linalg.norm(calibrated, axis=1) / reference - 1.0
    cells = direction_cells(calibrated)
    counts = np.bincount(cells, minlength=len(_CELL_NORMALS))
    sums = np.bincount(cells, weights=rel, minlength=len(_CELL_NORMALS))
    squares = np.bincount(cells, weights=rel * rel, minlength=len(_CELL_NORMALS))
    return tuple(
        DirectionResidual(
            cell=k + 1,
            direction=(float(n[0]), float(n[1]), float(n[2])),
            samples=int(counts[k]),
            mean_error_pct=100.0 * float(sums[k] / counts[k]),
            rms_error_pct=100.0 * float(np.sqrt(squares[k] / counts[k])),
        )
        for k, n in enumerate(_CELL_NORMALS)
        if counts[k]
    )
