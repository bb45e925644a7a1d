"""Sessions this daemon no longer holds in memory, rebuilt from the registry.

After a restart, `GET /v1/sessions/{id}` still answers for the sessions the
registry knows: the interrupted one shows as interrupted, finished ones with
their stored face captures and calibrations; `GET .../events` replays what the
registry kept (faces, results, the final state) and ends.
"""

from __future__ import annotations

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
_API_STATE = {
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
        if rec.device_id is None:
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
    state = _API_STATE[stored.state]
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
