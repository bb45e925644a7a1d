"""The unit's current calibration is one session's, retirements, and the session list."""

from __future__ import annotations

from datetime import timedelta

import pytest

from icocal.store import (
    CalibrationRetiredError,
    ChipIdentity,
    CurrentChangedError,
    InvalidCursorError,
    NoCalibrationError,
    Registry,
    SerialBoundElsewhereError,
    UnitAssignment,
    UnknownSessionError,
    UnknownUnitError,
)
from tests.store.factories import BENCH, T0, calibration, seed

CHIP_A = ChipIdentity(0x73, "b0b1b2")
CHIP_B = ChipIdentity(0x73, "a9aaab")


def _session(registry: Registry, name: str, *serials: str, chip: ChipIdentity = CHIP_A) -> str:
    assignments = [UnitAssignment(s, f"slot-{i}", chip) for i, s in enumerate(serials)]
    return registry.create_session(
        BENCH, {"name": name}, session_id=name, assignments=assignments
    ).session_id


def _store_session(
    registry: Registry,
    session_id: str,
    hours: float,
    *,
    failed: tuple[str, ...] = (),
    serial: str = "SN-1",
) -> list[int]:
    records = [
        calibration(
            f"{session_id}/{serial}/{sensor}",
            serial,
            sensor=sensor,
            hours=hours,
            accepted=sensor not in failed,
            session_id=session_id,
            scale=1.0 + hours / 100,
        )
        for sensor in ("accel", "gyro", "mag")
    ]
    return registry.store_calibrations(records)


def test_current_is_the_latest_session_whole_and_a_failure_is_not_hidden(
    registry: Registry,
) -> None:
    seed(registry)
    first = _session(registry, "s-1", "SN-1")
    good = _store_session(registry, first, 1)
    current = registry.current_calibration("SN-1")
    assert current.selection == "current" and current.session_id == first
    assert [c.calibration_id for c in current.calibrations.values()] == good
    assert current.accepted and current.failures == {}

    second = _session(registry, "s-2", "SN-1")
    _store_session(registry, second, 2, failed=("mag",))
    current = registry.current_calibration("SN-1")
    # Not accel and gyro from s-2 with mag from s-1: the whole of s-2, failure included.
    assert current.session_id == second
    assert {c.record.session_id for c in current.calibrations.values()} == {second}
    assert current.failures == {"mag": ("residual_too_large",)}
    assert not current.accepted

    # The accepted set stays reachable by name, and the mixed view only on request.
    explicit = registry.session_calibration("SN-1", first)
    assert explicit.selection == "session" and explicit.accepted
    assert [c.calibration_id for c in explicit.calibrations.values()] == good
    mixed = registry.mixed_calibration("SN-1")
    assert mixed.selection == "mixed" and mixed.session_id is None
    assert mixed.calibrations["mag"].calibration_id == good[2]
    assert mixed.calibrations["accel"].record.session_id == second
    assert len(registry.history("SN-1")) == 6


def test_a_session_with_fewer_sensors_is_current_with_those_only(registry: Registry) -> None:
    seed(registry)
    _store_session(registry, _session(registry, "s-1", "SN-1"), 1)
    later = _session(registry, "s-2", "SN-1")
    registry.store_calibrations([calibration("s-2/accel", hours=2, session_id=later)])
    current = registry.current_calibration("SN-1")
    assert current.session_id == later and list(current.calibrations) == ["accel"]


def test_retiring_the_failed_session_makes_the_previous_one_current(registry: Registry) -> None:
    seed(registry)
    first = _session(registry, "s-1", "SN-1")
    _store_session(registry, first, 1)
    failed_ids = _store_session(registry, _session(registry, "s-2", "SN-1"), 2, failed=("gyro",))
    for cid in failed_ids:
        retired = registry.retire_calibration(cid, "bench fault", retired_by="admin-anna")
        assert retired.retired is not None
        assert (retired.retired.reason, retired.retired.retired_by) == ("bench fault", "admin-anna")
    assert registry.current_calibration("SN-1").session_id == first
    with pytest.raises(CalibrationRetiredError, match="already retired"):
        registry.retire_calibration(failed_ids[0], "again")
    history = registry.history("SN-1")
    assert [c.retired is not None for c in history] == [False] * 3 + [True] * 3
    with pytest.raises(NoCalibrationError):
        registry.session_calibration("SN-1", "s-2")  # nothing of it is in force


def test_bad_lookups_name_what_is_missing(registry: Registry) -> None:
    seed(registry, ("SN-1", "SN-2"))
    with pytest.raises(UnknownUnitError):
        registry.current_calibration("SN-404")
    with pytest.raises(NoCalibrationError):
        registry.current_calibration("SN-2")
    with pytest.raises(UnknownSessionError):
        registry.session_calibration("SN-1", "no-such-session")
    other = _session(registry, "s-other", "SN-2")
    _store_session(registry, other, 1, serial="SN-2")
    with pytest.raises(NoCalibrationError, match="s-other"):
        registry.session_calibration("SN-1", other)


def test_a_serial_stays_on_its_chip_unless_rebound(registry: Registry) -> None:
    seed(registry)
    _session(registry, "s-1", "SN-1", chip=CHIP_A)
    _session(registry, "s-2", "SN-1", chip=CHIP_A)  # the same chip: nothing changes
    before = (registry.bindings("SN-1"), registry.session_page().sessions)
    with pytest.raises(SerialBoundElsewhereError, match="rebind") as refused:
        _session(registry, "s-3", "SN-1", "SN-NEW", chip=CHIP_B)
    assert refused.value.bound_session_id == "s-1"
    # Refused whole: no session, no new unit, no binding.
    assert (registry.bindings("SN-1"), registry.session_page().sessions) == before
    with pytest.raises(UnknownUnitError):
        registry.get_unit("SN-NEW")

    registry.create_session(
        BENCH,
        {},
        session_id="s-4",
        assignments=[UnitAssignment("SN-1", "slot-9", CHIP_B, rebind=True)],
        bound_by="admin-anna",
    )
    history = registry.bindings("SN-1")
    assert [(b.kind, b.chip, b.session_id) for b in history] == [
        ("bound", CHIP_A, "s-1"),
        ("rebound", CHIP_B, "s-4"),
    ]
    assert history[-1].bound_by == "admin-anna" and history[-1].slot == "slot-9"


def test_session_pages_filter_and_continue_without_repeats(db_url: str) -> None:
    now = [T0]

    def clock() -> object:
        now[0] += timedelta(minutes=1)
        return now[0]

    with Registry.open(db_url, clock=clock) as registry:  # type: ignore[arg-type]
        seed(registry, ("SN-1", "SN-2"))
        ids = [_session(registry, f"s-{i:02d}", "SN-1" if i % 2 else "SN-2") for i in range(7)]
        registry.set_session_state("s-03", "running")
        seen, cursor = [], None
        while True:
            page = registry.session_page(limit=3, cursor=cursor)
            seen += [s.session_id for s in page.sessions]
            cursor = page.next_cursor
            if cursor is None:
                break
        assert seen == ids[::-1]
        odd = registry.session_page(serial="SN-1")
        assert [s.session_id for s in odd.sessions] == ["s-05", "s-03", "s-01"]
        assert all(s.serials == ("SN-1",) for s in odd.sessions)
        assert [s.session_id for s in registry.session_page(states=["running"]).sessions] == [
            "s-03"
        ]
        created = {s.session_id: s.created_at for s in registry.session_page().sessions}
        window = registry.session_page(
            created_after=created["s-01"], created_before=created["s-03"]
        )
        assert [s.session_id for s in window.sessions] == ["s-02", "s-01"]
        with pytest.raises(InvalidCursorError):
            registry.session_page(cursor="not-a-cursor")
        with pytest.raises(UnknownUnitError):
            registry.session_page(serial="SN-404")


def test_a_store_made_while_a_session_is_current_is_refused_once_another_is(
    registry: Registry,
) -> None:
    seed(registry)
    first = _session(registry, "s-1", "SN-1")
    _store_session(registry, first, 1)
    again = [
        calibration(f"s-1/again/{s}", "SN-1", sensor=s, hours=1.5, session_id=first)
        for s in ("accel", "gyro", "mag")
    ]
    # While s-1 is current the conditional store goes through...
    stored = registry.store_calibrations(again[:1], while_current=("SN-1", first))
    assert registry.current_calibration("SN-1").calibrations["accel"].calibration_id == stored[0]
    second = _session(registry, "s-2", "SN-1")
    _store_session(registry, second, 2)
    before = registry.history("SN-1")
    # ... and once s-2 stored, it is refused whole, naming both sessions.
    with pytest.raises(CurrentChangedError, match="session s-2, not s-1"):
        registry.store_calibrations(again[1:], while_current=("SN-1", first))
    assert registry.history("SN-1") == before
    assert registry.current_calibration("SN-1").session_id == second
