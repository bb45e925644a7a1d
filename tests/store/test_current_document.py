"""The stored current document is the slow path's rendering of the same state, in every
state a write can leave a unit in, on both backends; and a reader never sees it behind
a store that has returned."""

from __future__ import annotations

import dataclasses
import json
import threading
from datetime import timedelta

import pytest
import sqlalchemy as sa
from sqlalchemy.pool import NullPool

from icocal.exports import calibration_set_document, refusal, render
from icocal.store import (
    ChipIdentity,
    CurrentDocument,
    NoCalibrationError,
    Registry,
    Renderer,
    UnitAssignment,
    downgrade,
    migrate,
)
from icocal.store.backend import create_engine, parse_url
from tests.store.factories import BENCH, T0, calibration, seed

CHIP_A = ChipIdentity(0x73, "b0b1b2")
CHIP_B = ChipIdentity(0x73, "a9aaab")
SENSORS = ("accel", "gyro", "mag")


def _session(
    registry: Registry, name: str, serial: str = "SN-1", *, chip: ChipIdentity = CHIP_A
) -> str:
    assignment = UnitAssignment(serial, "slot-0", chip, rebind=chip is CHIP_B)
    return registry.create_session(
        BENCH, {"name": name}, session_id=name, assignments=[assignment]
    ).session_id


def _store(
    registry: Registry,
    session_id: str,
    hours: float,
    *,
    serial: str = "SN-1",
    sensors: tuple[str, ...] = SENSORS,
    failed: tuple[str, ...] = (),
) -> list[int]:
    records = [
        calibration(
            f"{session_id}/{serial}/{sensor}",
            serial,
            sensor=sensor,  # type: ignore[arg-type]
            hours=hours,
            accepted=sensor not in failed,
            session_id=session_id,
            scale=1.0 + hours / 100,
        )
        for sensor in sensors
    ]
    return registry.store_calibrations(records)


def _slow(registry: Registry, serial: str) -> tuple[int, str] | None:
    """What the slow path answers for the current fetch, from the records."""
    try:
        chosen = registry.current_calibration(serial)
    except NoCalibrationError:
        return None
    refused = refusal(chosen)
    if refused is not None:
        return 409, json.dumps(refused)
    return 200, render(calibration_set_document(chosen), "json")


def _assert_stored_is_slow(registry: Registry, serial: str = "SN-1") -> CurrentDocument | None:
    stored = registry.current_document(serial)
    slow = _slow(registry, serial)
    if slow is None:
        assert stored is None
        return None
    assert stored is not None
    assert stored.renderer == registry.renderer.stamp
    assert (stored.status, stored.body) == slow
    return stored


def _session_of(stored: CurrentDocument) -> str:
    document = json.loads(stored.body)
    if stored.status == 409:
        return str(document["extensions"]["session_id"])
    sessions = {s["session_id"] for s in document["sensors"].values()}
    assert sessions == {document["session_id"]}  # never mixed
    return str(document["session_id"])


def test_every_write_leaves_the_slow_paths_answer_stored(registry: Registry) -> None:
    seed(registry)
    assert _assert_stored_is_slow(registry) is None  # a unit without a calibration: no row

    _store(registry, _session(registry, "S1"), 1)  # accepted
    first = _assert_stored_is_slow(registry)
    assert first is not None and first.status == 200 and _session_of(first) == "S1"

    failed_ids = _store(registry, _session(registry, "S2"), 2, failed=("gyro",))
    stored = _assert_stored_is_slow(registry)  # the latest verdict failed: a refusal
    assert stored is not None and stored.status == 409 and _session_of(stored) == "S2"
    assert json.loads(stored.body)["extensions"]["failures"] == {"gyro": ["residual_too_large"]}

    for calibration_id in failed_ids:  # retired: the session before is current again
        registry.retire_calibration(calibration_id, "bad fixture")
    assert _assert_stored_is_slow(registry) == first

    # A session that stored only the accelerometer: current alone, never mixed with S1's.
    _store(registry, _session(registry, "S3"), 3, sensors=("accel",))
    stored = _assert_stored_is_slow(registry)
    assert stored is not None and list(json.loads(stored.body)["sensors"]) == ["accel"]

    # Rebound to another chip, then calibrated there.
    _store(registry, _session(registry, "S4", chip=CHIP_B), 4)
    assert registry.bindings("SN-1")[-1].chip == CHIP_B
    stored = _assert_stored_is_slow(registry)
    assert stored is not None and _session_of(stored) == "S4"

    # A refit of the current session (stored while it is current, naming its source).
    refit = [
        dataclasses.replace(
            calibration(f"refit/{s}", sensor=s, hours=5, session_id="S5"),  # type: ignore[arg-type]
            provenance=dataclasses.replace(calibration("x").provenance, source_session_id="S4"),
        )
        for s in SENSORS
    ]
    _session(registry, "S5", chip=CHIP_B)
    registry.store_calibrations(refit, while_current=("SN-1", "S4"))
    stored = _assert_stored_is_slow(registry)
    assert stored is not None and _session_of(stored) == "S5"

    # Re-delivered results change nothing; a lone calibration outside any session does.
    registry.store_calibrations(refit)
    assert _assert_stored_is_slow(registry) == stored
    registry.store_calibration(calibration("lone", sensor="mag", hours=6))
    stored = _assert_stored_is_slow(registry)
    assert stored is not None and list(json.loads(stored.body)["sensors"]) == ["mag"]

    # Everything retired: no current calibration, no row.
    for entry in registry.history("SN-1"):
        if entry.retired is None:
            registry.retire_calibration(entry.calibration_id, "withdrawn")
    assert _assert_stored_is_slow(registry) is None


def test_writes_for_one_unit_leave_the_others_alone(registry: Registry) -> None:
    seed(registry, ("SN-1", "SN-2"))
    _store(registry, _session(registry, "S1"), 1)
    registry.create_session(
        BENCH, {}, session_id="S2", assignments=[UnitAssignment("SN-2", "slot-1", CHIP_B)]
    )
    _store(registry, "S2", 2, serial="SN-2", failed=("mag",))
    one, two = registry.current_document("SN-1"), registry.current_document("SN-2")
    assert one is not None and one.status == 200
    assert two is not None and two.status == 409
    _assert_stored_is_slow(registry, "SN-1")
    _assert_stored_is_slow(registry, "SN-2")
    assert registry.current_document("SN-unknown") is None


def test_a_document_of_another_renderer_is_rendered_again(db_url: str) -> None:
    old = Renderer("format 1; icocal 0.0.1", lambda chosen: (200, "{}\n"))
    with Registry.open(db_url, renderer=old) as registry:
        seed(registry)
        _store(registry, _session(registry, "S1"), 1)
        assert registry.current_document("SN-1") == CurrentDocument("SN-1", old.stamp, 200, "{}\n")
    with Registry.open(db_url) as registry:  # the upgraded software
        stale = registry.current_document("SN-1")
        assert stale is not None and stale.renderer != registry.renderer.stamp
        fresh = registry.refresh_current_document("SN-1")
        assert fresh == registry.current_document("SN-1")
        assert _assert_stored_is_slow(registry) == fresh
        assert registry.refresh_current_document("SN-unknown") is None


def test_units_stored_before_revision_7_are_rendered_on_demand(db_url: str) -> None:
    with Registry.open(db_url) as registry:
        seed(registry)
        _store(registry, _session(registry, "S1"), 1)
        expected = registry.current_document("SN-1")
    downgrade(db_url, "0006")  # as if stored by the software before this table
    migrate(db_url)
    with Registry.open(db_url) as registry:
        assert registry.current_document("SN-1") is None  # nothing lost: not rendered yet
        assert registry.refresh_current_document("SN-1") == expected
        assert registry.current_document("SN-1") == expected


def test_a_reader_never_sees_a_document_behind_a_returned_store(registry: Registry) -> None:
    seed(registry)
    sessions = [f"S{i:02d}" for i in range(12)]
    for name in sessions:
        _session(registry, name)
    committed = -1  # index of the last session whose store has returned
    observed: list[tuple[int, CurrentDocument]] = []
    truth: dict[int, CurrentDocument] = {}
    problems: list[str] = []
    done = threading.Event()

    def read() -> None:
        while not done.is_set():
            before = committed
            stored = registry.current_document("SN-1")
            if stored is None:
                if before >= 0:
                    problems.append(f"no document after session {before} stored")
                continue
            index = sessions.index(_session_of(stored))
            if index < before:
                problems.append(f"session {index} served after session {before} stored")
            observed.append((index, stored))

    readers = [threading.Thread(target=read) for _ in range(2)]
    for thread in readers:
        thread.start()
    try:
        for index, name in enumerate(sessions):
            # Every third session fails: the refusal is a state like any other.
            _store(registry, name, index, failed=("mag",) if index % 3 == 2 else ())
            committed = index
            found = registry.current_document("SN-1")
            assert found is not None
            truth[index] = found
    finally:
        done.set()
        for thread in readers:
            thread.join()
    assert problems == []
    assert observed  # the readers did read while the stores went on
    for index, stored in observed:
        assert stored == truth[index]  # whole: exactly what that store committed
    _assert_stored_is_slow(registry)


@pytest.mark.parametrize("rounds", [10])
def test_concurrent_stores_for_one_unit_leave_the_newest_document(
    registry: Registry, rounds: int
) -> None:
    """Two writers store sessions of one unit at once (benches sharing a registry); the
    stored document ends as the slow path's answer, whichever commits last."""
    seed(registry)
    names = [f"W{w}-{i}" for i in range(rounds) for w in (0, 1)]
    for name in names:
        _session(registry, name)
    errors: list[BaseException] = []

    def write(worker: int) -> None:
        try:
            for i in range(rounds):
                # The later session in calibration time alternates between the workers.
                hours = 2 * i + (worker if i % 2 == 0 else 1 - worker)
                _store(registry, f"W{worker}-{i}", hours)
        except BaseException as exc:  # reported below
            errors.append(exc)

    threads = [threading.Thread(target=write, args=(w,)) for w in (0, 1)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert errors == []
    stored = _assert_stored_is_slow(registry)
    assert stored is not None
    newest = max(registry.history("SN-1"), key=lambda c: c.record.calibrated_at)
    assert _session_of(stored) == newest.record.session_id
    assert newest.record.calibrated_at == T0 + timedelta(hours=2 * rounds - 1)


@pytest.mark.postgres
def test_a_connection_the_server_dropped_is_opened_again(db_url: str) -> None:
    if not db_url.startswith("postgresql"):
        pytest.skip("PostgreSQL only")
    with Registry.open(db_url) as registry:
        seed(registry)
        _store(registry, _session(registry, "S1"), 1)
        expected = registry.current_document("SN-1")
        assert expected is not None
        # This thread's reader connection (only its server process id is looked at).
        pid = registry._documents._local.pg.info.backend_pid
        engine = sa.create_engine(db_url, poolclass=NullPool)
        try:
            with engine.begin() as c:  # the server restarting, as far as the reader knows
                ended = c.execute(sa.text("SELECT pg_terminate_backend(:pid)"), {"pid": pid})
                assert ended.scalar_one() is True
        finally:
            engine.dispose()
        assert registry.current_document("SN-1") == expected


def test_writes_by_software_that_knows_no_documents_make_the_row_go(db_url: str) -> None:
    # A daemon of an earlier release on a shared registry stores and retires calibrations
    # without knowing of current_documents (benches upgraded one at a time). Its writes,
    # done here in plain SQL as it would do them, must not leave the line served the
    # answer from before them: the table's triggers forget the unit's row, and the next
    # fetch renders what is really current.
    with Registry.open(db_url) as registry:
        seed(registry)
        _store(registry, _session(registry, "S1"), 1)
        _store(registry, _session(registry, "S2"), 2)
        before = _assert_stored_is_slow(registry)
        assert before is not None and _session_of(before) == "S2"
        newest = max(entry.calibration_id for entry in registry.history("SN-1"))
        engine = create_engine(parse_url(db_url))
        try:
            calibrations = sa.Table("calibrations", sa.MetaData(), autoload_with=engine)
            by_id = calibrations.c.calibration_id == newest
            with engine.begin() as c:  # the earlier release's retire
                c.execute(sa.update(calibrations).where(by_id).values(retired_at=T0))
            assert registry.current_document("SN-1") is None
            retired = registry.refresh_current_document("SN-1")
            assert retired is not None and retired != before
            assert _assert_stored_is_slow(registry) == retired

            with engine.begin() as c:  # the earlier release's store: a copy of a row
                row = dict(c.execute(sa.select(calibrations).where(by_id)).mappings().one())
                row.pop("calibration_id")
                row.update(idempotency_key="earlier-release/SN-1", retired_at=None)
                c.execute(sa.insert(calibrations).values(**row))
            assert registry.current_document("SN-1") is None
            assert registry.refresh_current_document("SN-1") == _assert_stored_is_slow(registry)
        finally:
            engine.dispose()


def test_a_document_that_cannot_be_rendered_costs_no_stored_results(db_url: str) -> None:
    def broken(chosen: object) -> tuple[int, str]:
        raise ValueError("a renderer bug")

    with Registry.open(db_url, renderer=Renderer("broken", broken)) as registry:
        seed(registry)
        ids = _store(registry, _session(registry, "S1"), 1)
        assert len(ids) == 3
        assert {entry.calibration_id for entry in registry.history("SN-1")} == set(ids)
        assert registry.current_document("SN-1") is None  # no row: the full path answers
        assert registry.current_calibration("SN-1").session_id == "S1"
