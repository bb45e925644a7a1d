"""robust beats paper on scattered outliers and stays within 5 % of LM on clean data."""

import numpy as np
import pytest
from scipy.optimize import least_squares  # (the Sampson reference fit below)

from icocal.calibration import CalibrationError, fit
from icocal.calibration.models import k_from_theta, theta_from
from icocal.calibration.synthetic import (
    PAPER_B,
    PAPER_K,
    add_spikes,
    magnitude_error_vs_truth,
    paper_section4,
    random_model,
    sphere_set,
)
from icocal.geometry import Icosahedron


def _errors(outliers: float, kind: str, trials: int = 12) -> dict[str, float]:
    rng = np.random.default_rng(100 if outliers else 200)
    sums = {"lm": 0.0, "paper": 0.0, "robust": 0.0, "oracle": 0.0}
    for _ in range(trials):
        truth = random_model(rng, kind, 32.0)
        data = sphere_set(truth, 32.0, 3000, 1.0, rng, outlier_fraction=outliers)
        for method in ("lm", "paper", "robust"):
            r = fit(data.raw, sensor="mag", reference=32.0, model=kind, method=method)  # type: ignore[arg-type]
            sums[method] += magnitude_error_vs_truth(r.model, truth, 32.0) ** 2
        r = fit(data.raw[data.inlier], sensor="mag", reference=32.0, model=kind, method="lm")  # type: ignore[arg-type]
        sums["oracle"] += magnitude_error_vs_truth(r.model, truth, 32.0) ** 2
    return {k: float(np.sqrt(v / trials)) for k, v in sums.items()}


@pytest.mark.parametrize("kind", ["diagonal", "full"])
def test_robust_beats_paper_and_nears_oracle_on_scattered_outliers(kind: str) -> None:
    e = _errors(0.15, kind)
    assert e["robust"] < 0.75 * e["paper"] < 0.5 * e["lm"]
    assert e["robust"] <= 1.25 * e["oracle"]


@pytest.mark.parametrize("kind", ["diagonal", "full"])
def test_robust_within_five_percent_of_lm_on_clean_data(kind: str) -> None:
    e = _errors(0.0, kind)
    assert e["robust"] <= 1.05 * e["lm"]


def test_paper_section4_scenario() -> None:
    """LM is biased by the perturbed region as in the paper's table; IWLMA and robust fix most."""
    errs: dict[str, list[float]] = {"lm": [], "paper": [], "robust": []}
    for seed in range(4):
        data = paper_section4(np.random.default_rng(seed))
        for method, found in errs.items():
            r = fit(
                data.raw,
                sensor="mag",
                reference=32.0,
                method=method,  # type: ignore[arg-type]
                max_outer=3 if method == "paper" else 20,
            )
            found.append(float(np.max(np.abs(np.diag(r.model.K) - np.diag(PAPER_K)))))
            if method == "lm":
                # Paper: LM s_x = 1.0198 and b_x = -6.2143 uT against 1.2306 and -3.6071.
                assert r.model.K[0, 0] < 1.1 and r.model.b[0] < PAPER_B[0] - 1.5
    assert np.mean(errs["paper"]) < 0.4 * np.mean(errs["lm"])
    assert np.mean(errs["robust"]) < np.mean(errs["paper"])


def test_history_records_every_outer_iteration() -> None:
    data = paper_section4(np.random.default_rng(5))
    r = fit(
        data.raw, sensor="mag", reference=32.0, method="paper", max_outer=3, record_history=True
    )
    assert len(r.history) == r.quality.outer_iterations == 3
    assert np.all(r.history[0].weights == 1.0)
    # Outliers lose weight as the iterations proceed.
    assert (
        r.history[-1].weights[~data.inlier].mean() < 0.5 * r.history[-1].weights[data.inlier].mean()
    )
    assert r.quality.weights_settled is False


def test_robust_within_five_percent_of_lm_on_low_noise_face_means() -> None:
    """Variance-dominated case (20 faces, tiny noise): the flat-topped kernel keeps efficiency."""
    faces = Icosahedron().normals
    rng = np.random.default_rng(42)
    sq = {"lm": 0.0, "robust": 0.0}
    for _ in range(150):
        truth = random_model(rng, "diagonal", 9.80665)
        raw = truth.invert(9.80665 * faces) + rng.normal(scale=5e-3, size=(20, 3))
        for method in sq:
            r = fit(raw, sensor="accel", reference=9.80665, method=method)  # type: ignore[arg-type]
            sq[method] += magnitude_error_vs_truth(r.model, truth, 9.80665, n=200) ** 2
    assert np.sqrt(sq["robust"]) <= 1.05 * np.sqrt(sq["lm"])


def _sampson_fit(raw: np.ndarray, kind: str, start: np.ndarray) -> np.ndarray:
    """K, b of an LM fit of Sampson's distance (scipy's MINPACK), the likelihood limit."""
    n_k = 3 if kind == "diagonal" else 6

    def distance(t: np.ndarray) -> np.ndarray:
        K = k_from_theta(t[:n_k], kind)  # type: ignore[arg-type]
        c = (raw + t[n_k:]) @ K
        grad = 2.0 * (c @ K)
        out: np.ndarray = (np.einsum("ij,ij->i", c, c) - 32.0**2) / np.linalg.norm(grad, axis=1)
        return out

    return least_squares(distance, start, method="lm", xtol=1e-12, ftol=1e-12).x  # type: ignore[no-any-return]


@pytest.mark.parametrize("kind", ["diagonal", "full"])
def test_robust_reaches_the_sampson_fit_on_clean_sets(kind: str) -> None:
    """The refinement's step lands on the minimum of the first-order geometric cost."""
    rng = np.random.default_rng(300)
    truth = random_model(rng, kind, 32.0)
    data = sphere_set(truth, 32.0, 5000, 0.6, rng)
    result = fit(data.raw, sensor="mag", reference=32.0, model=kind)  # type: ignore[arg-type]
    robust = result.model
    start = fit(data.raw, sensor="mag", reference=32.0, model=kind, method="lm").model  # type: ignore[arg-type]
    best = _sampson_fit(data.raw, kind, theta_from(start.K, start.b, kind))  # type: ignore[arg-type]
    # Within a tenth of each parameter's standard error; plain LM is more than one away.
    se = np.array(result.quality.standard_errors)
    gap = np.abs(theta_from(robust.K, robust.b, kind) - best) / se  # type: ignore[arg-type]
    assert gap.max() < 0.1, gap
    assert (np.abs(theta_from(start.K, start.b, kind) - best) / se).max() > 1.0  # type: ignore[arg-type]
    # ... and that matters: the frozen-weight refit (plain LM here) is measurably worse.
    e_robust = magnitude_error_vs_truth(robust, truth, 32.0)
    assert e_robust < 0.8 * magnitude_error_vs_truth(start, truth, 32.0)


def test_a_few_large_spikes_do_not_break_a_large_fit() -> None:
    """1 % of samples at 1-3x the field: the squared-norm fit fails, robust does not."""
    rng = np.random.default_rng(3)
    failures_lm, errors = 0, []
    for _ in range(4):
        truth = random_model(rng, "full", 32.0)
        data = sphere_set(truth, 32.0, 2000, 0.6, rng)
        raw, inlier = add_spikes(data.raw, 0.01, 32.0, rng)
        try:
            fit(raw, sensor="mag", reference=32.0, model="full", method="lm")
        except CalibrationError:
            failures_lm += 1
        r = fit(raw, sensor="mag", reference=32.0, model="full")
        # Every spike that left the sphere by more than 5 noise sigmas is rejected (one that
        # landed near it is a reading like any other).
        off = np.abs(np.linalg.norm(truth.apply(raw), axis=1) - 32.0) > 3.0
        assert (off & ~inlier).sum() >= 10 and not (r.weights[off & ~inlier] >= 0.5).any()
        errors.append(magnitude_error_vs_truth(r.model, truth, 32.0))
    assert failures_lm >= 1  # (the set of seeds includes one that broke every method)
    assert max(errors) < 0.003  # within 0.3 % of |B|: the noise-limited figure is 0.1-0.2 %
