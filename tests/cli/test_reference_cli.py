"""`icocal reference`: what a bench at a place would fit to."""

from __future__ import annotations

import datetime as dt
import json

import pytest

from icocal.calibration.reference import earth_field, normal_gravity
from icocal.cli import main


def test_prints_the_gravity_and_field_for_a_place_and_date(
    capsys: pytest.CaptureFixture[str],
) -> None:
    args = ["reference", "--lat", "48.14", "--lon", "11.58", "--alt", "520"]
    assert main([*args, "--date", "2026-03-01", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    field = earth_field(48.14, 11.58, 520.0, dt.date(2026, 3, 1))
    assert out["gravity_ms2"] == pytest.approx(normal_gravity(48.14, 520.0), abs=1e-6)
    assert out["field_ut"] == pytest.approx(field.total_ut, abs=1e-3)
    assert (out["model"], out["warning"], out["date"]) == ("WMM_2025", None, "2026-03-01")
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "m/s^2" in text and "uT" in text and dt.datetime.now(dt.UTC).date().isoformat() in text


def test_a_date_past_the_model_warns_and_bad_input_is_named(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["reference", "--lat", "10", "--lon", "20", "--date", "2032-01-01"]) == 0
    assert "warning   2032.00 is past WMM_2025's validity" in capsys.readouterr().out
    assert main(["reference", "--lat", "95", "--lon", "20"]) == 2
    assert "latitude must be within -90..90" in capsys.readouterr().err
    assert main(["reference", "--lat", "10", "--lon", "20", "--date", "1.1.2026"]) == 2
    assert "--date must be YYYY-MM-DD" in capsys.readouterr().err
