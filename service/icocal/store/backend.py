"""Engines for the two backends, with the settings that keep calibrations safe.

SQLite (embedded default): WAL so API reads do not wait for writes; synchronous=FULL because
WAL with NORMAL may roll back the last commits after a power cut, and a calibration is
production data; foreign keys on (SQLite leaves them off by default); a busy timeout so
several processes can share the file; write transactions begin IMMEDIATE so the busy timeout
applies when the write lock is taken instead of failing later on a read-to-write upgrade.

PostgreSQL: psycopg 3, pre-ping on checkout (a shared server restarts under long-running
daemons), READ COMMITTED plus ON CONFLICT upserts for concurrent benches.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import sqlite3
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import sqlalchemy as sa
from sqlalchemy import event
from sqlalchemy.engine import URL, Engine
from sqlalchemy.exc import ArgumentError

from icocal.store.errors import RegistryCorruptError, RegistryError, UnsupportedDatabaseError

WRITE_OPTION = "icocal_write"  # execution option: this connection's transactions write
# Execution option: this connection runs reads of one statement each, with no BEGIN.
SINGLE_STATEMENT_OPTION = "icocal_single_statement"
DEFAULT_BUSY_TIMEOUT_MS = 10_000
# Connections kept open: as many as the daemon's threads that may read at once (asyncio's
# default executor, which runs every registry call, has min(32, CPUs + 4) threads). With
# fewer, each read beyond the pool opens a connection and closes it again: a TCP connect
# and login on PostgreSQL, a file open and three PRAGMAs on SQLite, per request.
POOL_SIZE = min(32, (os.cpu_count() or 1) + 4)
_BOOT_ID = Path("/proc/sys/kernel/random/boot_id")


def parse_url(url: str) -> URL:
    """Validate a registry URL; plain postgresql:// is taken to mean psycopg 3."""
    try:
        parsed = sa.make_url(url)
    except ArgumentError as exc:
        raise UnsupportedDatabaseError(f"not a database URL: {url!r} ({exc})") from exc
    backend, driver = parsed.get_backend_name(), parsed.get_driver_name()
    if backend == "sqlite":
        if driver not in ("pysqlite", "sqlite"):
            raise UnsupportedDatabaseError(
                f"SQLite driver {driver!r} is not supported; use sqlite:///"
            )
        db = parsed.database or ""
        if db in ("", ":memory:") or db.startswith("file::memory:"):
            raise UnsupportedDatabaseError(
                "the registry needs an SQLite file (sqlite:///path/registry.sqlite3); an in-memory "
                "database would lose every calibration when the process ends"
            )
        return parsed
    if backend in ("postgresql", "postgres"):
        if parsed.drivername in ("postgresql", "postgres", "postgresql+psycopg"):
            return parsed.set(drivername="postgresql+psycopg")
        raise UnsupportedDatabaseError(
            f"PostgreSQL driver {driver!r} is not supported; use postgresql+psycopg://"
        )
    raise UnsupportedDatabaseError(
        f"unsupported database {backend!r} in {parsed.render_as_string()!r}; "
        "use sqlite:///path.db or postgresql+psycopg://user@host/db"
    )


def create_engine(url: URL, busy_timeout_ms: int = DEFAULT_BUSY_TIMEOUT_MS) -> Engine:
    if url.get_backend_name() == "sqlite":
        return _sqlite_engine(url, busy_timeout_ms)
    connect_args: dict[str, Any] = {}
    if "connect_timeout" not in url.query:
        connect_args["connect_timeout"] = 10
    return sa.create_engine(url, pool_pre_ping=True, pool_size=POOL_SIZE, connect_args=connect_args)


def single_statement(engine: Engine) -> Engine:
    """The engine for reads that are one SELECT each, outside any explicit transaction.

    One statement sees one snapshot on both backends (SQLite holds its read lock for the
    statement, PostgreSQL takes a snapshot per statement), so BEGIN and COMMIT would only
    add two round trips. SQLite connections already leave transactions to the "begin"
    listener, which skips them; psycopg needs autocommit, or it sends BEGIN itself.
    SQLAlchemy's AUTOCOMMIT is not used on SQLite: switching it back runs a PRAGMA.
    """
    if engine.dialect.name == "sqlite":
        return engine.execution_options(**{SINGLE_STATEMENT_OPTION: True})
    return engine.execution_options(isolation_level="AUTOCOMMIT")


def _sqlite_engine(url: URL, busy_timeout_ms: int) -> Engine:
    folder = Path(url.database or "").resolve().parent
    if not folder.is_dir():
        raise RegistryError(f"folder {folder} for the SQLite registry does not exist")
    engine = sa.create_engine(
        url, pool_size=POOL_SIZE, connect_args={"timeout": busy_timeout_ms / 1000}
    )

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        # Let SQLAlchemy's "begin" event issue BEGIN itself (pysqlite would emit a DEFERRED one).
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        cursor.execute(f"PRAGMA busy_timeout = {int(busy_timeout_ms)}")
        cursor.execute("PRAGMA foreign_keys = ON")
        cursor.execute("PRAGMA synchronous = FULL")
        cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(connection: sa.Connection) -> None:
        options = connection.get_execution_options()
        if options.get(SINGLE_STATEMENT_OPTION, False):
            return  # one SELECT alone is its own read transaction (one snapshot)
        writes = options.get(WRITE_OPTION, False)
        connection.exec_driver_sql("BEGIN IMMEDIATE" if writes else "BEGIN")

    raw = engine.raw_connection()
    try:
        mode = raw.driver_connection.execute("PRAGMA journal_mode = WAL").fetchone()  # type: ignore[union-attr]
    finally:
        raw.close()
    if mode is None or str(mode[0]).lower() != "wal":
        engine.dispose()
        raise RegistryError(f"SQLite refused WAL mode for {url.database} (got {mode!r})")
    return engine


def integrity_problems(engine: Engine) -> list[str]:
    """Rows of PRAGMA integrity_check and foreign_key_check that say something is wrong."""
    raw = engine.raw_connection()
    try:
        conn: Any = raw.driver_connection
        rows = conn.execute("PRAGMA integrity_check").fetchall()
        problems = [str(r[0]) for r in rows if str(r[0]) != "ok"]
        fk_rows = conn.execute("PRAGMA foreign_key_check").fetchall()
        problems += [f"foreign key violation in {r[0]} rowid {r[1]} -> {r[2]}" for r in fk_rows]
    except sqlite3.DatabaseError as exc:
        # Damage bad enough that the check itself cannot read the file.
        problems = [f"integrity_check could not run: {exc}"]
    finally:
        raw.close()
    return problems


def _boot_id() -> str:
    try:
        return _BOOT_ID.read_text().strip()
    except OSError:
        return ""


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@dataclass
class OpenMarker:
    """A file next to the SQLite database that exists while a Registry has it open.

    One per open Registry (several processes may share the file). A marker whose process is
    gone, or that was written before the last reboot, means someone stopped without closing.
    """

    path: Path

    @classmethod
    def create(cls, database: Path) -> OpenMarker:
        token = secrets.token_hex(4)
        path = database.with_name(f"{database.name}.icocal-open.{os.getpid()}.{token}")
        path.write_text(json.dumps({"pid": os.getpid(), "boot_id": _boot_id()}))
        return cls(path)

    @staticmethod
    def stale(database: Path) -> list[Path]:
        found = []
        for path in database.parent.glob(f"{database.name}.icocal-open.*"):
            try:
                info = json.loads(path.read_text())
                dead = info.get("boot_id") != _boot_id() or not _process_alive(int(info["pid"]))
            except (OSError, ValueError, KeyError, TypeError):
                dead = True  # unreadable marker: its writer died while writing it
            if dead:
                found.append(path)
        return found

    def remove(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()


@dataclass(frozen=True)
class StartupCheck:
    """What Registry.open found: an unclean stop and the integrity check it triggered."""

    unclean_stop: bool
    integrity_checked: bool
    stale_markers: int


def check_sqlite_start(engine: Engine, database: Path) -> tuple[StartupCheck, OpenMarker]:
    stale = OpenMarker.stale(database)
    marker = OpenMarker.create(database)
    if stale:
        problems = integrity_problems(engine)
        if problems:
            marker.remove()
            raise RegistryCorruptError(str(database), problems)
        for path in stale:
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
    return StartupCheck(bool(stale), bool(stale), len(stale)), marker
