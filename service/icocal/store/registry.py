"""`Registry`: the one object the daemon holds to store and look up calibrations.

Every public method runs in exactly one database transaction: reads in a read transaction,
writes in a write transaction (BEGIN IMMEDIATE on SQLite), so a crash mid-write leaves the
state before that write. Inputs and outputs are the frozen records of `icocal.store.records`;
no ORM or Core row object leaves this package.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import sqlalchemy as sa
from sqlalchemy.engine import Engine

from icocal.store import _calibrations, _current_document, _entities, _session_list, raw_archive
from icocal.store._current_document import CurrentDocument, Renderer
from icocal.store._document_reader import DocumentReader
from icocal.store.backend import (
    DEFAULT_BUSY_TIMEOUT_MS,
    WRITE_OPTION,
    OpenMarker,
    StartupCheck,
    check_sqlite_start,
    create_engine,
    parse_url,
    single_statement,
)
from icocal.store.errors import NoCalibrationError, RegistryError, UnknownUnitError
from icocal.store.migrate import current_revision, head_revision, upgrade_engine
from icocal.store.outbox import Outbox
from icocal.store.raw_archive import RawArchiveRequest
from icocal.store.records import (
    Bench,
    Binding,
    CalibrationRecord,
    CalibrationSet,
    Device,
    FaceCapture,
    RawArchiveInfo,
    Session,
    SessionPage,
    StoredCalibration,
    StoredFaceCapture,
    Unit,
    UnitAssignment,
)
from icocal.vocabulary import SENSORS, Sensor


def _utc_now() -> datetime:
    return datetime.now(UTC)


class Registry:
    """Calibration registry on SQLite (one bench) or PostgreSQL (shared by many benches)."""

    def __init__(
        self,
        engine: Engine,
        startup: StartupCheck,
        marker: OpenMarker | None,
        raw_archive_cap_bytes: int,
        clock: Callable[[], datetime],
        *,
        renderer: Renderer | None = None,
        busy_timeout_ms: int = DEFAULT_BUSY_TIMEOUT_MS,
    ) -> None:
        self._engine = engine
        self._writer = engine.execution_options(**{WRITE_OPTION: True})
        self._single_statement = single_statement(engine)
        self._marker = marker
        self._clock = clock
        self.startup = startup
        self.raw_archive_cap_bytes = raw_archive_cap_bytes
        self._closed = False
        self._renderer = renderer
        self._documents = DocumentReader(engine.url, busy_timeout_ms)
        # Messages for the plant's MQTT broker (daemon/publish/), in the same database.
        self.outbox = Outbox(self._read, self._write, clock)

    @classmethod
    def open(
        cls,
        url: str,
        *,
        busy_timeout_ms: int = DEFAULT_BUSY_TIMEOUT_MS,
        raw_archive_cap_bytes: int = raw_archive.DEFAULT_CAP_BYTES,
        clock: Callable[[], datetime] = _utc_now,
        renderer: Renderer | None = None,
    ) -> Registry:
        """Connect, check an SQLite file after an unclean stop, and migrate to the newest schema."""
        parsed = parse_url(url)
        engine = create_engine(parsed, busy_timeout_ms)
        marker = None
        try:
            if parsed.get_backend_name() == "sqlite":
                startup, marker = check_sqlite_start(engine, Path(parsed.database or ""))
            else:
                # PostgreSQL replays its own WAL after a crash; there is nothing to check here.
                startup = StartupCheck(unclean_stop=False, integrity_checked=False, stale_markers=0)
            # Take the write lock only when there is something to migrate, so opening the
            # registry does not wait behind another process's write transaction.
            if current_revision(engine) != head_revision():
                upgrade_engine(engine)
        except BaseException:
            if marker is not None:
                marker.remove()
            engine.dispose()
            raise
        return cls(
            engine,
            startup,
            marker,
            raw_archive_cap_bytes,
            clock,
            renderer=renderer,
            busy_timeout_ms=busy_timeout_ms,
        )

    def close(self) -> None:
        """Release connections and record a clean stop (removes this process's open marker)."""
        if self._closed:
            return
        self._closed = True
        self._documents.close()
        self._engine.dispose()
        if self._marker is not None:
            self._marker.remove()

    def __enter__(self) -> Registry:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @property
    def renderer(self) -> Renderer:
        """What renders the stored current documents (exports' renderer unless given)."""
        if self._renderer is None:
            self._renderer = _current_document.default_renderer()
        return self._renderer

    @property
    def backend(self) -> str:
        """ "sqlite" or "postgresql"."""
        return self._engine.dialect.name

    def schema_revision(self) -> str | None:
        return current_revision(self._engine)

    def backup_sqlite(self, destination: str | Path) -> None:
        """Consistent copy of a live SQLite registry (online backup API; writers may continue).

        PostgreSQL registries are backed up with pg_dump instead (see docs/registry.md).
        """
        if self.backend != "sqlite":
            raise RegistryError(
                "backup_sqlite needs an SQLite registry; use pg_dump for PostgreSQL"
            )
        target = Path(destination)
        if target.exists():
            raise RegistryError(f"backup target {target} exists; refusing to overwrite it")
        raw = self._engine.raw_connection()
        copy = sqlite3.connect(target)
        try:
            source: Any = raw.driver_connection
            source.backup(copy)
        finally:
            copy.close()
            raw.close()

    @contextmanager
    def _read(self) -> Iterator[sa.Connection]:
        with self._engine.connect() as connection, connection.begin():
            yield connection

    @contextmanager
    def _read_statement(self) -> Iterator[sa.Connection]:
        """A connection for reads of one SQL statement (`backend.single_statement`)."""
        with self._single_statement.connect() as connection:
            yield connection

    @contextmanager
    def _write(self) -> Iterator[sa.Connection]:
        with self._writer.connect() as connection, connection.begin():
            yield connection

    # -- benches, devices, units -------------------------------------------------------------

    def ensure_bench(self, bench_id: str, description: str = "") -> Bench:
        with self._write() as c:
            return _entities.ensure_bench(c, bench_id, description, self._clock())

    def ensure_device(self, bench_id: str, slot: str, fingerprint: str) -> Device:
        with self._write() as c:
            return _entities.ensure_device(c, bench_id, slot, fingerprint, self._clock())

    def get_device(self, device_id: int) -> Device:
        with self._read() as c:
            return _entities.get_device(c, device_id)

    def ensure_unit(self, serial: str) -> Unit:
        with self._write() as c:
            return _entities.ensure_unit(c, serial, self._clock())

    def unit_serials(self) -> list[str]:
        """Every unit's serial, oldest unit first."""
        with self._read() as c:
            return _entities.list_unit_serials(c)

    def get_unit(self, serial: str) -> Unit:
        with self._read() as c:
            return _entities.get_unit(c, serial)

    # -- sessions and face captures ----------------------------------------------------------

    def create_session(
        self,
        bench_id: str,
        settings: Mapping[str, Any],
        *,
        session_id: str | None = None,
        assignments: Sequence[UnitAssignment] = (),
        bound_by: str | None = None,
    ) -> Session:
        """Store a session and the units it calibrates, binding each serial to its chip.

        A serial bound to another chip raises SerialBoundElsewhereError unless its
        assignment says rebind; then nothing at all is stored. `bound_by` names who
        asked (a token name) in the binding history.
        """
        with self._write() as c:
            return _entities.create_session(
                c,
                bench_id,
                settings,
                session_id,
                self._clock(),
                assignments=assignments,
                bound_by=bound_by,
            )

    def bindings(self, serial: str) -> list[Binding]:
        """Every binding of the serial to a chip, oldest first (the last is in force)."""
        with self._read() as c:
            return _entities.list_bindings(c, serial)

    def set_session_state(
        self, session_id: str, state: str, *, reason: str | None = None
    ) -> Session:
        with self._write() as c:
            return _entities.set_session_state(c, session_id, state, reason, self._clock())

    def get_session(self, session_id: str) -> Session:
        with self._read() as c:
            return _entities.get_session(c, session_id)

    def list_sessions(
        self, *, bench_id: str | None = None, state: str | None = None, limit: int = 100
    ) -> list[Session]:
        """Newest first."""
        with self._read() as c:
            return _entities.list_sessions(c, bench_id, state, limit)

    def session_page(
        self,
        *,
        bench_id: str | None = None,
        states: Sequence[str] = (),
        serial: str | None = None,
        created_after: datetime | None = None,
        created_before: datetime | None = None,
        limit: int = 50,
        cursor: str | None = None,
    ) -> SessionPage:
        """Newest first, filtered; pass `next_cursor` back for the next page."""
        with self._read() as c:
            return _session_list.session_page(
                c,
                bench_id=bench_id,
                states=states,
                serial=serial,
                created_after=created_after,
                created_before=created_before,
                limit=limit,
                cursor=cursor,
            )

    def mark_interrupted_sessions(
        self, bench_id: str, *, reason: str = "daemon restarted during the session"
    ) -> list[Session]:
        """On daemon start: sessions of this bench still pending/running become interrupted."""
        with self._write() as c:
            return _entities.mark_interrupted(c, bench_id, reason, self._clock())

    def add_face_capture(self, capture: FaceCapture) -> StoredFaceCapture:
        """Store a face capture; an identical re-delivery returns the stored one."""
        with self._write() as c:
            return _entities.add_face_capture(c, capture)

    def face_captures(
        self, session_id: str, *, device_id: int | None = None
    ) -> list[StoredFaceCapture]:
        with self._read() as c:
            return _entities.list_face_captures(c, session_id, device_id)

    # -- calibrations ------------------------------------------------------------------------

    def store_calibration(self, record: CalibrationRecord) -> int:
        """Store once per idempotency key; returns the calibration id (also on re-delivery)."""
        with self._write() as c:
            _current_document.lock_units(c, [record.serial])
            now = self._clock()
            new_id = _calibrations.store(c, record, now)
            self._refresh(c, [record.serial], now)
            return new_id

    def store_calibrations(
        self,
        records: Sequence[CalibrationRecord],
        *,
        archive: RawArchiveRequest | None = None,
        while_current: tuple[str, str] | None = None,
    ) -> list[int]:
        """Store several (one unit's results of a session) in one transaction: a reader
        sees all of them or none, so a unit is never current with half a session.

        `archive`, the inputs those results were fitted from, is stored in the same
        transaction: calibrations are never stored without the archive asked for. It is
        compressed first, outside the transaction; over the cap, RawArchiveTooLargeError
        and nothing is stored.

        `while_current` (serial, session_id): store only while the unit's current
        calibration is that session's (or it has none), checked in the same transaction,
        else CurrentChangedError and nothing is stored (a refit must not land over a
        session that stored since it was planned).
        """
        encoded = None
        if archive is not None:
            encoded = raw_archive.encode(archive.arrays, self.raw_archive_cap_bytes)
        serials = [record.serial for record in records]
        with self._write() as c:
            _current_document.lock_units(c, serials)
            if while_current is not None:
                _calibrations.require_current_session(c, *while_current)
            now = self._clock()
            ids = [_calibrations.store(c, record, now) for record in records]
            self._refresh(c, serials, now)
            if archive is not None and encoded is not None:
                raw_archive.store(
                    c,
                    session_id=archive.session_id,
                    device_id=archive.device_id,
                    label=archive.label,
                    encoded=encoded,
                    now=now,
                    settings=archive.settings,
                )
            return ids

    def current_calibration(self, serial: str) -> CalibrationSet:
        """The unit's current set: all its latest session stored for it, accepted or not.

        NoCalibrationError for a unit without one, UnknownUnitError for an unknown serial.
        """
        with self._read_statement() as c:
            return _calibrations.current(c, serial)

    def current_document(self, serial: str, *, wait: bool = True) -> CurrentDocument | None:
        """The unit's current fetch as stored rendered (one indexed SELECT): None when
        there is none (no calibration, or not rendered since an upgrade to schema 0007).
        A row whose `renderer` is not `self.renderer.stamp` is another code's rendering.

        `wait=False` on SQLite: DocumentBusyError rather than wait for a lock, so the event
        loop may call it (store/_document_reader.py); PostgreSQL always waits."""
        return self._documents.read(serial, wait=wait)

    def refresh_current_document(self, serial: str) -> CurrentDocument | None:
        """Render the unit's current fetch again and keep it (after an upgrade, or for a
        unit stored before schema 0007); None for a unit without a calibration."""
        try:
            self.current_calibration(serial)  # a read first: a GET of a 404 never writes
        except (NoCalibrationError, UnknownUnitError):
            return None
        with self._write() as c:
            _current_document.lock_units(c, [serial])
            return _current_document.refresh(
                c, serial, self.renderer, _calibrations.current, self._clock()
            )

    def _refresh(self, c: sa.Connection, serials: Sequence[str], now: datetime) -> None:
        """In a write that changed these units' calibrations: their documents, anew."""
        for serial in dict.fromkeys(serials):
            _current_document.refresh(c, serial, self.renderer, _calibrations.current, now)

    def session_calibration(self, serial: str, session_id: str) -> CalibrationSet:
        """What one session stored for the unit; NoCalibrationError if nothing."""
        with self._read() as c:
            return _calibrations.of_session(c, serial, session_id)

    def mixed_calibration(self, serial: str) -> CalibrationSet:
        """The newest accepted calibration of each sensor, across sessions (asked for only)."""
        with self._read() as c:
            return _calibrations.mixed(c, serial)

    def retire_calibration(
        self, calibration_id: int, reason: str, *, retired_by: str | None = None
    ) -> StoredCalibration:
        """Withdraw a calibration: kept in the history with the reason, never current again."""
        with self._write() as c:
            serial = _calibrations.get(c, calibration_id).record.serial
            _current_document.lock_units(c, [serial])
            now = self._clock()
            retired = _calibrations.retire(c, calibration_id, reason, retired_by, now)
            self._refresh(c, [serial], now)
            return retired

    def get_calibration(self, calibration_id: int) -> StoredCalibration:
        with self._read() as c:
            return _calibrations.get(c, calibration_id)

    def latest_accepted_all(self, serial: str) -> dict[Sensor, StoredCalibration]:
        """Per sensor, across sessions (retired ones left out); sensors never accepted are
        absent. What the line flashes is `current_calibration`; this is the mixed view."""
        with self._read() as c:
            found = _calibrations.latest_accepted_per_sensor(c, serial)
        return {s: found[s] for s in SENSORS if s in found}

    def history(self, serial: str, *, sensor: str | None = None) -> list[StoredCalibration]:
        """Every calibration of the unit, accepted or not, oldest first."""
        with self._read() as c:
            return _calibrations.history(c, serial, sensor)

    def by_session(self, session_id: str) -> list[StoredCalibration]:
        with self._read() as c:
            return _calibrations.by_session(c, session_id)

    # -- raw samples -------------------------------------------------------------------------

    def archive_raw(
        self,
        session_id: str,
        arrays: Mapping[str, np.ndarray],
        *,
        device_id: int | None = None,
        label: str = "raw",
        settings: Mapping[str, Any] | None = None,
    ) -> RawArchiveInfo:
        """Compress and store arrays; refused whole (RawArchiveTooLargeError) above the cap.
        `settings` (JSON) says how the arrays were fitted, for an archive of fit inputs."""
        encoded = raw_archive.encode(arrays, self.raw_archive_cap_bytes)  # outside the txn
        with self._write() as c:
            return raw_archive.store(
                c,
                session_id=session_id,
                device_id=device_id,
                label=label,
                encoded=encoded,
                now=self._clock(),
                settings=settings,
            )

    def find_raw_archive(
        self, session_id: str, device_id: int, label: str
    ) -> RawArchiveInfo | None:
        """The newest archive of one device of a session under `label`, None if there is none.
        UnknownSessionError for an unknown session."""
        with self._read() as c:
            _entities.get_session(c, session_id)
            return raw_archive.find(c, session_id, device_id, label)

    def load_raw(self, archive_id: int) -> dict[str, np.ndarray]:
        with self._read() as c:
            return raw_archive.load(c, archive_id)

    def raw_archives(self, session_id: str) -> list[RawArchiveInfo]:
        with self._read() as c:
            return raw_archive.list_for_session(c, session_id)
