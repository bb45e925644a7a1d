"""The fit job with face temperatures: the accelerometer's temperature report."""

from __future__ import annotations

import numpy as np

from icocal.calibration import SensorModel
from icocal.daemon.fitjob import FitJob, run_fit_job
from icocal.quality import FieldFitQuality
from tests.daemon.test_fitjob import job

DRIFT = np.array([0.012, -0.018, 0.009])  # m/s^2/degC, the datasheet's size (DS 3.2)


def _accel(fit_job: FitJob) -> tuple[np.ndarray, np.ndarray, FieldFitQuality]:
    (outcome,) = run_fit_job(FitJob(**{**fit_job.__dict__, "sensors": ("accel",)}))
    assert outcome.accepted, outcome.reasons
    assert outcome.K is not None and outcome.b is not None
    assert isinstance(outcome.quality, FieldFitQuality)
    return outcome.K, outcome.b, outcome.quality


def test_a_flat_session_reports_its_range_and_no_coefficient_and_fits_as_before() -> None:
    plain, _ = job(np.random.default_rng(11))
    flat = FitJob(**{**plain.__dict__, "face_temp": np.linspace(30.0, 30.2, 20)})
    k_plain, b_plain, q_plain = _accel(plain)
    k_flat, b_flat, q_flat = _accel(flat)
    assert q_plain.temperature is None  # no temperatures recorded: nothing to say
    t = q_flat.temperature
    assert t is not None and not t.observable and t.bias_per_c is None
    assert (t.min_c, t.max_c) == (30.0, 30.2)
    assert t.reason is not None and "span 0.20 degC" in t.reason
    np.testing.assert_array_equal(k_flat, k_plain)
    np.testing.assert_array_equal(b_flat, b_plain)
    assert flat.digest() != plain.digest()  # the temperatures are inputs too


def test_a_warm_up_gives_the_coefficient_and_the_bias_at_the_reference() -> None:
    rng = np.random.default_rng(12)
    base, truth = job(rng)
    temps = (25.0 + 6.0 * (1.0 - np.exp(-np.arange(20) * 4.5 / 100.0)))[rng.permutation(20)]
    t0 = float(temps.mean())  # equal counts: T0 is the plain mean
    drifted = base.face_accel - np.outer(temps - t0, DRIFT)
    drifting = FitJob(**{**base.__dict__, "face_accel": drifted, "face_temp": temps})
    _, b, quality = _accel(drifting)
    t = quality.temperature
    assert t is not None and t.observable, t and t.reason
    assert t.reference_c == t0
    assert t.bias_per_c is not None and t.bias_per_c_standard_errors is not None
    se = np.asarray(t.bias_per_c_standard_errors)
    assert np.all(np.abs(np.asarray(t.bias_per_c) - DRIFT) < 5 * se)
    accel_truth = truth["accel"]
    assert isinstance(accel_truth, SensorModel)
    np.testing.assert_allclose(b, accel_truth.b, atol=5e-3)
    # Without the temperatures the same means leave the drift in the fit's residual.
    _, _, ignored = _accel(FitJob(**{**drifting.__dict__, "face_temp": np.zeros(0)}))
    assert ignored.residual_rms is not None and quality.residual_rms is not None
    assert ignored.residual_rms > 3 * quality.residual_rms
