import numpy as np
import pytest

from icocal.calibration import SensorModel
from icocal.calibration.synthetic import random_directions, random_model


def test_apply_invert_round_trip_and_offset_matrix_form() -> None:
    rng = np.random.default_rng(0)
    model = random_model(rng, "full", 32.0)
    raw = rng.normal(size=(50, 3)) * 30
    cal = model.apply(raw)
    assert np.allclose(model.invert(cal), raw)
    # Paper convention by hand: K (raw + b).
    assert np.allclose(cal[0], model.K @ (raw[0] + model.b))
    offset, matrix = model.to_offset_matrix()
    assert np.allclose((raw - offset) @ matrix.T, cal)


def test_theta_round_trip_and_validation() -> None:
    model = SensorModel(
        np.array([[1.1, 0.02, -0.01], [0.02, 0.9, 0.03], [-0.01, 0.03, 1.0]]),
        np.array([1.0, -2.0, 3.0]),
        "full",
    )
    again = SensorModel.from_theta(model.theta, "full")
    assert np.allclose(again.K, model.K) and np.allclose(again.b, model.b)
    diag = SensorModel.from_theta(np.array([1.1, 0.9, 1.0, 1.0, 2.0, 3.0]), "diagonal")
    assert np.allclose(diag.K, np.diag([1.1, 0.9, 1.0]))
    with pytest.raises(ValueError, match="3x3"):
        SensorModel(np.eye(2), np.zeros(3))
    assert random_directions(5, np.random.default_rng(1)).shape == (5, 3)
