"""The moving-offset test (icocal.calibration.moving_offset) against synthetic truth.

A drift of the offset over the last part of a recording is found from the samples'
time order, in random order on the sphere (benchmarks.fit's scenario) and hold by
hold (a session's order); the fit without the drifted stretch comes out as good as
a fit given only the undrifted samples. The same samples in another order, clean
sets and clean sessions do not make it fire (beyond its 0.1 % false-alarm rate).
"""

from __future__ import annotations

import numpy as np
import pytest

from icocal.calibration import SensorModel, fit
from icocal.calibration import moving_offset as mo
from icocal.calibration import synthetic as syn
from icocal.calibration.models import theta_from

REF = 32.0  # uT
NOISE = 0.6  # uT
DRIFT = 8.0 * NOISE  # benchmarks.fit_oracle's drift scenario


def _error(model: SensorModel, truth: SensorModel) -> float:
    return syn.magnitude_error_vs_truth(model, truth, REF)


def _fires(raw: np.ndarray, model: SensorModel) -> bool:
    """Does the test find a moved segment at ``model`` (every sample weight 1)?"""
    centre = np.median(raw, axis=0)
    x = (raw - centre) / REF
    theta = theta_from(model.K, (model.b + centre) / REF, model.kind)
    return mo.moving_offset_segment(x, theta, model.kind, np.ones(raw.shape[0])) is not None


def _sphere_with_drift(seed: int, n: int) -> tuple[np.ndarray, np.ndarray, SensorModel]:
    rng = np.random.default_rng(seed)
    data = syn.sphere_set(syn.random_model(rng, "full", REF), REF, n, NOISE, rng)
    raw, inlier = syn.add_drift(data.raw, DRIFT, rng)
    return raw, inlier, data.truth


def _held(seed: int, drift: bool) -> tuple[np.ndarray, np.ndarray, SensorModel]:
    """40 holds of 40 samples at one orientation each, 60-sample turns between them."""
    rng = np.random.default_rng(seed)
    truth = syn.random_model(rng, "full", REF)
    raw = syn.simulate(truth, REF, syn.held_directions(rng, 40, 40, 60), NOISE, rng)
    inlier = np.ones(raw.shape[0], dtype=bool)
    if drift:
        raw, inlier = syn.add_drift(raw, DRIFT, rng)
    return raw, inlier, truth


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_drift_in_time_order_is_dropped_and_the_fit_is_as_good_as_without_it(
    seed: int,
) -> None:
    raw, inlier, truth = _sphere_with_drift(seed, 4000)
    undrifted = fit(raw[inlier], sensor="mag", reference=REF, model="full")
    plain_lm = fit(raw, sensor="mag", reference=REF, model="full", method="lm")
    result = fit(raw, sensor="mag", reference=REF, model="full")
    dropped = result.weights == 0.0
    # What it dropped is the drift: rows from the last 30 %, and most of them.
    assert dropped[: round(0.65 * raw.shape[0])].sum() == 0
    assert dropped[~inlier].mean() > 0.7
    # Without the drift the fit is within 25 % of the fit on the undrifted samples
    # alone (issue 16's bar; plain LM with the drift: several times that).
    assert _error(result.model, truth) < 1.25 * _error(undrifted.model, truth)
    assert _error(plain_lm.model, truth) > 3.0 * _error(undrifted.model, truth)
    assert result.quality.outlier_fraction >= dropped.mean()


def test_the_same_samples_in_another_order_do_not_fire() -> None:
    """Shuffled, the drifted samples are spread over every segment: no segment moved."""
    raw, _, _ = _sphere_with_drift(1, 4000)
    assert _fires(raw, fit(raw, sensor="mag", reference=REF, model="full", method="lm").model)
    shuffled = raw[np.random.default_rng(0).permutation(raw.shape[0])]
    lm = fit(shuffled, sensor="mag", reference=REF, model="full", method="lm")
    assert not _fires(shuffled, lm.model)


def test_false_alarms_on_clean_sets_stay_rare() -> None:
    rng = np.random.default_rng(16)
    fired = 0
    for _ in range(150):
        data = syn.sphere_set(syn.random_model(rng, "full", REF), REF, 1500, NOISE, rng)
        lm = fit(data.raw, sensor="mag", reference=REF, model="full", method="lm")
        fired += _fires(data.raw, lm.model)
    # ALPHA = 0.1 %: 0.15 expected; 3 or more has a probability of 1 % even at 1 %.
    assert fired <= 2


def test_clean_sessions_hold_by_hold_do_not_fire() -> None:
    """A segment of one hold sees the bias along its one direction only; the test
    gives it one degree of freedom there, and clean holds do not look moved."""
    fired = 0
    for seed in range(20):
        raw, _, _ = _held(seed, drift=False)
        result = fit(raw, sensor="mag", reference=REF, model="full")
        fired += bool((result.weights == 0.0).any())
    assert fired <= 1


@pytest.mark.parametrize("seed", [0, 2, 4])
def test_a_drift_over_the_last_holds_is_found_hold_by_hold(seed: int) -> None:
    raw, inlier, truth = _held(seed, drift=True)
    undrifted = fit(raw[inlier], sensor="mag", reference=REF, model="full")
    plain_lm = fit(raw, sensor="mag", reference=REF, model="full", method="lm")
    result = fit(raw, sensor="mag", reference=REF, model="full")
    assert (result.weights[~inlier] == 0.0).mean() > 0.6
    assert _error(result.model, truth) < 1.3 * _error(undrifted.model, truth)
    assert _error(plain_lm.model, truth) > 3.0 * _error(undrifted.model, truth)


def test_the_direct_accumulation_and_the_history_agree_with_the_moment_sums() -> None:
    raw, _, _ = _sphere_with_drift(2, 3000)
    moments = fit(raw, sensor="mag", reference=REF, model="full")
    direct = fit(raw, sensor="mag", reference=REF, model="full", accumulation="direct")
    recorded = fit(raw, sensor="mag", reference=REF, model="full", record_history=True)
    np.testing.assert_allclose(direct.model.K, moments.model.K, atol=1e-9)
    np.testing.assert_allclose(direct.model.b, moments.model.b, atol=1e-7)
    np.testing.assert_array_equal(direct.weights == 0.0, moments.weights == 0.0)
    np.testing.assert_allclose(recorded.model.b, moments.model.b, atol=1e-12)
    assert (recorded.history[-1].weights == 0.0).any()


def test_too_few_samples_for_segments_are_not_tested() -> None:
    assert mo.segment_bounds(mo.MIN_SEGMENTS * mo.MIN_SEGMENT_ROWS - 1) is None
    bounds = mo.segment_bounds(200_000)
    assert bounds is not None and bounds.shape[0] == mo.MAX_SEGMENTS + 1


@pytest.mark.parametrize(("along", "found"), [(True, True), (False, False)])
def test_a_one_hold_segment_sees_the_shift_along_its_direction_only(
    along: bool, found: bool
) -> None:
    """32 holds of 128 samples, one segment each; hold 20's offset moves by 1.5 uT.
    Along the hold's direction that is 28 sigma of its mean; across it, |x| moves by
    1.5^2 / 64 uT only, under the noise: a test that treated the segment as if it
    saw all three axes would be falsely sure either way."""
    rng = np.random.default_rng(5)
    truth = syn.random_model(rng, "full", REF)
    directions = syn.held_directions(rng, 32, 128, 0)
    raw = syn.simulate(truth, REF, directions, NOISE, rng)
    hold = slice(20 * 128, 21 * 128)
    # The ellipsoid's normal there: grad |K (raw + b)|^2 = 2 K^T K (raw + b).
    normal = truth.K.T @ truth.K @ (truth.invert(REF * directions[hold][:1])[0] + truth.b)
    normal /= np.linalg.norm(normal)
    across = np.cross(normal, [1.0, 0.0, 0.0])
    across /= np.linalg.norm(across)
    raw[hold] += 1.5 * (normal if along else across)
    centre = np.median(raw, axis=0)
    x = (raw - centre) / REF
    theta = theta_from(truth.K, (truth.b + centre) / REF, "full")
    segment = mo.moving_offset_segment(x, theta, "full", np.ones(raw.shape[0]))
    assert (segment == 20) if found else (segment is None)


def test_prior_weights_of_one_size_drop_the_same_segments() -> None:
    """Prior weights are inverse variances: all 2 is the same set, and the test (its
    noise variance per weight-1 sample) finds the same stretches."""
    raw, _, _ = _sphere_with_drift(3, 4000)
    unit = fit(raw, sensor="mag", reference=REF, model="full")
    doubled = fit(raw, sensor="mag", reference=REF, model="full", sample_weights=np.full(4000, 2.0))
    assert (unit.weights == 0.0).any()
    np.testing.assert_array_equal(doubled.weights == 0.0, unit.weights == 0.0)
    np.testing.assert_allclose(doubled.model.b, unit.model.b, atol=1e-6)


def _ar1(rng: np.random.Generator, n: int, rho: float, sd: float) -> np.ndarray:
    """(n, 3) AR(1) noise of lag-1 correlation rho and standard deviation sd per axis."""
    shocks = rng.normal(0.0, sd * np.sqrt(1.0 - rho * rho), (n, 3))
    out = np.empty((n, 3))
    out[0] = rng.normal(0.0, sd, 3)
    for k in range(1, n):
        out[k] = rho * out[k - 1] + shocks[k]
    return out


def _hand_sweep(seed: int, n: int, rho: float) -> tuple[np.ndarray, SensorModel]:
    """A smooth sweep over the sphere (a spiral from pole to pole, as a hand turns a
    module), with serially correlated noise and no offset moving."""
    rng = np.random.default_rng(seed)
    truth = syn.random_model(rng, "full", REF)
    z = np.linspace(-0.98, 0.98, n)
    phi = 24.0 * np.pi * z + rng.uniform(0.0, 2.0 * np.pi)
    ring = np.sqrt(1.0 - z * z)
    directions = np.column_stack([ring * np.cos(phi), ring * np.sin(phi), z])
    raw = syn.simulate(truth, REF, directions, 0.0, rng) + _ar1(rng, n, rho, NOISE)
    return raw, truth


@pytest.mark.parametrize("seed", [200, 201, 202, 203])
def test_serially_correlated_noise_is_not_taken_for_a_moving_offset(seed: int) -> None:
    # Hand-held recordings have residuals correlated from sample to sample (0.77 on a
    # real AK8963 recording, benchmarks.real_recordings); without the allowance for it
    # the test dropped up to 48 % of such sweeps at rho 0.8.
    raw, _ = _hand_sweep(seed, 2000, 0.8)
    plain = fit(raw, sensor="mag", reference=REF, model="full", method="lm")
    assert not _fires(raw, plain.model)
    robust = fit(raw, sensor="mag", reference=REF, model="full", method="robust")
    assert float(np.mean(robust.weights < 0.5)) < 0.05


def test_serial_inflation_matches_an_ar1_process() -> None:
    # For AR(1) residuals the allowance is (1 + rho) / (1 - rho) from their lag-1 sums.
    rng = np.random.default_rng(5)
    for rho in (0.0, 0.5, 0.8):
        r = _ar1(rng, 50_000, rho, 1.0)[:, 0]
        inflation = mo.serial_inflation(float(r[:-1] @ r[1:]), float(r @ r))
        expected = (1.0 + rho) / (1.0 - rho)
        assert inflation == pytest.approx(expected, rel=0.08, abs=0.03)
    assert mo.serial_inflation(-5.0, 10.0) == 1.0  # negative correlation: no allowance
    assert mo.serial_inflation(1.0, 0.0) == 1.0


def test_a_drift_is_still_found_in_a_correlated_hand_sweep() -> None:
    # The allowance widens the bound by the correlation, not past a drift of 8x the
    # noise: the drifted stretch is still dropped.
    raw, truth = _hand_sweep(210, 4000, 0.5)
    rng = np.random.default_rng(211)
    drifted, inlier = syn.add_drift(raw, 3.0 * DRIFT, rng)
    undrifted = fit(drifted[inlier], sensor="mag", reference=REF, model="full")
    robust = fit(drifted, sensor="mag", reference=REF, model="full")
    plain = fit(drifted, sensor="mag", reference=REF, model="full", method="lm")
    assert _error(robust.model, truth) < 1.5 * _error(undrifted.model, truth)
    assert _error(plain.model, truth) > 2.0 * _error(undrifted.model, truth)
