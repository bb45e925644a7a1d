"""The gyroscope's fit in a fit job: the transitions made into turns, then K.

The accelerometer's and magnetometer's calibrations come first (their hold
means are turned into calibrated directions); the gyroscope's bias comes from
the holds. Only arrays and plain records cross into the fit
(icocal.calibration.gyro_rotation).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from icocal.calibration.gyro_rotation import (
    FIELD_SE_FLOOR_RAD,
    GRAVITY_SE_FLOOR_RAD,
    K_NAMES,
    GyroFit,
    Turn,
    fit_gyro,
)
from icocal.quality import GyroBiasQuality, GyroScaleQuality
from icocal.segmentation.events import FaceCapture
from icocal.segmentation.transitions import GyroTransition

FloatArray = NDArray[np.float64]
Model = tuple[FloatArray, FloatArray]  # calibrated = K (raw + b)
# The accelerometer bias's temperature dependence: (c, T0), b(T) = b + c (T - T0)
# (icocal.calibration.temperature), applied at each hold's own temperature.
BiasDrift = tuple[FloatArray, float]


def _direction_se(before: FaceCapture, after: FaceCapture, which: str, floor: float) -> float:
    """Angle uncertainty (rad) of the pair of hold means of one channel."""
    total = floor**2
    for capture in (before, after):
        stats = getattr(capture, which)
        norm = float(np.linalg.norm(stats.mean))
        se = stats.std_error
        if norm > 0 and np.all(np.isfinite(se)):
            total += float(se @ se) / norm**2
    return math.sqrt(total)


def _calibrated(model: Model, raw: FloatArray) -> FloatArray:
    k, b = model
    out: FloatArray = k @ (raw + b)
    return out


def _gravity(accel: Model, drift: BiasDrift | None, capture: FaceCapture) -> FloatArray:
    if drift is None:
        return _calibrated(accel, capture.accel.mean)
    c, t0 = drift
    # The accelerometer's b is its bias at T0; a hold at another temperature had another.
    return _calibrated(accel, capture.accel.mean + c * (float(capture.temp.mean[0]) - t0))


def turns_from(
    transitions: tuple[GyroTransition, ...],
    accel: Model,
    mag: Model | None,
    *,
    field_floor_rad: float = FIELD_SE_FLOOR_RAD,
    accel_drift: BiasDrift | None = None,
) -> list[Turn]:
    """Each transition with its holds' directions calibrated; no field where mag is None
    or a hold saw no magnetometer sample. accel_drift: the accelerometer bias's
    temperature coefficient, when the session showed one."""
    turns: list[Turn] = []
    for tr in transitions:
        a, z = tr.before, tr.after
        field_before = field_after = None
        if mag is not None and a.mag.n > 0 and z.mag.n > 0:
            field_before = _calibrated(mag, a.mag.mean)
            field_after = _calibrated(mag, z.mag.mean)
        turns.append(
            Turn(
                rates=np.asarray(tr.gyro, dtype=np.float64),
                dt=1.0 / tr.rate_hz,
                gravity_before=_gravity(accel, accel_drift, a),
                gravity_after=_gravity(accel, accel_drift, z),
                gravity_se=_direction_se(a, z, "accel", GRAVITY_SE_FLOOR_RAD),
                field_before=field_before,
                field_after=field_after,
                field_se=_direction_se(a, z, "mag", field_floor_rad),
            )
        )
    return turns


def fit_from_transitions(
    transitions: tuple[GyroTransition, ...],
    bias: FloatArray,
    accel: Model,
    mag: Model | None,
    full_scale_rad_s: float,
    *,
    field_floor_rad: float = FIELD_SE_FLOOR_RAD,
    accel_drift: BiasDrift | None = None,
) -> GyroFit:
    """K of calibrated = K (raw + b) with b = -bias, from the session's transitions."""
    turns = turns_from(
        transitions, accel, mag, field_floor_rad=field_floor_rad, accel_drift=accel_drift
    )
    return fit_gyro(turns, -np.asarray(bias, dtype=np.float64), full_scale_rad_s)


def scale_quality(bias_quality: GyroBiasQuality, result: GyroFit, dropped: int) -> GyroScaleQuality:
    """The bias report and the K fit's figures in one record."""
    angles = result.turn_angles_deg
    return GyroScaleQuality(
        faces=bias_quality.faces,
        bias_rad_s=bias_quality.bias_rad_s,
        face_scatter_rms_rad_s=bias_quality.face_scatter_rms_rad_s,
        standard_errors=bias_quality.standard_errors,
        k_standard_errors={n: result.standard_errors[n] for n in K_NAMES},
        transitions_used=result.turns_used,
        transitions_saturated=result.turns_saturated,
        transitions_rejected=result.turns_rejected,
        transitions_not_kept=dropped,
        turn_median_deg=float(np.median(angles)) if angles.size else 0.0,
        turn_max_deg=float(angles.max()) if angles.size else 0.0,
        axis_spread=result.axis_spread,
        gravity_misfit_rms_deg=math.degrees(result.gravity_misfit_rms_rad)
        if math.isfinite(result.gravity_misfit_rms_rad)
        else None,
        field_misfit_rms_deg=None
        if result.field_misfit_rms_rad is None
        else math.degrees(result.field_misfit_rms_rad),
        mag_alignment_deg=(
            float(result.mag_alignment_deg[0]),
            float(result.mag_alignment_deg[1]),
            float(result.mag_alignment_deg[2]),
        ),
    )
