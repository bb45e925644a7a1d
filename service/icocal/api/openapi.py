"""The OpenAPI document of one app, as that app serves.

FastAPI writes what the code declares; added here:

- The event stream's schemas (icocal.api.sse) go into components.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI

from icocal.api.sse import add_event_schemas
from icocal.settings import Settings


def install_openapi(app: FastAPI, settings: Settings) -> None:
    """Make app.openapi() describe this app; call after the routes and problem_openapi."""
    build = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is not None:
            return app.openapi_schema
        schema = build()
        components = schema.setdefault("components", {})
        add_event_schemas(components.setdefault("schemas", {}))
        app.openapi_schema = schema
        return schema

    app.openapi = openapi  # type: ignore[method-assign]
