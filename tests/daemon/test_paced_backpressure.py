"""A paced simulated bench waits for its readers instead of losing their samples."""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Iterator

import pytest

from icocal.daemon.acquisition import Acquisition
from icocal.daemon.bench import HardwareBench, open_simulated
from icocal.samples import SampleBlock
from icocal.settings import Settings

# As fast as the machine goes: without waiting for its reader the bench would queue
# hundreds of blocks while the reader below pauses.
SPEED = 1000.0
BACKLOG = 20  # blocks of one device


@pytest.fixture
def bench() -> Iterator[HardwareBench]:
    b = open_simulated(Settings.model_validate({"simulation": {"devices": 2, "speed": SPEED}}))
    try:
        yield b
    finally:
        b.close()


def _wait_until(predicate: object, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():  # type: ignore[operator]
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.005)


def test_a_slow_reader_holds_simulated_time_back_and_loses_nothing(bench: HardwareBench) -> None:
    acquisition = Acquisition(
        bench.drivers.values(), paced_clock=bench.paced_clock, paced_backlog_blocks=BACKLOG
    )
    device = next(iter(bench.drivers))
    queue = acquisition.subscribe(device)
    drained: list[list[SampleBlock]] = []
    done = threading.Event()

    def reader() -> None:  # drains in bursts, with pauses far longer than a cycle
        while not done.is_set():
            drained.append(queue.drain())
            done.wait(0.2)

    thread = threading.Thread(target=reader)
    acquisition.start()
    thread.start()
    try:
        _wait_until(lambda: sum(map(len, drained)) >= 5 * BACKLOG, 30.0, "blocks to arrive")
    finally:
        done.set()
        thread.join()
        acquisition.stop()
    blocks = [b for batch in drained for b in batch]
    # Every pause reached the limit (the bench went on at once after each drain), and
    # one cycle can add one block beyond it before the next cycle waits.
    assert max(map(len, drained)) == BACKLOG + 1
    # Only the stream's first block follows a gap (the start); none was dropped.
    assert [i for i, b in enumerate(blocks) if b.discontinuity] == [0]
    for before, after in itertools.pairwise(blocks):
        assert after.first_index == before.first_index + len(before)


def test_a_reader_that_stops_draining_does_not_freeze_simulated_time(
    bench: HardwareBench,
) -> None:
    assert bench.paced_clock is not None
    clock = bench.paced_clock
    acquisition = Acquisition(
        bench.drivers.values(),
        paced_clock=clock,
        paced_backlog_blocks=BACKLOG,
        paced_reader_idle_s=0.3,
    )
    queue = acquisition.subscribe(next(iter(bench.drivers)))
    acquisition.start()
    try:
        _wait_until(lambda: len(queue) > BACKLOG, 30.0, "the backlog")
        # Waiting for it held time back: now its reader counts as gone, time runs on.
        _wait_until(lambda: len(queue) > 10 * BACKLOG, 30.0, "time to run on")
        assert acquisition.running
    finally:
        acquisition.stop()
