"""A writer killed with SIGKILL mid-write leaves the registry consistent, earlier rows intact."""

from __future__ import annotations

import multiprocessing
import os
import signal
import sqlite3
import time
from pathlib import Path

import pytest

from icocal.store import Registry, RegistryCorruptError
from tests.store.factories import calibration, seed
from tests.store.workers import hold_uncommitted_write, write_forever

EARLIER = [calibration(f"earlier-{i}", hours=i - 10) for i in range(3)]


def _seed_earlier(db_url: str) -> list[int]:
    with Registry.open(db_url) as registry:
        seed(registry)
        return [registry.store_calibration(r) for r in EARLIER]


def _check_earlier(registry: Registry, ids: list[int]) -> None:
    assert [registry.get_calibration(i).record for i in ids] == EARLIER


def _sqlite_integrity(db_url: str) -> str:
    with sqlite3.connect(db_url.removeprefix("sqlite:///")) as connection:
        return str(connection.execute("PRAGMA integrity_check").fetchone()[0])


def _kill(process: multiprocessing.process.BaseProcess) -> None:
    assert process.pid is not None
    os.kill(process.pid, signal.SIGKILL)
    process.join(timeout=30)  # reaps it, so its open marker now names a dead process
    assert process.exitcode == -signal.SIGKILL


@pytest.mark.slow
def test_kill_before_commit_leaves_the_previous_state(db_url: str) -> None:
    ids = _seed_earlier(db_url)
    ctx = multiprocessing.get_context("spawn")
    ready = ctx.Event()
    child = ctx.Process(target=hold_uncommitted_write, args=(db_url, ready))
    child.start()
    try:
        assert ready.wait(timeout=60), "child never reached its write"
        with Registry.open(db_url) as registry:
            # Readers are not blocked by the open write transaction (WAL / MVCC).
            _check_earlier(registry, ids)
            assert [c.record.idempotency_key for c in registry.history("SN-1")][-1] != "uncommitted"
    finally:
        _kill(child)

    with Registry.open(db_url, busy_timeout_ms=2000) as registry:
        if registry.backend == "sqlite":
            assert registry.startup.unclean_stop and registry.startup.integrity_checked
        _check_earlier(registry, ids)
        assert len(registry.history("SN-1")) == len(EARLIER)
        # The killed writer's lock is gone: the same key can now be written, and only once.
        new_id = registry.store_calibration(calibration("uncommitted", hours=50, scale=1.05))
        assert registry.get_calibration(new_id).record.K[0][0] == 1.05
    if db_url.startswith("sqlite"):
        assert _sqlite_integrity(db_url) == "ok"


@pytest.mark.slow
def test_kill_during_a_tight_write_loop_keeps_every_reported_commit(db_url: str) -> None:
    ids = _seed_earlier(db_url)
    ctx = multiprocessing.get_context("spawn")
    receiver, sender = ctx.Pipe(duplex=False)
    child = ctx.Process(target=write_forever, args=(db_url, sender))
    child.start()
    sender.close()
    reported: dict[int, int] = {}
    deadline = time.monotonic() + 60
    try:
        while len(reported) < 40 and time.monotonic() < deadline:
            if receiver.poll(1):
                n, stored = receiver.recv()
                reported[n] = stored
    finally:
        _kill(child)
    while receiver.poll(0):
        try:
            n, stored = receiver.recv()
        except EOFError:
            break
        reported[n] = stored
    assert len(reported) >= 40

    with Registry.open(db_url) as registry:
        if registry.backend == "sqlite":
            assert registry.startup.unclean_stop and registry.startup.integrity_checked
        _check_earlier(registry, ids)
        loop = [c for c in registry.history("SN-1") if c.record.idempotency_key.startswith("loop-")]
        # Every commit the child reported is there; at most one more committed unreported.
        assert len(reported) <= len(loop) <= len(reported) + 1
        assert [c.record.idempotency_key for c in loop] == [f"loop-{n}" for n in range(len(loop))]
        for c in loop:
            n = int(c.record.idempotency_key.removeprefix("loop-"))
            assert c.record == calibration(f"loop-{n}", hours=n)
            if n in reported:
                assert reported[n] == c.calibration_id
    if db_url.startswith("sqlite"):
        assert _sqlite_integrity(db_url) == "ok"


def test_clean_close_is_not_an_unclean_stop(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path}/r.db"
    with Registry.open(url) as registry:
        assert not registry.startup.unclean_stop
    with Registry.open(url) as registry:
        assert not registry.startup.unclean_stop
        assert registry.startup.stale_markers == 0


def test_damaged_file_after_an_unclean_stop_is_refused(tmp_path: Path) -> None:
    db = tmp_path / "r.db"
    with Registry.open(f"sqlite:///{db}") as registry:
        seed(registry)
        for i in range(300):
            registry.store_calibration(calibration(f"k{i}", hours=i))
    page = 4096  # SQLite default page size
    middle = db.stat().st_size // page // 2
    with db.open("r+b") as f:
        for p in range(middle, middle + 3):
            f.seek(p * page + 100)
            f.write(b"\xa5" * 2000)
    # A marker left by a process that no longer exists: the last stop was unclean.
    (db.parent / f"{db.name}.icocal-open.1.0").write_text('{"pid": 1, "boot_id": "earlier"}')
    with pytest.raises(RegistryCorruptError, match="failed integrity_check"):
        Registry.open(f"sqlite:///{db}")
    # The evidence stays, so the next start refuses again until the file is restored.
    assert (db.parent / f"{db.name}.icocal-open.1.0").exists()
