"""Child-process bodies for the concurrency and crash tests (run under the spawn method)."""

from __future__ import annotations

import itertools
import time
from datetime import UTC, datetime
from multiprocessing.connection import Connection
from typing import Any

from icocal.store import Registry, _calibrations
from tests.store.factories import BENCH, calibration

SERIALS = tuple(f"SN-{i}" for i in range(5))


def worker_record(worker: int, n: int) -> Any:
    return calibration(
        f"w{worker}-{n}",
        SERIALS[n % len(SERIALS)],
        hours=n + worker / 10,
        scale=1 + worker / 1000 + n / 1e6,
    )


def shared_record(n: int) -> Any:
    return calibration(f"shared-{n}", "SN-0", hours=1000 + n)


def store_batch(  # noqa: PLR0917  (multiprocessing passes args positionally)
    url: str, worker: int, count: int, shared: int, barrier: Any, out: Any
) -> None:
    """Store `count` own calibrations and `shared` ones every worker also delivers."""
    results: list[tuple[str, int]] = []
    with Registry.open(url) as registry:
        registry.ensure_bench(BENCH)
        barrier.wait(timeout=60)  # start writing together, not one after another
        for n in range(max(count, shared)):
            registry.ensure_unit(SERIALS[n % len(SERIALS)])
            if n < count:
                results.append(("own", registry.store_calibration(worker_record(worker, n))))
            if n < shared:
                results.append((f"shared-{n}", registry.store_calibration(shared_record(n))))
    out.put((worker, results))


def hold_uncommitted_write(url: str, ready: Any) -> None:
    """Write a calibration inside the registry's write transaction and wait to be killed."""
    registry = Registry.open(url)
    with registry._write() as connection:
        _calibrations.store(connection, calibration("uncommitted", hours=50), datetime.now(UTC))
        ready.set()
        time.sleep(120)
    raise AssertionError("the parent should have killed this process before the commit")


def write_forever(url: str, report: Connection) -> None:
    """Store calibrations back to back, reporting each committed id, until killed."""
    registry = Registry.open(url)
    for n in itertools.count():
        stored = registry.store_calibration(calibration(f"loop-{n}", hours=n))
        report.send((n, stored))
