"""A result delivered twice is stored once; a conflicting re-delivery is refused."""

from __future__ import annotations

import dataclasses

import pytest
import sqlalchemy as sa

from icocal.store import IdempotencyConflictError, Registry
from tests.store.factories import calibration, provenance, seed


def _rows(db_url: str) -> int:
    engine = sa.create_engine(db_url)
    try:
        with engine.connect() as c:
            return int(c.execute(sa.text("SELECT count(*) FROM calibrations")).scalar_one())
    finally:
        engine.dispose()


def test_second_delivery_returns_the_same_id_and_stores_nothing(
    registry: Registry, db_url: str
) -> None:
    seed(registry)
    record = calibration("session-1/device-0/accel")
    first = registry.store_calibration(record)
    # An equal record built again from scratch (as a retried HTTP call would) is a duplicate.
    assert registry.store_calibration(calibration("session-1/device-0/accel")) == first
    assert _rows(db_url) == 1
    assert len(registry.history("SN-1")) == 1


def test_same_key_different_content_is_a_conflict_naming_the_fields(registry: Registry) -> None:
    seed(registry)
    record = calibration("k")
    stored_id = registry.store_calibration(record)
    changed = dataclasses.replace(
        record,
        b=(0.0, 0.0, 0.0),
        provenance=dataclasses.replace(provenance(), software_version="0.2.0"),
    )
    with pytest.raises(IdempotencyConflictError) as info:
        registry.store_calibration(changed)
    assert info.value.fields == ("b", "provenance.software_version")
    assert info.value.existing_id == stored_id
    assert "'k'" in str(info.value)
    # The original is untouched.
    assert registry.get_calibration(stored_id).record == record
