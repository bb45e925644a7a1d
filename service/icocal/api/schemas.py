"""Request and response bodies of the /v1 resources (devices, sessions, units, simulation)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, field_validator, model_validator

from icocal.settings import MAX_HOLD_S, MAX_TIMEOUT_S, MIN_HOLD_S, MIN_TIMEOUT_S
from icocal.vocabulary import FACE_COUNT, SENSORS, Sensor

# No "/": a serial is a path segment of /v1/units/{serial}/..., and one with a slash
# could be stored but never fetched back.
SERIAL_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._:-]{0,99}$"
DEVICE_ID_LENGTH = 100
MAX_DEVICES = 64  # settings.simulation.devices: the most a bench is built with
DeviceId = Annotated[str, Field(min_length=1, max_length=DEVICE_ID_LENGTH)]


def _integral(value: object) -> object:
    # JSON Schema counts 14.0 as an integer ("type": "integer" is any number with a
    # zero fractional part), so strict validation must not refuse it; 14.5 it does.
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


# A request body's face number or count (the icosahedron's 20): 14 or 14.0, never
# true or "14".
Face = Annotated[int, Field(ge=1, le=FACE_COUNT), BeforeValidator(_integral)]


class _Body(BaseModel):
    # strict: JSON true is not the number 1, nor "5" the number 5.
    model_config = ConfigDict(extra="forbid", strict=True)


class DeviceCounters(BaseModel):
    samples: int
    fifo_overflows: int
    fifo_resets: int
    i2c_errors: int
    retries: int
    mag_overflows: int
    reinitialisations: int
    fifo_near_full: int


class DeviceOut(BaseModel):
    id: str = Field(description="Stable slot id, e.g. i2c-1/0x68 or i2c-1/mux70.3/0x69")
    bus: str
    address: str
    mux: str | None
    chip: str | None
    who_am_i: str | None = Field(description="WHO_AM_I as read, hex (0x73 = MPU-9255)")
    fingerprint: str | None = Field(description="Hex of the AK8963 fuse-ROM ASA bytes")
    status: str = Field(description="ok, faulty, uninitialised, accel-gyro-only or unknown-chip")
    fault_reason: str | None
    has_magnetometer: bool
    sample_rate_hz: float | None
    session_id: str | None = Field(description="The session the device is busy in, if any")
    counters: DeviceCounters | None


class DeviceAssignment(_Body):
    device_id: DeviceId
    serial: str = Field(pattern=SERIAL_PATTERN, description="Unit serial number")
    rebind: bool = Field(
        default=False,
        description="Move the serial to this chip from the one it is bound to (admin scope)",
    )


class SessionCreate(_Body):
    devices: list[DeviceAssignment] = Field(min_length=1, max_length=MAX_DEVICES)
    # uniqueItems declares in the OpenAPI document what _unique_sensors enforces.
    sensors: list[Sensor] = Field(
        default_factory=lambda: list(SENSORS),
        min_length=1,
        json_schema_extra={"uniqueItems": True},
    )
    mode: Literal["auto", "triggered"] = "auto"
    hold_s: float | None = Field(
        default=None, ge=MIN_HOLD_S, le=MAX_HOLD_S, description="Seconds each face is held"
    )
    faces_required: Face | None = None
    mag_coverage_required: float | None = Field(default=None, ge=0, le=1)
    timeout_s: float | None = Field(
        default=None,
        ge=MIN_TIMEOUT_S,
        le=MAX_TIMEOUT_S,
        description="Wall-clock limit on collection, seconds",
    )
    mag_reference: Literal["reference", "estimated"] = Field(
        default="reference",
        description="reference: fit the magnetometer to the bench's field magnitude "
        "(422 no-field-reference without one); estimated: the fit finds the magnitude "
        "itself and its verdict carries scale_unreferenced",
    )

    @field_validator("sensors")
    @classmethod
    def _unique_sensors(cls, value: list[Sensor]) -> list[Sensor]:
        if len(set(value)) != len(value):
            raise ValueError("sensors must not repeat")
        return value

    @model_validator(mode="after")
    def _unique_devices(self) -> SessionCreate:
        ids = [d.device_id for d in self.devices]
        dupes = sorted({i for i in ids if ids.count(i) > 1})
        if dupes:
            raise ValueError(f"devices listed twice: {', '.join(dupes)}")
        serials = [d.serial for d in self.devices]
        dupes = sorted({s for s in serials if serials.count(s) > 1})
        if dupes:
            raise ValueError(f"one serial per device; repeated: {', '.join(dupes)}")
        return self


class CaptureRequest(_Body):
    face: Face = Field(description="The face the operator has just placed down")
    devices: list[DeviceId] | None = Field(
        default=None,
        min_length=1,
        max_length=MAX_DEVICES,
        description="Devices to capture for; default all",
    )


class CaptureAnswer(BaseModel):
    status: Literal["pending", "refused"]
    code: str | None
    reason: str


class CaptureResponse(BaseModel):
    face: int
    devices: dict[str, CaptureAnswer]


class PoseOut(BaseModel):
    state: str = Field(description="moving, settling, capturing, captured or still")
    face: int | None
    fraction: float = Field(ge=0, le=1, description="Of the hold, while capturing")


class SensorResultOut(BaseModel):
    sensor: Sensor
    model: str
    K: list[list[float]] | None = Field(description="calibrated = K (raw + b)")
    b: list[float] | None
    accepted: bool
    reasons: list[str]
    quality: dict[str, Any]
    error: str | None
    calibration_id: int | None


class MountingOut(BaseModel):
    rotation: list[list[float]] | None = Field(
        description="Sensor frame to fixture frame (row-major 3x3), once determined"
    )
    status: str = Field(description="configured, determined, or what is still needed")


class SessionDeviceOut(BaseModel):
    device_id: str
    serial: str
    state: str = Field(description="collecting, collected, fitting, done or failed")
    reason: str | None
    pose: PoseOut
    next_face: int | None = Field(description="Suggested next face: an uncaptured neighbour")
    faces_captured: list[int]
    faces: dict[str, dict[str, Any]] = Field(description="Capture statistics by face number")
    mag_coverage: float
    mag_cells: str | None = Field(
        description="Magnetometer direction cells covered so far, one character per cell of "
        "the segmenter's equal-area grid (HEALPix RING order, 12 nside^2 cells): 1 covered, "
        "0 not. Null where not known (a session replayed from the registry)."
    )
    samples: int
    mounting: MountingOut
    results: list[SensorResultOut]


class SessionOut(BaseModel):
    id: str
    state: str = Field(
        description="created, collecting, fitting, completed, failed, cancelled or interrupted"
    )
    reason: str | None
    mode: Literal["auto", "triggered"]
    sensors: list[Sensor]
    hold_s: float
    faces_required: int
    mag_coverage_required: float
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    devices: list[SessionDeviceOut]


class SessionSummary(BaseModel):
    id: str
    state: str
    reason: str | None
    bench_id: str
    serials: list[str] = Field(description="The units the session calibrates")
    created_at: datetime
    finished_at: datetime | None


class RetirementOut(BaseModel):
    retired_at: datetime
    reason: str
    retired_by: str | None = Field(description="The token that retired it (null: auth off)")


class RetireRequest(_Body):
    reason: str = Field(
        min_length=1, max_length=1000, description="Why the calibration must not be used"
    )

    @field_validator("reason")
    @classmethod
    def _trimmed(cls, value: str) -> str:
        if not value.strip() or value != value.strip():
            raise ValueError("reason must be text without surrounding whitespace")
        return value


class BindingOut(BaseModel):
    kind: Literal["bound", "rebound"]
    who_am_i: str | None = Field(description="WHO_AM_I of the chip, hex")
    fingerprint: str | None = Field(description="Hex of the chip's AK8963 fuse-ROM ASA bytes")
    session_id: str | None = Field(description="The session that bound it")
    bench_id: str
    slot: str
    bound_by: str | None = Field(description="The token that asked (null: auth off)")
    bound_at: datetime


class CalibrationOut(BaseModel):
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
    retired: RetirementOut | None = Field(description="Set once an administrator retired it")


class UnitCalibration(BaseModel):
    format_version: int
    convention: str
    serial: str
    selection: Literal["current", "session", "mixed"] = Field(
        description="current: the unit's latest session; session: the one asked for; "
        "mixed: the newest accepted of each sensor, across sessions (asked for)"
    )
    session_id: str | None = Field(
        description="The one session every sensor comes from (null when mixed)"
    )
    sensors: dict[str, dict[str, Any]] = Field(
        description="Per sensor; each entry's session_id names the session that made it"
    )


class SensorTruth(BaseModel):
    K: list[list[float]]
    b: list[float]


class WarmupTruth(BaseModel):
    """The chip's die temperature: start_c + rise_c (1 - exp(-t / tau_s)), t in sim seconds."""

    start_c: float
    rise_c: float
    tau_s: float


class SimulatedDeviceTruth(BaseModel):
    device_id: str
    accel: SensorTruth = Field(
        description="Symmetric K (the polar factor the fit can observe) and b at warmup.start_c"
    )
    accel_b_per_c: list[float] = Field(
        description="d b / d T of the accelerometer, m/s^2 per degC: b(T) = b + this (T - start_c)"
    )
    warmup: WarmupTruth
    mag: SensorTruth
    gyro: SensorTruth = Field(
        description="K in the accelerometer's calibrated frame, per tick of the chip's own "
        "sample clock (what a fit from the transitions can recover), and b"
    )
    gyro_bias: list[float] = Field(description="rad/s, as a still gyro reads it")
    mounting: list[list[float]]
    gravity_ms2: float
    field_ut: float


class FixtureOut(BaseModel):
    face: int | None = Field(description="The face the simulated fixture rests on, if still")
    operator_done: bool
    sim_time_s: float
