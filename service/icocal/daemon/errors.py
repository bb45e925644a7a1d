"""Errors of the daemon's session layer; the API maps each to one problem type."""

from __future__ import annotations

from icocal.errors import IcocalError


class DaemonError(IcocalError):
    """Base: `code` is stable for machines, the message names the problem."""

    code = "daemon-error"


class UnknownDeviceError(DaemonError):
    code = "unknown-device"

    def __init__(self, device_id: str, known: list[str]) -> None:
        listed = ", ".join(known) if known else "none"
        super().__init__(f"no device {device_id!r} on this bench (devices: {listed})")
        self.device_id = device_id


class DeviceBusyError(DaemonError):
    code = "device-busy"

    def __init__(self, device_id: str, session_id: str) -> None:
        super().__init__(f"device {device_id} is busy in session {session_id}")
        self.device_id = device_id
        self.session_id = session_id


class DeviceUnavailableError(DaemonError):
    code = "device-unavailable"

    def __init__(self, device_id: str, reason: str) -> None:
        super().__init__(f"device {device_id} cannot calibrate now: {reason}")
        self.device_id = device_id


class SessionNotFoundError(DaemonError):
    code = "session-not-found"

    def __init__(self, session_id: str) -> None:
        super().__init__(f"no calibration session {session_id!r}")
        self.session_id = session_id


class SessionStateError(DaemonError):
    """The request does not fit the session's mode or state (409)."""

    code = "session-state"


class InvalidSessionRequestError(DaemonError):
    code = "invalid-session"


class NoFieldReferenceError(DaemonError):
    """A session with the magnetometer on a bench that has no Earth-field reference."""

    code = "no-field-reference"


class NoRawArchiveError(DaemonError):
    """A refit asked of a session that stored no fit inputs for the unit (it ran before
    they were archived, or the unit's calibration was stored outside a session)."""

    code = "no-raw-archive"

    def __init__(self, serial: str, session_id: str | None, why: str) -> None:
        super().__init__(f"unit {serial!r}: {why}; there is nothing to refit")
        self.serial = serial
        self.session_id = session_id


class RefitNotCurrentError(DaemonError):
    """Storing the refit would make an old session the unit's current calibration."""

    code = "refit-not-current"

    def __init__(self, serial: str, session_id: str, current_session_id: str | None) -> None:
        super().__init__(
            f"unit {serial!r}: session {session_id} is not its current calibration "
            f"(session {current_session_id} is); a stored refit would replace the newer "
            "one, so it is refused (a dry run computes it without storing)"
        )
        self.serial = serial
        self.session_id = session_id
        self.current_session_id = current_session_id


class RawArchiveFormatError(DaemonError):
    """A raw archive that cannot be turned back into the inputs of a fit."""

    code = "raw-archive-unusable"
