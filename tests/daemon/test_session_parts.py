"""The small parts sessions are built from: block queues, the event log, the paced clock,
the bound on what finished sessions hold."""

from __future__ import annotations

import asyncio
import time
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest

from icocal.daemon.acquisition import BlockQueue
from icocal.daemon.pacing import PacedClock
from icocal.daemon.sessions.events import CoverageEvent, DeclaredEvent, PoseEvent, StateEvent
from icocal.daemon.sessions.lifecycle import (
    FINISHED_SESSIONS_KEPT,
    FINISHED_SESSIONS_WHOLE,
    bound_finished_sessions,
)
from icocal.daemon.sessions.model import (
    CalibrationSession,
    DeviceRun,
    EventLog,
    SessionSpec,
    SessionState,
)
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


def _pose(device: str, face: int) -> PoseEvent:
    return PoseEvent(
        device_id=device, state=PoseState.CAPTURING, face=face, fraction=0.5, next_face=None
    )


def test_a_closed_log_keeps_every_outcome_and_each_devices_last_update() -> None:
    log = EventLog()
    for i in range(300):
        device = f"dev{i % 3}"
        log.append(_pose(device, i % 20 + 1))
        log.append(CoverageEvent(device_id=device, fraction=i / 300))
        if i % 30 == 0:
            log.append(StateEvent(state=SessionState.COLLECTING, reason=f"outcome {i}"))
    log.append(StateEvent(state=SessionState.COMPLETED))
    log.close()
    whole = log.since(0)
    log.drop_superseded()
    kept = log.since(0)

    outcomes = [e for e in whole if e.type == "state"]
    assert [e for e in kept if e.type == "state"] == outcomes
    last = {(e.type, getattr(e.data, "device_id", "")): e for e in whole if e.type != "state"}
    assert sorted(e.id for e in kept if e.type != "state") == sorted(e.id for e in last.values())
    assert len(kept) == len(outcomes) + 2 * 3  # pose and coverage, per device
    assert [e.id for e in kept] == sorted(e.id for e in kept)
    # A reader resuming from any id gets what is kept after it.
    middle = whole[len(whole) // 2].id
    assert log.since(middle) == [e for e in kept if e.id > middle]


def test_only_a_closed_log_drops_updates() -> None:
    log = EventLog()
    log.append(_pose("dev", 1))
    with pytest.raises(RuntimeError):
        log.drop_superseded()


def _finished_session(n: int, *, devices: int, poses_per_device: int) -> CalibrationSession:
    names = [f"dev{i}" for i in range(devices)]
    spec = SessionSpec(
        serials={d: f"S{n}-{d}" for d in names},
        sensors=("accel",),
        mode="auto",
        hold_s=1.0,
        faces_required=20,
        mag_coverage_required=0.0,
        timeout_s=None,
    )
    runs = {d: DeviceRun(d, spec.serials[d], "fingerprint", i) for i, d in enumerate(names)}
    started = datetime(2026, 12, 18, tzinfo=UTC) + timedelta(minutes=n)
    session = CalibrationSession(
        f"session-{n}", spec, runs, created_at=started, finished_at=started
    )
    session.events.append(StateEvent(state=SessionState.COLLECTING))
    for i in range(poses_per_device):
        for d in names:
            session.events.append(_pose(d, i % 20 + 1))
    for d in names:
        session.events.append(CoverageEvent(device_id=d, fraction=0.5))
    session.state = SessionState.COMPLETED
    session.events.append(StateEvent(state=session.state))
    session.events.close()
    return session


@pytest.mark.parametrize("poses_per_device", [40, 400])
def test_finished_sessions_hold_a_bounded_number_of_events(poses_per_device: int) -> None:
    # What the daemon holds for its finished sessions must not grow with the number
    # of sessions run (past FINISHED_SESSIONS_KEPT) nor with how long each ran (past
    # the newest FINISHED_SESSIONS_WHOLE): per held session, its outcomes and one
    # pose and one coverage update per device.
    devices = 8
    sessions: dict[str, CalibrationSession] = {}
    for n in range(FINISHED_SESSIONS_KEPT + 10):
        session = _finished_session(n, devices=devices, poses_per_device=poses_per_device)
        sessions[session.session_id] = session
        bound_finished_sessions(sessions)  # as SessionManager does at each session's end

    assert len(sessions) == FINISHED_SESSIONS_KEPT
    newest = sorted(sessions.values(), key=lambda s: s.created_at, reverse=True)
    assert newest[0].session_id == f"session-{FINISHED_SESSIONS_KEPT + 9}"
    whole = 2 + devices * (poses_per_device + 1)  # two states, every update
    assert [len(s.events) for s in newest[:FINISHED_SESSIONS_WHOLE]] == [whole] * 2
    compact = 2 + devices * 2  # two states, the last pose and coverage per device
    assert [len(s.events) for s in newest[FINISHED_SESSIONS_WHOLE:]] == [compact] * (
        FINISHED_SESSIONS_KEPT - FINISHED_SESSIONS_WHOLE
    )
