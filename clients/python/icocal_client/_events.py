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

from pydantic import BaseModel, ConfigDict, ValidationError

from icocal_client._exceptions import ResponseError


class _Payload(BaseModel):
    # Fields the daemon adds within /v1 are ignored. A field that may be null defaults
    # to None: daemons before the typed events left such fields out (a first `state`
    # event was {"state": "pending"}), and this client must still read them. Every
    # other field is required, as the daemon's OpenAPI document declares it;
    # tests/clients compares the two. States and codes are plain strings: a new one
    # within /v1 must not break a reader.
    model_config = ConfigDict(extra="ignore", frozen=True)


class StatePayload(_Payload):
    """`state`: the session moved on; a stream ends after a terminal state."""

    state: str
    reason: str | None = None


class PosePayload(_Payload):
    """`pose`: where one device's fixture is in its hold cycle."""

    device_id: str
    state: str
    face: int | None = None
    fraction: float
    next_face: int | None = None


class ChannelSummary(_Payload):
    mean: list[float]
    std_error: list[float | None]
    n: int


class FaceStatistics(_Payload):
    face: int
    n: int
    t_start: float
    t_end: float
    excluded: int
    angle_deg: float | None  # null: declared before the device's mounting was known
    accel: ChannelSummary
    gyro: ChannelSummary
    mag: ChannelSummary
    temp: ChannelSummary


class FacePayload(_Payload):
    """`face`: a face was captured and stored for one device."""

    device_id: str
    face: int
    faces_captured: int
    next_face: int | None = None
    statistics: FaceStatistics


class RefusedPayload(_Payload):
    """`refused`: a declared face (triggered mode) was refused once settled."""

    device_id: str
    face: int
    code: str
    reason: str
    measured_face: int | None = None


class DeclaredPayload(_Payload):
    """`declared`: a face was declared (triggered mode)."""

    device_id: str
    face: int
    status: str
    code: str | None = None
    reason: str


class CoveragePayload(_Payload):
    """`coverage`: one device's magnetometer direction coverage."""

    device_id: str
    fraction: float


class DevicePayload(_Payload):
    """`device`: one device collected, or failed."""

    device_id: str
    state: str
    reason: str | None = None


class SensorVerdict(_Payload):
    accepted: bool
    reasons: list[str]
    calibration_id: int | None = None


class ResultPayload(_Payload):
    """`result`: one device's fits are stored."""

    device_id: str
    serial: str
    sensors: dict[str, SensorVerdict]


EventPayload = (
    StatePayload
    | PosePayload
    | FacePayload
    | RefusedPayload
    | DeclaredPayload
    | CoveragePayload
    | DevicePayload
    | ResultPayload
)
# The SSE `event:` line names the type; the data carries only the fields.
PAYLOAD_MODELS: dict[str, type[EventPayload]] = {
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

    def payload(self) -> EventPayload | None:
        """The typed payload of a known event type; None for a type this client does not know.

        ResponseError if the data of a known type does not match its model.
        """
        model = PAYLOAD_MODELS.get(self.type)
        if model is None:
            return None
        try:
            return model.model_validate(self.data)
        except ValidationError as exc:
            message = f"{self.type} event {self.id} does not match the API: {exc}"
            raise ResponseError(message) from exc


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
