"""The events of a calibration session: one pydantic model per server-sent event type.

A model's fields are the event's `data:` JSON; its `event` field is the SSE event
type. That field is the union's discriminator and is left out of the JSON, because
the stream already carries it in its own `event:` line (the wire format clients
have read since the first release). Everything the daemon tells SSE readers is one
of these, appended to a session's EventLog (model.py), which serialises it;
the API declares the same models in its OpenAPI document (icocal.api.sse).

Bounds here are invariants of the emitters (a face is 1-20, a fraction 0-1), so a
model that fails them is a bug at the place that built it, not bad client input.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from icocal.daemon.sessions.model import DeviceRun, DeviceState, SessionState
from icocal.segmentation.events import DeclareStatus, PoseState, RefusalCode
from icocal.vocabulary import FACE_COUNT, Sensor

Face = Annotated[int, Field(ge=1, le=FACE_COUNT)]  # the icosahedron's faces
Fraction = Annotated[float, Field(ge=0.0, le=1.0)]


class _Message(BaseModel):
    # Serialisation schemas list every field as required: the daemon always sends
    # them all (null where there is no value), and the client relies on that.
    model_config = ConfigDict(
        extra="forbid", frozen=True, json_schema_serialization_defaults_required=True
    )

    def to_json(self) -> str:
        """The event's `data:` line: compact JSON, without the `event` discriminator."""
        return self.model_dump_json()


class StateEvent(_Message):
    """The session moved to another state; the last event of a stream is a terminal one."""

    event: Literal["state"] = Field(default="state", exclude=True)
    state: SessionState
    reason: str | None = None


class PoseEvent(_Message):
    """Where one device's fixture is in its hold cycle (at most every 0.25 s per device)."""

    event: Literal["pose"] = Field(default="pose", exclude=True)
    device_id: str
    state: PoseState
    face: Face | None
    fraction: Fraction = Field(description="Of the hold, while capturing; 1 once captured")
    next_face: Face | None = Field(description="Suggested next face: an uncaptured neighbour")


class ChannelSummary(_Message):
    mean: list[float]
    std_error: list[float | None] = Field(description="null where fewer than 2 samples")
    n: int = Field(ge=0)


class FaceStatistics(_Message):
    """What a held face measured, as the registry stores it."""

    # A replay reads these back from the registry; a member a later version adds to
    # stored captures must not make an older daemon's replay fail.
    model_config = ConfigDict(extra="ignore")

    face: Face
    n: int = Field(ge=0)
    t_start: float
    t_end: float
    excluded: int = Field(ge=0, description="Samples of the hold a bump disturbed")
    angle_deg: float | None = Field(
        description="Between measured down and the face's normal; null when the face was "
        "declared before the device's mounting was known"
    )
    accel: ChannelSummary
    gyro: ChannelSummary
    mag: ChannelSummary
    temp: ChannelSummary


class FaceEvent(_Message):
    """A face was captured (and stored) for one device."""

    event: Literal["face"] = Field(default="face", exclude=True)
    device_id: str
    face: Face
    faces_captured: int = Field(ge=1, le=FACE_COUNT)
    next_face: Face | None = Field(description="null in a replay: capture order is not stored")
    statistics: FaceStatistics


class RefusedEvent(_Message):
    """A declared face (triggered mode) was refused once the fixture had settled."""

    event: Literal["refused"] = Field(default="refused", exclude=True)
    device_id: str
    face: Face
    code: RefusalCode
    reason: str
    measured_face: Face | None = Field(description="The face gravity says is down, if any")


class DeclaredEvent(_Message):
    """A client declared a face (triggered mode); pending until the fixture settles."""

    event: Literal["declared"] = Field(default="declared", exclude=True)
    device_id: str
    face: Face
    status: DeclareStatus
    code: RefusalCode | None
    reason: str


class CoverageEvent(_Message):
    """One device's magnetometer direction coverage changed (by 0.01 or more)."""

    event: Literal["coverage"] = Field(default="coverage", exclude=True)
    device_id: str
    fraction: Fraction


class DeviceEvent(_Message):
    """One device collected, or failed (the reason says why)."""

    event: Literal["device"] = Field(default="device", exclude=True)
    device_id: str
    state: DeviceState
    reason: str | None = None


class SensorVerdict(_Message):
    accepted: bool
    reasons: list[str]
    calibration_id: int | None = Field(description="The stored calibration, if one was stored")


class ResultEvent(_Message):
    """One device's fits are stored: each sensor's verdict."""

    event: Literal["result"] = Field(default="result", exclude=True)
    device_id: str
    serial: str
    sensors: dict[Sensor, SensorVerdict]


SessionEventData = Annotated[
    StateEvent
    | PoseEvent
    | FaceEvent
    | RefusedEvent
    | DeclaredEvent
    | CoverageEvent
    | DeviceEvent
    | ResultEvent,
    Field(discriminator="event"),
]
SESSION_EVENT_MODELS: tuple[type[_Message], ...] = (
    StateEvent,
    PoseEvent,
    FaceEvent,
    RefusedEvent,
    DeclaredEvent,
    CoverageEvent,
    DeviceEvent,
    ResultEvent,
)


def event_type(model: type[_Message]) -> str:
    """The SSE event type a model is sent as: its `event` field's one value."""
    default = model.model_fields["event"].default
    assert isinstance(default, str)
    return default


def result_event(run: DeviceRun) -> ResultEvent:
    """The `result` event of a fitted device: each sensor's verdict and stored calibration id."""
    return ResultEvent(
        device_id=run.device_id,
        serial=run.serial,
        sensors={
            r.sensor: SensorVerdict(
                accepted=r.accepted, reasons=list(r.reasons), calibration_id=r.calibration_id
            )
            for r in run.results
        },
    )
