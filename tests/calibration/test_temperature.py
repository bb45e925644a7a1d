"""The bias temperature coefficient on face means with a known drift.

Face means are drawn as the simulator draws readings: raw = K^-1 g u - b0 - c (T - T0)
with noise on each mean, at temperatures along a warm-up visited in a random order
(or in the fixture's numbering, where temperature follows the tilt).
"""

from __future__ import annotations

import numpy as np
import pytest

from icocal.calibration import SensorModel, fit
from icocal.calibration.synthetic import face_means_set
from icocal.calibration.temperature import (
    MAX_STANDARD_ERROR_MS2_PER_C,
    MIN_SPAN_C,
    TemperatureFit,
    calibrate_at,
    fit_bias_temperature,
)
from icocal.geometry import Icosahedron
from icocal.units import STANDARD_GRAVITY

NORMALS = Icosahedron().normals
FACE_NOISE = 7e-4  # m/s^2: a 1.5 s face mean at the simulator's noise (tests/e2e)
DRIFT = 0.015  # m/s^2/degC, about the datasheet's 1.5 mg/degC (DS 3.2)


def _session(
    rng: np.random.Generator, *, rise_c: float = 8.0, order: str = "random", faces: int = 20
) -> tuple[np.ndarray, np.ndarray, SensorModel, np.ndarray]:
    """Face means, their temperatures, the truth at the reference T0 and the true c."""
    k = np.eye(3) + np.diag(rng.uniform(-0.03, 0.03, 3))
    k[0, 1] = k[1, 0] = 0.004
    k[1, 2] = k[2, 1] = -0.006
    truth = SensorModel(k, rng.uniform(-0.3, 0.3, 3), "full")
    means = face_means_set(truth, STANDARD_GRAVITY, NORMALS, FACE_NOISE, rng).raw[:faces]
    t = 20.0 + 4.5 * np.arange(faces)  # a face every 4.5 s: 3 s hold, 1.5 s turn
    warmup = 25.0 + rise_c * (1.0 - np.exp(-t / 120.0))
    temps = warmup[rng.permutation(faces)] if order == "random" else warmup
    c = rng.normal(0.0, DRIFT, 3)
    t0 = float(temps.mean())  # equal weights: T0 is the plain mean
    return means - np.outer(temps - t0, c), temps, truth, c


def _fit(means: np.ndarray, temps: np.ndarray) -> TemperatureFit:
    return fit_bias_temperature(
        means,
        temps,
        reference=STANDARD_GRAVITY,
        model="full",
        method="robust",
        kappa=2.0,
        sample_weights=np.ones(len(means)),
    )


def test_the_coefficient_matches_the_truth_within_its_standard_error() -> None:
    z = []
    for seed in range(30):
        means, temps, truth, c = _session(np.random.default_rng(seed))
        found = _fit(means, temps)
        t = found.temperature
        assert t.coefficient is not None and t.standard_error is not None, t.reason
        assert t.reference_c == pytest.approx(temps.mean())
        # K and b are those at T0, as good as without any drift (10 face errors).
        np.testing.assert_allclose(found.result.model.b, truth.b, atol=10 * FACE_NOISE)
        z.append((t.coefficient - c) / t.standard_error)
    scores = np.abs(np.array(z))
    # A t statistic with 8 degrees of freedom: RMS sqrt(8/6) = 1.15 if the error is honest.
    assert np.sqrt(np.mean(scores**2)) < 1.5
    assert scores.max() < 6.0


def test_a_disturbed_face_does_not_throw_the_coefficient() -> None:
    # One face knocked during its hold (add_scattered_outliers): the robust fit weighs it
    # down, and the coefficient's Jacobian and degrees of freedom count only what it kept.
    worst = 0.0
    for seed in range(10):
        rng = np.random.default_rng(100 + seed)
        truth = SensorModel(np.diag(1.0 + rng.uniform(-0.03, 0.03, 3)), rng.uniform(-0.3, 0.3, 3))
        means = face_means_set(truth, STANDARD_GRAVITY, NORMALS, FACE_NOISE, rng, outlier_count=1)
        t = 20.0 + 4.5 * np.arange(20)
        temps = (25.0 + 8.0 * (1.0 - np.exp(-t / 120.0)))[rng.permutation(20)]
        c = rng.normal(0.0, DRIFT, 3)
        found = _fit(means.raw - np.outer(temps - temps.mean(), c), temps).temperature
        assert found.coefficient is not None and found.standard_error is not None, found.reason
        worst = max(worst, float(np.max(np.abs(found.coefficient - c) / found.standard_error)))
    assert worst < 6.0


def test_a_flat_temperature_session_reports_the_coefficient_as_not_observable() -> None:
    means, _, _, _ = _session(np.random.default_rng(1), rise_c=0.0)
    temps = np.full(20, 31.0) + np.random.default_rng(2).normal(0.0, 0.05, 20)
    found = _fit(means, temps)
    t = found.temperature
    assert not t.observable and t.coefficient is None and t.standard_error is None
    assert t.reason is not None and "span" in t.reason and f"{MIN_SPAN_C}" in t.reason
    assert (t.min_c, t.max_c) == (temps.min(), temps.max())
    # Nothing changes about the fit itself: it is the plain one on the raw means.
    plain = fit(means, sensor="accel", reference=STANDARD_GRAVITY, model="full")
    np.testing.assert_array_equal(found.result.model.K, plain.model.K)
    np.testing.assert_array_equal(found.samples, means)


def test_a_warm_up_in_face_order_is_tied_to_the_tilt_and_not_observable() -> None:
    # The numbering runs from one pole to the other, so a monotone warm-up moves the
    # bias as a tilt-dependent bias would: the standard error tells, not the span.
    means, temps, _, _ = _session(np.random.default_rng(4), rise_c=3.0, order="numbered")
    t = _fit(means, temps).temperature
    assert t.max_c - t.min_c > MIN_SPAN_C
    assert not t.observable and t.reason is not None and "standard error" in t.reason
    assert f"{MAX_STANDARD_ERROR_MS2_PER_C:.2e}" in t.reason


def test_too_few_faces_for_the_extra_parameters_are_not_observable() -> None:
    means, temps, _, _ = _session(np.random.default_rng(5), faces=14)
    t = _fit(means, temps).temperature
    assert not t.observable and t.reason is not None and "degrees of freedom" in t.reason


def test_bad_temperatures_are_refused_by_name() -> None:
    means, temps, _, _ = _session(np.random.default_rng(6))
    with pytest.raises(ValueError, match="19 face temperatures for 20 face means"):
        _fit(means, temps[:19])
    bad = temps.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        _fit(means, bad)


def test_ignoring_the_coefficient_costs_magnitude_error_across_the_warm_up() -> None:
    rng = np.random.default_rng(7)
    means, temps, truth, c = _session(rng)
    found = _fit(means, temps)
    paper = fit(means, sensor="accel", reference=STANDARD_GRAVITY, model="full")
    # Fresh orientations at temperatures over the whole warm-up, without noise.
    u = rng.normal(size=(2000, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    at = rng.uniform(temps.min(), temps.max(), 2000)
    raw = truth.invert(STANDARD_GRAVITY * u) - np.outer(at - temps.mean(), c)

    def rms_pct(calibrated: np.ndarray) -> float:
        err = np.linalg.norm(calibrated, axis=1) / STANDARD_GRAVITY - 1.0
        return float(100.0 * np.sqrt(np.mean(err**2)))

    with_c = rms_pct(calibrate_at(found.result.model, found.temperature, raw, at))
    ignored = rms_pct(paper.model.apply(raw))  # the paper's model: no temperature term
    assert ignored > 5 * with_c, (ignored, with_c)
    # Measurable: many times what one face mean's noise is worth (0.007 % of g).
    assert ignored > 5 * 100.0 * FACE_NOISE / STANDARD_GRAVITY, (ignored, with_c)
