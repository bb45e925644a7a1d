"""Calibration sessions: start, follow (JSON and server-sent events), declare faces, cancel."""

from __future__ import annotations

import asyncio
import re
from collections.abc import AsyncIterator
from datetime import datetime
from typing import Annotated
from urllib.parse import urlencode

from fastapi import APIRouter, Header, Query, Request, Response
from fastapi.responses import StreamingResponse
from pydantic import BeforeValidator

from icocal.api.auth import OperatorDep, SessionReaderDep
from icocal.api.deps import RegistryDep, SessionsDep
from icocal.api.problems import ForbiddenError, InvalidError, problem_responses
from icocal.api.schemas import (
    CaptureAnswer,
    CaptureRequest,
    CaptureResponse,
    SessionCreate,
    SessionOut,
    SessionSummary,
)
from icocal.api.sse import SSE_MEDIA_TYPE, event_stream_response, frame, keep_alive, retry_field
from icocal.api.tokens import ANONYMOUS
from icocal.api.views import session_out
from icocal.daemon.sessions.lifecycle import SessionRequest
from icocal.daemon.sessions.model import SessionState
from icocal.daemon.sessions.stored import list_sessions as stored_sessions
from icocal.store.records import MAX_TEXT

router = APIRouter(tags=["sessions"])


@router.post(
    "/sessions",
    status_code=201,
    responses=problem_responses(401, 403, 404, 409, 503),
)
async def create_session(
    body: SessionCreate, principal: OperatorDep, sessions: SessionsDep, response: Response
) -> SessionOut:
    rebind = frozenset(d.device_id for d in body.devices if d.rebind)
    if rebind and not principal.allows("admin"):
        # Moving a serial to another chip is an administrator's decision (docs/api.md).
        raise ForbiddenError(
            f"Token {principal.name!r} may not rebind a serial; that needs the 'admin' scope.",
            required_scope="admin",
        )
    request = SessionRequest(
        serials={d.device_id: d.serial for d in body.devices},
        sensors=tuple(body.sensors),
        mode=body.mode,
        hold_s=body.hold_s,
        faces_required=body.faces_required,
        mag_coverage_required=body.mag_coverage_required,
        timeout_s=body.timeout_s,
        rebind=rebind,
        requested_by=None if principal is ANONYMOUS else principal.name,
        mag_reference=body.mag_reference,
    )
    session = await sessions.create(request)
    response.headers["Location"] = f"/v1/sessions/{session.session_id}"
    return session_out(session)


_ISO_DATE = re.compile(r"\d{4}-\d{2}-\d{2}[Tt ]")


def _iso_text(value: object) -> object:
    # pydantic reads "0.5" as a Unix time; a query time must be written out as one.
    if isinstance(value, str) and not _ISO_DATE.match(value):
        raise ValueError("not an ISO 8601 date-time, e.g. 2026-12-17T08:00:00Z")
    return value


@router.get("/sessions", responses=problem_responses(401, 403, 404, 503))
async def list_sessions(
    *,
    request: Request,
    _: SessionReaderDep,
    sessions: SessionsDep,
    registry: RegistryDep,
    response: Response,
    limit: Annotated[int, Query(ge=1, le=500, description="Sessions per page")] = 50,
    cursor: Annotated[
        str | None,
        Query(min_length=1, max_length=1000, description="From the previous page's Next-Cursor"),
    ] = None,
    serial: Annotated[
        str | None,
        Query(min_length=1, max_length=MAX_TEXT, description="Only sessions calibrating it"),
    ] = None,
    state: Annotated[
        list[SessionState] | None, Query(description="Only sessions in these states")
    ] = None,
    created_after: Annotated[
        datetime | None,
        BeforeValidator(_iso_text),
        Query(description="Created at or after (ISO 8601 with zone)"),
    ] = None,
    created_before: Annotated[
        datetime | None,
        BeforeValidator(_iso_text),
        Query(description="Created before (ISO 8601 with zone)"),
    ] = None,
) -> list[SessionSummary]:
    """The sessions the registry holds (before a restart too), newest first, a page at a
    time: the next page's cursor comes in the Next-Cursor and Link headers."""
    for name, value in (("created_after", created_after), ("created_before", created_before)):
        if value is not None and value.tzinfo is None:
            raise InvalidError(f"{name} needs a time zone (e.g. 2026-12-17T08:00:00Z)")
    listed, next_cursor = await asyncio.to_thread(
        stored_sessions,
        registry,
        sessions.sessions,
        states=state or (),
        serial=serial,
        created_after=created_after,
        created_before=created_before,
        limit=limit,
        cursor=cursor,
    )
    if next_cursor is not None:
        query = [(k, v) for k, v in request.query_params.multi_items() if k != "cursor"]
        link = f"{request.url.path}?{urlencode([*query, ('cursor', next_cursor)])}"
        response.headers["Next-Cursor"] = next_cursor
        response.headers["Link"] = f'<{link}>; rel="next"'
    return [
        SessionSummary(
            id=s.session_id,
            state=s.state.value,
            reason=s.reason,
            bench_id=s.bench_id,
            serials=list(s.serials),
            created_at=s.created_at,
            finished_at=s.finished_at,
        )
        for s in listed
    ]


@router.get("/sessions/{session_id}", responses=problem_responses(401, 403, 404, 503))
async def get_session(session_id: str, _: SessionReaderDep, sessions: SessionsDep) -> SessionOut:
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
    _: SessionReaderDep,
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
