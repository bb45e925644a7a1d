"""What a session hands to a worker process for one device, and what comes back.

`run_fit_job` is importable and picklable so `WorkerPool.run` can execute it in a
child. It only calls the calibration core: no I/O, no daemon state.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import time
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from icocal.calibration import CalibrationError, FitResult, fit
from icocal.calibration.directions import direction_residuals
from icocal.calibration.face_table import face_gravity_table
from icocal.calibration.gyro_rotation import FIELD_SE_FLOOR_RAD
from icocal.calibration.quality import OUTLIER_WEIGHT
from icocal.calibration.temperature import BiasTemperature, fit_bias_temperature
from icocal.calibration.validation import HeldOutError, held_out_error
from icocal.calibration.verdict import Thresholds, Verdict, judge
from icocal.daemon.gyro_fit import fit_from_transitions, scale_quality
from icocal.quality import (
    BiasTemperatureRecord,
    DirectionResidualRecord,
    FaceGravityError,
    FieldFitQuality,
    FitFailure,
    GyroBiasQuality,
    Quality,
)
from icocal.segmentation.transitions import GyroTransition
from icocal.vocabulary import FACE_COUNT, FieldSensor, Method, ModelKind, Sensor

FloatArray = NDArray[np.float64]

# MPU-9255 product specification rev 1.0, 3.1: gyro initial ZRO tolerance +-5 dps.
# Twice that still passes a board; more means a damaged part or a moving fixture.
GYRO_BIAS_MAX_RAD_S = math.radians(10.0)
# A hold is still by construction; faces whose gyro means scatter more than this
# (rad/s, RMS about their mean) say the fixture was not really at rest.
GYRO_FACE_SCATTER_MAX_RAD_S = math.radians(0.5)


@dataclass(frozen=True)
class FitJob:
    """One device's data for the fits. Arrays are plain numpy (pickled to the worker)."""

    device_id: str
    sensors: tuple[Sensor, ...]
    face_numbers: FloatArray  # (F,) face number of each capture
    face_accel: FloatArray  # (F, 3) mean specific force per face, m/s^2
    face_counts: FloatArray  # (F,) samples behind each mean
    face_gyro: FloatArray  # (F, 3) mean rate per face, rad/s
    mag_samples: FloatArray  # (M, 3) uT
    accel_reference: float
    mag_reference: float | None
    mag_coverage: float
    faces_required: int
    mag_coverage_required: float
    accel_model: ModelKind = "full"
    mag_model: ModelKind = "full"
    method: Method = "robust"
    kappa: float = 2.0
    gyro_model: Literal["bias", "full"] = "bias"
    # The gyroscope's samples between consecutive captures (segmentation/transitions.py)
    # and how many spans the segmenter could not keep (too long, interrupted).
    transitions: tuple[GyroTransition, ...] = ()
    transitions_not_kept: int = 0
    gyro_full_scale_rad_s: float = math.radians(500.0)  # DriverConfig's default range
    # (F,) mean die temperature per face, degC; empty: not recorded (no temperature fit).
    face_temp: FloatArray = field(default_factory=lambda: np.zeros(0))

    def digest(self) -> str:
        """SHA-256 over the input arrays: provenance for the stored calibration."""
        h = hashlib.sha256()
        arrays = [self.face_accel, self.face_counts, self.face_gyro, self.mag_samples]
        if self.face_temp.size:  # jobs without temperatures keep the digest they had
            arrays.append(self.face_temp)
        for arr in arrays:
            h.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
        for tr in self.transitions:  # nothing is added for a job without them
            h.update(np.ascontiguousarray(tr.gyro, dtype=np.float64).tobytes())
        return h.hexdigest()


@dataclass(frozen=True)
class SensorOutcome:
    """The fit of one sensor of one device, accepted or not (never silently dropped)."""

    sensor: Sensor
    model: str
    K: FloatArray | None
    b: FloatArray | None
    accepted: bool
    reasons: tuple[str, ...]
    quality: Quality
    error: str | None = None  # human-readable message when the fit itself failed
    seconds: float = 0.0


def _failed(sensor: Sensor, model: str, code: str, message: str, t0: float) -> SensorOutcome:
    return SensorOutcome(
        sensor,
        model,
        None,
        None,
        False,
        (code,),
        FitFailure(error=message),
        message,
        time.perf_counter() - t0,
    )


@dataclass(frozen=True)
class _VectorFit:
    """One norm-constrained fit (accelerometer or magnetometer) and how to judge it."""

    sensor: FieldSensor
    model: ModelKind
    samples: FloatArray
    reference: float
    weights: FloatArray | None
    coverage: float
    coverage_required: float
    faces: FloatArray | None = None  # face number of each sample (face means only)
    temps: FloatArray | None = None  # temperature of each sample (accelerometer faces)


def _temperature_record(found: BiasTemperature) -> BiasTemperatureRecord:
    def vector(v: FloatArray | None) -> tuple[float, float, float] | None:
        return None if v is None else (float(v[0]), float(v[1]), float(v[2]))

    return BiasTemperatureRecord(
        min_c=found.min_c,
        max_c=found.max_c,
        reference_c=found.reference_c,
        observable=found.observable,
        bias_per_c=vector(found.coefficient),
        bias_per_c_standard_errors=vector(found.standard_error),
        reason=found.reason,
    )


def _quality(
    spec: _VectorFit,
    result: FitResult,
    validation: HeldOutError | None,
    temperature: BiasTemperature | None = None,
) -> FieldFitQuality:
    """The fit's report, its held-out error and (face means) the per-face table."""
    faces = None
    if spec.faces is not None:
        table = face_gravity_table(spec.faces, spec.samples, result.model, spec.reference)
        faces = tuple(FaceGravityError.model_validate(dataclasses.asdict(row)) for row in table)
    directions = None
    if spec.sensor == "mag":
        inlier = result.weights >= OUTLIER_WEIGHT
        rows = direction_residuals(spec.samples, result.model, spec.reference, inlier)
        directions = tuple(
            DirectionResidualRecord.model_validate(dataclasses.asdict(row)) for row in rows
        )
    return FieldFitQuality.model_validate(
        {
            **result.quality.to_dict(),
            "validation_error_rms_pct": None if validation is None else validation.rms_pct,
            "validation_error_max_pct": None if validation is None else validation.max_pct,
            "validation_scheme": None if validation is None else validation.scheme,
            "validation_refits": None if validation is None else validation.refits,
            "validation_failed_refits": None if validation is None else validation.failed_refits,
            "faces": faces,
            "directions": directions,
            "temperature": None if temperature is None else _temperature_record(temperature),
        }
    )


def _fit_vector(job: FitJob, spec: _VectorFit, thresholds: Thresholds) -> SensorOutcome:
    t0 = time.perf_counter()
    temperature: BiasTemperature | None = None
    try:
        if spec.temps is not None and spec.weights is not None:
            # K and b at the session's mean temperature, with the bias's drift, where
            # the faces' temperatures show it; from here on the face means moved to
            # that temperature stand for the samples (validation, verdict, table).
            found = fit_bias_temperature(
                spec.samples,
                spec.temps,
                reference=spec.reference,
                model=spec.model,
                method=job.method,
                kappa=job.kappa,
                sample_weights=spec.weights,
            )
            result, temperature = found.result, found.temperature
            spec = dataclasses.replace(spec, samples=found.samples)
        else:
            result = fit(
                spec.samples,
                sensor=spec.sensor,
                reference=spec.reference,
                model=spec.model,
                method=job.method,
                kappa=job.kappa,
                sample_weights=spec.weights,
            )
    except CalibrationError as exc:
        return _failed(spec.sensor, spec.model, exc.code, str(exc), t0)
    validation = held_out_error(
        spec.samples,
        result,
        sensor=spec.sensor,
        reference=spec.reference,
        model=spec.model,
        method=job.method,
        kappa=job.kappa,
        sample_weights=spec.weights,
    )
    # The session decides how much coverage is enough; the verdict holds it to that.
    limits = dataclasses.replace(thresholds, min_coverage=spec.coverage_required)
    verdict = judge(
        result,
        sensor=spec.sensor,
        thresholds=limits,
        coverage=spec.coverage,
        validation=validation,
    )
    if validation is None:
        # No refit could be made or scored: a fit that fragile is not passed unchecked.
        verdict = Verdict(False, (*verdict.reasons, "validation_unavailable"))
    return SensorOutcome(
        spec.sensor,
        spec.model,
        np.array(result.model.K),
        np.array(result.model.b),
        verdict.accepted,
        verdict.reasons,
        _quality(spec, result, validation, temperature),
        None,
        time.perf_counter() - t0,
    )


def _usable_temperatures(temps: FloatArray, faces: int) -> bool:
    """One finite temperature per face, or no temperature fit (older jobs carry none)."""
    return temps.shape == (faces,) and bool(np.all(np.isfinite(temps)))


def _fit_accel(job: FitJob, thresholds: Thresholds) -> SensorOutcome:
    faces = len(job.face_accel)
    if faces < job.faces_required:
        message = f"{faces} faces captured, {job.faces_required} required"
        return _failed("accel", job.accel_model, "too_few_faces", message, time.perf_counter())
    # Faces with fewer still samples (bumps excluded) count for less.
    weights = job.face_counts / max(float(job.face_counts.max()), 1.0)
    spec = _VectorFit(
        "accel",
        job.accel_model,
        job.face_accel,
        job.accel_reference,
        weights,
        coverage=faces / FACE_COUNT,
        coverage_required=job.faces_required / FACE_COUNT,
        faces=job.face_numbers,
        temps=job.face_temp if _usable_temperatures(job.face_temp, faces) else None,
    )
    return _fit_vector(job, spec, thresholds)


def _fit_mag(job: FitJob, thresholds: Thresholds) -> SensorOutcome:
    if job.mag_reference is None:
        message = "no magnetometer reference magnitude configured"
        return _failed("mag", job.mag_model, "no_reference", message, time.perf_counter())
    spec = _VectorFit(
        "mag",
        job.mag_model,
        job.mag_samples,
        job.mag_reference,
        None,
        coverage=job.mag_coverage,
        coverage_required=job.mag_coverage_required,
    )
    return _fit_vector(job, spec, thresholds)


def _gyro_bias(job: FitJob) -> SensorOutcome:
    """Gyro bias from the holds: calibrated = I (raw + b) with b = -mean of the face means."""
    t0 = time.perf_counter()
    n = len(job.face_gyro)
    if n == 0:
        message = "no still holds captured: the gyro bias needs at least one"
        return _failed("gyro", "bias", "too_few_faces", message, t0)
    weights = job.face_counts / job.face_counts.sum()
    bias = weights @ job.face_gyro
    scatter = float(np.sqrt(np.mean(np.sum((job.face_gyro - bias) ** 2, axis=1))))
    reasons: list[str] = []
    if float(np.max(np.abs(bias))) > GYRO_BIAS_MAX_RAD_S:
        reasons.append("bias_out_of_bounds")
    if scatter > GYRO_FACE_SCATTER_MAX_RAD_S:
        reasons.append("residual_too_high")
    quality = GyroBiasQuality(
        faces=n,
        bias_rad_s=tuple(bias.tolist()),
        face_scatter_rms_rad_s=scatter,
        standard_errors=tuple((np.std(job.face_gyro, axis=0) / math.sqrt(n)).tolist()),
    )
    return SensorOutcome(
        "gyro",
        "bias",
        np.eye(3),
        -bias,
        not reasons,
        tuple(reasons),
        quality,
        None,
        time.perf_counter() - t0,
    )


def _gyro_full(
    job: FitJob, bias_outcome: SensorOutcome, accel: SensorOutcome, mag: SensorOutcome | None
) -> SensorOutcome:
    """K from the transitions, with the accelerometer's (and magnetometer's) calibration
    applied to the holds first; the bias is the holds' (bias_outcome)."""
    t0 = time.perf_counter()
    if not isinstance(bias_outcome.quality, GyroBiasQuality) or bias_outcome.b is None:
        return bias_outcome
    if accel.K is None or accel.b is None:
        # K needs the accelerometer's frame and directions; the holds' bias does not, and
        # is kept (stored with the unit's records), refused with the reason.
        reasons = (*bias_outcome.reasons, "accel_not_calibrated")
        return replace(bias_outcome, accepted=False, reasons=reasons)
    mag_model = None
    field_floor = 0.0
    # A rejected field fit's directions are not trusted: gravity alone then.
    if mag is not None and mag.accepted and mag.K is not None and mag.b is not None:
        mag_model = (mag.K, mag.b)
        if isinstance(mag.quality, FieldFitQuality):
            # The field fit's magnitude error is about its direction error too.
            field_floor = (mag.quality.magnitude_error_rms_pct or 0.0) / 100.0
    drift = None
    temperature = accel.quality.temperature if isinstance(accel.quality, FieldFitQuality) else None
    if temperature is not None and temperature.observable and temperature.bias_per_c is not None:
        drift = (np.asarray(temperature.bias_per_c), temperature.reference_c)
    result = fit_from_transitions(
        job.transitions,
        -bias_outcome.b,
        (accel.K, accel.b),
        mag_model,
        job.gyro_full_scale_rad_s,
        field_floor_rad=max(FIELD_SE_FLOOR_RAD, field_floor),
        accel_drift=drift,
    )
    # K is expressed in the accelerometer's calibrated frame: it stands or falls with it.
    accel_reasons = () if accel.accepted else ("accel_rejected",)
    reasons = (*bias_outcome.reasons, *result.reasons, *accel_reasons)
    return SensorOutcome(
        "gyro",
        "full",
        result.K,
        result.b,
        not reasons,
        reasons,
        scale_quality(bias_outcome.quality, result, job.transitions_not_kept),
        None,
        bias_outcome.seconds + time.perf_counter() - t0,
    )


def run_fit_job(job: FitJob, thresholds: Thresholds | None = None) -> list[SensorOutcome]:
    """Fit every requested sensor of one device; one sensor failing does not stop the others.

    The gyroscope comes last: its K rests on the other two sensors' calibrations.
    """
    limits = thresholds or Thresholds()
    done: dict[Sensor, SensorOutcome] = {}
    for sensor in job.sensors:
        if sensor == "accel":
            done["accel"] = _fit_accel(job, limits)
        elif sensor == "mag":
            done["mag"] = _fit_mag(job, limits)
    if "gyro" in job.sensors:
        gyro = _gyro_bias(job)
        if job.gyro_model == "full":
            accel = done.get("accel") or _fit_accel(job, limits)
            gyro = _gyro_full(job, gyro, accel, done.get("mag"))
        done["gyro"] = gyro
    return [done[s] for s in job.sensors]
