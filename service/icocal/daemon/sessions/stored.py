"""Sessions this daemon no longer holds in memory, rebuilt from the registry.

After a restart, `GET /v1/sessions/{id}` still answers for the sessions the
registry knows: the interrupted one shows as interrupted, finished ones with
their stored face captures and calibrations; `GET .../events` replays what the
registry kept (faces, results, the final state) and ends.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any, cast

from icocal.daemon.errors import SessionNotFoundError, SessionStateError
from icocal.daemon.sessions.events import (
    DeviceEvent,
    FaceEvent,
    FaceStatistics,
    StateEvent,
    result_event,
)
from icocal.daemon.sessions.model import (
    REGISTRY_STATE,
    CalibrationSession,
    DeviceRun,
    DeviceState,
    EventLog,
    SensorResult,
    SessionSpec,
    SessionState,
)
from icocal.quality import FitFailure
from icocal.store import InvalidRecordError, NotFoundError, Registry
from icocal.vocabulary import FACE_COUNT, Sensor

# The registry's coarser states, seen from the API (store.records.SESSION_STATES).
API_STATE = {
    "pending": SessionState.CREATED,
    "running": SessionState.COLLECTING,
    "completed": SessionState.COMPLETED,
    "failed": SessionState.FAILED,
    "cancelled": SessionState.CANCELLED,
    "interrupted": SessionState.INTERRUPTED,
}


def load_stored_session(registry: Registry, session_id: str) -> CalibrationSession:
    """Blocking (registry reads): call it from a worker thread."""
    try:
        stored = registry.get_session(session_id)
    except (NotFoundError, InvalidRecordError):  # malformed ids name no session either
        raise SessionNotFoundError(session_id) from None
    settings: dict[str, Any] = stored.settings
    serials: dict[str, str] = dict(settings.get("serials", {}))
    spec = SessionSpec(
        serials=serials,
        sensors=cast(tuple[Sensor, ...], tuple(settings.get("sensors", ()))),
        mode=settings.get("mode", "auto"),
        hold_s=float(settings.get("hold_s", 0.0)),
        faces_required=int(settings.get("faces_required", FACE_COUNT)),
        mag_coverage_required=float(settings.get("mag_coverage_required", 0.0)),
        timeout_s=settings.get("timeout_s"),
    )
    slot_of: dict[int, str] = {}
    runs: dict[str, DeviceRun] = {}
    for dev, serial in serials.items():
        runs[dev] = DeviceRun(dev, serial, fingerprint="", registry_id=-1)
    for capture in registry.face_captures(session_id):
        device_id = capture.capture.device_id
        if device_id not in slot_of:
            slot_of[device_id] = registry.get_device(device_id).slot
        run = runs.get(slot_of[device_id])
        if run is not None:
            run.faces[capture.capture.face] = capture.capture.stats
    for cal in registry.by_session(session_id):
        rec = cal.record
        # A refit of the session's inputs is the unit's (its history), not what the
        # session itself produced.
        if rec.device_id is None or rec.provenance.source_session_id is not None:
            continue
        if rec.device_id not in slot_of:
            slot_of[rec.device_id] = registry.get_device(rec.device_id).slot
        run = runs.get(slot_of[rec.device_id])
        if run is None:
            continue
        fitted = not isinstance(rec.quality, FitFailure)
        run.results.append(
            SensorResult(
                sensor=rec.sensor,
                model=rec.model,
                K=[list(row) for row in rec.K] if fitted else None,
                b=list(rec.b) if fitted else None,
                accepted=rec.accepted,
                reasons=rec.reasons,
                quality=rec.quality,
                error=rec.quality.error if isinstance(rec.quality, FitFailure) else None,
                calibration_id=cal.calibration_id,
            )
        )
    state = API_STATE[stored.state]
    for run in runs.values():
        run.next_face = None
        if run.results:
            run.state = DeviceState.DONE
        elif state.terminal:
            run.state = DeviceState.FAILED
            # A session that ended on its own (completed) does not store why one device
            # produced nothing; an interrupted, failed or cancelled one does, for all.
            run.reason = stored.state_reason or "no calibration stored (the reason is not kept)"
    return CalibrationSession(
        session_id,
        spec,
        runs,
        created_at=stored.created_at,
        state=state,
        reason=stored.state_reason,
        started_at=stored.started_at,
        finished_at=stored.finished_at,
    )


@dataclass(frozen=True)
class SessionListing:
    """One row of the session list: the registry's record, the live state if held."""

    session_id: str
    state: SessionState
    reason: str | None
    bench_id: str
    serials: tuple[str, ...]
    created_at: datetime
    finished_at: datetime | None


def list_sessions(
    registry: Registry,
    held: Mapping[str, CalibrationSession],
    *,
    states: Sequence[SessionState] = (),
    serial: str | None = None,
    created_after: datetime | None = None,
    created_before: datetime | None = None,
    limit: int = 50,
    cursor: str | None = None,
) -> tuple[list[SessionListing], str | None]:
    """A page of the sessions the registry holds, newest first, and the next cursor.

    Blocking (registry reads): call it from a worker thread. The registry keeps one
    "running" state for collecting and fitting; a session this daemon holds shows its
    live state, and a filter on one of the two drops the other from the page, so a
    page may hold fewer than `limit` sessions (only a missing cursor means the end).
    """
    page = registry.session_page(
        states=sorted({REGISTRY_STATE[s] for s in states}),
        serial=serial,
        created_after=created_after,
        created_before=created_before,
        limit=limit,
        cursor=cursor,
    )
    out = []
    for stored in page.sessions:
        live = held.get(stored.session_id)
        state = live.state if live is not None else API_STATE[stored.state]
        if states and state not in states:
            continue
        out.append(
            SessionListing(
                session_id=stored.session_id,
                state=state,
                reason=live.reason if live is not None else stored.state_reason,
                bench_id=stored.bench_id,
                serials=stored.serials,
                created_at=stored.created_at,
                finished_at=live.finished_at if live is not None else stored.finished_at,
            )
        )
    return out, page.next_cursor


def replay_events(session: CalibrationSession, after: int = 0) -> EventLog:
    """A closed event log of a stored, finished session, in the live log's event shapes:
    each device's faces (in face order: the capture times are not kept), its device
    state and results, then the session's final state. Pose, coverage, refused and
    declared events are not stored, so they are not replayed.

    after: the id a client resumes from (Last-Event-ID). The replay's ids start after
    it, so a client that followed the live session before a restart still gets the
    whole stored outcome, ending in the terminal state, rather than nothing (its live
    ids are unrelated to the replay's). A session the registry still lists as pending
    or running is not over; SessionStateError (409): its events are only where it runs.
    """
    if not session.state.terminal:
        raise SessionStateError(
            f"session {session.session_id} is {session.state.value} in the registry but not "
            "held by this daemon (another bench's, or not closed); its events are only "
            "available from the daemon running it"
        )
    log = EventLog(first_id=after + 1)
    for run in session.devices.values():
        for count, face in enumerate(sorted(run.faces), start=1):
            log.append(
                FaceEvent(
                    device_id=run.device_id,
                    face=face,
                    faces_captured=count,
                    next_face=None,
                    statistics=FaceStatistics.model_validate(run.faces[face]),
                )
            )
        if run.state is DeviceState.FAILED:
            log.append(DeviceEvent(device_id=run.device_id, state=run.state, reason=run.reason))
        if run.results:
            log.append(result_event(run))
    log.append(StateEvent(state=session.state, reason=session.reason))
    log.close()
    return log
