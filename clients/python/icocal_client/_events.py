"""Session progress events and a decoder for the server-sent event stream.

The stream is text/event-stream as the WHATWG HTML standard (section 9.2)
defines it: `field: value` lines, a blank line ends an event, lines starting
with ':' are comments (the daemon's keep-alives). The daemon numbers events
from 1 per session, so the last `id:` seen is what a client sends back as
Last-Event-ID to resume without gaps or repeats.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel, ConfigDict


class _Payload(BaseModel):
    model_config = ConfigDict(extra="ignore")


class StatePayload(_Payload):
    state: str
    reason: str | None = None


class PosePayload(_Payload):
    device_id: str
    state: str
    face: int | None
    fraction: float
    next_face: int | None = None


class FacePayload(_Payload):
    device_id: str
    face: int
    faces_captured: int
    next_face: int | None = None
    statistics: dict[str, Any] = {}


class RefusedPayload(_Payload):
    device_id: str
    face: int | None
    code: str
    reason: str
    measured_face: int | None = None


class DeclaredPayload(_Payload):
    device_id: str
    face: int
    status: str
    code: str | None = None
    reason: str = ""


class CoveragePayload(_Payload):
    device_id: str
    fraction: float


class DevicePayload(_Payload):
    device_id: str
    state: str
    reason: str | None = None


class SensorVerdict(_Payload):
    accepted: bool
    reasons: list[str]
    calibration_id: int | None = None


class ResultPayload(_Payload):
    device_id: str
    serial: str
    sensors: dict[str, SensorVerdict]


PAYLOAD_MODELS: dict[str, type[_Payload]] = {
    "state": StatePayload,
    "pose": PosePayload,
    "face": FacePayload,
    "refused": RefusedPayload,
    "declared": DeclaredPayload,
    "coverage": CoveragePayload,
    "device": DevicePayload,
    "result": ResultPayload,
}


@dataclass(frozen=True)
class Event:
    """One event of a session. `type` may be one this client does not know yet."""

    id: int
    type: str
    data: dict[str, Any]

    def payload(self) -> _Payload | None:
        """The typed payload for a known event type; None for an unknown type."""
        model = PAYLOAD_MODELS.get(self.type)
        return model.model_validate(self.data) if model is not None else None


@dataclass
class SSEDecoder:
    """Turns stream lines into Events; feed every line, including the blank ones."""

    retry_ms: int | None = None
    _id: str | None = None
    _type: str = "message"
    _data: list[str] = field(default_factory=list)

    def feed(self, line: str) -> Event | None:
        if line == "":
            return self._dispatch()
        if line.startswith(":"):
            return None
        name, _, value = line.partition(":")
        value = value.removeprefix(" ")
        if name == "data":
            self._data.append(value)
        elif name == "event":
            self._type = value
        elif name == "id" and "\0" not in value:
            self._id = value
        elif name == "retry" and value.isdigit():
            self.retry_ms = int(value)
        return None

    def _dispatch(self) -> Event | None:
        # The last event id persists across events (WHATWG HTML, server-sent events: the
        # "last event ID buffer" is only changed by an id field); data and type do not.
        data, type_, id_ = self._data, self._type, self._id
        self._data, self._type = [], "message"
        if not data:
            return None
        try:
            event_id = int(id_) if id_ is not None else 0
        except ValueError:
            event_id = 0
        try:
            decoded = json.loads("\n".join(data))
        except json.JSONDecodeError:
            decoded = {"text": "\n".join(data)}
        if not isinstance(decoded, dict):
            decoded = {"value": decoded}
        return Event(event_id, type_, decoded)
