"""Replayed event logs of stored sessions: order, ids after a resume, refusal while running."""

from __future__ import annotations

import asyncio
from typing import Any

import pytest

from icocal.daemon.errors import SessionStateError
from icocal.daemon.sessions.events import DeviceEvent, FaceEvent, ResultEvent, StateEvent
from icocal.daemon.sessions.model import (
    CalibrationSession,
    DeviceRun,
    DeviceState,
    SensorResult,
    SessionEvent,
    SessionSpec,
    SessionState,
)
from icocal.daemon.sessions.stored import replay_events

LOST = "no calibration stored (the reason is not kept)"
SPEC = SessionSpec({"dev-a": "A-1", "dev-b": "B-1"}, ("accel",), "auto", 10.0, 20, 0.0, None)


def _stats(face: int, n: int) -> dict[str, Any]:
    """Capture statistics as the registry keeps them (collection._capture_stats)."""
    channel = {"mean": [0.0, 0.0, 1.0], "std_error": [None, 0.1, 0.1], "n": n}
    return {
        "face": face,
        "n": n,
        "t_start": 1.0,
        "t_end": 2.0,
        "excluded": 0,
        "angle_deg": 0.5,
        **{name: channel for name in ("accel", "gyro", "mag", "temp")},
    }


def _session(state: SessionState) -> CalibrationSession:
    done = DeviceRun("dev-a", "A-1", fingerprint="", registry_id=1, state=DeviceState.DONE)
    done.faces = {3: _stats(3, 5), 1: _stats(1, 4)}
    done.results = [SensorResult("accel", "full", None, None, True, (), {}, None, calibration_id=7)]
    lost = DeviceRun("dev-b", "B-1", fingerprint="", registry_id=2, state=DeviceState.FAILED)
    lost.reason = LOST
    return CalibrationSession("s-1", SPEC, {"dev-a": done, "dev-b": lost}, state=state)


async def _all(after: int, session: CalibrationSession) -> list[SessionEvent]:
    return [e async for e in replay_events(session, after=after).follow(after) if e is not None]


def test_a_replay_ends_in_the_final_state_and_is_numbered_after_the_resume_id() -> None:
    session = _session(SessionState.COMPLETED)
    for after in (0, 437):  # a fresh reader, and one resuming from a live session's id
        events = asyncio.run(_all(after, session))
        assert [e.type for e in events] == ["face", "face", "result", "device", "state"]
        assert [e.id for e in events] == list(range(after + 1, after + 6))
        faces = [e.data for e in events[:2] if isinstance(e.data, FaceEvent)]
        assert [f.face for f in faces] == [1, 3]  # face order
        assert [f.faces_captured for f in faces] == [1, 2]
        assert [f.statistics.n for f in faces] == [4, 5]
        assert isinstance(events[2].data, ResultEvent)
        assert events[2].data.sensors["accel"].calibration_id == 7
        assert events[3].data == DeviceEvent(
            device_id="dev-b", state=DeviceState.FAILED, reason=LOST
        )
        assert events[-1].data == StateEvent(state=SessionState.COMPLETED, reason=None)
        assert events[-1].data.to_json() == '{"state":"completed","reason":null}'


@pytest.mark.parametrize("state", [SessionState.CREATED, SessionState.COLLECTING])
def test_a_session_still_running_elsewhere_is_refused(state: SessionState) -> None:
    with pytest.raises(SessionStateError, match="only available from the daemon running it"):
        replay_events(_session(state))
