"""The shortcuts of the fast numpy path give what the plain computations give (issue 12)."""

import tracemalloc

import numpy as np
import pytest

from icocal.calibration import fit, small_linalg
from icocal.calibration.models import ModelKind
from icocal.calibration.normal_equations import MomentSums
from icocal.calibration.outer import VIEW_ROWS
from icocal.calibration.synthetic import random_model, sphere_set


@pytest.mark.parametrize("kind", ["diagonal", "full"])
def test_cached_trial_point_gives_fresh_normal_equations(kind: ModelKind) -> None:
    """LM prices a point and then asks for its normal equations: the reuse changes nothing."""
    rng = np.random.default_rng(11)
    x = rng.normal(size=(300, 3))
    w = rng.uniform(0.2, 1.0, 300)
    n = 6 if kind == "diagonal" else 9
    thetas = [np.concatenate([np.ones(3), rng.normal(0, 0.02, n - 6), rng.normal(0, 0.1, 3)])]
    thetas.append(thetas[0] + rng.normal(0, 0.01, n))
    sums = MomentSums(x, w)
    for theta in thetas:  # a second point must not see the first one's numbers
        cost = sums.cost(theta, kind, 1.0)
        cached = sums.normal_equations(theta, kind, 1.0)
        fresh = MomentSums(x, w).normal_equations(theta.copy(), kind, 1.0)
        assert cost == fresh.cost
        assert np.array_equal(cached.gamma, fresh.gamma)
        assert np.array_equal(cached.phi, fresh.phi)


def test_direct_solves_match_numpy_and_raise_on_singular() -> None:
    rng = np.random.default_rng(12)
    for n in (6, 9):
        A = rng.normal(size=(n, n))
        A = A @ A.T + 0.1 * np.eye(n)
        b = rng.normal(size=n)
        # Bit-identical where numpy's and scipy's OpenBLAS builds pick the same kernels (the
        # AMD EPYC VMs); on an Intel Xeon they differ in the last bits, hence the tolerance.
        np.testing.assert_allclose(small_linalg.solve(A, b), np.linalg.solve(A, b), rtol=1e-12)
        np.testing.assert_allclose(small_linalg.inv(A), np.linalg.inv(A), rtol=1e-12)
    with pytest.raises(np.linalg.LinAlgError):
        small_linalg.solve(np.zeros((6, 6)), np.ones(6))


def test_unit_weight_view_never_reaches_the_caller() -> None:
    """Above VIEW_ROWS the loop's unit weights are a read-only view; fit returns arrays."""
    rng = np.random.default_rng(13)
    data = sphere_set(random_model(rng, "diagonal", 32.0), 32.0, 2 * VIEW_ROWS, 0.6, rng)
    for method in ("lm", "robust"):
        r = fit(data.raw, sensor="mag", reference=32.0, method=method, record_history=True)
        assert r.weights.shape == (2 * VIEW_ROWS,) and r.weights.flags.writeable
        assert np.all(r.weights == 1.0)  # clean data: robust keeps every sample
        assert all(h.weights.flags.writeable for h in r.history)


@pytest.mark.parametrize("kind", ["diagonal", "full"])
def test_peak_memory_stays_under_three_times_the_input(kind: ModelKind) -> None:
    """Issue 12's target at 200 000 samples with 10 % disturbed: peak below 3x the input."""
    rng = np.random.default_rng(14)
    data = sphere_set(random_model(rng, kind, 32.0), 32.0, 200_000, 0.6, rng, outlier_fraction=0.1)
    tracemalloc.start()
    try:
        fit(data.raw, sensor="mag", reference=32.0, model=kind)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 3.0 * data.raw.nbytes
