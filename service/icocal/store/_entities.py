"""Benches, devices, units, sessions and face captures: the records around a calibration."""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from datetime import datetime
from typing import Any

import sqlalchemy as sa

from icocal.store._sql import insert_or_ignore
from icocal.store.errors import (
    IdempotencyConflictError,
    InvalidRecordError,
    InvalidTransitionError,
    SerialBoundElsewhereError,
    UnknownBenchError,
    UnknownDeviceError,
    UnknownSessionError,
    UnknownUnitError,
)
from icocal.store.records import (
    ACTIVE_SESSION_STATES,
    SESSION_STATES,
    TERMINAL_SESSION_STATES,
    Bench,
    Binding,
    ChipIdentity,
    Device,
    FaceCapture,
    Session,
    StoredFaceCapture,
    Unit,
    UnitAssignment,
    require_json_object,
    require_text,
)
from icocal.store.schema import (
    benches,
    devices,
    face_captures,
    session_units,
    sessions,
    unit_bindings,
    units,
)

# Which state a session may move to from each state (same-state writes are no-ops).
_NEXT_STATES = {
    "pending": {"running", "failed", "cancelled", "interrupted"},
    "running": {"completed", "failed", "cancelled", "interrupted"},
}


def ensure_bench(c: sa.Connection, bench_id: str, description: str, now: datetime) -> Bench:
    require_text("bench_id", bench_id)
    if not isinstance(description, str):
        raise InvalidRecordError(f"bench description must be a string, got {description!r}")
    values = {"bench_id": bench_id, "description": description, "created_at": now}
    insert_or_ignore(c, benches, values, ["bench_id"])
    return get_bench(c, bench_id)


def get_bench(c: sa.Connection, bench_id: str) -> Bench:
    row = c.execute(sa.select(benches).where(benches.c.bench_id == bench_id)).one_or_none()
    if row is None:
        raise UnknownBenchError(f"no bench {bench_id!r} in the registry (call ensure_bench first)")
    return Bench(row.bench_id, row.description, row.created_at)


def ensure_device(
    c: sa.Connection, bench_id: str, slot: str, fingerprint: str, now: datetime
) -> Device:
    require_text("slot", slot)
    require_text("fingerprint", fingerprint)
    get_bench(c, bench_id)
    values = {"bench_id": bench_id, "slot": slot, "fingerprint": fingerprint, "created_at": now}
    insert_or_ignore(c, devices, values, ["bench_id", "slot", "fingerprint"])
    row = c.execute(
        sa.select(devices).where(
            devices.c.bench_id == bench_id,
            devices.c.slot == slot,
            devices.c.fingerprint == fingerprint,
        )
    ).one()
    return _device(row)


def get_device(c: sa.Connection, device_id: int) -> Device:
    row = c.execute(sa.select(devices).where(devices.c.device_id == device_id)).one_or_none()
    if row is None:
        raise UnknownDeviceError(f"no device with id {device_id} in the registry")
    return _device(row)


def _device(row: sa.Row[Any]) -> Device:
    return Device(row.device_id, row.bench_id, row.slot, row.fingerprint, row.created_at)


def ensure_unit(c: sa.Connection, serial: str, now: datetime) -> Unit:
    require_text("serial", serial)
    insert_or_ignore(c, units, {"serial": serial, "created_at": now}, ["serial"])
    return get_unit(c, serial)


def list_unit_serials(c: sa.Connection) -> list[str]:
    """Every unit's serial, in the order the units were first stored."""
    return list(c.execute(sa.select(units.c.serial).order_by(units.c.unit_id)).scalars())


def get_unit(c: sa.Connection, serial: str) -> Unit:
    try:
        require_text("serial", serial)
    except InvalidRecordError as e:
        # As for sessions: a lookup of a serial no unit can carry finds nothing, and says why.
        raise UnknownUnitError(f"no unit with serial {serial!r} in the registry: {e}") from e
    row = c.execute(sa.select(units).where(units.c.serial == serial)).one_or_none()
    if row is None:
        raise UnknownUnitError(f"no unit with serial {serial!r} in the registry")
    return Unit(row.unit_id, row.serial, row.created_at)


def create_session(
    c: sa.Connection,
    bench_id: str,
    settings: object,
    session_id: str | None,
    now: datetime,
    *,
    assignments: Sequence[UnitAssignment] = (),
    bound_by: str | None = None,
) -> Session:
    get_bench(c, bench_id)
    clean = require_json_object("settings", settings)
    sid = require_text("session_id", session_id) if session_id is not None else str(uuid.uuid4())
    serials = [a.serial for a in assignments]
    if len(set(serials)) != len(serials):
        raise InvalidRecordError(f"a session calibrates each unit once; serials: {serials}")
    # Every binding is checked before anything is written, so a refused session leaves
    # no unit, binding or session row behind (and the transaction rolls back anyway).
    unit_ids = {a.serial: ensure_unit(c, a.serial, now).unit_id for a in assignments}
    changes = [_binding_change(c, unit_ids[a.serial], a) for a in assignments]
    values = {
        "session_id": sid,
        "bench_id": bench_id,
        "state": "pending",
        "settings": clean,
        "created_at": now,
        "updated_at": now,
    }
    insert_or_ignore(c, sessions, values, ["session_id"])
    session = get_session(c, sid)
    if session.bench_id != bench_id or session.settings != clean:
        raise IdempotencyConflictError(f"session {sid}", sid, ["bench_id", "settings"])
    for assignment, change in zip(assignments, changes, strict=True):
        unit_id = unit_ids[assignment.serial]
        row = {
            "session_id": sid,
            "unit_id": unit_id,
            "slot": assignment.slot,
            "who_am_i": assignment.chip.who_am_i,
            "fingerprint": assignment.chip.fingerprint,
        }
        insert_or_ignore(c, session_units, row, ["session_id", "unit_id"])
        if change is not None:
            c.execute(
                sa.insert(unit_bindings).values(
                    unit_id=unit_id,
                    kind=change,
                    who_am_i=assignment.chip.who_am_i,
                    fingerprint=assignment.chip.fingerprint,
                    session_id=sid,
                    bench_id=bench_id,
                    slot=assignment.slot,
                    bound_by=bound_by,
                    bound_at=now,
                )
            )
    return get_session(c, sid)


def _binding_change(c: sa.Connection, unit_id: int, assignment: UnitAssignment) -> str | None:
    """ "bound" (first chip), "rebound" (another chip, asked for), or None (same chip)."""
    if not assignment.chip.known:
        return None  # nothing to bind to (a chip that reports no identity)
    current = _current_binding(c, unit_id)
    if current is None:
        return "bound"
    if current.chip == assignment.chip:
        return None
    if not assignment.rebind:
        raise SerialBoundElsewhereError(
            assignment.serial, current.chip.label(), assignment.chip.label(), current.session_id
        )
    return "rebound"


_BINDINGS = sa.select(unit_bindings, units.c.serial).join(
    units, units.c.unit_id == unit_bindings.c.unit_id
)


def _current_binding(c: sa.Connection, unit_id: int) -> Binding | None:
    row = c.execute(
        _BINDINGS.where(unit_bindings.c.unit_id == unit_id)
        .order_by(unit_bindings.c.binding_id.desc())
        .limit(1)
    ).one_or_none()
    return None if row is None else _binding(row)


def _binding(row: sa.Row[Any]) -> Binding:
    return Binding(
        binding_id=row.binding_id,
        serial=row.serial,
        kind=row.kind,
        chip=ChipIdentity(row.who_am_i, row.fingerprint),
        session_id=row.session_id,
        bench_id=row.bench_id,
        slot=row.slot,
        bound_by=row.bound_by,
        bound_at=row.bound_at,
    )


def list_bindings(c: sa.Connection, serial: str) -> list[Binding]:
    """Every binding of the unit, oldest first; the last is the one in force."""
    unit = get_unit(c, serial)
    rows = c.execute(
        _BINDINGS.where(unit_bindings.c.unit_id == unit.unit_id).order_by(
            unit_bindings.c.binding_id
        )
    )
    return [_binding(r) for r in rows]


def get_session(c: sa.Connection, session_id: str) -> Session:
    try:
        require_text("session_id", session_id)
    except InvalidRecordError as e:
        # A lookup, not a write: an id that could never have been stored names no session,
        # which is a 404 for whoever asked, with the reason it cannot exist.
        raise UnknownSessionError(
            f"no session {session_id!r} in the registry: {e}", session_id
        ) from e
    row = c.execute(sa.select(sessions).where(sessions.c.session_id == session_id)).one_or_none()
    if row is None:
        raise UnknownSessionError(f"no session {session_id!r} in the registry", session_id)
    return _session(row, session_serials(c, [session_id]).get(session_id, ()))


def session_serials(c: sa.Connection, session_ids: Sequence[str]) -> dict[str, tuple[str, ...]]:
    """The serials each session calibrates, sorted, in one query."""
    if not session_ids:
        return {}
    rows = c.execute(
        sa.select(session_units.c.session_id, units.c.serial)
        .join(units, units.c.unit_id == session_units.c.unit_id)
        .where(session_units.c.session_id.in_(list(session_ids)))
        .order_by(units.c.serial)
    )
    out: dict[str, list[str]] = {}
    for row in rows:
        out.setdefault(row.session_id, []).append(row.serial)
    return {k: tuple(v) for k, v in out.items()}


def _session(row: sa.Row[Any], serials: tuple[str, ...] = ()) -> Session:
    return Session(
        session_id=row.session_id,
        bench_id=row.bench_id,
        state=row.state,
        settings=dict(row.settings),
        created_at=row.created_at,
        updated_at=row.updated_at,
        started_at=row.started_at,
        finished_at=row.finished_at,
        state_reason=row.state_reason,
        serials=serials,
    )


def set_session_state(
    c: sa.Connection, session_id: str, state: str, reason: str | None, now: datetime
) -> Session:
    if state not in SESSION_STATES:
        raise InvalidRecordError(
            f"session state must be one of {', '.join(SESSION_STATES)}: {state!r}"
        )
    current = get_session(c, session_id)
    if current.state == state:
        return current
    if state not in _NEXT_STATES.get(current.state, set()):
        raise InvalidTransitionError(
            f"session {session_id} cannot go from {current.state!r} to {state!r}"
        )
    values: dict[str, Any] = {"state": state, "updated_at": now, "state_reason": reason}
    if state == "running":
        values["started_at"] = now
    if state in TERMINAL_SESSION_STATES:
        values["finished_at"] = now
    # The state in the WHERE clause makes a concurrent change lose cleanly instead of mixing.
    changed = c.execute(
        sa.update(sessions)
        .where(sessions.c.session_id == session_id, sessions.c.state == current.state)
        .values(**values)
    ).rowcount
    if changed != 1:
        raise InvalidTransitionError(f"session {session_id} changed state concurrently; retry")
    return get_session(c, session_id)


def list_sessions(
    c: sa.Connection, bench_id: str | None, state: str | None, limit: int
) -> list[Session]:
    if state is not None and state not in SESSION_STATES:
        raise InvalidRecordError(
            f"session state must be one of {', '.join(SESSION_STATES)}: {state!r}"
        )
    if limit < 1:
        raise InvalidRecordError(f"limit must be at least 1, got {limit}")
    query = sa.select(sessions)
    if bench_id is not None:
        query = query.where(sessions.c.bench_id == bench_id)
    if state is not None:
        query = query.where(sessions.c.state == state)
    query = query.order_by(sessions.c.created_at.desc(), sessions.c.session_id.desc())
    rows = list(c.execute(query.limit(limit)))
    serials = session_serials(c, [r.session_id for r in rows])
    return [_session(r, serials.get(r.session_id, ())) for r in rows]


def mark_interrupted(c: sa.Connection, bench_id: str, reason: str, now: datetime) -> list[Session]:
    get_bench(c, bench_id)
    active = sessions.c.state.in_(sorted(ACTIVE_SESSION_STATES))
    ids = list(
        c.execute(
            sa.select(sessions.c.session_id).where(sessions.c.bench_id == bench_id, active)
        ).scalars()
    )
    if ids:
        c.execute(
            sa.update(sessions)
            .where(sessions.c.session_id.in_(ids), active)
            .values(state="interrupted", state_reason=reason, updated_at=now, finished_at=now)
        )
    return [get_session(c, sid) for sid in ids]


def add_face_capture(c: sa.Connection, capture: FaceCapture) -> StoredFaceCapture:
    session = get_session(c, capture.session_id)
    device = get_device(c, capture.device_id)
    if device.bench_id != session.bench_id:
        raise InvalidRecordError(
            f"device {device.device_id} is on bench {device.bench_id!r}, "
            f"session {session.session_id} on bench {session.bench_id!r}"
        )
    key = (
        face_captures.c.session_id == capture.session_id,
        face_captures.c.device_id == capture.device_id,
        face_captures.c.face == capture.face,
    )
    last = c.execute(
        sa.select(face_captures).where(*key).order_by(face_captures.c.attempt.desc()).limit(1)
    ).one_or_none()
    if last is not None:
        previous = _capture(last)
        if previous.capture == capture:
            return previous  # the same capture delivered again
    attempt = 1 if last is None else last.attempt + 1
    new_id = c.execute(
        sa.insert(face_captures)
        .values(
            session_id=capture.session_id,
            device_id=capture.device_id,
            face=capture.face,
            attempt=attempt,
            stats=capture.stats,
            captured_at=capture.captured_at,
        )
        .returning(face_captures.c.capture_id)
    ).scalar_one()
    return StoredFaceCapture(new_id, attempt, capture)


def list_face_captures(
    c: sa.Connection, session_id: str, device_id: int | None
) -> list[StoredFaceCapture]:
    get_session(c, session_id)
    query = sa.select(face_captures).where(face_captures.c.session_id == session_id)
    if device_id is not None:
        query = query.where(face_captures.c.device_id == device_id)
    order = (face_captures.c.device_id, face_captures.c.face, face_captures.c.attempt)
    return [_capture(r) for r in c.execute(query.order_by(*order))]


def _capture(row: sa.Row[Any]) -> StoredFaceCapture:
    capture = FaceCapture(
        session_id=row.session_id,
        device_id=row.device_id,
        face=row.face,
        stats=dict(row.stats),
        captured_at=row.captured_at,
    )
    return StoredFaceCapture(row.capture_id, row.attempt, capture)
