"""Storing calibrations (idempotent, in one transaction) and the queries the API serves."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from datetime import datetime
from typing import Any

import sqlalchemy as sa

from icocal.quality import quality_json, stored_quality
from icocal.store._entities import get_bench, get_device, get_session, get_unit
from icocal.store._sql import insert_or_ignore
from icocal.store.errors import (
    CalibrationRetiredError,
    CurrentChangedError,
    IdempotencyConflictError,
    InvalidRecordError,
    NoCalibrationError,
    UnknownCalibrationError,
)
from icocal.store.records import (
    AcquisitionSetup,
    CalibrationRecord,
    CalibrationSet,
    Provenance,
    Retirement,
    StoredCalibration,
    require_text,
)
from icocal.store.schema import calibrations, units
from icocal.vocabulary import SENSORS, Sensor

_NEWEST_FIRST = (calibrations.c.calibrated_at.desc(), calibrations.c.calibration_id.desc())
_OLDEST_FIRST = (calibrations.c.calibrated_at, calibrations.c.calibration_id)
_IN_FORCE = calibrations.c.retired_at.is_(None)  # retired rows are history, never current


def content_digest(record: CalibrationRecord) -> str:
    canonical = json.dumps(record.content(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()


def store(c: sa.Connection, record: CalibrationRecord, now: datetime) -> int:
    unit = get_unit(c, record.serial)
    get_bench(c, record.provenance.bench_id)
    if record.session_id is not None:
        get_session(c, record.session_id)
    if record.device_id is not None:
        device = get_device(c, record.device_id)
        if device.fingerprint != record.provenance.device_fingerprint:
            raise InvalidRecordError(
                f"device {device.device_id} has fingerprint {device.fingerprint!r} but the "
                f"record's provenance says {record.provenance.device_fingerprint!r}"
            )
    digest = content_digest(record)
    p = record.provenance
    values: dict[str, Any] = {
        "idempotency_key": record.idempotency_key,
        "content_digest": digest,
        "unit_id": unit.unit_id,
        "sensor": record.sensor,
        "model": record.model,
        "k_matrix": [list(row) for row in record.K],
        "b_vector": list(record.b),
        "gyro_bias": None if record.gyro_bias is None else list(record.gyro_bias),
        "accepted": record.accepted,
        "reasons": list(record.reasons),
        "quality": quality_json(record.quality),
        "session_id": record.session_id,
        "device_id": record.device_id,
        "software_version": p.software_version,
        "bench_id": p.bench_id,
        "fixture_id": p.fixture_id,
        "device_fingerprint": p.device_fingerprint,
        "input_digest": p.input_digest,
        "temp_min_c": p.temp_min_c,
        "temp_max_c": p.temp_max_c,
        "reference_magnitude": p.reference_magnitude,
        "calibrated_at": record.calibrated_at,
        "stored_at": now,
    }
    if p.mounting is not None:  # revision 0003's column; absent, a default NULL
        values["mounting"] = [list(row) for row in p.mounting]
    if p.acquisition is not None:
        # Left out when unknown (the column's NULL), as records from before 0005 were.
        values["acquisition"] = dataclasses.asdict(p.acquisition)
    if p.source_session_id is not None:  # revision 0006's column; absent, a default NULL
        values["source_session_id"] = p.source_session_id
    new_id = insert_or_ignore(
        c, calibrations, values, ["idempotency_key"], returning=calibrations.c.calibration_id
    )
    if new_id is not None:
        return int(new_id)
    existing = _one(c, calibrations.c.idempotency_key == record.idempotency_key)
    assert existing is not None  # ON CONFLICT fired, so the row is there
    if existing.content_digest == digest:
        return int(existing.calibration_id)  # the same result delivered again: stored once
    previous = to_stored(existing)
    raise IdempotencyConflictError(
        record.idempotency_key, previous.calibration_id, previous.record.differing_fields(record)
    )


# The quality report as the JSON text it is stored as, for `stored_quality` to parse and
# check in one pass rather than have SQLAlchemy json.loads it first (CAST is a no-op on
# SQLite; PostgreSQL's driver would decode a JSON column itself).
_QUALITY_TEXT = sa.cast(calibrations.c.quality, sa.Text).label("quality")
_COLUMNS = [c for c in calibrations.c if c.name != "quality"]


def _select() -> sa.Select[Any]:
    return sa.select(*_COLUMNS, _QUALITY_TEXT, units.c.serial).join(
        units, units.c.unit_id == calibrations.c.unit_id
    )


def _one(c: sa.Connection, *where: Any) -> sa.Row[Any] | None:
    return c.execute(_select().where(*where)).one_or_none()


# Each field's default, or MISSING where the record has none (as its constructor fills them).
_RECORD_DEFAULTS = {f.name: f.default for f in dataclasses.fields(CalibrationRecord)}


def _vector(value: Any) -> Any:
    return None if value is None else (float(value[0]), float(value[1]), float(value[2]))


def _read_back(**values: Any) -> CalibrationRecord:
    """A record from a row, without `CalibrationRecord.__post_init__`'s checks.

    The row was checked when it was stored, and its quality is parsed by
    `stored_quality` just before; the checks' second pydantic round trip and numpy
    passes cost more than the rest of a fetch. What `__post_init__` normalises (tuples
    of floats, a bool, a UTC time) the caller hands over normalised, so a record read
    back compares equal to the one stored.
    """
    record = object.__new__(CalibrationRecord)
    for name, default in _RECORD_DEFAULTS.items():
        value = values.pop(name, default)
        if value is dataclasses.MISSING:
            raise TypeError(f"CalibrationRecord needs {name!r}, which to_stored does not read")
        object.__setattr__(record, name, value)
    if values:
        raise TypeError(f"CalibrationRecord has no field {', '.join(sorted(values))}")
    return record


def to_stored(row: sa.Row[Any]) -> StoredCalibration:
    k = row.k_matrix
    record = _read_back(
        idempotency_key=row.idempotency_key,
        serial=row.serial,
        sensor=row.sensor,
        model=row.model,
        K=(_vector(k[0]), _vector(k[1]), _vector(k[2])),
        b=_vector(row.b_vector),
        gyro_bias=_vector(row.gyro_bias),
        accepted=bool(row.accepted),
        reasons=tuple(row.reasons),
        quality=stored_quality(row.quality, row.sensor),
        provenance=Provenance(
            software_version=row.software_version,
            bench_id=row.bench_id,
            fixture_id=row.fixture_id,
            device_fingerprint=row.device_fingerprint,
            input_digest=row.input_digest,
            temp_min_c=row.temp_min_c,
            temp_max_c=row.temp_max_c,
            reference_magnitude=row.reference_magnitude,
            mounting=row.mounting,
            acquisition=AcquisitionSetup.from_json(row.acquisition),
            source_session_id=row.source_session_id,
        ),
        calibrated_at=row.calibrated_at,  # UtcDateTime hands back aware UTC
        session_id=row.session_id,
        device_id=row.device_id,
    )
    retired = None
    if row.retired_at is not None:
        retired = Retirement(row.retired_at, row.retired_reason or "", row.retired_by)
    return StoredCalibration(row.calibration_id, record, row.stored_at, retired)


def _check_sensor(sensor: str) -> None:
    if sensor not in SENSORS:
        raise InvalidRecordError(f"sensor must be one of {', '.join(SENSORS)}, got {sensor!r}")


def get(c: sa.Connection, calibration_id: int) -> StoredCalibration:
    row = _one(c, calibrations.c.calibration_id == calibration_id)
    if row is None:
        raise UnknownCalibrationError(f"no calibration with id {calibration_id}")
    return to_stored(row)


def _latest_per_sensor_query() -> sa.Select[Any]:
    rank = (
        sa.func.row_number()
        .over(partition_by=calibrations.c.sensor, order_by=_NEWEST_FIRST)
        .label("rank")
    )
    ranked = (
        sa.select(calibrations.c.calibration_id, rank)
        .join(units, units.c.unit_id == calibrations.c.unit_id)
        .where(
            units.c.serial == sa.bindparam("serial"),
            calibrations.c.accepted.is_(True),
            _IN_FORCE,
        )
        .subquery()
    )
    newest = sa.select(ranked.c.calibration_id).where(ranked.c.rank == 1)
    return _select().where(calibrations.c.calibration_id.in_(newest))


# Built once: constructing the windowed statement costs more than running it.
_LATEST_PER_SENSOR = _latest_per_sensor_query()


def latest_accepted_per_sensor(c: sa.Connection, serial: str) -> dict[str, StoredCalibration]:
    """The newest accepted, unretired calibration of each sensor of a unit, in one query,
    whichever sessions they come from (the "mixed" selection, only on request)."""
    require_text("serial", serial)
    rows = c.execute(_LATEST_PER_SENSOR, {"serial": serial}).all()
    if not rows:
        get_unit(c, serial)  # an unknown serial is an error, not an empty answer
    return {row.sensor: to_stored(row) for row in rows}


def history(c: sa.Connection, serial: str, sensor: str | None) -> list[StoredCalibration]:
    unit = get_unit(c, serial)
    query = _select().where(calibrations.c.unit_id == unit.unit_id)
    if sensor is not None:
        _check_sensor(sensor)
        query = query.where(calibrations.c.sensor == sensor)
    return [to_stored(r) for r in c.execute(query.order_by(*_OLDEST_FIRST))]


def by_session(c: sa.Connection, session_id: str) -> list[StoredCalibration]:
    get_session(c, session_id)
    query = _select().where(calibrations.c.session_id == session_id)
    return [to_stored(r) for r in c.execute(query.order_by(calibrations.c.calibration_id))]


def _newest_in_force() -> sa.CTE:
    """The unit's newest calibration in force, and its session: the current session."""
    return (
        sa.select(calibrations.c.calibration_id, calibrations.c.session_id, calibrations.c.unit_id)
        .join(units, units.c.unit_id == calibrations.c.unit_id)
        .where(units.c.serial == sa.bindparam("serial"), _IN_FORCE)
        .order_by(*_NEWEST_FIRST)
        .limit(1)
        .cte("newest")
    )


def _current_set_query() -> sa.Select[Any]:
    """Every calibration in force of the unit's current session, oldest first, in one
    statement (one consistent snapshot on both backends, so no explicit transaction is
    needed). A newest calibration stored outside any session stands alone: its NULL
    session matches nothing, so only its own id does."""
    newest = _newest_in_force()
    return (
        _select()
        .join(newest, newest.c.unit_id == calibrations.c.unit_id)
        .where(
            _IN_FORCE,
            sa.or_(
                calibrations.c.session_id == newest.c.session_id,
                calibrations.c.calibration_id == newest.c.calibration_id,
            ),
        )
        .order_by(*_OLDEST_FIRST)
    )


# Built once: constructing a statement costs more than SQLite takes to run it.
_CURRENT_SET = _current_set_query()
_OF_SESSION = (
    _select()
    .where(
        units.c.serial == sa.bindparam("serial"),
        calibrations.c.session_id == sa.bindparam("session_id"),
        _IN_FORCE,
    )
    .order_by(*_OLDEST_FIRST)
)


def _per_sensor(rows: list[sa.Row[Any]]) -> dict[Sensor, StoredCalibration]:
    """Oldest first in, the newest of each sensor out (a session stores one per sensor)."""
    newest: dict[Sensor, sa.Row[Any]] = {}
    for row in rows:
        newest[row.sensor] = row
    return {s: to_stored(newest[s]) for s in SENSORS if s in newest}


def require_current_session(c: sa.Connection, serial: str, session_id: str) -> None:
    """Inside a write: CurrentChangedError unless the unit's current calibration is that
    session's (or it has none). The unit's row is locked first on PostgreSQL, where a
    session storing for the unit meanwhile (its rows take a key-share lock on it) waits
    for this transaction; SQLite's writes are serial (BEGIN IMMEDIATE) already."""
    c.execute(sa.select(units.c.unit_id).where(units.c.serial == serial).with_for_update())
    try:
        found = current(c, serial).session_id
    except NoCalibrationError:
        return
    if found != session_id:
        raise CurrentChangedError(serial, session_id, found)


def current(c: sa.Connection, serial: str) -> CalibrationSet:
    """The unit's current calibration: everything its latest session with a verdict for it
    stored, accepted or not (the caller decides what a failure means), never mixed."""
    require_text("serial", serial)
    rows = list(c.execute(_CURRENT_SET, {"serial": serial}))
    if not rows:
        get_unit(c, serial)
        raise NoCalibrationError(f"unit {serial!r} has no calibration", serial)
    # Every row is of the one session (or is the one row that stands alone).
    return CalibrationSet(serial, "current", rows[0].session_id, _per_sensor(rows))


def of_session(c: sa.Connection, serial: str, session_id: str) -> CalibrationSet:
    """What one named session stored for the unit (retired calibrations left out)."""
    get_unit(c, serial)
    get_session(c, session_id)
    rows = list(c.execute(_OF_SESSION, {"serial": serial, "session_id": session_id}))
    if not rows:
        raise NoCalibrationError(
            f"session {session_id} stored no calibration in force for unit {serial!r}",
            serial,
            session_id,
        )
    return CalibrationSet(serial, "session", session_id, _per_sensor(rows))


def mixed(c: sa.Connection, serial: str) -> CalibrationSet:
    found = latest_accepted_per_sensor(c, serial)
    if not found:
        raise NoCalibrationError(f"unit {serial!r} has no accepted calibration", serial)
    ordered: dict[Sensor, StoredCalibration] = {s: found[s] for s in SENSORS if s in found}
    return CalibrationSet(serial, "mixed", None, ordered)


def _one_row(c: sa.Connection, calibration_id: int) -> sa.Row[Any]:
    row = _one(c, calibrations.c.calibration_id == calibration_id)
    if row is None:
        raise UnknownCalibrationError(f"no calibration with id {calibration_id}")
    return row


def retire(
    c: sa.Connection, calibration_id: int, reason: str, retired_by: str | None, now: datetime
) -> StoredCalibration:
    """Withdraw a calibration (kept in the history with the reason); never twice."""
    require_text("reason", reason, max_len=1000)
    stored = to_stored(_one_row(c, calibration_id))
    if stored.retired is not None:
        raise CalibrationRetiredError(calibration_id, stored.retired.reason)
    changed = c.execute(
        sa.update(calibrations)
        .where(calibrations.c.calibration_id == calibration_id, _IN_FORCE)
        .values(retired_at=now, retired_reason=reason, retired_by=retired_by)
    ).rowcount
    if changed != 1:  # retired concurrently between the read and the update
        raise CalibrationRetiredError(calibration_id, "retired concurrently")
    return to_stored(_one_row(c, calibration_id))
