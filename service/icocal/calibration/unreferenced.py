"""A magnetometer fitted with no reference magnitude: fixing the scale it cannot know.

A fit of |K (raw + b)| = r finds K only up to the factor r: with a placeholder r,
any K times a constant fits the same samples. Heading needs directions only, so the
constant is chosen to keep the sensor's own factory scale on average: K is rescaled
to unit determinant (volume-preserving), and the field magnitude the fitted
calibration then reports is the estimate that is recorded.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from icocal.calibration.errors import InvalidArgumentError

FloatArray = NDArray[np.float64]

# The placeholder magnitude the fit aims for before the rescale: mid-range of the
# Earth's main field at the surface (about 22-67 uT, WMM2025 technical report).
PLACEHOLDER_FIELD_UT = 50.0
SCALE_UNREFERENCED = "scale_unreferenced"  # verdict code: no absolute scale was known


def unreferenced_scale(k: FloatArray, placeholder_ut: float) -> tuple[FloatArray, float]:
    """K rescaled to unit determinant, and the field magnitude (uT) that implies."""
    det = float(np.linalg.det(k))
    if not (math.isfinite(det) and det > 0):
        raise InvalidArgumentError(f"a fitted K must have a positive determinant, got {det}")
    s = det ** (-1.0 / 3.0)
    out: FloatArray = np.asarray(k, dtype=np.float64) * s
    return out, placeholder_ut * s
