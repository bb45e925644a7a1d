"""Errors raised by the registry.

Hierarchy (every class names the offending value in its message)::

    RegistryError (an IcocalError)
    ├── UnsupportedDatabaseError    URL names a backend the registry does not speak
    ├── RegistryCorruptError        SQLite integrity_check failed after an unclean stop
    ├── InvalidRecordError          malformed input (shapes, non-finite numbers, empty serial, ...)
    │   └── RawArchiveTooLargeError compressed raw samples exceed the archive cap
    ├── InvalidTransitionError      a session state change that the life cycle forbids
    │   └── InvalidCursorError      a session-list cursor this registry did not hand out
    ├── IdempotencyConflictError    same idempotency key, different content
    ├── SerialBoundElsewhereError   a session puts a bound serial on another chip
    ├── CalibrationRetiredError     retiring a calibration that is already retired
    ├── CurrentChangedError         a write made on condition of the unit's current session
    ├── DocumentBusyError           a stored document SQLite could not read without waiting
    └── NotFoundError (also LookupError)
        ├── UnknownBenchError, UnknownDeviceError, UnknownUnitError, UnknownSessionError
        ├── UnknownCalibrationError, UnknownRawArchiveError
        └── NoCalibrationError      a known unit (or session) holds no calibration asked for
"""

from __future__ import annotations

from collections.abc import Sequence

from icocal.errors import IcocalError


class RegistryError(IcocalError):
    """Base class of every error the registry raises on purpose."""


class UnsupportedDatabaseError(RegistryError, ValueError):
    """The database URL is not SQLite (file) or PostgreSQL via psycopg 3."""


class RegistryCorruptError(RegistryError):
    """PRAGMA integrity_check reported problems; the file must be restored from a backup."""

    def __init__(self, path: str, problems: Sequence[str]) -> None:
        self.path = path
        self.problems = tuple(problems)
        shown = "; ".join(self.problems[:5])
        super().__init__(f"SQLite registry {path} failed integrity_check: {shown}")


class InvalidRecordError(RegistryError, ValueError):
    """A record is malformed; the message names the field and what is wrong with it."""


class RawArchiveTooLargeError(InvalidRecordError):
    """The compressed raw-sample archive is bigger than the configured cap."""

    def __init__(self, compressed_bytes: int, cap_bytes: int) -> None:
        self.compressed_bytes = compressed_bytes
        self.cap_bytes = cap_bytes
        super().__init__(
            f"raw-sample archive is {compressed_bytes} bytes compressed, over the cap of "
            f"{cap_bytes} bytes; nothing was stored (archive fewer or shorter arrays)"
        )


class InvalidCursorError(InvalidRecordError):
    """The cursor is not one the session list handed out (or was altered)."""


class InvalidTransitionError(RegistryError):
    """A session cannot move from its current state to the requested one."""


class IdempotencyConflictError(RegistryError):
    """A calibration with this idempotency key exists and its content differs."""

    def __init__(self, key: str, existing_id: int | str, fields: Sequence[str]) -> None:
        self.key = key
        self.existing_id = existing_id
        self.fields = tuple(fields)
        super().__init__(
            f"idempotency key {key!r} is already stored (id {existing_id}) with "
            f"different content (fields: {', '.join(self.fields) or 'unknown'}); "
            "refusing to overwrite"
        )


class SerialBoundElsewhereError(RegistryError):
    """The serial is bound to another chip; only a request that says rebind may move it."""

    def __init__(self, serial: str, bound: str, requested: str, session_id: str | None) -> None:
        self.serial = serial
        self.bound_chip = bound
        self.requested_chip = requested
        self.bound_session_id = session_id
        where = f" by session {session_id}" if session_id else ""
        super().__init__(
            f"serial {serial!r} is bound to the chip with {bound}{where}, not to the chip "
            f"with {requested}; a request with rebind=true (admin) may move it"
        )


class CalibrationRetiredError(RegistryError):
    """The calibration was retired already; a retirement is never overwritten."""

    def __init__(self, calibration_id: int, reason: str) -> None:
        self.calibration_id = calibration_id
        super().__init__(f"calibration {calibration_id} is already retired ({reason})")


class CurrentChangedError(RegistryError):
    """A write made only while a unit's current calibration is from one session found
    another session current (one that stored for the unit in between)."""

    def __init__(self, serial: str, expected: str, current: str | None) -> None:
        super().__init__(
            f"unit {serial!r}: its current calibration is from session {current}, "
            f"not {expected}; nothing was stored"
        )
        self.serial = serial
        self.expected = expected
        self.current = current


class NotFoundError(RegistryError, LookupError):
    """Base class for lookups of something the registry does not hold."""


class UnknownBenchError(NotFoundError):
    pass


class UnknownDeviceError(NotFoundError):
    pass


class UnknownUnitError(NotFoundError):
    pass


class UnknownSessionError(NotFoundError):
    """`session_id` is the id asked for, so the API's problem can carry it."""

    def __init__(self, message: str, session_id: str | None = None) -> None:
        super().__init__(message)
        self.session_id = session_id


class UnknownCalibrationError(NotFoundError):
    pass


class UnknownRawArchiveError(NotFoundError):
    pass


class NoCalibrationError(NotFoundError):
    """The unit exists but holds no calibration of the kind asked for."""

    def __init__(self, message: str, serial: str, session_id: str | None = None) -> None:
        super().__init__(message)
        self.serial = serial
        self.session_id = session_id


class DocumentBusyError(RegistryError):
    """SQLite could not read a stored current document at once (a writer holds the
    file); the caller may retry on a thread that is allowed to wait."""
