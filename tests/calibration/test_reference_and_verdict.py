import dataclasses
import datetime as dt

import numpy as np
import pytest

from icocal.calibration import CalibrationError, SensorModel, fit
from icocal.calibration.reference import earth_field, earth_field_magnitude_ut, normal_gravity
from icocal.calibration.synthetic import add_scattered_outliers, random_directions, simulate
from icocal.calibration.verdict import Thresholds, judge
from icocal.units import STANDARD_GRAVITY


def test_normal_gravity_matches_wgs84_published_values() -> None:
    # NIMA TR8350.2 table 3.3: gamma_e = 9.7803253359, gamma_p = 9.8321849378 m/s^2.
    assert normal_gravity(0.0) == pytest.approx(9.7803253359, abs=1e-10)
    assert normal_gravity(90.0) == pytest.approx(9.8321849378, abs=1e-9)
    assert normal_gravity(-30.0) == pytest.approx(normal_gravity(30.0))
    # Free-air gradient near the surface is about -3.086e-6 s^-2.
    assert (normal_gravity(45.0, 100.0) - normal_gravity(45.0)) / 100.0 == pytest.approx(
        -3.086e-6, rel=0.01
    )
    assert STANDARD_GRAVITY == 9.80665
    with pytest.raises(CalibrationError):
        normal_gravity(91.0)


def test_earth_field_magnitude_from_wmm() -> None:
    # The field is weakest over the South Atlantic (~22 uT) and strongest near the poles (~60+ uT).
    south_atlantic = earth_field_magnitude_ut(-26.0, -50.0, 0.0, dt.date(2026, 1, 1))
    antarctic = earth_field_magnitude_ut(-70.0, 140.0, 0.0, dt.date(2026, 1, 1))
    assert 20.0 < south_atlantic < 26.0
    assert 55.0 < antarctic < 70.0
    # Higher means weaker (roughly (r0/r)^3).
    assert earth_field_magnitude_ut(
        45.0, 10.0, 100_000.0, dt.date(2022, 6, 1)
    ) < earth_field_magnitude_ut(45.0, 10.0, 0.0, dt.date(2022, 6, 1))
    with pytest.raises(CalibrationError) as info:
        earth_field_magnitude_ut(45.0, 10.0, 0.0, dt.date(1999, 1, 1))
    assert info.value.code == "reference_unavailable"


def test_the_field_for_a_date_and_past_the_models_validity(
    caplog: pytest.LogCaptureFixture,
) -> None:
    # Munich (WMM2025 at 2026.0: F ~ 48.8 uT, inclination ~64 deg, declination ~4 deg E).
    field = earth_field(48.14, 11.58, 520.0, dt.date(2026, 1, 1))
    assert (field.model, field.outside_validity) == ("WMM_2025", None)
    assert field.total_ut == pytest.approx(48.8, abs=0.3)
    inclination = np.degrees(np.arctan2(field.down_ut, field.horizontal_ut))
    assert inclination == pytest.approx(64.3, abs=0.5)
    assert field.east_ut > 0 and field.north_ut > 0
    # The date matters: the secular variation moves the field by tens of nT a year.
    later = earth_field(48.14, 11.58, 520.0, dt.date(2029, 12, 1))
    assert later.total_ut != field.total_ut
    # Past the newest model's span: still an answer, from the newest model, with a warning.
    with caplog.at_level("WARNING", logger="icocal.calibration.reference"):
        past = earth_field(48.14, 11.58, 520.0, dt.date(2031, 6, 1))
    assert past.model == "WMM_2025" and past.outside_validity is not None
    assert "past WMM_2025's validity" in caplog.text
    assert abs(past.total_ut - field.total_ut) < 1.0


def _accel_fit(K: np.ndarray, b: np.ndarray, outliers: float = 0.0):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(0)
    truth = SensorModel(K, b)
    raw = simulate(truth, 9.80665, random_directions(400, rng), 0.005, rng)
    if outliers:
        raw, _ = add_scattered_outliers(raw, outliers, 9.80665, rng)
    return fit(raw, sensor="accel", reference=9.80665)


def test_verdict_accepts_a_typical_board_and_names_each_problem() -> None:
    good = _accel_fit(np.diag([1.02, 0.98, 1.01]), np.array([0.2, -0.1, 0.3]))
    assert judge(good, sensor="accel").accepted
    assert judge(good, sensor="accel", coverage=0.5).reasons == ("coverage_too_low",)
    scale = _accel_fit(np.diag([1.2, 0.98, 1.01]), np.array([0.2, -0.1, 0.3]))
    assert judge(scale, sensor="accel").reasons == ("scale_out_of_bounds",)
    # Same fit is fine by the magnetometer's looser scale bounds.
    assert judge(scale, sensor="mag").accepted
    bias = _accel_fit(np.diag([1.02, 0.98, 1.01]), np.array([2.5, -0.1, 0.3]))
    assert judge(bias, sensor="accel").reasons == ("bias_out_of_bounds",)
    many = _accel_fit(np.diag([1.02, 0.98, 1.01]), np.array([0.2, -0.1, 0.3]), outliers=0.45)
    assert "too_many_outliers" in judge(many, sensor="accel").reasons
    strict = Thresholds(accel=dataclasses.replace(Thresholds().accel, residual_rms_max_pct=0.01))
    assert judge(good, sensor="accel", thresholds=strict).reasons == ("residual_too_high",)
