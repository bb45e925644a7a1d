# ruff: noqa: N818  (the daemon and API already speak these names: UnknownUnit, InvalidRecord, ...)
"""Errors raised by the registry.

Hierarchy (every class names the offending value in its message)::

    RegistryError
    ├── UnsupportedDatabase      URL names a backend the registry does not speak
    ├── RegistryCorrupt          SQLite integrity_check failed after an unclean stop
    ├── InvalidRecord            malformed input (shapes, non-finite numbers, empty serial, ...)
    │   └── RawArchiveTooLarge   compressed raw samples exceed the archive cap
    ├── InvalidTransition        a session state change that the life cycle forbids
    ├── IdempotencyConflict      same idempotency key, different content
    └── NotFound (also LookupError)
        ├── UnknownBench, UnknownDevice, UnknownUnit, UnknownSession
        └── UnknownCalibration, UnknownRawArchive
"""

from __future__ import annotations

from collections.abc import Sequence


class RegistryError(Exception):
    """Base class of every error the registry raises on purpose."""


class UnsupportedDatabase(RegistryError, ValueError):
    """The database URL is not SQLite (file) or PostgreSQL via psycopg 3."""


class RegistryCorrupt(RegistryError):
    """PRAGMA integrity_check reported problems; the file must be restored from a backup."""

    def __init__(self, path: str, problems: Sequence[str]) -> None:
        self.path = path
        self.problems = tuple(problems)
        shown = "; ".join(self.problems[:5])
        super().__init__(f"SQLite registry {path} failed integrity_check: {shown}")


class InvalidRecord(RegistryError, ValueError):
    """A record is malformed; the message names the field and what is wrong with it."""


class RawArchiveTooLarge(InvalidRecord):
    """The compressed raw-sample archive is bigger than the configured cap."""

    def __init__(self, compressed_bytes: int, cap_bytes: int) -> None:
        self.compressed_bytes = compressed_bytes
        self.cap_bytes = cap_bytes
        super().__init__(
            f"raw-sample archive is {compressed_bytes} bytes compressed, over the cap of "
            f"{cap_bytes} bytes; nothing was stored (archive fewer or shorter arrays)"
        )


class InvalidTransition(RegistryError):
    """A session cannot move from its current state to the requested one."""


class IdempotencyConflict(RegistryError):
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


class NotFound(RegistryError, LookupError):
    """Base class for lookups of something the registry does not hold."""


class UnknownBench(NotFound):
    pass


class UnknownDevice(NotFound):
    pass


class UnknownUnit(NotFound):
    pass


class UnknownSession(NotFound):
    pass


class UnknownCalibration(NotFound):
    pass


class UnknownRawArchive(NotFound):
    pass
