"""The last-stage selection rules of benchmarks.final_stage_selection (issue 16, part 1).

Those rules switch robust's Sampson steps off inside the process to get the
candidate before refinement; these tests check that the switch is undone and that
it changes the fit, and that the noise-model likelihood tells the two noise models
apart where the truth is known (the Jacobian term has the right sign).
"""

from __future__ import annotations

import numpy as np

from benchmarks.final_stage_selection import Rule, _log_likelihood, robust_fit
from icocal.calibration import FitResult, SensorModel, fit
from icocal.calibration import robust as robust_module
from icocal.calibration import synthetic as syn
from icocal.calibration.quality import QualityReport

REFERENCE = 32.0
K_STRONG = np.diag([1.45, 1.0, 0.66])  # soft iron as strong as the noisy QMC recording's
B = np.array([10.0, -5.0, 3.0])


def _truth_result(model: SensorModel, n: int) -> FitResult:
    """A FitResult carrying the true model (only .model and .weights are read)."""
    quality = fit(
        syn.sphere_set(model, REFERENCE, 200, 0.1, np.random.default_rng(0)).raw,
        sensor="mag",
        reference=REFERENCE,
        model="full",
    ).quality
    assert isinstance(quality, QualityReport)
    return FitResult(model, quality, np.ones(n))


def test_unrefined_candidate_differs_and_the_switch_is_undone() -> None:
    rng = np.random.default_rng(3)
    truth = SensorModel(K_STRONG, B)
    data = syn.sphere_set(truth, REFERENCE, 4000, 0.05 * REFERENCE, rng)
    original = robust_module.geometric_refinement
    refined = robust_fit(data.raw, "mag", REFERENCE, refine=True)
    unrefined = robust_fit(data.raw, "mag", REFERENCE, refine=False)
    assert robust_module.geometric_refinement is original
    assert not np.allclose(refined.model.K, unrefined.model.K, rtol=1e-4, atol=1e-6)
    # the refined candidate is robust's own fit, bit for bit
    default = fit(data.raw, sensor="mag", reference=REFERENCE, model="full")
    np.testing.assert_array_equal(default.model.K, refined.model.K)
    # and at this noise it is the closer one to the truth
    refined_err = syn.magnitude_error_vs_truth(refined.model, truth, REFERENCE)
    unrefined_err = syn.magnitude_error_vs_truth(unrefined.model, truth, REFERENCE)
    assert refined_err < unrefined_err


def test_rule_counts_its_choices() -> None:
    rng = np.random.default_rng(4)
    data = syn.sphere_set(SensorModel(K_STRONG, B), REFERENCE, 600, 0.6, rng)
    rule = Rule("always unrefined", lambda raw, sensor, reference, both: False)
    result = rule.fit(data.raw, "mag", REFERENCE)
    assert (rule.decisions, rule.unrefined_chosen, len(rule.seconds)) == (1, 1, 1)
    expected = robust_fit(data.raw, "mag", REFERENCE, refine=False)
    np.testing.assert_array_equal(result.model.K, expected.model.K)


def test_noise_model_likelihood_prefers_the_true_noise_model_at_the_truth() -> None:
    rng = np.random.default_rng(5)
    truth = SensorModel(K_STRONG, B)
    n = 20000
    u = syn.random_directions(n, rng)
    noiseless = truth.invert(REFERENCE * u)
    raw_noise = noiseless + rng.normal(scale=1.0, size=noiseless.shape)
    field_noise = truth.invert(REFERENCE * u + rng.normal(scale=1.0, size=noiseless.shape))
    result = _truth_result(truth, n)
    kept = np.ones(n, dtype=bool)
    for raw, raw_isotropic in ((raw_noise, True), (field_noise, False)):
        raw_ll = _log_likelihood(result, raw, REFERENCE, kept, True)
        field_ll = _log_likelihood(result, raw, REFERENCE, kept, False)
        assert (raw_ll > field_ll) == raw_isotropic
