"""The quality report of one sensor's calibration, as a typed record.

A fit produces it in a worker, the registry stores it as a JSON object, the API and the
exports hand that object out. Three shapes, told apart by their keys alone (each model
forbids extra keys on write), so rows stored before these types existed read back
unchanged, and rows a newer version wrote read back without its new keys:

- `FieldFitQuality`: an accelerometer or magnetometer fit, the summary of
  `icocal.calibration.QualityReport.to_dict()` key for key;
- `GyroScaleQuality`: the gyroscope's bias and its full K from the transitions;
- `GyroBiasQuality`: the gyroscope bias taken from the still holds (alone);
- `FitFailure`: no fit at all, and why.

Pydantic rather than plain dataclasses: the stored JSON is parsed and checked against the
same definition that produces it.
"""

from __future__ import annotations

import json
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, TypeAdapter, ValidationError

from icocal.vocabulary import FieldSensor, Method, ModelKind

Vector3 = tuple[float, float, float]


class _Record(BaseModel):
    # JSON has no NaN: a non-finite number would be stored as null and never read back.
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class FaceGravityError(_Record):
    """One face of the paper's Tables IV-VII: measured |g| before and after calibration."""

    face: int
    before: float  # |raw face mean| at the nominal scale, m/s^2
    before_error_pct: float  # abs(before / reference - 1), %
    after: float  # |calibrated face mean|, m/s^2
    after_error_pct: float


class DirectionResidualRecord(_Record):
    """One direction cell of a magnetometer fit (icocal.calibration.directions)."""

    cell: int
    direction: Vector3
    samples: int
    mean_error_pct: float
    rms_error_pct: float


class BiasTemperatureRecord(_Record):
    """The bias's temperature dependence (icocal.calibration.temperature), accelerometer.

    The range and the reference T0 are always there; the coefficient d b / d T (sensor
    units per degC, so b(T) = b + bias_per_c (T - reference_c)) and its standard errors
    only where the session could show it, else `reason` says why not.
    """

    min_c: float
    max_c: float
    reference_c: float
    observable: bool
    bias_per_c: Vector3 | None
    bias_per_c_standard_errors: Vector3 | None
    reason: str | None


class FieldFitQuality(_Record):
    """How well the fitted model explains the samples; units are the sensor's (m/s^2, uT).

    A number the fit could not compute (an infinite condition number, ...) is None.
    The fields up to `weights_settled` are the fit's own report; the validation
    figures and the per-face table are added by the fit job (None in rows stored
    before they existed, and when the held-out refits all failed).
    """

    sensor: FieldSensor
    model: ModelKind
    method: Method
    reference: float
    kappa: float
    n_samples: int
    residual_rms: float | None
    magnitude_error_rms_pct: float | None
    magnitude_error_max_pct: float | None
    outlier_fraction: float
    effective_sample_count: float | None
    condition_number: float | None
    standard_errors: dict[str, float | None]  # by parameter name (s_x, ..., b_z)
    outer_iterations: int
    lm_iterations: int
    weights_settled: bool
    # Held-out error (icocal.calibration.validation): what the calibration does at
    # orientations its fit did not see, in % of the reference.
    validation_error_rms_pct: float | None = None
    validation_error_max_pct: float | None = None
    validation_scheme: str | None = None  # "leave-one-out" or "cell-fold"
    validation_refits: int | None = None  # refits that succeeded
    validation_failed_refits: int | None = None
    faces: tuple[FaceGravityError, ...] | None = None  # accelerometer only
    directions: tuple[DirectionResidualRecord, ...] | None = None  # magnetometer only
    temperature: BiasTemperatureRecord | None = None  # accelerometer, with face temperatures


class GyroBiasQuality(_Record):
    """The gyroscope's bias: the count-weighted mean of the faces' mean rates (rad/s)."""

    sensor: Literal["gyro"] = "gyro"
    model: Literal["bias"] = "bias"
    faces: int
    bias_rad_s: Vector3
    face_scatter_rms_rad_s: float  # RMS of the face means about the bias
    standard_errors: Vector3  # per axis: spread of the face means / sqrt(faces)


class GyroScaleQuality(_Record):
    """The gyroscope's bias (as GyroBiasQuality) and its full K from the transitions.

    K is fitted so that the calibrated rates, integrated over each transition between
    two holds, turn the first hold's gravity and field directions into the second's
    (icocal.calibration.gyro_rotation).
    """

    sensor: Literal["gyro"] = "gyro"
    model: Literal["full"] = "full"
    faces: int
    bias_rad_s: Vector3
    face_scatter_rms_rad_s: float
    standard_errors: Vector3  # of the bias, per axis
    k_standard_errors: dict[str, float | None]  # k_xx, k_xy, ... row-major
    transitions_used: int
    transitions_saturated: int  # left out: a rate at full scale
    transitions_rejected: int  # left out: a misfit far beyond the others'
    transitions_not_kept: int  # too long or interrupted: the segmenter kept no samples
    turn_median_deg: float
    turn_max_deg: float
    axis_spread: float  # smallest / largest eigenvalue of sum(theta^2 a a^T)
    gravity_misfit_rms_deg: float | None
    field_misfit_rms_deg: float | None  # None without a magnetometer
    mag_alignment_deg: Vector3  # rotation vector, magnetometer -> accelerometer frame


class FitFailure(_Record):
    """The sensor was not fitted; `error` is the message that says why."""

    error: str


Quality = FieldFitQuality | GyroScaleQuality | GyroBiasQuality | FitFailure
_QUALITY: TypeAdapter[Quality] = TypeAdapter(Quality)
_Shape = tuple[
    type[FieldFitQuality | GyroScaleQuality | GyroBiasQuality | FitFailure], frozenset[str]
]
_SHAPES: tuple[_Shape, ...] = tuple(
    (model, frozenset(model.model_fields))
    for model in (FieldFitQuality, GyroScaleQuality, GyroBiasQuality, FitFailure)
)
_GYRO_FIRST: tuple[_Shape, ...] = (_SHAPES[1], _SHAPES[2], _SHAPES[0], _SHAPES[3])


def quality_from_json(data: object) -> Quality:
    """The record a stored (or just produced) JSON object describes; ValueError if none does."""
    return _QUALITY.validate_python(data)


def stored_quality(data: object, sensor: str | None = None) -> Quality:
    """The record a row of the registry holds, ignoring keys this version does not know.

    Benches of different versions share one registry (PostgreSQL), so a row may carry a
    key a newer icocal added; an older bench must still serve that unit. Writes stay
    strict (`quality_from_json`); only this read drops what it does not know. The
    shapes are tried most specific first, so a fit's report is never read as a failure;
    a gyroscope's report is tried as one first, since no field fit can take it (its
    `sensor` is "gyro").

    `data` may be the row's JSON text, with the row's `sensor`: then the shape that sensor's
    reports have is parsed and checked in one pass by pydantic-core, with no Python dicts
    in between (a fetch's largest cost before). Whatever that shape takes exactly, the
    tolerant order above takes the same way; anything else (a newer key, a failure) is
    parsed and goes that way.
    """
    if isinstance(data, str | bytes):
        if sensor is not None:
            models: tuple[type[FieldFitQuality | GyroScaleQuality | GyroBiasQuality], ...] = (
                (GyroScaleQuality, GyroBiasQuality) if sensor == "gyro" else (FieldFitQuality,)
            )
            for model in models:  # extra="forbid": a bias report is never read as a K one
                try:
                    return model.model_validate_json(data)
                except ValidationError:
                    pass
        data = json.loads(data)
    if isinstance(data, dict):
        shapes = _GYRO_FIRST if data.get("sensor") == "gyro" else _SHAPES
        for shape, names in shapes:
            known = {k: v for k, v in data.items() if k in names}
            try:
                return shape.model_validate(known)
            except ValidationError:
                continue
    return quality_from_json(data)  # raises, naming what does not fit


def quality_json(quality: Quality) -> dict[str, Any]:
    """The JSON object the registry stores and the API serves."""
    return quality.model_dump(mode="json")
