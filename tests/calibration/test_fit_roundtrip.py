"""Property-based round trips: the fit recovers the simulator's truth within noise-tied bounds."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from icocal.calibration import fit
from icocal.calibration.synthetic import magnitude_error_vs_truth, random_model, sphere_set


@settings(max_examples=12, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    kind=st.sampled_from(["diagonal", "full"]),
    method=st.sampled_from(["lm", "paper", "robust"]),
    reference=st.sampled_from([9.80665, 32.0, 50.0]),
    noise_fraction=st.sampled_from([0.0, 0.002, 0.02]),
)
def test_fit_recovers_random_truth(
    seed: int, kind: str, method: str, reference: float, noise_fraction: float
) -> None:
    rng = np.random.default_rng(seed)
    truth = random_model(rng, kind, reference, bias_fraction=0.5)
    n = 1500
    noise = noise_fraction * reference
    data = sphere_set(truth, reference, n, noise, rng)
    result = fit(data.raw, sensor="mag", reference=reference, model=kind, method=method)  # type: ignore[arg-type]
    # Per-parameter error of a squared-norm fit on n spread samples is about
    # noise / (reference sqrt(n / 3)) relative; allow 8x that plus rounding,
    # plus the known noise bias 3 sigma^2 / (2 ref^2) on the scales.
    rel = noise / reference
    tol_scale = 8 * rel / np.sqrt(n / 3) + 1.5 * rel**2 + 1e-9
    assert np.max(np.abs(result.model.K - truth.K)) <= 1.5 * tol_scale * 1.3 + 1e-9
    assert (
        np.max(np.abs(result.model.b - truth.b))
        <= 8 * noise / np.sqrt(n / 3) * 1.3 + 1e-7 * reference
    )
    assert magnitude_error_vs_truth(result.model, truth, reference) <= tol_scale + 1e-9
    assert result.quality.n_samples == n
    assert result.weights.shape == (n,)


def test_exact_data_recovered_to_rounding_for_both_models() -> None:
    rng = np.random.default_rng(11)
    for kind in ("diagonal", "full"):
        truth = random_model(rng, kind, 9.80665)
        data = sphere_set(truth, 9.80665, 200, 0.0, rng)
        result = fit(data.raw, sensor="accel", reference=9.80665, model=kind, method="lm")  # type: ignore[arg-type]
        assert np.allclose(result.model.K, truth.K, atol=1e-8)
        assert np.allclose(result.model.b, truth.b, atol=1e-7)
        assert result.quality.magnitude_error_rms_pct < 1e-6
