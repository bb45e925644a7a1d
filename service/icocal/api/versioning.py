"""The API version: in the /v1 prefix (major), in /v1/info and in every response header."""

from __future__ import annotations

from starlette.datastructures import MutableHeaders
from starlette.types import ASGIApp, Message, Receive, Scope, Send

API_PREFIX = "/v1"
# Semantic version of the HTTP API; within /v1 only additive changes (docs/api.md).
API_VERSION = "1.0.0"
API_VERSION_HEADER = "API-Version"


class ApiVersionHeader:
    """Pure ASGI middleware (no buffering, so SSE streams pass straight through)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_version(message: Message) -> None:
            if message["type"] == "http.response.start":
                MutableHeaders(scope=message)[API_VERSION_HEADER] = API_VERSION
            await send(message)

        await self.app(scope, receive, send_with_version)
