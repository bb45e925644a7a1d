"""The per-device fit job: accel from face means, mag from samples, gyro bias from holds."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np

from icocal.calibration import SensorModel
from icocal.calibration.synthetic import face_means_set, random_model, sphere_set
from icocal.daemon.fitjob import GYRO_BIAS_MAX_RAD_S, FitJob, run_fit_job
from icocal.geometry import Icosahedron
from icocal.quality import (
    FieldFitQuality,
    GyroScaleQuality,
    quality_from_json,
    quality_json,
    stored_quality,
)
from icocal.units import STANDARD_GRAVITY

FIELD_UT = 47.4


def job(rng: np.random.Generator, **changes: object) -> tuple[FitJob, dict[str, object]]:
    # An MPU-9255-like accelerometer: scales within 3 %, axes within half a degree.
    k = np.eye(3) + np.diag(rng.uniform(-0.03, 0.03, 3))
    k[0, 1] = k[1, 0] = 0.004
    k[1, 2] = k[2, 1] = -0.006
    accel_truth = SensorModel(k, rng.uniform(-0.3, 0.3, 3), "full")
    faces = face_means_set(accel_truth, STANDARD_GRAVITY, Icosahedron().normals, 2e-4, rng)
    mag_truth = random_model(rng, "full", FIELD_UT, bias_fraction=0.3)
    mag = sphere_set(mag_truth, FIELD_UT, 3000, 0.3, rng)
    gyro_bias = np.array([0.01, -0.02, 0.005])
    face_gyro = gyro_bias + rng.normal(0.0, 1e-4, (20, 3))
    values: dict[str, object] = {
        "device_id": "i2c-1/0x68",
        "sensors": ("accel", "gyro", "mag"),
        "face_numbers": np.arange(1.0, 21.0),
        "face_accel": faces.raw,
        "face_counts": np.full(20, 1000.0),
        "face_gyro": face_gyro,
        "mag_samples": mag.raw,
        "accel_reference": STANDARD_GRAVITY,
        "mag_reference": FIELD_UT,
        "mag_coverage": 0.95,
        "faces_required": 20,
        "mag_coverage_required": 0.8,
    }
    values.update(changes)
    truth = {"accel": accel_truth, "mag": mag_truth, "gyro_bias": gyro_bias}
    return FitJob(**values), truth  # type: ignore[arg-type]


def test_every_sensor_is_fitted_and_accepted_against_known_truth() -> None:
    fit_job, truth = job(np.random.default_rng(3))
    outcomes = {o.sensor: o for o in run_fit_job(fit_job)}
    assert set(outcomes) == {"accel", "gyro", "mag"}
    for sensor in ("accel", "mag"):
        o = outcomes[sensor]
        model = truth[sensor]
        assert o.accepted, (sensor, o.reasons)
        assert o.K is not None and o.b is not None
        scale = 1e-3 if sensor == "accel" else 5e-3
        assert np.max(np.abs(o.K - model.K)) < scale  # type: ignore[attr-defined]
        assert np.max(np.abs(o.b - model.b)) < scale * 10  # type: ignore[attr-defined]
    gyro = outcomes["gyro"]
    assert gyro.accepted and gyro.b is not None
    # calibrated = raw + b, so b is minus the bias a still gyro reads
    assert np.allclose(gyro.b, -truth["gyro_bias"], atol=1e-4)  # type: ignore[operator]


def test_missing_faces_no_reference_and_coverage_give_codes_not_exceptions() -> None:
    rng = np.random.default_rng(4)
    fit_job, _ = job(
        rng, faces_required=20, mag_reference=None, mag_coverage=0.5, sensors=("accel", "mag")
    )
    short = FitJob(**{**fit_job.__dict__, "face_accel": fit_job.face_accel[:12],
                      "face_counts": fit_job.face_counts[:12]})  # fmt: skip
    outcomes = {o.sensor: o for o in run_fit_job(short)}
    assert outcomes["accel"].reasons == ("too_few_faces",) and outcomes["accel"].K is None
    assert outcomes["mag"].reasons == ("no_reference",) and not outcomes["mag"].accepted
    with_ref = FitJob(**{**fit_job.__dict__, "mag_reference": FIELD_UT})
    mag = next(o for o in run_fit_job(with_ref) if o.sensor == "mag")
    assert mag.K is not None and "coverage_too_low" in mag.reasons


def test_a_moving_or_wild_gyro_is_rejected_with_reasons() -> None:
    rng = np.random.default_rng(5)
    fit_job, _ = job(rng, sensors=("gyro",))
    wild = fit_job.face_gyro + 2.0 * GYRO_BIAS_MAX_RAD_S
    scattered = fit_job.face_gyro + rng.normal(0.0, math.radians(2.0), (20, 3))
    bad_bias = run_fit_job(FitJob(**{**fit_job.__dict__, "face_gyro": wild}))[0]
    bad_scatter = run_fit_job(FitJob(**{**fit_job.__dict__, "face_gyro": scattered}))[0]
    assert bad_bias.reasons == ("bias_out_of_bounds",)
    assert "residual_too_high" in bad_scatter.reasons


def test_the_input_digest_changes_with_the_data() -> None:
    fit_job, _ = job(np.random.default_rng(6))
    same = FitJob(**fit_job.__dict__)
    moved = FitJob(**{**fit_job.__dict__, "face_accel": fit_job.face_accel + 1e-9})
    assert fit_job.digest() == same.digest() != moved.digest()


def test_results_carry_held_out_error_and_the_per_face_table() -> None:
    numbers = np.array([float(n) for n in (7, 3, 12, 1, 20, 5, 9, 14, 2, 18,
                                           4, 11, 16, 6, 19, 8, 13, 10, 17, 15)])  # fmt: skip
    fit_job, truth = job(np.random.default_rng(5), face_numbers=numbers)
    outcomes = {o.sensor: o for o in run_fit_job(fit_job)}
    accel, mag = outcomes["accel"].quality, outcomes["mag"].quality
    assert isinstance(accel, FieldFitQuality) and isinstance(mag, FieldFitQuality)
    assert accel.validation_scheme == "leave-one-out" and mag.validation_scheme == "cell-fold"
    assert (accel.validation_refits, accel.validation_failed_refits) == (20, 0)
    assert accel.validation_error_rms_pct is not None and mag.validation_error_rms_pct is not None
    # Held out, the faces show more error than the fit's own residuals, and stay small.
    assert accel.magnitude_error_rms_pct is not None
    assert accel.magnitude_error_rms_pct < accel.validation_error_rms_pct < 0.05
    assert mag.faces is None and accel.faces is not None
    # The magnetometer's residuals against direction: 3 000 uniform samples reach
    # every one of the 20 cells, each within a few tenths of a % of the field.
    assert accel.directions is None and mag.directions is not None
    assert [row.cell for row in mag.directions] == list(range(1, 21))
    assert sum(row.samples for row in mag.directions) == len(fit_job.mag_samples)
    assert max(abs(row.mean_error_pct) for row in mag.directions) < 0.3
    assert [row.face for row in accel.faces] == [int(n) for n in numbers]
    # Before: the raw means as decoded; after: the calibration applied to them.
    raw_norms = np.linalg.norm(fit_job.face_accel, axis=1)
    assert np.allclose([row.before for row in accel.faces], raw_norms)
    true_norms = np.linalg.norm(truth["accel"].apply(fit_job.face_accel), axis=1)  # type: ignore[attr-defined]
    assert np.allclose([row.after for row in accel.faces], true_norms, rtol=2e-4)
    assert max(row.after_error_pct for row in accel.faces) < 0.05


def test_a_full_gyro_model_without_turns_says_so_and_keeps_the_bias() -> None:
    fit_job, truth = job(np.random.default_rng(8), gyro_model="full")
    gyro = next(o for o in run_fit_job(fit_job) if o.sensor == "gyro")
    assert (gyro.model, gyro.accepted) == ("full", False)
    assert "too_few_rotations" in gyro.reasons
    assert gyro.K is not None and gyro.b is not None
    np.testing.assert_array_equal(gyro.K, np.eye(3))  # nothing to fit it from
    assert np.allclose(gyro.b, -truth["gyro_bias"], atol=1e-4)  # type: ignore[operator]
    quality = gyro.quality
    assert isinstance(quality, GyroScaleQuality) and quality.transitions_used == 0
    data = quality_json(quality)
    assert quality_from_json(data) == quality == stored_quality(data)
    # The fetch's fast path (the row's JSON text and its sensor) reads it as the K report.
    assert stored_quality(json.dumps(data), "gyro") == quality


def test_the_gyro_k_stands_or_falls_with_the_accelerometer() -> None:
    failed, truth = job(np.random.default_rng(9), gyro_model="full", faces_required=21)
    gyro = next(o for o in run_fit_job(failed) if o.sensor == "gyro")
    assert (gyro.accepted, gyro.reasons) == (False, ("accel_not_calibrated",))
    # No K without the accelerometer's frame, but the holds' bias is kept, as measured.
    assert gyro.model == "bias" and gyro.K is not None and gyro.b is not None
    np.testing.assert_array_equal(gyro.K, np.eye(3))
    assert np.allclose(gyro.b, -truth["gyro_bias"], atol=1e-4)  # type: ignore[operator]
    bias_only = dataclasses.replace(failed, gyro_model="bias")
    plain = next(o for o in run_fit_job(bias_only) if o.sensor == "gyro")
    assert plain.b is not None and np.array_equal(gyro.b, plain.b)
