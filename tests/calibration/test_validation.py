"""Held-out validation and the per-face table, against the simulator's truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from icocal.calibration import InvalidArgumentError, SensorModel, fit
from icocal.calibration import synthetic as syn
from icocal.calibration.directions import direction_residuals
from icocal.calibration.face_table import face_gravity_table
from icocal.calibration.validation import calibrated_magnitude_errors, held_out_error
from icocal.calibration.verdict import Thresholds, judge
from icocal.geometry import Icosahedron
from icocal.units import STANDARD_GRAVITY

G = STANDARD_GRAVITY
FACE_NOISE = 5e-3  # m/s^2: a 10 s face mean


def fresh_error_pct(model: SensorModel, data: syn.SyntheticSet, noise: float, seed: int) -> float:
    """RMS % of |calibrated| / reference - 1 over new noisy readings at new orientations."""
    rng = np.random.default_rng(seed)
    clean = data.truth.invert(data.reference * syn.random_directions(4000, rng))
    noisy = clean + rng.normal(scale=noise, size=clean.shape)
    rel = calibrated_magnitude_errors(model, noisy, data.reference)
    return 100.0 * float(np.sqrt(np.mean(rel**2)))


def faces(seed: int, outliers: int = 0, truth: SensorModel | None = None) -> syn.SyntheticSet:
    rng = np.random.default_rng(seed)
    model = truth or syn.random_model(rng, "full", G, bias_fraction=0.1)
    return syn.face_means_set(
        model, G, Icosahedron().normals, FACE_NOISE, rng, outlier_count=outliers
    )


def test_leave_one_out_predicts_the_error_at_new_orientations_where_in_sample_flatters() -> None:
    ratios, flattery = [], []
    for seed in range(6):
        data = faces(seed)
        result = fit(data.raw, sensor="accel", reference=G, model="full")
        held = held_out_error(data.raw, result, sensor="accel", reference=G, model="full")
        assert held is not None and held.scheme == "leave-one-out"
        assert (held.refits, held.scored, held.failed_refits) == (20, 20, 0)
        truth = fresh_error_pct(result.model, data, FACE_NOISE, seed + 100)
        ratios.append(held.rms_pct / truth)
        flattery.append(result.quality.magnitude_error_rms_pct / truth)
    assert all(0.5 <= r <= 2.0 for r in ratios), ratios
    # 20 faces for 9 parameters: the fit's own residuals understate the error.
    assert float(np.median(flattery)) < 0.8 < float(np.median(ratios)), (flattery, ratios)


def test_disturbed_faces_are_not_scored() -> None:
    data = faces(11, outliers=3)
    result = fit(data.raw, sensor="accel", reference=G, model="full")
    held = held_out_error(data.raw, result, sensor="accel", reference=G, model="full")
    assert held is not None
    rejected = int(np.count_nonzero(result.weights < 0.5))
    assert rejected == 3 and not (result.weights[~data.inlier] >= 0.5).any()
    assert held.scored == held.refits == 17
    # The disturbances are 20-60 % of g: any scored one would dominate the figure.
    assert held.max_pct < 0.3
    assert held.rms_pct < 2.0 * fresh_error_pct(result.model, data, FACE_NOISE, 5)


def test_magnetometer_folds_leave_out_whole_directions_and_take_the_noise_off() -> None:
    rng = np.random.default_rng(21)
    truth = syn.random_model(rng, "full", 32.0)
    data = syn.sphere_set(truth, 32.0, 20000, 0.6, rng, outlier_fraction=0.15)
    result = fit(data.raw, sensor="mag", reference=32.0, model="full")
    held = held_out_error(data.raw, result, sensor="mag", reference=32.0, model="full")
    assert held is not None and held.scheme == "cell-fold" and held.refits == 5
    assert held.scored == 20  # one score per direction cell (the icosahedron's faces)
    own = 100.0 * syn.magnitude_error_vs_truth(result.model, truth, 32.0)
    # The figure is the calibration's own error, not one reading's noise (1.9 % here).
    assert held.rms_pct < 0.1 * result.quality.magnitude_error_rms_pct
    assert 0.4 <= held.rms_pct / own <= 2.5, (held.rms_pct, own)


def test_a_magnetometer_fit_that_does_not_carry_to_unseen_directions_is_caught() -> None:
    # Samples from one hemisphere only, with a cross-axis coupling the diagonal model
    # cannot follow: the directions left out are where that shows.
    rng = np.random.default_rng(22)
    K = np.diag([1.1, 0.95, 1.0])
    K[0, 2] = K[2, 0] = 0.12
    truth = SensorModel(K, np.array([3.0, -2.0, 1.0]), "full")
    data = syn.sphere_set(truth, 32.0, 6000, 0.3, rng)
    result = fit(data.raw, sensor="mag", reference=32.0, model="diagonal")
    held = held_out_error(data.raw, result, sensor="mag", reference=32.0, model="diagonal")
    good = fit(data.raw, sensor="mag", reference=32.0, model="full")
    held_good = held_out_error(data.raw, good, sensor="mag", reference=32.0, model="full")
    assert held is not None and held_good is not None
    assert held.rms_pct > 10.0 * held_good.rms_pct


def test_a_model_that_does_not_carry_to_new_orientations_fails_validation() -> None:
    # A board with cross-axis coupling fitted with the diagonal model: the fit's own
    # residuals are already poor; held out, the faces are worse still.
    K = np.diag([1.01, 0.99, 1.0])
    K[0, 1] = K[1, 0] = 0.02
    data = faces(31, truth=SensorModel(K, np.array([0.1, -0.2, 0.05]), "full"))
    result = fit(data.raw, sensor="accel", reference=G, model="diagonal")
    held = held_out_error(data.raw, result, sensor="accel", reference=G, model="diagonal")
    assert held is not None and held.rms_pct > result.quality.magnitude_error_rms_pct > 0.5
    assert "validation_error_high" in judge(result, sensor="accel", validation=held).reasons
    # The same check on a good fit passes, and fails only when its bound is set below it.
    board = SensorModel(np.diag([1.02, 0.98, 1.01]), np.array([0.2, -0.1, 0.3]), "full")
    good = faces(32, truth=board)
    good_fit = fit(good.raw, sensor="accel", reference=G, model="full")
    good_held = held_out_error(good.raw, good_fit, sensor="accel", reference=G, model="full")
    assert good_held is not None
    assert judge(good_fit, sensor="accel", validation=good_held).accepted
    strict = Thresholds(
        accel=dataclasses.replace(
            Thresholds().accel, validation_rms_max_pct=0.5 * good_held.rms_pct
        )
    )
    verdict = judge(good_fit, sensor="accel", thresholds=strict, validation=good_held)
    assert verdict.reasons == ("validation_error_high",)


def test_bad_arguments_name_the_problem() -> None:
    data = faces(41)
    result = fit(data.raw, sensor="accel", reference=G, model="full")
    with pytest.raises(InvalidArgumentError, match="19 samples"):
        held_out_error(data.raw[:19], result, sensor="accel", reference=G, model="full")
    with pytest.raises(InvalidArgumentError, match="folds"):
        held_out_error(data.raw, result, sensor="accel", reference=G, model="full", folds=1)


def test_face_table_before_and_after_calibration() -> None:
    # A board 4 % off in x: before calibration faces along x read up to 4 % high.
    truth = SensorModel(np.diag([1 / 1.04, 1.0, 1.0]), np.array([0.05, 0.0, -0.05]), "full")
    data = faces(51, truth=truth)
    numbers = np.arange(20, 0, -1)
    result = fit(data.raw, sensor="accel", reference=G, model="full")
    rows = face_gravity_table(numbers, data.raw, result.model, G)
    assert [r.face for r in rows] == list(range(20, 0, -1))
    before = np.array([r.before_error_pct for r in rows])
    after = np.array([r.after_error_pct for r in rows])
    along_x = np.abs(data.directions[:, 0])
    assert before.max() > 3.0 and float(before[np.argmax(along_x)]) > 3.0
    assert after.max() < 0.3  # the face means' noise is 0.05 %
    assert np.allclose([r.before for r in rows], np.linalg.norm(data.raw, axis=1))
    with pytest.raises(InvalidArgumentError, match="face number"):
        face_gravity_table(numbers[:5], data.raw, result.model, G)


def test_residuals_against_direction_show_where_a_calibration_is_off() -> None:
    rng = np.random.default_rng(61)
    truth = SensorModel(np.diag([1.0, 1.0, 1.0]), np.array([2.0, -1.0, 0.5]), "full")
    data = syn.sphere_set(truth, 32.0, 8000, 0.3, rng)
    inlier = np.ones(8000, dtype=bool)
    exact = direction_residuals(data.raw, truth, 32.0, inlier)
    assert len(exact) == 20 and max(abs(r.mean_error_pct) for r in exact) < 0.2  # noise: 0.05 %
    # A calibration 2 % short along x reads low in the cells around +-x, right elsewhere.
    short = SensorModel(np.diag([0.98, 1.0, 1.0]), truth.b, "full")
    rows = direction_residuals(data.raw, short, 32.0, inlier)
    along_x = [r for r in rows if abs(r.direction[0]) > 0.8]  # (no cell normal is x itself)
    across = [r for r in rows if abs(r.direction[0]) < 0.2]
    assert len(along_x) == 4 and len(across) == 6
    assert all(r.mean_error_pct < -1.2 for r in along_x)
    assert all(abs(r.mean_error_pct) < 0.3 for r in across)
