"""Migrations from an empty database and from the previous revision, data intact."""

from __future__ import annotations

import json
from datetime import UTC, datetime

import numpy as np
import sqlalchemy as sa
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext

from icocal.store import Registry, _calibrations, _entities, downgrade, head_revision, migrate
from icocal.store.backend import WRITE_OPTION, create_engine, parse_url
from icocal.store.schema import metadata
from tests.store.factories import BENCH, calibration


def _inspect(db_url: str) -> tuple[set[str], set[str]]:
    engine = create_engine(parse_url(db_url))
    try:
        inspector = sa.inspect(engine)
        tables = set(inspector.get_table_names())
        indexes = {i["name"] for i in inspector.get_indexes("calibrations") if i["name"]}
    finally:
        engine.dispose()
    return tables, indexes


def test_empty_database_migrates_to_head_matching_the_schema_module(db_url: str) -> None:
    with Registry.open(db_url) as registry:
        assert registry.schema_revision() == head_revision() == "0007"
    engine = create_engine(parse_url(db_url))
    try:
        with engine.connect() as connection:
            diffs = compare_metadata(MigrationContext.configure(connection), metadata)
    finally:
        engine.dispose()
    assert diffs == []  # the migrations build exactly what schema.py describes


def test_upgrade_from_revision_1_keeps_the_data(db_url: str) -> None:
    migrate(db_url, "0001")
    tables, indexes = _inspect(db_url)
    assert "raw_archives" not in tables and "calibrations" in tables
    assert "ix_calibrations_unit_id_sensor_calibrated_at" not in indexes

    # Data written while the database is at revision 1.
    now = datetime(2026, 2, 1, tzinfo=UTC)
    records = [calibration(f"r1-{i}", hours=i, scale=1 + i / 100) for i in range(5)]
    engine = create_engine(parse_url(db_url)).execution_options(**{WRITE_OPTION: True})
    try:
        with engine.begin() as c:
            _entities.ensure_bench(c, BENCH, "", now)
            _entities.ensure_unit(c, "SN-1", now)
            ids = [_calibrations.store(c, r, now) for r in records]
    finally:
        engine.dispose()

    with Registry.open(db_url) as registry:  # upgrades 0001 -> head
        assert registry.schema_revision() == head_revision()
        assert [c.calibration_id for c in registry.history("SN-1")] == ids
        assert [c.record for c in registry.history("SN-1")] == records
        assert registry.latest_accepted_all("SN-1")["accel"].record == records[-1]
        # What revision 2 added works on the upgraded database.
        session = registry.create_session(BENCH, {})
        info = registry.archive_raw(session.session_id, {"x": np.arange(10)})
        assert np.array_equal(registry.load_raw(info.archive_id)["x"], np.arange(10))
    tables, indexes = _inspect(db_url)
    assert "raw_archives" in tables
    assert "ix_calibrations_unit_id_sensor_calibrated_at" in indexes


def test_downgrade_to_revision_1_and_back_keeps_calibrations(db_url: str) -> None:
    with Registry.open(db_url) as registry:
        registry.ensure_bench(BENCH)
        registry.ensure_unit("SN-1")
        stored = registry.store_calibration(calibration("kept"))
    downgrade(db_url, "0001")
    assert "raw_archives" not in _inspect(db_url)[0]
    with Registry.open(db_url) as registry:
        assert registry.get_calibration(stored).record == calibration("kept")


def test_upgrade_from_revision_2_lists_old_sessions_by_serial(db_url: str) -> None:
    """Sessions stored before revision 3 name their units only in their settings; the
    upgrade copies them into session_units, so the serial filter finds them."""
    migrate(db_url, "0002")
    now = datetime(2026, 2, 1, tzinfo=UTC)
    engine = create_engine(parse_url(db_url)).execution_options(**{WRITE_OPTION: True})
    try:
        with engine.begin() as c:
            _entities.ensure_bench(c, BENCH, "", now)
            for serial in ("OLD-1", "OLD-2"):
                _entities.ensure_unit(c, serial, now)
            c.execute(
                sa.insert(sa.table(
                    "sessions", *(sa.column(n) for n in (
                        "session_id", "bench_id", "state", "settings", "created_at",
                        "updated_at",
                    ))
                )),
                [
                    {
                        "session_id": "old-session",
                        "bench_id": BENCH,
                        "state": "completed",
                        "settings": json.dumps({"serials": {"i2c-1/0x68": "OLD-1"}}),
                        "created_at": now.replace(tzinfo=None),
                        "updated_at": now.replace(tzinfo=None),
                    }
                ],
            )  # fmt: skip
    finally:
        engine.dispose()
    with Registry.open(db_url) as registry:
        assert registry.schema_revision() == head_revision()
        page = registry.session_page(serial="OLD-1")
        assert [s.session_id for s in page.sessions] == ["old-session"]
        assert page.sessions[0].serials == ("OLD-1",)
        assert registry.session_page(serial="OLD-2").sessions == []


def test_downgrade_to_revision_2_drops_bindings_and_keeps_calibrations(db_url: str) -> None:
    with Registry.open(db_url) as registry:
        registry.ensure_bench(BENCH)
        registry.ensure_unit("SN-1")
        kept = registry.store_calibration(calibration("kept"))
        registry.retire_calibration(kept, "bench fault")
    downgrade(db_url, "0002")
    tables, _ = _inspect(db_url)
    assert "unit_bindings" not in tables and "session_units" not in tables
    with Registry.open(db_url) as registry:  # back to head: the retirement went with 0003
        assert registry.get_calibration(kept).retired is None
        assert registry.get_calibration(kept).record == calibration("kept")
