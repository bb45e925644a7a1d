"""The line's fetch reads: the current set in one statement, quality parsed from its text."""

from __future__ import annotations

import contextlib
import dataclasses
import json
from collections.abc import Iterator
from typing import Any

import sqlalchemy as sa
from sqlalchemy import event

from icocal.quality import FitFailure, quality_json, stored_quality
from icocal.store import Registry
from tests.store.factories import calibration, quality, seed


@contextlib.contextmanager
def _statements(registry: Registry) -> Iterator[list[str]]:
    """The SQL the registry's engine sends while the block runs."""
    seen: list[str] = []

    def record(_c: Any, _cursor: Any, statement: str, *_: Any) -> None:
        seen.append(statement)

    engine = registry._engine
    event.listen(engine, "before_cursor_execute", record)
    try:
        yield seen
    finally:
        event.remove(engine, "before_cursor_execute", record)


def test_the_current_set_is_one_statement_without_a_transaction(registry: Registry) -> None:
    seed(registry)
    registry.create_session("bench-1", {}, session_id="s-1")
    for sensor in ("accel", "gyro", "mag"):
        registry.store_calibration(
            calibration(f"s-1/{sensor}", sensor=sensor, hours=1, session_id="s-1")
        )
    with _statements(registry) as seen:
        current = registry.current_calibration("SN-1")
    assert [s.split()[0] for s in seen] == ["WITH"]  # no BEGIN, no second query
    assert current.session_id == "s-1" and list(current.calibrations) == ["accel", "gyro", "mag"]
    # The pooled connection is left outside any transaction for the next reader.
    with registry._engine.connect() as connection:
        raw: Any = connection.connection.dbapi_connection
        in_transaction = (
            raw.in_transaction
            if registry.backend == "sqlite"
            else raw.info.transaction_status.name != "IDLE"
        )
        assert not in_transaction


def test_a_calibration_outside_any_session_stands_alone_in_the_one_statement(
    registry: Registry,
) -> None:
    seed(registry)
    registry.create_session("bench-1", {}, session_id="s-1")
    registry.store_calibration(calibration("s-1/gyro", sensor="gyro", hours=1, session_id="s-1"))
    alone = registry.store_calibration(calibration("alone", sensor="accel", hours=2))
    current = registry.current_calibration("SN-1")
    assert current.session_id is None
    assert [c.calibration_id for c in current.calibrations.values()] == [alone]


def test_quality_from_row_text_is_what_the_tolerant_dict_read_gives() -> None:
    reports = [quality("accel"), quality("mag"), quality("gyro"), FitFailure(error="no fit")]
    for sensor, report in zip(("accel", "mag", "gyro", "mag"), reports, strict=True):
        data = quality_json(report)
        newer = {**data, "added_by_a_later_version": [1, 2]}
        for stored in (data, newer):
            text = json.dumps(stored)
            from_text = stored_quality(text, sensor)
            assert from_text == stored_quality(stored) == report
            assert type(from_text) is type(report)
    # A report of the other shape than its sensor's usual one still reads as itself.
    gyro_text = json.dumps(quality_json(quality("gyro")))
    assert stored_quality(gyro_text, "accel") == quality("gyro")


def test_a_record_read_back_equals_the_record_stored(registry: Registry) -> None:
    seed(registry)
    record = dataclasses.replace(calibration("k", sensor="mag"), device_id=None)
    stored_id = registry.store_calibration(record)
    read = registry.get_calibration(stored_id).record
    assert read == record
    assert read.content() == record.content()
    assert all(isinstance(v, float) for row in read.K for v in row)
    assert read.calibrated_at.utcoffset() is not None
    with registry._read() as c:
        text = c.execute(
            sa.text("SELECT CAST(quality AS TEXT) FROM calibrations WHERE calibration_id = :i"),
            {"i": stored_id},
        ).scalar_one()
    assert json.loads(text) == quality_json(record.quality)
