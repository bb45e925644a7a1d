"""Typed bodies of the daemon's /v1 API, written for the client.

These mirror the server's schemas but are deliberately independent of the server
package, so the client installs without numpy or FastAPI. Response models ignore
fields they do not know (the API adds fields within /v1); request models forbid
unknown fields so a typo fails here, before the round trip.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

Sensor = Literal["accel", "gyro", "mag"]
Mode = Literal["auto", "triggered"]
ExportFormat = Literal["json", "yaml", "c"]
Selection = Literal["current", "session", "mixed"]
ALL_SENSORS: tuple[Sensor, ...] = ("accel", "gyro", "mag")
EXPORT_FORMATS: tuple[ExportFormat, ...] = ("json", "yaml", "c")
# Session states after which nothing changes any more (the SSE stream ends there).
TERMINAL_STATES = frozenset({"completed", "failed", "cancelled", "interrupted"})


class _Response(BaseModel):
    model_config = ConfigDict(extra="ignore")


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid")


# --------------------------------------------------------------------------- system
class MqttHealth(_Response):
    state: str
    broker: str
    error: str | None = None
    since: datetime
    outbox: int
    sent: int


class Health(_Response):
    status: str
    uptime_s: float
    resources: list[str]
    mqtt: MqttHealth | None = None  # null when the daemon publishes to no broker


class SimulationInfo(_Response):
    enabled: bool
    devices: int
    speed: float


class Info(_Response):
    api_version: str
    server_version: str
    bench_id: str
    fixture_id: str | None
    simulation: SimulationInfo
    auth_enabled: bool


# --------------------------------------------------------------------------- devices
class DeviceCounters(_Response):
    samples: int
    fifo_overflows: int
    fifo_resets: int
    i2c_errors: int
    retries: int
    mag_overflows: int
    reinitialisations: int
    fifo_near_full: int


class Device(_Response):
    id: str
    bus: str
    address: str
    mux: str | None
    chip: str | None
    who_am_i: str | None
    fingerprint: str | None
    status: str
    fault_reason: str | None
    has_magnetometer: bool
    sample_rate_hz: float | None
    session_id: str | None
    counters: DeviceCounters | None


# --------------------------------------------------------------------------- sessions
class DeviceAssignment(_Request):
    device_id: str = Field(min_length=1, max_length=100)
    serial: str = Field(min_length=1, max_length=100)
    # Move the serial to this chip from the one it is bound to (needs the admin scope).
    rebind: bool = False


class SessionCreate(_Request):
    devices: list[DeviceAssignment] = Field(min_length=1)
    sensors: list[Sensor] | None = None
    mode: Mode | None = None
    hold_s: float | None = None
    faces_required: int | None = None
    mag_coverage_required: float | None = None
    timeout_s: float | None = None
    # "estimated": fit the magnetometer without a field reference (scale_unreferenced).
    mag_reference: Literal["reference", "estimated"] | None = None


class CaptureRequest(_Request):
    face: int
    devices: list[str] | None = None


class CaptureAnswer(_Response):
    status: Literal["pending", "refused"]
    code: str | None
    reason: str


class CaptureResponse(_Response):
    face: int
    devices: dict[str, CaptureAnswer]


class Pose(_Response):
    state: str
    face: int | None
    fraction: float


class SensorResult(_Response):
    """One sensor's fit in a session: calibrated = K (raw + b)."""

    sensor: Sensor
    model: str
    K: list[list[float]] | None
    b: list[float] | None
    accepted: bool
    reasons: list[str]
    quality: dict[str, Any]
    error: str | None
    calibration_id: int | None


class Mounting(_Response):
    """A device's sensor-to-fixture rotation once the session has found it."""

    rotation: list[list[float]] | None
    status: str


class SessionDevice(_Response):
    device_id: str
    serial: str
    state: str
    reason: str | None
    pose: Pose
    next_face: int | None
    faces_captured: list[int]
    faces: dict[str, dict[str, Any]]
    mag_coverage: float
    # Covered magnetometer cells, "1"/"0" per cell (HEALPix RING); None from older daemons.
    mag_cells: str | None = None
    samples: int
    mounting: Mounting
    results: list[SensorResult]

    @property
    def passed(self) -> bool:
        """Fitted, and every sensor's verdict is accepted."""
        return self.state == "done" and bool(self.results) and all(r.accepted for r in self.results)


class Session(_Response):
    id: str
    state: str
    reason: str | None
    mode: Mode
    sensors: list[Sensor]
    hold_s: float
    faces_required: int
    # Optional, so that this client still reads a daemon that does not report it.
    mag_coverage_required: float | None = None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    devices: list[SessionDevice]

    @property
    def terminal(self) -> bool:
        return self.state in TERMINAL_STATES

    @property
    def passed(self) -> bool:
        """Completed, and every device passed every sensor."""
        return self.state == "completed" and all(d.passed for d in self.devices)


class SessionSummary(_Response):
    id: str
    state: str
    reason: str | None
    # Optional, so that this client still reads a daemon that does not report them.
    bench_id: str | None = None
    serials: list[str] = Field(default_factory=list)
    created_at: datetime
    finished_at: datetime | None


class SessionPage(_Response):
    """One page of GET /v1/sessions; `next_cursor` is None on the last page."""

    sessions: list[SessionSummary]
    next_cursor: str | None


# --------------------------------------------------------------------------- units
class Retirement(_Response):
    retired_at: datetime
    reason: str
    retired_by: str | None


class RetireRequest(_Request):
    reason: str = Field(min_length=1, max_length=1000)


class Binding(_Response):
    """One binding of a serial to a chip (WHO_AM_I and AK8963 fuse-ROM fingerprint)."""

    kind: Literal["bound", "rebound"]
    who_am_i: str | None
    fingerprint: str | None
    session_id: str | None
    bench_id: str
    slot: str
    bound_by: str | None
    bound_at: datetime


class Calibration(_Response):
    calibration_id: int
    serial: str
    sensor: Sensor
    model: str
    K: list[list[float]]
    b: list[float]
    accepted: bool
    reasons: list[str]
    calibrated_at: datetime
    session_id: str | None
    quality: dict[str, Any]
    provenance: dict[str, Any]
    retired: Retirement | None = None


class UnitCalibration(_Response):
    """GET /v1/units/{serial}/calibration?format=json: one session's calibration of a
    unit (its latest, or the one asked for), or, asked for, a mix across sessions."""

    format_version: int
    convention: str
    serial: str
    selection: Selection = "current"
    session_id: str | None = None
    sensors: dict[str, dict[str, Any]]


# --------------------------------------------------------------------------- simulation
class SensorTruth(_Response):
    K: list[list[float]]
    b: list[float]


class Warmup(_Response):
    """A simulated die's temperature: start_c + rise_c (1 - exp(-t / tau_s))."""

    start_c: float
    rise_c: float
    tau_s: float


class SimulatedDevice(_Response):
    """Ground truth of one simulated device, in the fit's convention."""

    device_id: str
    accel: SensorTruth
    # m/s^2 per degC above warmup.start_c; None from daemons older than the warm-up.
    accel_b_per_c: list[float] | None = None
    warmup: Warmup | None = None
    mag: SensorTruth
    gyro: SensorTruth | None = None  # daemons before the gyroscope's K served none
    gyro_bias: list[float]
    mounting: list[list[float]]
    gravity_ms2: float
    field_ut: float


class Fixture(_Response):
    face: int | None
    operator_done: bool
    sim_time_s: float


# --------------------------------------------------------------------------- problems
class ValidationIssue(_Response):
    loc: list[str | int]
    msg: str
    type: str


class Problem(BaseModel):
    """An RFC 9457 problem document as the daemon sends it; extension members kept."""

    model_config = ConfigDict(extra="allow")

    type: str = "about:blank"
    title: str = ""
    status: int
    code: str = ""
    detail: str | None = None
    instance: str | None = None
    errors: list[ValidationIssue] | None = None

    @property
    def extensions(self) -> dict[str, Any]:
        return dict(self.model_extra or {})
