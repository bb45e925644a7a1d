"""The quality records a fit job returns keep the JSON the registry and the API always had."""

from __future__ import annotations

import numpy as np
import pytest

from icocal.calibration import fit
from icocal.daemon.fitjob import run_fit_job
from icocal.quality import (
    FieldFitQuality,
    FitFailure,
    GyroBiasQuality,
    quality_from_json,
    quality_json,
)
from tests.daemon.test_fitjob import job

# The keys of the gyroscope's report before it was a record (icocal 0.1, December 2026).
GYRO_KEYS = {"sensor", "model", "faces", "bias_rad_s", "face_scatter_rms_rad_s", "standard_errors"}


def test_a_field_fit_reports_what_the_calibration_core_reports_key_for_key() -> None:
    fit_job, _ = job(np.random.default_rng(5), sensors=("accel",))
    (outcome,) = run_fit_job(fit_job)
    assert isinstance(outcome.quality, FieldFitQuality)
    weights = fit_job.face_counts / fit_job.face_counts.max()
    direct = fit(
        fit_job.face_accel,
        sensor="accel",
        reference=fit_job.accel_reference,
        model=fit_job.accel_model,
        method=fit_job.method,
        kappa=fit_job.kappa,
        sample_weights=weights,
    )
    data = quality_json(outcome.quality)
    # The job's additions (held-out error, per-face table, temperature) come on top of
    # the core's keys.
    added = {
        "validation_error_rms_pct",
        "validation_error_max_pct",
        "validation_scheme",
        "validation_refits",
        "validation_failed_refits",
        "faces",
        "directions",
        "temperature",
    }
    assert set(data) - set(direct.quality.to_dict()) == added
    assert {k: v for k, v in data.items() if k not in added} == direct.quality.to_dict()


def test_the_gyro_bias_and_a_failure_keep_their_json_shapes() -> None:
    fit_job, truth = job(np.random.default_rng(6), mag_reference=None)
    outcomes = {o.sensor: o for o in run_fit_job(fit_job)}
    gyro = outcomes["gyro"].quality
    assert isinstance(gyro, GyroBiasQuality)
    data = quality_json(gyro)
    assert set(data) == GYRO_KEYS
    assert (data["sensor"], data["model"], data["faces"]) == ("gyro", "bias", 20)
    assert np.allclose(data["bias_rad_s"], truth["gyro_bias"], atol=1e-4)
    failed = outcomes["mag"]
    assert failed.quality == FitFailure(error=failed.error or "")
    assert quality_json(failed.quality) == {"error": failed.error}


def test_each_shape_reads_back_from_its_json_as_the_same_record() -> None:
    fit_job, _ = job(np.random.default_rng(7), mag_reference=None)
    for outcome in run_fit_job(fit_job):
        assert quality_from_json(quality_json(outcome.quality)) == outcome.quality
    with pytest.raises(ValueError, match="validation error"):
        quality_from_json({"residual_rms": 0.01})  # none of the three shapes
