"""RFC 9457 problem details for every error response.

Every non-2xx answer is ``application/problem+json`` with a stable ``type`` URI
(``https://icocal.dev/problems/<code>``, listed in docs/api.md) and the same
``code`` as a plain member, so clients can switch on either. Codes for plain HTTP
statuses are the reason phrase in kebab case (``method-not-allowed``), and the
domain classes below reuse those where they overlap, so each code has one title.

Exception tree (raise these from routes and the runtime; one class, one code):

    ProblemError                      (any status, base)
     +-- NotFoundError                404 not-found
     +-- ConflictError                409 conflict   (e.g. a device busy in another session)
     +-- InvalidError                 422 invalid    (semantically bad input past schema checks)
     +-- UnauthorisedError            401 unauthorized, WWW-Authenticate: Bearer
     +-- ForbiddenError               403 forbidden (insufficient scope)
     +-- UnavailableError             503 service-unavailable, Retry-After

Subclass to add a more specific code: ``class DeviceBusyError(ConflictError):
code = "device-busy"; title = "Device busy"``.
"""

from __future__ import annotations

import json
import logging
import re
import uuid
from http import HTTPStatus
from typing import Any, ClassVar

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from icocal.errors import IcocalError

PROBLEM_MEDIA_TYPE = "application/problem+json"
PROBLEM_TYPE_BASE = "https://icocal.dev/problems/"
PROBLEM_SCHEMA_REF = "#/components/schemas/Problem"

log = logging.getLogger(__name__)


def problem_type(code: str) -> str:
    return PROBLEM_TYPE_BASE + code


class ValidationIssue(BaseModel):
    loc: list[str | int]
    msg: str
    type: str


class Problem(BaseModel):
    """An RFC 9457 problem document; extension members are allowed."""

    model_config = ConfigDict(extra="allow")

    type: str = Field(description="URI naming the problem type; documented in docs/api.md")
    title: str = Field(description="Short summary, the same for every problem of this type")
    status: int = Field(ge=400, le=599)
    code: str = Field(description="The last path segment of `type`, for easy matching")
    detail: str | None = Field(default=None, description="What went wrong this time")
    instance: str | None = Field(default=None, description="The request path")
    errors: list[ValidationIssue] | None = Field(
        default=None, description="Per-field problems (validation-failed only)"
    )


class ProblemResponse(JSONResponse):
    media_type = PROBLEM_MEDIA_TYPE


class ProblemError(IcocalError):
    """A domain failure that maps to exactly one problem type."""

    status: ClassVar[int] = 500
    code: ClassVar[str] = "internal-error"
    title: ClassVar[str] = "Internal server error"

    def __init__(
        self,
        detail: str | None = None,
        *,
        headers: dict[str, str] | None = None,
        **extensions: Any,
    ) -> None:
        super().__init__(detail or self.title)
        self.detail = detail
        self.headers = dict(headers or {})
        self.extensions = extensions

    def to_problem(self, instance: str | None = None) -> Problem:
        return Problem.model_validate(
            {
                **self.extensions,
                "type": problem_type(self.code),
                "title": self.title,
                "status": self.status,
                "code": self.code,
                "detail": self.detail,
                "instance": instance,
            }
        )


class NotFoundError(ProblemError):
    status, code, title = 404, "not-found", "Not Found"


class ConflictError(ProblemError):
    status, code, title = 409, "conflict", "Conflict"


class InvalidError(ProblemError):
    status, code, title = 422, "invalid", "Invalid request"


class UnauthorisedError(ProblemError):
    status, code, title = 401, "unauthorized", "Unauthorized"

    def __init__(self, detail: str | None = None, *, invalid_token: bool = False) -> None:
        # RFC 6750 3: a challenge on every 401; error="invalid_token" when one was sent.
        challenge = 'Bearer realm="icocal"'
        if invalid_token:
            challenge += ', error="invalid_token"'
        super().__init__(detail, headers={"WWW-Authenticate": challenge})


class ForbiddenError(ProblemError):
    status, code, title = 403, "forbidden", "Forbidden"

    def __init__(self, detail: str | None = None, *, required_scope: str | None = None) -> None:
        headers = {}
        extensions: dict[str, Any] = {}
        if required_scope is not None:
            # RFC 6750 3.1: insufficient_scope names the scope that would have worked.
            headers["WWW-Authenticate"] = (
                f'Bearer realm="icocal", error="insufficient_scope", scope="{required_scope}"'
            )
            extensions["required_scope"] = required_scope
        super().__init__(detail, headers=headers, **extensions)


class UnavailableError(ProblemError):
    status, code, title = 503, "service-unavailable", "Service Unavailable"

    def __init__(self, detail: str | None = None, *, retry_after_s: int = 5, **ext: Any) -> None:
        super().__init__(
            detail, headers={"Retry-After": str(retry_after_s)}, retry_after_s=retry_after_s, **ext
        )


def _problem_response(problem: Problem, headers: dict[str, str] | None = None) -> ProblemResponse:
    body = problem.model_dump(mode="json", exclude_none=True)
    return ProblemResponse(body, status_code=problem.status, headers=headers)


def _http_code(status: int) -> tuple[str, str]:
    try:
        phrase = HTTPStatus(status).phrase
    except ValueError:
        phrase = "HTTP error"
    return phrase.lower().replace(" ", "-").replace("'", ""), phrase


def _allowed_methods(request: Request) -> str | None:
    """The methods the OpenAPI document declares at this path (RFC 9110 15.5.6: a 405
    lists them), or None for a path it does not describe.

    Starlette's own Allow names only the first route whose path matched, so a path
    served by GET and POST in two routes answered OPTIONS with `Allow: POST`.
    """
    path = request.url.path
    for template, item in request.app.openapi().get("paths", {}).items():
        pattern = re.sub(r"\\\{[^/]+?\\\}", "[^/]+", re.escape(template))
        if re.fullmatch(pattern, path):
            return ", ".join(sorted(method.upper() for method in item))
    return None


async def _on_http_exception(request: Request, exc: Exception) -> ProblemResponse:
    assert isinstance(exc, StarletteHTTPException)
    headers = dict(exc.headers or {})
    if exc.status_code == 405:
        allow = _allowed_methods(request)
        if allow is not None:
            headers["Allow"] = allow
    code, title = _http_code(exc.status_code)
    detail = exc.detail if isinstance(exc.detail, str) and exc.detail != title else None
    problem = Problem(
        type=problem_type(code),
        title=title,
        status=exc.status_code,
        code=code,
        detail=detail,
        instance=request.url.path,
    )
    return _problem_response(problem, headers)


async def _on_validation_error(request: Request, exc: Exception) -> ProblemResponse:
    assert isinstance(exc, RequestValidationError)
    # Only loc/msg/type: `ctx` may hold values that do not serialise, `input` may echo secrets.
    issues = [
        ValidationIssue(
            loc=[p if isinstance(p, int) else str(p) for p in e.get("loc", ())],
            msg=str(e.get("msg", "")),
            type=str(e.get("type", "")),
        )
        for e in jsonable_encoder(exc.errors())
    ]
    summary = "; ".join(f"{'.'.join(map(str, i.loc))}: {i.msg}" for i in issues)
    problem = Problem(
        type=problem_type("validation-failed"),
        title="Request validation failed",
        status=422,
        code="validation-failed",
        detail=summary or None,
        instance=request.url.path,
        errors=issues,
    )
    return _problem_response(problem)


async def _on_problem_error(request: Request, exc: Exception) -> ProblemResponse:
    assert isinstance(exc, ProblemError)
    return _problem_response(exc.to_problem(request.url.path), exc.headers)


def _internal_error(method: str, path: str) -> Problem:
    error_id = uuid.uuid4().hex[:12]
    log.exception("unhandled error %s on %s %s", error_id, method, path)
    problem = Problem(
        type=problem_type("internal-error"),
        title="Internal server error",
        status=500,
        code="internal-error",
        # Never the exception text or traceback: they can carry paths, SQL or secrets.
        detail=f"An unexpected error occurred; the server log has details (error id {error_id}).",
        instance=path,
    )
    problem.error_id = error_id  # type: ignore[attr-defined]  # extension member
    return problem


class UnexpectedErrorMiddleware:
    """Answers an unhandled exception with a 500 problem document, and stops it there.

    Starlette's own last-resort handler sends its response and then re-raises, and
    the server then drops the keep-alive connection, so a client's next request on
    it fails with a reset. Catching here, inside that handler, keeps the
    connection usable; the traceback goes to the log once, under an error id.
    """

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = False

        async def tracking_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, receive, tracking_send)
        except Exception:
            if started:  # half a response is out; the server can only close the connection
                raise
            problem = _internal_error(scope.get("method", "?"), scope.get("path", "?"))
            await _problem_response(problem)(scope, receive, send)


DEFAULT_MAX_BODY_BYTES = 64 * 1024  # settings.server.max_body_bytes


def _too_large(path: str, size: int | None, limit: int) -> ProblemResponse:
    told = f"is {size} bytes" if size is not None else "is longer"
    problem = Problem(
        type=problem_type("body-too-large"),
        title="Request body too large",
        status=413,
        code="body-too-large",
        detail=f"The request body {told}; this daemon reads at most {limit} bytes "
        "(server.max_body_bytes).",
        instance=path,
    )
    problem.max_body_bytes = limit  # type: ignore[attr-defined]  # extension member
    return _problem_response(problem, {"Connection": "close"})


class BodyLimitMiddleware:
    """Refuses a request body over `max_bytes` with 413 before anything parses it.

    A Content-Length over the limit is refused unread. A chunked body (no length) is
    read up to the limit here and handed on whole, or refused once it passes it: the
    JSON parser and validation never see a large body, so one request cannot spend
    seconds of the event loop that also drains the devices' FIFOs.
    """

    def __init__(self, app: ASGIApp, max_bytes: int = DEFAULT_MAX_BODY_BYTES) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers") or [])
        length = headers.get(b"content-length")
        path = scope.get("path", "?")
        if length is not None:
            try:
                size = int(length)
            except ValueError:
                size = None
            if size is not None and size > self.max_bytes:
                await _too_large(path, size, self.max_bytes)(scope, receive, send)
                return
            await self.app(scope, receive, send)
            return
        if b"chunked" not in headers.get(b"transfer-encoding", b"").lower():
            await self.app(scope, receive, send)
            return
        buffered: list[Message] = []
        total = 0
        while True:
            message = await receive()
            buffered.append(message)
            if message["type"] != "http.request":
                break
            total += len(message.get("body", b""))
            if total > self.max_bytes:
                await _too_large(path, None, self.max_bytes)(scope, receive, send)
                return
            if not message.get("more_body", False):
                break

        async def replay() -> Message:
            return buffered.pop(0) if buffered else await receive()

        await self.app(scope, replay, send)


def install_problem_handlers(app: FastAPI) -> None:
    app.add_exception_handler(StarletteHTTPException, _on_http_exception)
    app.add_exception_handler(RequestValidationError, _on_validation_error)
    app.add_exception_handler(ProblemError, _on_problem_error)
    app.add_middleware(UnexpectedErrorMiddleware)


def problem_responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI `responses=` entries declaring problem documents for these statuses."""
    responses: dict[int | str, dict[str, Any]] = {}
    for status in statuses:
        responses[status] = {
            "description": _http_code(status)[1],
            "content": {PROBLEM_MEDIA_TYPE: {"schema": {"$ref": PROBLEM_SCHEMA_REF}}},
        }
    return responses


def problem_openapi(app: FastAPI) -> None:
    """Make app.openapi() declare problem documents: replace FastAPI's 422, add 500 everywhere."""
    build = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is not None:
            return app.openapi_schema
        schema = build()
        schemas = schema.setdefault("components", {}).setdefault("schemas", {})
        problem_schemas = Problem.model_json_schema(ref_template="#/components/schemas/{model}")
        schemas.update(problem_schemas.pop("$defs", {}))
        schemas["Problem"] = problem_schemas
        declared = problem_responses(413, 422, 500)
        for path_item in schema.get("paths", {}).values():
            for operation in path_item.values():
                responses = operation.setdefault("responses", {})
                if "422" in responses:
                    responses["422"] = declared[422]
                if "requestBody" in operation:  # BodyLimitMiddleware
                    responses.setdefault("413", declared[413])
                responses.setdefault("500", declared[500])
        # Drop FastAPI's own validation schemas once nothing refers to them.
        for name in ("HTTPValidationError", "ValidationError"):
            if f'"#/components/schemas/{name}"' not in json.dumps(schema):
                schemas.pop(name, None)
        app.openapi_schema = schema
        return schema

    app.openapi = openapi  # type: ignore[method-assign]
