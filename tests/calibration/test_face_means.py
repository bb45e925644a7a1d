"""The daemon's case: 20 accelerometer face means, full model, method robust.

Clean face means must give LM's accuracy (the robust method keeps LM's fit
when its residuals show no outliers); a few disturbed faces must be found
even when they drag LM so far that its residuals hide them (masking).
"""

import numpy as np
import pytest

from icocal.calibration import fit
from icocal.calibration.synthetic import face_means_set, magnitude_error_vs_truth, random_model
from icocal.geometry import Icosahedron
from icocal.vocabulary import ModelKind

G = 9.80665
FACE_NOISE = 5e-3  # m/s^2: a 10 s face mean at 400 Hz


def _face_sets(kind: ModelKind, seed: int, trials: int, outliers: int, magnitude=(0.2, 0.6)):
    rng = np.random.default_rng(seed)
    normals = Icosahedron().normals
    for _ in range(trials):
        truth = random_model(rng, kind, G, bias_fraction=0.1)
        yield face_means_set(
            truth, G, normals, FACE_NOISE, rng, outlier_count=outliers, magnitude=magnitude
        )


def _error(data, method: str, kind: ModelKind, inliers_only: bool = False) -> float:
    raw = data.raw[data.inlier] if inliers_only else data.raw
    result = fit(raw, sensor="accel", reference=G, model=kind, method=method)  # type: ignore[arg-type]
    return magnitude_error_vs_truth(result.model, data.truth, G, n=300) ** 2


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_robust_matches_lm_on_clean_full_model_face_means(seed: int) -> None:
    sq = {"lm": 0.0, "robust": 0.0}
    for data in _face_sets("full", seed, 60, 0):
        for method in sq:
            sq[method] += _error(data, method, "full")
    assert np.sqrt(sq["robust"] / sq["lm"]) <= 1.05


def test_clean_face_means_mostly_return_lms_fit_exactly() -> None:
    same = 0
    sets = list(_face_sets("full", 4, 40, 0))
    for data in sets:
        lm = fit(data.raw, sensor="accel", reference=G, model="full", method="lm")
        robust = fit(data.raw, sensor="accel", reference=G, model="full", method="robust")
        if robust.quality.outer_iterations == 1:
            assert np.array_equal(robust.model.K, lm.model.K)
            assert np.array_equal(robust.model.b, lm.model.b)
            assert np.all(robust.weights == 1.0) and robust.quality.outlier_fraction == 0.0
            same += 1
    # The outlier test's false-alarm rate is 1-2 % by design; allow a few.
    assert same >= 36


@pytest.mark.parametrize("kind", ["diagonal", "full"])
@pytest.mark.parametrize("outliers", [2, 3])
def test_disturbed_faces_are_found_and_robust_nears_the_oracle(
    kind: ModelKind, outliers: int
) -> None:
    sq = {"lm": 0.0, "robust": 0.0, "oracle": 0.0}
    good_cut = bad_found = 0
    trials = 25
    for data in _face_sets(kind, 10 + outliers, trials, outliers):
        sq["lm"] += _error(data, "lm", kind)
        sq["oracle"] += _error(data, "lm", kind, inliers_only=True)
        result = fit(data.raw, sensor="accel", reference=G, model=kind, method="robust")
        sq["robust"] += magnitude_error_vs_truth(result.model, data.truth, G, n=300) ** 2
        cut = result.weights < 0.5
        good_cut += int(np.count_nonzero(cut & data.inlier))
        bad_found += int(np.count_nonzero(cut & ~data.inlier))
    # Not every disturbed face is cut: a push mostly along the sphere, or one the
    # model's misalignment terms absorb, barely changes |calibrated|.
    assert bad_found >= 0.8 * outliers * trials
    assert good_cut <= 0.02 * (20 - outliers) * trials
    assert np.sqrt(sq["robust"] / sq["oracle"]) <= 1.25  # the target
    assert sq["robust"] < 1e-3 * sq["lm"]


def test_small_disturbances_still_cost_little() -> None:
    """Faces knocked by only 1-5 % of g (20-100x the noise; masked in LM's residuals)."""
    sq = {"robust": 0.0, "oracle": 0.0}
    for data in _face_sets("full", 21, 25, 2, magnitude=(0.01, 0.05)):
        sq["oracle"] += _error(data, "lm", "full", inliers_only=True)
        sq["robust"] += _error(data, "robust", "full")
    assert np.sqrt(sq["robust"] / sq["oracle"]) <= 1.25


def test_prior_weights_are_honoured_on_face_means() -> None:
    """The daemon passes samples-per-face as prior weights; a zero-weight face is ignored."""
    data = next(_face_sets("full", 30, 1, 0))
    raw = data.raw.copy()
    raw[5] += np.array([3.0, -2.0, 1.0])  # wild, but weighted out by the caller
    weights = np.ones(20)
    weights[5] = 0.0
    with_prior = fit(raw, sensor="accel", reference=G, model="full", sample_weights=weights)
    without_face = fit(np.delete(raw, 5, axis=0), sensor="accel", reference=G, model="full")
    assert np.allclose(with_prior.model.K, without_face.model.K, atol=1e-9)
    assert np.allclose(with_prior.model.b, without_face.model.b, atol=1e-9)
