"""The API's requests as data, shared by the sync and the async client.

Each endpoint is a function returning a `Call`: method, path, query, body and how
to turn a 2xx response into a value. `Client` and `AsyncClient` only differ in
how they send a Call, so the two cannot drift apart.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, Generic, TypeVar
from urllib.parse import quote

import httpx
import pydantic

from icocal_client import _models as m
from icocal_client._exceptions import ResponseError, error_for

T = TypeVar("T")

DEFAULT_URL = "http://127.0.0.1:8155"
URL_VARIABLE = "ICOCAL_URL"
TOKEN_VARIABLE = "ICOCAL_TOKEN"
DEFAULT_TIMEOUT_S = 10.0
# The daemon sends a keep-alive comment every 15 s; a stream silent for much longer is dead.
STREAM_READ_TIMEOUT_S = 60.0
PROBLEM_MEDIA_TYPE = "application/problem+json"


def resolve_url(url: str | None) -> str:
    chosen = url or os.environ.get(URL_VARIABLE) or DEFAULT_URL
    if not chosen.startswith(("http://", "https://")):
        raise ValueError(f"daemon URL must start with http:// or https://, got {chosen!r}")
    return chosen.rstrip("/")


def resolve_token(token: str | None) -> str | None:
    return token or os.environ.get(TOKEN_VARIABLE) or None


def default_headers(token: str | None, version: str) -> dict[str, str]:
    headers = {"User-Agent": f"icocal-client/{version}", "Accept": "application/json"}
    if token:
        headers["Authorization"] = f"Bearer {token}"
    return headers


def segment(value: str) -> str:
    """One path segment; device ids and serials may contain '/' and ':'."""
    return quote(value, safe="")


@dataclass(frozen=True)
class Call(Generic[T]):
    method: str
    path: str
    parse: Callable[[httpx.Response], T]
    params: dict[str, str] | httpx.QueryParams = field(default_factory=dict)
    body: dict[str, Any] | None = None


def raise_for_problem(response: httpx.Response) -> None:
    """Raise the ApiError subclass that matches a non-2xx response."""
    if response.status_code < 400:
        return
    problem: m.Problem | None = None
    try:
        data = response.json()
        if isinstance(data, dict):
            data.setdefault("status", response.status_code)
            problem = m.Problem.model_validate(data)
    except (ValueError, pydantic.ValidationError):
        problem = None
    if problem is None:  # e.g. a proxy's HTML error page
        problem = m.Problem(
            status=response.status_code,
            title=response.reason_phrase,
            code=response.reason_phrase.lower().replace(" ", "-"),
            detail=response.text[:200] or None,
        )
    raise error_for(problem)


def _model(model: type[T]) -> Callable[[httpx.Response], T]:
    adapter = pydantic.TypeAdapter(model)

    def parse(response: httpx.Response) -> T:
        try:
            return adapter.validate_json(response.content)
        except pydantic.ValidationError as exc:
            raise ResponseError(f"{response.request.url.path}: unexpected body: {exc}") from exc

    return parse


def _text(response: httpx.Response) -> str:
    return response.text


def health() -> Call[m.Health]:
    return Call("GET", "/v1/health", _model(m.Health))


def info() -> Call[m.Info]:
    return Call("GET", "/v1/info", _model(m.Info))


def devices() -> Call[list[m.Device]]:
    return Call("GET", "/v1/devices", _model(list[m.Device]))


def assignments(
    devices: Mapping[str, str] | Sequence[m.DeviceAssignment],
) -> list[m.DeviceAssignment]:
    if isinstance(devices, Mapping):
        return [m.DeviceAssignment(device_id=d, serial=s) for d, s in devices.items()]
    return list(devices)


def create_session(request: m.SessionCreate) -> Call[m.Session]:
    body = request.model_dump(exclude_none=True)
    return Call("POST", "/v1/sessions", _model(m.Session), body=body)


_SUMMARIES = pydantic.TypeAdapter(list[m.SessionSummary])


def _session_page(response: httpx.Response) -> m.SessionPage:
    try:
        found = _SUMMARIES.validate_json(response.content)
    except pydantic.ValidationError as exc:
        raise ResponseError(f"{response.request.url.path}: unexpected body: {exc}") from exc
    return m.SessionPage(sessions=found, next_cursor=response.headers.get("Next-Cursor"))


def session_page(
    *,
    limit: int | None = None,
    cursor: str | None = None,
    serial: str | None = None,
    states: Sequence[str] = (),
    created_after: datetime | None = None,
    created_before: datetime | None = None,
) -> Call[m.SessionPage]:
    params: list[tuple[str, str | int | float | bool | None]] = []
    if limit is not None:
        params.append(("limit", str(limit)))
    if cursor is not None:
        params.append(("cursor", cursor))
    if serial is not None:
        params.append(("serial", serial))
    params += [("state", s) for s in states]
    for name, when in (("created_after", created_after), ("created_before", created_before)):
        if when is not None:
            if when.tzinfo is None:
                raise ValueError(f"{name} needs a time zone")
            params.append((name, when.isoformat()))
    return Call("GET", "/v1/sessions", _session_page, params=httpx.QueryParams(params))


def session(session_id: str) -> Call[m.Session]:
    return Call("GET", f"/v1/sessions/{segment(session_id)}", _model(m.Session))


def cancel_session(session_id: str) -> Call[m.Session]:
    return Call("POST", f"/v1/sessions/{segment(session_id)}/cancel", _model(m.Session))


def capture(session_id: str, request: m.CaptureRequest) -> Call[m.CaptureResponse]:
    return Call(
        "POST",
        f"/v1/sessions/{segment(session_id)}/captures",
        _model(m.CaptureResponse),
        body=request.model_dump(exclude_none=True),
    )


def events_path(session_id: str) -> str:
    return f"/v1/sessions/{segment(session_id)}/events"


def _choice(fmt: str, session: str | None, mix: bool) -> dict[str, str]:
    if session is not None and mix:
        raise ValueError("ask for one session or for the mixed view, not both")
    params = {"format": fmt}
    if session is not None:
        params["session"] = session
    if mix:
        params["mix"] = "true"
    return params


def unit_calibration(
    serial: str, *, session: str | None = None, mix: bool = False
) -> Call[m.UnitCalibration]:
    return Call(
        "GET",
        f"/v1/units/{segment(serial)}/calibration",
        _model(m.UnitCalibration),
        params=_choice("json", session, mix),
    )


def export_calibration(
    serial: str, fmt: m.ExportFormat, *, session: str | None = None, mix: bool = False
) -> Call[str]:
    if fmt not in m.EXPORT_FORMATS:
        raise ValueError(f"unknown format {fmt!r}; use one of {', '.join(m.EXPORT_FORMATS)}")
    return Call(
        "GET",
        f"/v1/units/{segment(serial)}/calibration",
        _text,
        params=_choice(fmt, session, mix),
    )


def calibration_history(serial: str) -> Call[list[m.Calibration]]:
    return Call("GET", f"/v1/units/{segment(serial)}/calibrations", _model(list[m.Calibration]))


def bindings(serial: str) -> Call[list[m.Binding]]:
    return Call("GET", f"/v1/units/{segment(serial)}/bindings", _model(list[m.Binding]))


def retire_calibration(serial: str, calibration_id: int, reason: str) -> Call[m.Calibration]:
    return Call(
        "POST",
        f"/v1/units/{segment(serial)}/calibrations/{calibration_id}/retire",
        _model(m.Calibration),
        body=m.RetireRequest(reason=reason).model_dump(),
    )


def simulation_devices() -> Call[list[m.SimulatedDevice]]:
    return Call("GET", "/v1/simulation/devices", _model(list[m.SimulatedDevice]))


def simulation_fixture() -> Call[m.Fixture]:
    return Call("GET", "/v1/simulation/fixture", _model(m.Fixture))
