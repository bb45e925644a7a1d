"""Per-face gravity before and after calibration: Peng et al. 2022, Tables IV-VII.

The paper reports, for each face of the icosahedron, the magnitude of gravity the
accelerometer measured and its absolute error in % of the reference, once with the
sensor's nominal scale (the raw face mean as the driver decodes it) and once with
the calibration applied. A face that a disturbance spoiled shows here as one large
"after" error among small ones, which a single RMS figure hides.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from icocal.calibration.errors import InvalidArgumentError
from icocal.calibration.models import FloatArray, SensorModel


@dataclass(frozen=True)
class FaceGravity:
    """One face's row: measured |g| (sensor units) and abs(|g| / reference - 1) in %."""

    face: int
    before: float
    before_error_pct: float
    after: float
    after_error_pct: float


def face_gravity_table(
    faces: FloatArray, raw_means: FloatArray, model: SensorModel, reference: float
) -> tuple[FaceGravity, ...]:
    """The rows for face numbers ``faces`` and their raw means (F, 3), in the given order."""
    means = np.asarray(raw_means, dtype=np.float64)
    numbers = np.asarray(faces)
    if means.ndim != 2 or means.shape[1] != 3 or numbers.shape != (means.shape[0],):
        raise InvalidArgumentError(
            f"need one face number per (3,) mean, got {numbers.shape} and {means.shape}"
        )
    before = np.linalg.norm(means, axis=1)
    after = np.linalg.norm(model.apply(means), axis=1)
    return tuple(
        FaceGravity(
            int(face),
            float(b),
            100.0 * abs(float(b) / reference - 1.0),
            float(a),
            100.0 * abs(float(a) / reference - 1.0),
        )
        for face, b, a in zip(numbers.tolist(), before, after, strict=True)
    )
