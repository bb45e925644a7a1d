"""Every error code, and the direct accumulation path giving the same fit."""

import numpy as np
import pytest

from icocal.calibration import CalibrationError, fit
from icocal.calibration.errors import InsufficientPoseDiversityError
from icocal.calibration.synthetic import random_directions, random_model, simulate, sphere_set


def _code(raw: np.ndarray, **kw: object) -> str:
    with pytest.raises(CalibrationError) as info:
        fit(raw, **{"sensor": "mag", "reference": 32.0, **kw})  # type: ignore[arg-type]
    assert str(info.value)  # a message that says something
    return info.value.code


def test_too_few_points() -> None:
    rng = np.random.default_rng(0)
    assert _code(rng.normal(size=(5, 3))) == "too_few_points"
    assert _code(rng.normal(size=(8, 3)), model="full") == "too_few_points"
    assert _code(rng.normal(size=(10, 3)), sample_weights=[1] * 5 + [0] * 5) == "too_few_points"


def test_non_finite_input() -> None:
    raw = sphere_set(
        random_model(np.random.default_rng(1), "diagonal", 32.0),
        32.0,
        100,
        0.1,
        np.random.default_rng(1),
    ).raw
    raw[17, 1] = np.nan
    assert _code(raw) == "non_finite_input"
    raw[17, 1] = np.inf
    assert _code(raw) == "non_finite_input"


@pytest.mark.parametrize("kind", ["diagonal", "full"])
def test_insufficient_pose_diversity_plane_and_cap(kind: str) -> None:
    rng = np.random.default_rng(2)
    truth = random_model(rng, kind, 32.0)
    d = random_directions(2000, rng)
    plane = d.copy()
    plane[:, 2] = 0
    plane /= np.linalg.norm(plane, axis=1, keepdims=True)
    assert (
        _code(simulate(truth, 32.0, plane, 0.5, rng), model=kind) == "insufficient_pose_diversity"
    )
    cap = d[d[:, 2] > np.cos(np.radians(45))]
    assert _code(simulate(truth, 32.0, cap, 0.5, rng), model=kind) == "insufficient_pose_diversity"
    # All in one point: covariance is noise only.
    assert (
        _code(np.full((50, 3), 3.0) + rng.normal(size=(50, 3)) * 1e-3)
        == "insufficient_pose_diversity"
    )


def test_no_convergence_with_iteration_limit() -> None:
    rng = np.random.default_rng(3)
    data = sphere_set(random_model(rng, "full", 32.0), 32.0, 500, 1.0, rng, outlier_fraction=0.15)
    assert _code(data.raw, model="full", method="lm", max_iterations=1) == "no_convergence"


def test_invalid_arguments() -> None:
    raw = np.random.default_rng(4).normal(size=(30, 3))
    assert _code(raw, reference=-1.0) == "invalid_argument"
    assert _code(raw, method="magic") == "invalid_argument"
    assert _code(raw[:, :2]) == "invalid_argument"
    assert _code(raw, kappa=0.0) == "invalid_argument"


@pytest.mark.parametrize("kind", ["diagonal", "full"])
def test_direct_accumulation_gives_the_same_fit(kind: str) -> None:
    rng = np.random.default_rng(5)
    data = sphere_set(random_model(rng, kind, 32.0), 32.0, 3000, 1.0, rng, outlier_fraction=0.15)
    a = fit(data.raw, sensor="mag", reference=32.0, model=kind, accumulation="moments")  # type: ignore[arg-type]
    b = fit(
        data.raw,
        sensor="mag",
        reference=32.0,
        model=kind,
        accumulation="direct",  # type: ignore[arg-type]
        chunk_rows=1000,
    )
    assert np.allclose(a.model.K, b.model.K, atol=1e-8)
    assert np.allclose(a.model.b, b.model.b, atol=1e-6)
    assert np.allclose(a.weights, b.weights, atol=1e-6)


def test_extreme_inputs_get_typed_errors() -> None:
    rng = np.random.default_rng(5)
    sphere = sphere_set(random_model(rng, "diagonal", 32.0), 32.0, 300, 0.3, rng).raw
    # Readings a million times the reference: wrong units or reference, said so.
    assert _code(sphere * 1e6) == "invalid_argument"
    assert _code(sphere, reference=1e-300) == "invalid_argument"
    # Every sample the same: planar (ratio 0), not a 0 / 0 warning.
    assert _code(np.full((40, 3), 2.0)) == "insufficient_pose_diversity"


def test_one_outer_iteration_with_outliers_still_gives_a_converged_fit() -> None:
    rng = np.random.default_rng(6)
    data = sphere_set(random_model(rng, "full", 32.0), 32.0, 2000, 0.6, rng, outlier_fraction=0.15)
    result = fit(data.raw, sensor="mag", reference=32.0, model="full", max_outer=1)
    assert result.quality.outer_iterations == 1
    assert np.max(np.abs(result.model.K - data.truth.K)) < 0.2  # LM's fit, finished


@pytest.mark.parametrize(("axis", "name"), [(0, "x"), (1, "y"), (2, "z")])
def test_planar_refusal_names_the_axis_the_sensor_was_turned_about(axis: int, name: str) -> None:
    # A magnetometer turned about one sensor axis only: every sample has the same
    # component along that axis, and the refusal names it and what is missing.
    rng = np.random.default_rng(40 + axis)
    angle = rng.uniform(0.0, 2.0 * np.pi, 400)
    samples = np.empty((400, 3))
    others = [i for i in range(3) if i != axis]
    samples[:, others[0]] = 28.0 * np.cos(angle) + 4.0
    samples[:, others[1]] = 28.0 * np.sin(angle) - 3.0
    samples[:, axis] = 18.0
    samples += rng.normal(0.0, 0.3, samples.shape)
    with pytest.raises(InsufficientPoseDiversityError) as caught:
        fit(samples, sensor="mag", reference=33.3, model="full", method="robust")
    message = str(caught.value)
    assert f"turned about its {name} axis only" in message
    assert f"missing are orientations with the {name} axis pointing along or against" in message
