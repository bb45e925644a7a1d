"""Several processes writing to one registry at once: every row accounted for."""

from __future__ import annotations

import multiprocessing

import pytest

from icocal.store import Registry
from tests.store.factories import BENCH
from tests.store.workers import shared_record, store_batch, worker_record

WORKERS = 3


@pytest.mark.slow
@pytest.mark.parametrize("count", [60])
def test_concurrent_writers_lose_nothing_and_duplicate_nothing(db_url: str, count: int) -> None:
    shared = 10
    with Registry.open(db_url) as registry:  # migrate once, before the crowd arrives
        registry.ensure_bench(BENCH)
    ctx = multiprocessing.get_context("spawn")
    barrier = ctx.Barrier(WORKERS)
    out = ctx.Queue()
    procs = [
        ctx.Process(target=store_batch, args=(db_url, w, count, shared, barrier, out))
        for w in range(WORKERS)
    ]
    for p in procs:
        p.start()
    results = dict(out.get(timeout=120) for _ in procs)
    for p in procs:
        p.join(timeout=30)
        assert p.exitcode == 0

    with Registry.open(db_url) as registry:
        everything = {
            c.record.idempotency_key: c
            for serial in ("SN-0", "SN-1", "SN-2", "SN-3", "SN-4")
            for c in registry.history(serial)
        }
        assert len(everything) == WORKERS * count + shared
        for worker, stored in results.items():
            own = [cid for tag, cid in stored if tag == "own"]
            assert len(own) == count
            for n, cid in enumerate(own):
                expected = worker_record(worker, n)
                assert everything[expected.idempotency_key].calibration_id == cid
                assert everything[expected.idempotency_key].record == expected
        for n in range(shared):
            # Every worker delivered shared-n; all of them got the one stored id back.
            ids = {
                cid for stored in results.values() for tag, cid in stored if tag == f"shared-{n}"
            }
            assert ids == {everything[f"shared-{n}"].calibration_id}
            assert everything[f"shared-{n}"].record == shared_record(n)
