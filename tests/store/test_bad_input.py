"""Malformed records and unknown references fail with an error that names the problem."""

from __future__ import annotations

import dataclasses
import math
from datetime import datetime
from typing import Any

import pytest

from icocal.store import (
    InvalidRecordError,
    Registry,
    UnknownBenchError,
    UnknownDeviceError,
    UnknownSessionError,
    UnknownUnitError,
    UnsupportedDatabaseError,
)
from tests.store.factories import BENCH, calibration, provenance, quality, seed

GOOD = calibration("good")


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"K": [[1, 0, 0], [0, 1, 0]]}, r"K must have shape \(3, 3\), got \(2, 3\)"),
        ({"K": [[1, 0, 0], [0, math.nan, 0], [0, 0, 1]]}, "K contains non-finite"),
        ({"b": [0, math.inf, 0]}, "b contains non-finite"),
        ({"b": ["x", 0, 0]}, "b must be numeric"),
        ({"gyro_bias": [1, 2]}, r"gyro_bias must have shape \(3,\)"),
        ({"serial": ""}, "serial must be a non-empty string"),
        ({"serial": " SN-1"}, "serial ' SN-1' has leading or trailing whitespace"),
        ({"sensor": "baro"}, "sensor must be one of accel, gyro, mag, got 'baro'"),
        ({"model": ""}, "model must be a non-empty string"),
        ({"accepted": False, "reasons": ()}, "rejected calibration needs at least one reason"),
        ({"reasons": "bad"}, "reasons must be a sequence"),
        ({"quality": {"rms": 0.01}}, "quality must be a quality record"),
        (
            {"quality": quality().model_copy(update={"residual_rms": math.nan})},
            "quality is not a valid quality record",
        ),
        ({"calibrated_at": datetime(2026, 1, 1)}, "calibrated_at .* has no timezone"),
        ({"idempotency_key": "x" * 201}, "idempotency_key is 201 characters long"),
    ],
)
def test_malformed_calibration_is_refused(change: dict[str, Any], message: str) -> None:
    with pytest.raises(InvalidRecordError, match=message):
        dataclasses.replace(GOOD, **change)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"temp_min_c": 30.0, "temp_max_c": 20.0}, "temperature range is reversed"),
        ({"temp_min_c": 20.0, "temp_max_c": None}, "must be given together"),
        ({"reference_magnitude": -9.8}, "reference_magnitude must be positive"),
        ({"reference_magnitude": math.nan}, "reference_magnitude must be finite"),
        ({"fixture_id": ""}, "provenance.fixture_id must be a non-empty string"),
    ],
)
def test_malformed_provenance_is_refused(change: dict[str, Any], message: str) -> None:
    with pytest.raises(InvalidRecordError, match=message):
        dataclasses.replace(provenance(), **change)


def test_references_to_unknown_rows_are_named(registry: Registry) -> None:
    seed(registry)
    with pytest.raises(UnknownUnitError, match="SN-404"):
        registry.store_calibration(calibration("k", serial="SN-404"))
    with pytest.raises(UnknownBenchError, match="bench-404"):
        registry.store_calibration(calibration("k", bench_id="bench-404"))
    with pytest.raises(UnknownSessionError, match="s-404"):
        registry.store_calibration(calibration("k", session_id="s-404"))
    with pytest.raises(UnknownSessionError, match="leading or trailing whitespace"):
        registry.session_calibration("SN-1", " s-1")  # a lookup: 404, not a malformed record
    with pytest.raises(UnknownDeviceError, match="404"):
        registry.store_calibration(calibration("k", device_id=404))
    other = registry.ensure_device(BENCH, "slot-0", "another-chip")
    with pytest.raises(InvalidRecordError, match="another-chip"):
        registry.store_calibration(calibration("k", device_id=other.device_id))
    with pytest.raises(InvalidRecordError, match="sensor must be one of"):
        registry.history("SN-1", sensor="temperature")
    assert registry.history("SN-1") == []  # nothing half-written by the failures above


@pytest.mark.parametrize(
    ("url", "message"),
    [
        ("mysql://localhost/db", "unsupported database 'mysql'"),
        ("sqlite://", "needs an SQLite file"),
        ("sqlite:///:memory:", "needs an SQLite file"),
        ("postgresql+asyncpg://localhost/db", "driver 'asyncpg' is not supported"),
        ("not a url", "not a database URL"),
    ],
)
def test_unsupported_urls_are_refused(url: str, message: str) -> None:
    with pytest.raises(UnsupportedDatabaseError, match=message):
        Registry.open(url)
