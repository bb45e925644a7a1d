"""The line's fetch of a stored current document, on driver connections of its own.

Through SQLAlchemy one indexed SELECT costs more Python than the rest of the fetch: a
pool checkout, on PostgreSQL a pre-ping round trip and an isolation-level switch to
autocommit and back, statement compilation from its cache, result wrapping. This reader
keeps one plain driver connection per thread that reads (the daemon's two read threads,
and the event loop for SQLite), runs the one statement on it, and keeps nothing else.

SQLite: a connection that never waits (timeout 0): in WAL mode a reader is not blocked
by writers, and in the rare case the file is busy (a checkpoint restarting the log, a
process holding it exclusively) `DocumentBusyError` is raised, so the caller can retry
where waiting is allowed; this is what lets the read run on the event loop. PostgreSQL:
autocommit (one statement, one snapshot); a
connection that the server dropped (a restart) is opened again and the read retried
once, which is what the pool's pre-ping bought.
"""

from __future__ import annotations

import sqlite3
import threading
from typing import Any

from sqlalchemy.engine import URL

from icocal.store._current_document import CurrentDocument
from icocal.store.errors import DocumentBusyError

MMAP_BYTES = 256 * 1024 * 1024  # address space, not memory; beyond it SQLite reads
_SQL = "SELECT renderer, status, body FROM current_documents WHERE serial = "


class DocumentReader:
    """One SELECT of a unit's stored current document, per-thread driver connections."""

    def __init__(self, url: URL, busy_timeout_ms: int) -> None:
        self._url = url
        self._sqlite = url.get_backend_name() == "sqlite"
        self._busy_timeout_s = busy_timeout_ms / 1000
        self._local = threading.local()
        self._opened: list[Any] = []
        self._lock = threading.Lock()
        self._closed = False

    def read(self, serial: str, *, wait: bool = True) -> CurrentDocument | None:
        """The stored document, None if the unit has none. `wait=False` (SQLite): never
        wait for a lock; DocumentBusyError instead."""
        if self._sqlite:
            return self._read_sqlite(serial, wait)
        return self._read_postgresql(serial)

    def _connection(self, key: str) -> Any:
        found = getattr(self._local, key, None)
        if found is not None:
            return found
        with self._lock:
            if self._closed:
                raise RuntimeError("the registry is closed")
            if self._sqlite:
                timeout = self._busy_timeout_s if key == "waiting" else 0.0
                made: Any = sqlite3.connect(
                    self._url.database or "",
                    timeout=timeout,
                    isolation_level=None,  # autocommit: the SELECT is its own transaction
                    check_same_thread=False,  # closed by close(), on another thread
                )
                made.execute("PRAGMA query_only = ON")
                # Documents are about 20 kB, in overflow pages: mapped, a read of one is
                # memory copies rather than a read() per page (the OS caches it either way).
                made.execute(f"PRAGMA mmap_size = {MMAP_BYTES}")
            else:
                import psycopg  # noqa: PLC0415 (only PostgreSQL registries need it)

                conninfo = self._url.set(drivername="postgresql").render_as_string(
                    hide_password=False
                )
                made = psycopg.connect(conninfo, autocommit=True, connect_timeout=10)
            self._opened.append(made)
        setattr(self._local, key, made)
        return made

    def _read_sqlite(self, serial: str, wait: bool) -> CurrentDocument | None:
        connection = self._connection("waiting" if wait else "at_once")
        try:
            row = connection.execute(_SQL + "?", (serial,)).fetchone()
        except sqlite3.OperationalError as exc:
            if not wait and "locked" in str(exc):
                raise DocumentBusyError(str(exc)) from exc
            raise
        return None if row is None else CurrentDocument(serial, row[0], row[1], row[2])

    def _read_postgresql(self, serial: str) -> CurrentDocument | None:
        import psycopg  # noqa: PLC0415

        for attempt in (1, 2):
            connection = self._connection("pg")
            cursor = getattr(self._local, "cursor", None)
            if cursor is None or cursor.connection is not connection:
                # Kept: a new cursor per read costs a quarter of psycopg's part of it.
                cursor = self._local.cursor = connection.cursor()
            try:
                row = cursor.execute(_SQL + "%s", (serial,)).fetchone()
            except psycopg.OperationalError:
                if attempt == 2 or not connection.closed:
                    raise
                self._local.pg = None  # dropped by the server: open a new one, once
                continue
            return None if row is None else CurrentDocument(serial, row[0], row[1], row[2])
        raise AssertionError("unreachable")

    def close(self) -> None:
        with self._lock:
            self._closed = True
            opened, self._opened = self._opened, []
        for connection in opened:
            connection.close()
