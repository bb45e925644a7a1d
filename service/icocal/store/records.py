"""Plain, frozen records that go into and come out of the registry.

Inputs validate themselves on construction and raise `InvalidRecordError` naming the field, so a
malformed record never reaches the database. Vectors and matrices are held as tuples of
floats (comparable, picklable, JSON-able); `k_matrix()` and `b_vector()` hand out numpy copies.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, Literal

import numpy as np

from icocal.quality import (
    FieldFitQuality,
    FitFailure,
    GyroBiasQuality,
    GyroScaleQuality,
    Quality,
    quality_from_json,
    quality_json,
)
from icocal.store.errors import InvalidRecordError
from icocal.vocabulary import FACE_COUNT, SENSORS, Sensor

SESSION_STATES = ("pending", "running", "completed", "failed", "cancelled", "interrupted")
# A session in one of these states is finished; its state never changes again.
TERMINAL_SESSION_STATES = frozenset({"completed", "failed", "cancelled", "interrupted"})
ACTIVE_SESSION_STATES = frozenset({"pending", "running"})
MAX_TEXT = 200  # longest identifier (serial, bench id, key, ...) the schema stores

Vector3 = tuple[float, float, float]
Matrix3 = tuple[Vector3, Vector3, Vector3]
JsonObject = dict[str, Any]


def require_text(name: str, value: object, *, max_len: int = MAX_TEXT) -> str:
    """A non-empty identifier without surrounding whitespace."""
    if not isinstance(value, str) or not value.strip():
        raise InvalidRecordError(f"{name} must be a non-empty string, got {value!r}")
    if value != value.strip():
        raise InvalidRecordError(f"{name} {value!r} has leading or trailing whitespace")
    if len(value) > max_len:
        raise InvalidRecordError(f"{name} is {len(value)} characters long, the limit is {max_len}")
    return value


def require_utc(name: str, value: object) -> datetime:
    """Timezone-aware datetime converted to UTC (naive times are ambiguous on a bench)."""
    if not isinstance(value, datetime):
        raise InvalidRecordError(f"{name} must be a datetime, got {type(value).__name__}")
    if value.tzinfo is None or value.utcoffset() is None:
        raise InvalidRecordError(
            f"{name} {value.isoformat()} has no timezone; pass an aware datetime"
        )
    return value.astimezone(UTC)


def require_json_object(name: str, value: object) -> JsonObject:
    """A JSON object of finite numbers, normalised by a JSON round trip (tuples -> lists)."""
    if not isinstance(value, Mapping):
        raise InvalidRecordError(f"{name} must be a mapping, got {type(value).__name__}")
    try:
        text = json.dumps(dict(value), allow_nan=False, sort_keys=True, default=_numpy_scalar)
    except (TypeError, ValueError) as exc:
        raise InvalidRecordError(f"{name} is not JSON of finite numbers: {exc}") from exc
    normalised: JsonObject = json.loads(text)
    return normalised


def _numpy_scalar(value: object) -> object:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _finite_array(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidRecordError(f"{name} must be numeric with shape {shape}: {exc}") from exc
    if array.shape != shape:
        raise InvalidRecordError(f"{name} must have shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise InvalidRecordError(f"{name} contains non-finite values: {array.tolist()}")
    return array


def require_vector3(name: str, value: object) -> Vector3:
    a = _finite_array(name, value, (3,))
    return (float(a[0]), float(a[1]), float(a[2]))


def require_matrix3(name: str, value: object) -> Matrix3:
    a = _finite_array(name, value, (3, 3))
    rows = [(float(r[0]), float(r[1]), float(r[2])) for r in a]
    return (rows[0], rows[1], rows[2])


def as_matrix3(value: object) -> Matrix3:
    """Any 3x3 array-like (e.g. a fitted numpy K) as the tuple form records hold."""
    return require_matrix3("K", value)


def as_vector3(value: object) -> Vector3:
    """Any length-3 array-like (b, gyro bias) as the tuple form records hold."""
    return require_vector3("vector", value)


def _optional_finite(name: str, value: object) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise InvalidRecordError(f"{name} must be a number or None, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise InvalidRecordError(f"{name} must be finite, got {number}")
    return number


@dataclass(frozen=True)
class Bench:
    bench_id: str
    description: str
    created_at: datetime


@dataclass(frozen=True)
class Device:
    """One IMU slot of a bench as seen at a time; a new fingerprint in a slot is a new device."""

    device_id: int
    bench_id: str
    slot: str
    fingerprint: str
    created_at: datetime


@dataclass(frozen=True)
class Unit:
    """A product unit, known to the production line by its serial number."""

    unit_id: int
    serial: str
    created_at: datetime


@dataclass(frozen=True)
class Session:
    session_id: str
    bench_id: str
    state: str
    settings: JsonObject
    created_at: datetime
    updated_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    state_reason: str | None
    # The serials the session calibrates (revision 0003 keeps them in session_units).
    serials: tuple[str, ...] = ()


@dataclass(frozen=True)
class SessionPage:
    """One page of sessions, newest first; `next_cursor` fetches the next (None: the end)."""

    sessions: list[Session]
    next_cursor: str | None


@dataclass(frozen=True)
class ChipIdentity:
    """What tells one IMU from another: its WHO_AM_I variant and its AK8963 fuse-ROM
    fingerprint (the ASA bytes; None on a chip without a magnetometer).

    The fuse ROM is written at the factory per die, so two chips rarely share it; it is
    not a serial number (AK8963C datasheet 8.3.11: ASA holds sensitivity adjustments), so
    a swapped chip is caught with high probability, not certainty.
    """

    who_am_i: int | None
    fingerprint: str | None

    def __post_init__(self) -> None:
        if self.who_am_i is not None and (
            isinstance(self.who_am_i, bool)
            or not isinstance(self.who_am_i, int)
            or not 0 <= self.who_am_i <= 0xFF
        ):
            raise InvalidRecordError(f"who_am_i must be a byte or None, got {self.who_am_i!r}")
        if self.fingerprint is not None:
            require_text("fingerprint", self.fingerprint)

    @property
    def known(self) -> bool:
        return self.who_am_i is not None or self.fingerprint is not None

    def label(self) -> str:
        who = f"0x{self.who_am_i:02x}" if self.who_am_i is not None else "?"
        return f"WHO_AM_I {who}, fingerprint {self.fingerprint or 'none'}"


@dataclass(frozen=True)
class UnitAssignment:
    """A unit placed on a bench slot for a session, and whether it may change chips."""

    serial: str
    slot: str
    chip: ChipIdentity
    rebind: bool = False

    def __post_init__(self) -> None:
        require_text("serial", self.serial)
        require_text("slot", self.slot)
        if not isinstance(self.chip, ChipIdentity):
            raise InvalidRecordError("chip must be a ChipIdentity")


@dataclass(frozen=True)
class Binding:
    """One binding of a serial to a chip: "bound" the first time, "rebound" on a change."""

    binding_id: int
    serial: str
    kind: Literal["bound", "rebound"]
    chip: ChipIdentity
    session_id: str | None
    bench_id: str
    slot: str
    bound_by: str | None
    bound_at: datetime


@dataclass(frozen=True)
class FaceCapture:
    """Statistics of one face held still by one device (means, spreads, sample count, ...)."""

    session_id: str
    device_id: int
    face: int
    stats: JsonObject
    captured_at: datetime

    def __post_init__(self) -> None:
        require_text("session_id", self.session_id)
        if isinstance(self.device_id, bool) or not isinstance(self.device_id, int):
            raise InvalidRecordError(f"device_id must be an integer, got {self.device_id!r}")
        if isinstance(self.face, bool) or not isinstance(self.face, int):
            raise InvalidRecordError(f"face must be an integer 1..{FACE_COUNT}, got {self.face!r}")
        if not 1 <= self.face <= FACE_COUNT:
            raise InvalidRecordError(f"face must be in 1..{FACE_COUNT}, got {self.face}")
        object.__setattr__(self, "stats", require_json_object("stats", self.stats))
        object.__setattr__(self, "captured_at", require_utc("captured_at", self.captured_at))


@dataclass(frozen=True)
class StoredFaceCapture:
    capture_id: int
    attempt: int  # 1 for the first capture of this face, 2 for a re-capture, ...
    capture: FaceCapture


@dataclass(frozen=True)
class AcquisitionSetup:
    """How the driver read the samples a calibration was fitted to: what its numbers assume.

    The parameters apply to samples taken the same way: in these units, this axis frame,
    with the AK8963's fuse-ROM sensitivity adjustment (ASA) applied or not, and the
    magnetometer remapped onto the accelerometer's axes as `mag_remap` says.
    """

    axis_frame: str  # e.g. "accelerometer": every sensor in the MPU-9255 accelerometer axes
    mag_remap: str | None  # how the AK8963 axes become the frame's, None without a magnetometer
    mag_asa_applied: bool
    accel_range_g: int
    gyro_range_dps: int
    mag_range_ut: float | None
    dlpf_bandwidth_hz: float
    sample_rate_hz: float
    mag_rate_hz: float | None

    def __post_init__(self) -> None:
        require_text("acquisition.axis_frame", self.axis_frame)
        for name in ("accel_range_g", "gyro_range_dps", "dlpf_bandwidth_hz", "sample_rate_hz"):
            value = _optional_finite(f"acquisition.{name}", getattr(self, name))
            if value is None or value <= 0:
                raise InvalidRecordError(f"acquisition.{name} must be positive, got {value!r}")

    @classmethod
    def from_json(cls, data: Any) -> AcquisitionSetup | None:
        if data is None:
            return None
        if not isinstance(data, dict):
            raise InvalidRecordError(f"acquisition must be an object, got {data!r}")
        # A member a later version adds must not make this version's reads fail.
        return cls(**{k: v for k, v in data.items() if k in _ACQUISITION_FIELDS})


_ACQUISITION_FIELDS = frozenset(f.name for f in dataclasses.fields(AcquisitionSetup))


@dataclass(frozen=True)
class Provenance:
    """Where a calibration came from, enough to judge or reproduce it months later."""

    software_version: str
    bench_id: str
    fixture_id: str
    device_fingerprint: str
    input_digest: str  # digest of the input samples, e.g. sha256 hex
    temp_min_c: float | None = None
    temp_max_c: float | None = None
    reference_magnitude: float | None = None  # g in m/s^2 or |m| in uT; None for the gyro
    # Sensor frame -> fixture frame as the session found or was told it (3x3, row-major).
    mounting: tuple[tuple[float, float, float], ...] | None = None
    # None for calibrations stored before the setup was recorded (schema 0005).
    acquisition: AcquisitionSetup | None = None
    # The session whose archived fit inputs this calibration was re-fitted from (a refit
    # with newer code, schema 0006); None for a fit made while its session ran.
    source_session_id: str | None = None

    def __post_init__(self) -> None:
        for name in ("software_version", "bench_id", "fixture_id", "device_fingerprint"):
            require_text(f"provenance.{name}", getattr(self, name))
        require_text("provenance.input_digest", self.input_digest, max_len=128)
        if self.source_session_id is not None:
            require_text("provenance.source_session_id", self.source_session_id)
        tmin = _optional_finite("provenance.temp_min_c", self.temp_min_c)
        tmax = _optional_finite("provenance.temp_max_c", self.temp_max_c)
        if (tmin is None) != (tmax is None):
            raise InvalidRecordError("provenance.temp_min_c and temp_max_c must be given together")
        if tmin is not None and tmax is not None and tmin > tmax:
            raise InvalidRecordError(f"provenance temperature range is reversed: {tmin} > {tmax}")
        ref = _optional_finite("provenance.reference_magnitude", self.reference_magnitude)
        if ref is not None and ref <= 0:
            raise InvalidRecordError(f"provenance.reference_magnitude must be positive, got {ref}")
        object.__setattr__(self, "temp_min_c", tmin)
        object.__setattr__(self, "temp_max_c", tmax)
        object.__setattr__(self, "reference_magnitude", ref)
        if self.mounting is not None:
            rows = tuple(tuple(float(v) for v in row) for row in self.mounting)
            if len(rows) != 3 or any(len(r) != 3 for r in rows):
                raise InvalidRecordError("provenance.mounting must be a 3x3 matrix")
            if not all(math.isfinite(v) for r in rows for v in r):
                raise InvalidRecordError("provenance.mounting must hold finite numbers")
            object.__setattr__(self, "mounting", rows)


@dataclass(frozen=True)
class CalibrationRecord:
    """One fitted sensor of one unit: x_cal = K (x_raw + b), plus verdict and provenance.

    `idempotency_key` is chosen by the client (a UUID, or "<session>/<device>/<sensor>") so a
    result delivered twice is stored once. `calibrated_at` is when the fit finished; it orders
    history and decides which calibration was in force at a date.
    """

    idempotency_key: str
    serial: str
    sensor: Sensor
    model: str
    K: Matrix3
    b: Vector3
    accepted: bool
    reasons: tuple[str, ...]
    quality: Quality
    provenance: Provenance
    calibrated_at: datetime
    session_id: str | None = None
    device_id: int | None = None
    gyro_bias: Vector3 | None = None

    def __post_init__(self) -> None:
        require_text("idempotency_key", self.idempotency_key)
        require_text("serial", self.serial)
        if self.sensor not in SENSORS:
            raise InvalidRecordError(
                f"sensor must be one of {', '.join(SENSORS)}, got {self.sensor!r}"
            )
        require_text("model", self.model, max_len=64)
        object.__setattr__(self, "K", require_matrix3("K", self.K))
        object.__setattr__(self, "b", require_vector3("b", self.b))
        if self.gyro_bias is not None:
            object.__setattr__(self, "gyro_bias", require_vector3("gyro_bias", self.gyro_bias))
        if not isinstance(self.accepted, bool | np.bool_):
            raise InvalidRecordError(f"accepted must be a bool, got {self.accepted!r}")
        object.__setattr__(self, "accepted", bool(self.accepted))
        if isinstance(self.reasons, str) or not isinstance(self.reasons, Sequence):
            raise InvalidRecordError(f"reasons must be a sequence of codes, got {self.reasons!r}")
        reasons = tuple(require_text("reason code", r, max_len=64) for r in self.reasons)
        if not self.accepted and not reasons:
            raise InvalidRecordError("a rejected calibration needs at least one reason code")
        object.__setattr__(self, "reasons", reasons)
        shapes = FieldFitQuality | GyroScaleQuality | GyroBiasQuality | FitFailure
        if not isinstance(self.quality, shapes):
            raise InvalidRecordError(f"quality must be a quality record, got {self.quality!r}")
        try:  # again: model_copy and model_construct skip validation
            quality_from_json(self.quality.model_dump())
        except ValueError as exc:
            raise InvalidRecordError(f"quality is not a valid quality record: {exc}") from exc
        if not isinstance(self.provenance, Provenance):
            raise InvalidRecordError("provenance must be a Provenance record")
        object.__setattr__(self, "calibrated_at", require_utc("calibrated_at", self.calibrated_at))
        if self.session_id is not None:
            require_text("session_id", self.session_id)
        if self.device_id is not None and (
            isinstance(self.device_id, bool) or not isinstance(self.device_id, int)
        ):
            raise InvalidRecordError(
                f"device_id must be an integer or None, got {self.device_id!r}"
            )

    def k_matrix(self) -> np.ndarray:
        return np.array(self.K, dtype=float)

    def b_vector(self) -> np.ndarray:
        return np.array(self.b, dtype=float)

    def content(self) -> JsonObject:
        """Everything but the key, as canonical JSON-able data (digest and conflict check)."""
        data = {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if f.name != "idempotency_key"
        }
        data["quality"] = quality_json(self.quality)
        data["provenance"] = dataclasses.asdict(self.provenance)
        if self.provenance.acquisition is None:
            # Records stored before the setup was recorded keep their digests.
            del data["provenance"]["acquisition"]
        if self.provenance.source_session_id is None:
            del data["provenance"]["source_session_id"]  # likewise records from before 0006
        data["calibrated_at"] = self.calibrated_at.isoformat()
        return json.loads(json.dumps(data, sort_keys=True))  # type: ignore[no-any-return]

    def differing_fields(self, other: CalibrationRecord) -> list[str]:
        mine, theirs = self.content(), other.content()
        names = []
        for key in sorted(mine):
            if key == "provenance":
                names += [
                    f"provenance.{k}" for k in sorted(mine[key]) if mine[key][k] != theirs[key][k]
                ]
            elif mine[key] != theirs[key]:
                names.append(key)
        return names


@dataclass(frozen=True)
class Retirement:
    """An administrator withdrew a calibration: it stays in the history, never current."""

    retired_at: datetime
    reason: str
    retired_by: str | None


@dataclass(frozen=True)
class StoredCalibration:
    calibration_id: int
    record: CalibrationRecord
    stored_at: datetime
    retired: Retirement | None = None

    @property
    def serial(self) -> str:
        return self.record.serial

    @property
    def sensor(self) -> Sensor:
        return self.record.sensor

    @property
    def accepted(self) -> bool:
        return self.record.accepted


@dataclass(frozen=True)
class RawArchiveInfo:
    archive_id: int
    session_id: str
    device_id: int | None
    label: str
    array_names: tuple[str, ...]
    raw_bytes: int
    stored_bytes: int
    sha256: str
    created_at: datetime
    # How the arrays were fitted (JSON), for archives of fit inputs; None otherwise.
    settings: dict[str, Any] | None = None


# How a set of calibrations was chosen: the unit's current session, a named session, or
# the newest accepted calibration of each sensor whatever its session (asked for only).
Selection = Literal["current", "session", "mixed"]


@dataclass(frozen=True)
class CalibrationSet:
    """Calibrations of one unit chosen together, by sensor."""

    serial: str
    selection: Selection
    session_id: str | None  # the one session they all come from; None for "mixed"
    calibrations: dict[Sensor, StoredCalibration]

    @property
    def failures(self) -> dict[Sensor, tuple[str, ...]]:
        """The sensors whose verdict is a failure, with their reason codes."""
        return {s: c.record.reasons for s, c in self.calibrations.items() if not c.accepted}

    @property
    def accepted(self) -> bool:
        return bool(self.calibrations) and not self.failures
