"""Calibration sessions: start, follow (JSON and server-sent events), declare faces, cancel."""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import APIRouter, Header, Query, Response
from fastapi.responses import StreamingResponse

from icocal.api.auth import OperatorDep
from icocal.api.deps import SessionsDep
from icocal.api.problems import problem_responses
from icocal.api.schemas import (
    CaptureAnswer,
    CaptureRequest,
    CaptureResponse,
    SessionCreate,
    SessionOut,
    SessionSummary,
)
from icocal.api.sse import SSE_MEDIA_TYPE, event_stream_response, frame, keep_alive, retry_field
from icocal.api.views import session_out
from icocal.daemon.sessions.lifecycle import SessionRequest

router = APIRouter(tags=["sessions"])


@router.post(
    "/sessions",
    status_code=201,
    responses=problem_responses(401, 403, 404, 409, 503),
)
async def create_session(
    body: SessionCreate, _: OperatorDep, sessions: SessionsDep, response: Response
) -> SessionOut:
    request = SessionRequest(
        serials={d.device_id: d.serial for d in body.devices},
        sensors=tuple(body.sensors),
        mode=body.mode,
        hold_s=body.hold_s,
        faces_required=body.faces_required,
        mag_coverage_required=body.mag_coverage_required,
        timeout_s=body.timeout_s,
        mag_reference=body.mag_reference,
    )
    session = await sessions.create(request)
    response.headers["Location"] = f"/v1/sessions/{session.session_id}"
    return session_out(session)


@router.get("/sessions", responses=problem_responses(401, 403, 503))
async def list_sessions(_: OperatorDep, sessions: SessionsDep) -> list[SessionSummary]:
    return [
        SessionSummary(
            id=s.session_id,
            state=s.state.value,
            reason=s.reason,
            created_at=s.created_at,
            finished_at=s.finished_at,
        )
        for s in sessions.recent()
    ]


@router.get("/sessions/{session_id}", responses=problem_responses(401, 403, 404, 503))
async def get_session(session_id: str, _: OperatorDep, sessions: SessionsDep) -> SessionOut:
    return session_out(await sessions.find(session_id))


@router.post(
    "/sessions/{session_id}/captures", responses=problem_responses(401, 403, 404, 409, 503)
)
async def declare_capture(
    session_id: str, body: CaptureRequest, _: OperatorDep, sessions: SessionsDep
) -> CaptureResponse:
    answers = await sessions.declare(session_id, body.face, body.devices)
    return CaptureResponse(
        face=body.face, devices={dev: CaptureAnswer(**a) for dev, a in answers.items()}
    )


@router.post("/sessions/{session_id}/cancel", responses=problem_responses(401, 403, 404, 409, 503))
async def cancel_session(session_id: str, _: OperatorDep, sessions: SessionsDep) -> SessionOut:
    return session_out(await sessions.cancel(session_id))


@router.get(
    "/sessions/{session_id}/events",
    response_class=StreamingResponse,
    responses={200: event_stream_response(), **problem_responses(401, 403, 404, 409, 503)},
)
async def session_events(
    session_id: str,
    _: OperatorDep,
    sessions: SessionsDep,
    last_event_id: Annotated[str | None, Header()] = None,
    after: Annotated[int | None, Query(ge=0, description="Resume after this event id")] = None,
) -> StreamingResponse:
    start = after if after is not None else _parse_id(last_event_id)
    # Not held in memory (e.g. from before a restart): a replay of what was stored.
    events = await sessions.event_log(session_id, after=start)

    async def stream() -> AsyncIterator[str]:
        yield retry_field()
        async for event in events.follow(start):
            yield keep_alive() if event is None else frame(event)

    return StreamingResponse(
        stream(),
        media_type=SSE_MEDIA_TYPE,
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )


def _parse_id(value: str | None) -> int:
    if value is None:
        return 0
    try:
        return max(0, int(value))
    except ValueError:
        return 0
