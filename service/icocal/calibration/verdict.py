"""Accept or reject one fit against bounds suited to an MPU-9255 (accel + AK8963 mag).

Reasons are machine-readable codes; an accepted verdict has none.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from icocal.calibration.fit import FitResult
from icocal.calibration.validation import HeldOutError
from icocal.vocabulary import FieldSensor  # verdicts judge the fitted sensors


@dataclass(frozen=True)
class Bounds:
    scale_min: float  # smallest allowed diagonal of K
    scale_max: float  # largest allowed diagonal of K
    off_diagonal_max: float  # largest allowed |K_ij|, i != j
    bias_max: float  # largest allowed |b_i|, sensor units
    residual_rms_max_pct: float  # RMS |calibrated| error, % of the reference
    max_condition: float  # equilibrated condition number of J^T W J
    validation_rms_max_pct: float  # held-out RMS |calibrated| error, % of the reference


@dataclass(frozen=True)
class Thresholds:
    """Defaults for an MPU-9255 board (sources per field)."""

    # Accelerometer: scale 0.9-1.1 (MPU-9250 product spec rev 1.1 gives +-3 %
    # initial sensitivity tolerance; the margin covers the fixture and board
    # mounting). |b| <= 1.5 m/s^2: zero-g offset tolerance is +-80 mg (same spec)
    # plus soldering shift; ArduPilot's accel bound is 1 g, far looser.
    # RMS <= 0.5 %: about 5 mg on face means of a still fixture. Condition <= 500:
    # the worst 12-of-20 face subset measures 450 (full model), see fit.py.
    # Held-out RMS <= 1 %: twice the in-sample bound. Leaving a face out raises a
    # well-determined fit's error by about sqrt((n + p) / (n - p)) = 1.6 for 20
    # faces and 9 parameters; more says the fit does not carry to new orientations.
    accel: Bounds = Bounds(0.9, 1.1, 0.05, 1.5, 0.5, 500.0, 1.0)
    # Magnetometer: scale 0.5-2 (ArduPilot accepts diagonals in (0.2, 5); soft
    # iron on a bare board is milder). |b| <= 180 uT: ArduPilot COMPASS_OFFS_MAX
    # default 1800 mG. RMS <= 5 %: MotionCal's "fit error < 5 %" gate.
    # Condition <= 300: a dense hemisphere of samples measures 300-380.
    # Held-out RMS <= 3 %: the held-out figure is the calibration's own error at
    # orientations left out (noise taken off, icocal.calibration.validation), so a
    # few tenths of a % on a good fit; 3 % of |B| is a fit that does not carry to
    # the directions it did not see (design choice, 10x a typical figure).
    mag: Bounds = Bounds(0.5, 2.0, 0.3, 180.0, 5.0, 300.0, 3.0)
    # Share of samples (or faces) the outer loop may reject: 8 of 20 faces,
    # keeping the 12 that imu_tk's minimum asks for (anchor study, section 10).
    max_outlier_fraction: float = 0.4
    # Fraction of the fixture's poses that must have been visited (12 of 20 faces).
    min_coverage: float = 0.6

    def for_sensor(self, sensor: FieldSensor) -> Bounds:
        return self.accel if sensor == "accel" else self.mag


@dataclass(frozen=True)
class Verdict:
    accepted: bool
    reasons: tuple[str, ...]


def judge(
    result: FitResult,
    *,
    sensor: FieldSensor,
    thresholds: Thresholds = Thresholds(),
    coverage: float | None = None,
    validation: HeldOutError | None = None,
) -> Verdict:
    """Check scales, off-diagonals, biases, residual, conditioning, outliers, coverage
    and, when given, the held-out error (icocal.calibration.validation)."""
    bounds = thresholds.for_sensor(sensor)
    K = result.model.K
    diag = np.diag(K)
    off = K[~np.eye(3, dtype=bool)]
    q = result.quality
    reasons: list[str] = []
    if np.any(diag < bounds.scale_min) or np.any(diag > bounds.scale_max):
        reasons.append("scale_out_of_bounds")
    if off.size and float(np.max(np.abs(off))) > bounds.off_diagonal_max:
        reasons.append("off_diagonal_out_of_bounds")
    if float(np.max(np.abs(result.model.b))) > bounds.bias_max:
        reasons.append("bias_out_of_bounds")
    if not q.magnitude_error_rms_pct <= bounds.residual_rms_max_pct:
        reasons.append("residual_too_high")
    if not q.condition_number <= bounds.max_condition:
        reasons.append("poorly_conditioned")
    if q.outlier_fraction > thresholds.max_outlier_fraction:
        reasons.append("too_many_outliers")
    if coverage is not None and coverage < thresholds.min_coverage:
        reasons.append("coverage_too_low")
    if validation is not None and not validation.rms_pct <= bounds.validation_rms_max_pct:
        reasons.append("validation_error_high")
    return Verdict(not reasons, tuple(reasons))
