"""The calibration registry: SQLite on the bench, PostgreSQL shared by many benches.

    from icocal.store import Registry
    with Registry.open("sqlite:////var/lib/icocal/registry.sqlite3") as registry:
        registry.ensure_unit("SN-0001")
        ...

See docs/registry.md for the schema, URLs and guarantees.
"""

from icocal.store._current_document import CurrentDocument, Renderer
from icocal.store.backend import StartupCheck
from icocal.store.errors import (
    CalibrationRetiredError,
    CurrentChangedError,
    DocumentBusyError,
    IdempotencyConflictError,
    InvalidCursorError,
    InvalidRecordError,
    InvalidTransitionError,
    NoCalibrationError,
    NotFoundError,
    RawArchiveTooLargeError,
    RegistryCorruptError,
    RegistryError,
    SerialBoundElsewhereError,
    UnknownBenchError,
    UnknownCalibrationError,
    UnknownDeviceError,
    UnknownRawArchiveError,
    UnknownSessionError,
    UnknownUnitError,
    UnsupportedDatabaseError,
)
from icocal.store.migrate import downgrade, head_revision, migrate
from icocal.store.outbox import Outbox, OutgoingMessage, QueuedMessage
from icocal.store.raw_archive import RawArchiveRequest
from icocal.store.records import (
    SESSION_STATES,
    AcquisitionSetup,
    Bench,
    Binding,
    CalibrationRecord,
    CalibrationSet,
    ChipIdentity,
    Device,
    FaceCapture,
    Provenance,
    RawArchiveInfo,
    Retirement,
    Selection,
    Session,
    SessionPage,
    StoredCalibration,
    StoredFaceCapture,
    Unit,
    UnitAssignment,
    as_matrix3,
    as_vector3,
)
from icocal.store.registry import Registry
from icocal.vocabulary import SENSORS

__all__ = [
    "SENSORS",
    "SESSION_STATES",
    "AcquisitionSetup",
    "Bench",
    "Binding",
    "CalibrationRecord",
    "CalibrationRetiredError",
    "CalibrationSet",
    "ChipIdentity",
    "CurrentChangedError",
    "CurrentDocument",
    "Device",
    "DocumentBusyError",
    "FaceCapture",
    "IdempotencyConflictError",
    "InvalidCursorError",
    "InvalidRecordError",
    "InvalidTransitionError",
    "NoCalibrationError",
    "NotFoundError",
    "Outbox",
    "OutgoingMessage",
    "Provenance",
    "QueuedMessage",
    "RawArchiveInfo",
    "RawArchiveRequest",
    "RawArchiveTooLargeError",
    "Registry",
    "RegistryCorruptError",
    "RegistryError",
    "Renderer",
    "Retirement",
    "Selection",
    "SerialBoundElsewhereError",
    "Session",
    "SessionPage",
    "StartupCheck",
    "StoredCalibration",
    "StoredFaceCapture",
    "Unit",
    "UnitAssignment",
    "UnknownBenchError",
    "UnknownCalibrationError",
    "UnknownDeviceError",
    "UnknownRawArchiveError",
    "UnknownSessionError",
    "UnknownUnitError",
    "UnsupportedDatabaseError",
    "as_matrix3",
    "as_vector3",
    "downgrade",
    "head_revision",
    "migrate",
]
