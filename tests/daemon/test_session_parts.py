"""The small parts sessions are built from: block queues, the event log, the paced clock."""

from __future__ import annotations

import asyncio
import time

import numpy as np

from icocal.daemon.acquisition import BlockQueue
from icocal.daemon.pacing import PacedClock
from icocal.daemon.sessions.events import DeclaredEvent, PoseEvent
from icocal.daemon.sessions.model import EventLog
from icocal.samples import SampleBlock
from icocal.segmentation.events import DeclareStatus, PoseState


def block(first: int, n: int = 5) -> SampleBlock:
    t = (first + np.arange(n)) / 500.0
    z3 = np.zeros((n, 3))
    return SampleBlock("dev", t, z3, z3.copy(), np.zeros(n), np.zeros(0), np.zeros((0, 3)),
                       first, 500.0)  # fmt: skip


def test_a_full_queue_drops_the_oldest_and_flags_the_gap() -> None:
    queue = BlockQueue("dev", maxlen=3)
    for i in range(5):
        queue.put(block(i * 5))
    drained = queue.drain()
    assert [b.first_index for b in drained] == [10, 15, 20]
    assert drained[0].discontinuity and not drained[1].discontinuity
    queue.put(block(25))
    assert not queue.drain()[0].discontinuity  # the gap is reported once


def test_the_event_log_trims_progress_but_keeps_every_capture() -> None:
    async def scenario() -> None:
        log = EventLog(limit=50)
        for i in range(200):
            log.append(
                PoseEvent(
                    device_id="dev", state=PoseState.MOVING, face=None, fraction=0, next_face=1
                )
            )
            if i % 10 == 0:
                face = i // 10 + 1
                log.append(
                    DeclaredEvent(
                        device_id="dev",
                        face=face,
                        status=DeclareStatus.PENDING,
                        code=None,
                        reason="",
                    )
                )
        faces = [e.data.face for e in log.since(0) if isinstance(e.data, DeclaredEvent)]
        assert faces == list(range(1, 21))
        assert len(log.since(0)) <= 60
        ids = [e.id for e in log.since(0)]
        assert ids == sorted(ids)
        later = log.since(ids[-5])
        assert [e.id for e in later] == ids[-4:]
        log.close()
        seen = [e async for e in log.follow(ids[-3]) if e is not None]
        assert [e.id for e in seen] == ids[-2:]

    asyncio.run(scenario())


def test_the_paced_clock_runs_at_speed_and_never_jumps_more_than_a_step() -> None:
    clock = PacedClock(speed=10.0, max_step_s=0.02)
    t0 = time.monotonic()
    previous = clock.now()
    for _ in range(50):
        now = clock.tick()
        assert 0 < now - previous <= 0.02 + 1e-12
        previous = now
    wall = time.monotonic() - t0
    # 50 steps of 20 ms simulated at 10x take about 0.1 s of wall time, not less.
    assert abs(clock.now() - 1.0) < 1e-9
    assert wall >= 0.09
    clock.sleep(0.5)  # a driver's own wait moves time on at once
    assert abs(clock.now() - 1.5) < 1e-9
