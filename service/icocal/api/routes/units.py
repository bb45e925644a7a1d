"""Per-unit calibrations for the production line: the current one, history, exports,
chip bindings, and an administrator's retirement of a calibration."""

from __future__ import annotations

import asyncio
import json
import re
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Path, Query, Response
from starlette.types import ASGIApp, Receive, Scope, Send

from icocal.api.auth import AdminDep, ReaderDep
from icocal.api.deps import ReadThreadsDep, RegistryDep, UnitCacheDep
from icocal.api.domain_errors import (
    CalibrationFailedProblemError,
    CalibrationNotFoundProblemError,
    InvalidSerialProblemError,
    LatestCalibrationFailedProblemError,
)
from icocal.api.problems import problem_responses
from icocal.api.schemas import (
    SERIAL_PATTERN,
    BindingOut,
    CalibrationOut,
    RetireRequest,
    UnitCalibration,
)
from icocal.api.state import AppState
from icocal.api.tokens import ANONYMOUS
from icocal.api.versioning import API_PREFIX
from icocal.api.views import binding_out, calibration_out
from icocal.daemon.read_threads import ReadThreads
from icocal.exports import MEDIA_TYPES, calibration_set_document, refusal, render
from icocal.store import (
    CalibrationSet,
    CurrentDocument,
    DocumentBusyError,
    NoCalibrationError,
    Registry,
)
from icocal.vocabulary import SENSORS

router = APIRouter(tags=["units"])
_SERIAL = re.compile(SERIAL_PATTERN)
# Declared in the OpenAPI document but checked here, so that a malformed serial gets
# its own problem code (invalid-serial) rather than the generic validation-failed.
SerialPath = Annotated[
    str,
    Path(description="Unit serial number", json_schema_extra={"pattern": SERIAL_PATTERN}),
]


def checked_serial(serial: str) -> str:
    if not _SERIAL.fullmatch(serial):
        raise InvalidSerialProblemError(
            f"{serial[:120]!r} is not a serial: 1-100 characters of A-Z a-z 0-9 . _ : -, "
            "starting with a letter or digit",
            serial=serial[:120],
        )
    return serial


def _refuse_failed(chosen: CalibrationSet) -> None:
    """A failed verdict is never served as parameters to flash; the problem says which."""
    refused = refusal(chosen)
    if refused is None:
        return
    if chosen.selection == "current":
        raise LatestCalibrationFailedProblemError(refused["detail"], **refused["extensions"])
    raise CalibrationFailedProblemError(refused["detail"], **refused["extensions"])


def _stored_answer(stored: CurrentDocument) -> Response:
    """The answer a unit's stored current fetch gives: its bytes, or its refusal."""
    if stored.status == 409:
        refused = json.loads(stored.body)
        raise LatestCalibrationFailedProblemError(refused["detail"], **refused["extensions"])
    return Response(
        stored.body, media_type=MEDIA_TYPES["json"], headers=_disposition(stored.serial, "json")
    )


async def _stored_document(
    registry: Registry, threads: ReadThreads, serial: str
) -> CurrentDocument | None:
    """SQLite: on the event loop (one primary-key SELECT on a connection that never waits
    costs less than the hop to a thread), on a read thread only if the file is busy.
    PostgreSQL: on a read thread, as a round trip would block the loop."""
    if registry.backend == "sqlite":
        try:
            return registry.current_document(serial, wait=False)
        except DocumentBusyError:
            pass
    return await threads.run(registry.current_document, serial)


def _disposition(serial: str, format: str) -> dict[str, str]:
    filename = f"{serial}-calibration.{'h' if format == 'c' else format}"
    return {"Content-Disposition": f'inline; filename="{filename}"'}


def _choose(registry: Registry, serial: str, session: str | None, mix: bool) -> CalibrationSet:
    if session is not None:
        chosen = registry.session_calibration(serial, session)
        if not mix:
            return chosen
        # Both: that session's sensors, the sensors it lacks from the newest accepted
        # elsewhere. A failure in the named session is still refused, never filled in.
        _refuse_failed(chosen)
        try:
            others = registry.mixed_calibration(serial).calibrations
        except NoCalibrationError:
            others = {}
        merged = {**others, **chosen.calibrations}
        ordered = {s: merged[s] for s in SENSORS if s in merged}
        return CalibrationSet(serial, "mixed", None, ordered)
    if mix:
        return registry.mixed_calibration(serial)
    return registry.current_calibration(serial)


@router.get(
    "/units/{serial}/calibration",
    response_model=UnitCalibration,
    responses={
        200: {
            "content": {
                "application/yaml": {"schema": {"type": "string"}},
                "text/x-chdr": {"schema": {"type": "string"}},
            }
        },
        **problem_responses(401, 403, 404, 409, 503),
    },
)
async def get_unit_calibration(
    *,
    serial: SerialPath,
    _: ReaderDep,
    registry: RegistryDep,
    cache: UnitCacheDep,
    threads: ReadThreadsDep,
    format: Annotated[Literal["json", "yaml", "c"], Query(description="Export format")] = "json",
    session: Annotated[
        str | None,
        Query(
            min_length=1,
            max_length=200,
            description="This session's calibration of the unit instead of the current one",
        ),
    ] = None,
    mix: Annotated[
        bool,
        Query(
            description="The newest accepted calibration of each sensor, across sessions; "
            "with session: that session's sensors, the ones it lacks from elsewhere"
        ),
    ] = False,
) -> Response:
    """The unit's current calibration: every sensor from its latest session with a verdict
    for it. 409 latest-calibration-failed when that verdict is a failure."""
    checked_serial(serial)
    current = session is None and not mix
    if current and format == "json":
        # The line's fetch: the document as the registry keeps it rendered, written in
        # the transaction that made it current (store/_current_document.py). Cheaper
        # than the memory cache would be, and current across benches sharing a registry.
        stored = await _stored_document(registry, threads, serial)
        if stored is None or stored.renderer != registry.renderer.stamp:
            # Never rendered (a unit stored before schema 0007) or by other code (an
            # upgrade): render it now and keep it; None for a unit without a calibration.
            stored = await threads.run(registry.refresh_current_document, serial)
        if stored is not None:
            return _stored_answer(stored)
    body = cache.get(serial, format) if current else None
    if body is None:
        generation = cache.generation(serial)

        def fetch() -> tuple[dict[str, Any], str]:
            # Query, document and rendering in one hop to the read threads: none of it
            # runs on the event loop, which keeps serving other requests meanwhile.
            chosen = _choose(registry, serial, session, mix)
            _refuse_failed(chosen)
            document = calibration_set_document(chosen)
            return document, render(document, format)

        document, body = await threads.run(fetch)
        if current:
            cache.put(serial, document, format, generation, body)
    return Response(body, media_type=MEDIA_TYPES[format], headers=_disposition(serial, format))


@router.get("/units/{serial}/calibrations", responses=problem_responses(401, 403, 404, 422, 503))
async def get_unit_history(
    serial: SerialPath, _: ReaderDep, registry: RegistryDep
) -> list[CalibrationOut]:
    """Every calibration of the unit, accepted, failed or retired, oldest first."""
    checked_serial(serial)
    history = await asyncio.to_thread(registry.history, serial)
    return [calibration_out(c) for c in history]


@router.get("/units/{serial}/bindings", responses=problem_responses(401, 403, 404, 422, 503))
async def get_unit_bindings(
    serial: SerialPath, _: ReaderDep, registry: RegistryDep
) -> list[BindingOut]:
    """Every binding of the serial to a chip, oldest first; the last one is in force."""
    checked_serial(serial)
    bindings = await asyncio.to_thread(registry.bindings, serial)
    return [binding_out(b) for b in bindings]


@router.post(
    "/units/{serial}/calibrations/{calibration_id}/retire",
    responses=problem_responses(401, 403, 404, 409, 503),
)
async def retire_calibration(
    *,
    serial: SerialPath,
    calibration_id: Annotated[int, Path(ge=1, le=2**62)],
    body: RetireRequest,
    principal: AdminDep,
    registry: RegistryDep,
    cache: UnitCacheDep,
) -> CalibrationOut:
    """Withdraw a calibration (admin): it stays in the history with the reason and is
    never current again, so the unit's previous session may become current."""
    checked_serial(serial)

    def retire() -> CalibrationOut:
        found = registry.get_calibration(calibration_id)
        if found.serial != serial:
            raise CalibrationNotFoundProblemError(
                f"unit {serial!r} has no calibration {calibration_id}",
                serial=serial,
                calibration_id=calibration_id,
            )
        by = None if principal is ANONYMOUS else principal.name
        return calibration_out(
            registry.retire_calibration(calibration_id, body.reason, retired_by=by)
        )

    retired = await asyncio.to_thread(retire)
    cache.invalidate(serial)
    return retired


_FETCH_PATH = re.compile(re.escape(API_PREFIX) + r"/units/([^/]+)/calibration")
_BEARER = re.compile(r"[Bb][Ee][Aa][Rr][Ee][Rr] +(\S+) *")
_JSON_HEADERS = [(b"content-type", MEDIA_TYPES["json"].encode())]


class LineFetch:
    """ASGI middleware: the production line's fetch (GET .../units/{serial}/calibration,
    no query) answered with the stored document, before FastAPI's routing and dependency
    solving, which cost more than the rest of that fetch (docs/api.md).

    Only the ordinary case is answered here: a reader (or no tokens configured), a stored
    document of this renderer, accepted. Anything else (a query, a missing or refused
    token, no row, a stale or refused row, a busy file, an error) goes on to the route,
    which answers exactly as it would have without this; so does every other request.
    """

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope["method"] == "GET" and not scope["query_string"]:
            found = _FETCH_PATH.fullmatch(scope["path"])
            if found is not None and await self._answer(scope, found[1], send):
                return
        await self.app(scope, receive, send)

    async def _answer(self, scope: Scope, serial: str, send: Send) -> bool:
        state = getattr(scope["app"].state, "icocal", None)
        if not isinstance(state, AppState) or not _SERIAL.fullmatch(serial):
            return False
        if state.verifier.enabled and not _reader(state, scope):
            return False
        registry = state.resources.get("registry")
        threads = state.resources.get("read_threads")
        if not isinstance(registry, Registry) or not isinstance(threads, ReadThreads):
            return False
        try:
            stored = await _stored_document(registry, threads, serial)
        except Exception:
            return False
        if stored is None or stored.status != 200 or stored.renderer != registry.renderer.stamp:
            return False
        body = stored.body.encode()
        headers = [
            *_JSON_HEADERS,
            (b"content-length", str(len(body)).encode()),
            *_disposition_raw(serial),
        ]
        await send({"type": "http.response.start", "status": 200, "headers": headers})
        await send({"type": "http.response.body", "body": body})
        return True


def _reader(state: AppState, scope: Scope) -> bool:
    """The request carries a bearer token that holds the reader scope (auth.require's test)."""
    for name, value in scope["headers"]:
        if name == b"authorization":
            found = _BEARER.fullmatch(value.decode("latin-1"))
            if found is None:
                return False
            principal = state.verifier.verify(found[1])
            return principal is not None and principal.allows("reader")
    return False


def _disposition_raw(serial: str) -> list[tuple[bytes, bytes]]:
    return [(k.lower().encode(), v.encode()) for k, v in _disposition(serial, "json").items()]
