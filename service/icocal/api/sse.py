"""Server-sent events on the wire, and how the OpenAPI document declares them.

A session's stream is text/event-stream (WHATWG HTML, section 9.2): `id:`,
`event:` and `data:` lines per event, `data:` being the JSON of one model of
icocal.daemon.sessions.events. OpenAPI 3.1 has no keyword for "a stream of these"
(3.2 adds `itemSchema`), so, as schemathesis and other tools read a 3.1 document,
the media type's `schema` describes one event: an object of the SSE fields whose
`data` string holds JSON (`contentMediaType`) of the event type's schema
(`contentSchema`), one alternative per type, told apart by `event`.
"""

from __future__ import annotations

import json
from typing import Any

from icocal.daemon.sessions.events import SESSION_EVENT_MODELS, event_type
from icocal.daemon.sessions.model import SessionEvent

SSE_MEDIA_TYPE = "text/event-stream"
RETRY_MS = 2000  # how long a client waits before it reconnects (the `retry:` field)
_REF = "#/components/schemas/{model}"


def retry_field() -> str:
    return f"retry: {RETRY_MS}\n\n"


def keep_alive() -> str:
    return ": keep-alive\n\n"


def frame(event: SessionEvent) -> str:
    """One event as the stream sends it; the JSON never holds a raw newline."""
    return f"id: {event.id}\nevent: {event.type}\ndata: {event.data.to_json()}\n\n"


def _message_name(model_name: str) -> str:
    return f"{model_name}Message"


def event_stream_response() -> dict[str, Any]:
    """The 200 response entry of the events route: one schema per event type."""
    return {
        "description": "Server-sent events, in id order, until the session's terminal state "
        "event. Clients ignore event types they do not know: new ones may be added within /v1.",
        "content": {
            SSE_MEDIA_TYPE: {
                "schema": {
                    "oneOf": [
                        {"$ref": _REF.format(model=_message_name(m.__name__))}
                        for m in SESSION_EVENT_MODELS
                    ]
                }
            }
        },
    }


def event_schemas() -> dict[str, Any]:
    """Component schemas: each event type's data model, and its SSE message around it."""
    schemas: dict[str, Any] = {}
    for model in SESSION_EVENT_MODELS:
        data = model.model_json_schema(ref_template=_REF, mode="serialization")
        schemas.update(data.pop("$defs", {}))
        schemas[model.__name__] = data
        name = event_type(model)
        schemas[_message_name(model.__name__)] = {
            "title": f"{name} event",
            "type": "object",
            "properties": {
                "event": {"const": name},
                # Strictly increasing within a session; send the last one back as
                # Last-Event-ID (or ?after=) to resume.
                "id": {"type": "string", "pattern": "^[0-9]+$"},
                "data": {
                    "type": "string",
                    "contentMediaType": "application/json",
                    "contentSchema": {"$ref": _REF.format(model=model.__name__)},
                },
            },
            "required": ["event", "id", "data"],
        }
    return schemas


def add_event_schemas(components: dict[str, Any]) -> None:
    """Add event_schemas() to an OpenAPI document's schemas; a name clash is a bug here."""
    for name, schema in event_schemas().items():
        existing = components.get(name)
        if existing is not None and json.dumps(existing, sort_keys=True) != json.dumps(
            schema, sort_keys=True
        ):
            raise ValueError(f"OpenAPI schema {name!r} is declared twice, differently")
        components[name] = schema
