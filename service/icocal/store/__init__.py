"""The calibration registry: SQLite on the bench, PostgreSQL shared by many benches.

    from icocal.store import Registry
    with Registry.open("sqlite:////var/lib/icocal/registry.sqlite3") as registry:
        registry.ensure_unit("SN-0001")
        ...

See docs/registry.md for the schema, URLs and guarantees.
"""

from icocal.store.backend import StartupCheck
from icocal.store.errors import (
    IdempotencyConflictError,
    InvalidRecordError,
    InvalidTransitionError,
    NotFoundError,
    RawArchiveTooLargeError,
    RegistryCorruptError,
    RegistryError,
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
from icocal.store.records import (
    SESSION_STATES,
    AcquisitionSetup,
    Bench,
    CalibrationRecord,
    Device,
    FaceCapture,
    Provenance,
    RawArchiveInfo,
    Session,
    StoredCalibration,
    StoredFaceCapture,
    Unit,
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
    "CalibrationRecord",
    "Device",
    "FaceCapture",
    "IdempotencyConflictError",
    "InvalidRecordError",
    "InvalidTransitionError",
    "NotFoundError",
    "Outbox",
    "OutgoingMessage",
    "Provenance",
    "QueuedMessage",
    "RawArchiveInfo",
    "RawArchiveTooLargeError",
    "Registry",
    "RegistryCorruptError",
    "RegistryError",
    "Session",
    "StartupCheck",
    "StoredCalibration",
    "StoredFaceCapture",
    "Unit",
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
