"""The OpenAPI document of one app, as that app serves: built from its settings.

FastAPI writes what the code declares; three things only the running app knows:

- Auth: a bearer token is required only when tokens are configured. Without
  them every request is admitted (loopback only, see icocal.api.auth), so the
  document then declares no security and no 401 or 403.
- A body that is not JSON at all gets 400 (problem+json) before any validation.
- The event stream's schemas (icocal.api.sse) go into components.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI

from icocal.api.problems import problem_responses
from icocal.api.sse import add_event_schemas
from icocal.settings import Settings

_AUTH_STATUSES = ("401", "403")


def _operations(schema: dict[str, Any]) -> list[dict[str, Any]]:
    return [op for item in schema.get("paths", {}).values() for op in item.values()]


def install_openapi(app: FastAPI, settings: Settings) -> None:
    """Make app.openapi() describe this app; call after the routes and problem_openapi."""
    build = app.openapi
    auth = settings.auth.enabled
    bad_body = problem_responses(400)[400]
    bad_body["description"] = "The body is not JSON, or not encoded as its Content-Type says"

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is not None:
            return app.openapi_schema
        schema = build()
        components = schema.setdefault("components", {})
        add_event_schemas(components.setdefault("schemas", {}))
        for operation in _operations(schema):
            responses = operation.setdefault("responses", {})
            if "requestBody" in operation:
                responses.setdefault("400", bad_body)
            if not auth:
                operation.pop("security", None)
                for status in _AUTH_STATUSES:
                    responses.pop(status, None)
        if not auth:
            components.pop("securitySchemes", None)
        app.openapi_schema = schema
        return schema

    app.openapi = openapi  # type: ignore[method-assign]
