"""Map the daemon's and the registry's errors onto problem types (one class, one code)."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request

from icocal.api.problems import ConflictError, InvalidError, NotFoundError, ProblemError
from icocal.daemon import errors as daemon
from icocal.store import errors as store


class UnknownDeviceProblemError(NotFoundError):
    code, title = "unknown-device", "Unknown device"


class SessionNotFoundProblemError(NotFoundError):
    code, title = "session-not-found", "Session not found"


class UnitNotFoundProblemError(NotFoundError):
    code, title = "unit-not-found", "Unit not found"


class NoCalibrationProblemError(NotFoundError):
    code, title = "no-calibration", "No calibration"


class CalibrationNotFoundProblemError(NotFoundError):
    code, title = "calibration-not-found", "Calibration not found"


class LatestCalibrationFailedProblemError(ConflictError):
    code, title = "latest-calibration-failed", "The unit's latest calibration failed"


class CalibrationFailedProblemError(ConflictError):
    code, title = "calibration-failed", "The session's calibration of the unit failed"


class SerialBoundElsewhereProblemError(ConflictError):
    code, title = "serial-bound-elsewhere", "Serial bound to another chip"


class CalibrationRetiredProblemError(ConflictError):
    code, title = "calibration-retired", "Calibration already retired"


class InvalidSerialProblemError(InvalidError):
    code, title = "invalid-serial", "Malformed serial"


class InvalidCursorProblemError(InvalidError):
    code, title = "invalid-cursor", "Invalid cursor"


class DeviceBusyProblemError(ConflictError):
    code, title = "device-busy", "Device busy"


class DeviceUnavailableProblemError(ConflictError):
    code, title = "device-unavailable", "Device unavailable"


class SessionStateProblemError(ConflictError):
    code, title = "session-state", "Not possible in this session state"


class InvalidSessionProblemError(InvalidError):
    code, title = "invalid-session", "Invalid session request"


class NoFieldReferenceProblemError(InvalidError):
    code, title = "no-field-reference", "No magnetometer reference"


class NoRawArchiveProblemError(ConflictError):
    code, title = "no-raw-archive", "No archived fit inputs to refit"


class RefitNotCurrentProblemError(ConflictError):
    code, title = "refit-not-current", "A stored refit would replace a newer calibration"


class RawArchiveUnusableProblemError(ConflictError):
    code, title = "raw-archive-unusable", "The archived fit inputs cannot be refitted"


_MAPPING: dict[type[daemon.DaemonError], type[ProblemError]] = {
    daemon.UnknownDeviceError: UnknownDeviceProblemError,
    daemon.SessionNotFoundError: SessionNotFoundProblemError,
    daemon.DeviceBusyError: DeviceBusyProblemError,
    daemon.DeviceUnavailableError: DeviceUnavailableProblemError,
    daemon.SessionStateError: SessionStateProblemError,
    daemon.InvalidSessionRequestError: InvalidSessionProblemError,
    daemon.NoFieldReferenceError: NoFieldReferenceProblemError,
    daemon.NoRawArchiveError: NoRawArchiveProblemError,
    daemon.RefitNotCurrentError: RefitNotCurrentProblemError,
    daemon.RawArchiveFormatError: RawArchiveUnusableProblemError,
}


_NAMED_IDS = (
    "device_id",
    "session_id",
    "serial",
    "calibration_id",
    "bound_chip",
    "requested_chip",
    "bound_session_id",
    "current_session_id",
)


def _extensions(exc: Exception) -> dict[str, Any]:
    """The ids an error names, as the problem's extension members."""
    return {k: v for k, v in vars(exc).items() if k in _NAMED_IDS and v is not None}


def as_problem(exc: daemon.DaemonError) -> ProblemError:
    return _MAPPING.get(type(exc), ConflictError)(str(exc), **_extensions(exc))


async def _on_daemon_error(request: Request, exc: Exception) -> object:
    assert isinstance(exc, daemon.DaemonError)
    handler = request.app.exception_handlers[ProblemError]
    return await handler(request, as_problem(exc))


# The registry's lookups each name what is missing; an unknown device is not an unknown unit.
# Benches, calibrations and raw archives have no problem type of their own: not-found.
_STORE_MAPPING: dict[type[store.RegistryError], type[ProblemError]] = {
    store.UnknownDeviceError: UnknownDeviceProblemError,
    store.UnknownSessionError: SessionNotFoundProblemError,
    store.UnknownUnitError: UnitNotFoundProblemError,
    store.UnknownCalibrationError: CalibrationNotFoundProblemError,
    store.NoCalibrationError: NoCalibrationProblemError,
    store.SerialBoundElsewhereError: SerialBoundElsewhereProblemError,
    store.CalibrationRetiredError: CalibrationRetiredProblemError,
    store.InvalidCursorError: InvalidCursorProblemError,
    # An id from a request the registry cannot even look up (padded, too long, ...).
    store.InvalidRecordError: InvalidError,
}
# The registry errors a request can cause, beyond lookups; others are bugs (500).
_STORE_REQUEST_ERRORS = (
    store.SerialBoundElsewhereError,
    store.CalibrationRetiredError,
    store.InvalidRecordError,
)


def store_problem(exc: store.RegistryError) -> ProblemError:
    # The nearest mapped class (InvalidCursorError before InvalidRecordError); a lookup
    # with no type of its own (a bench, a raw archive) is plainly not-found. The same
    # extensions as the daemon's errors: a session the daemon no longer holds answers
    # with its session_id whichever of the two looked it up.
    kind = next((k for k in type(exc).__mro__ if k in _STORE_MAPPING), None)
    problem = _STORE_MAPPING[kind] if kind is not None else NotFoundError
    return problem(str(exc), **_extensions(exc))


async def _on_store_error(request: Request, exc: Exception) -> object:
    assert isinstance(exc, store.RegistryError)
    handler = request.app.exception_handlers[ProblemError]
    return await handler(request, store_problem(exc))


def install_domain_handlers(app: FastAPI) -> None:
    app.add_exception_handler(daemon.DaemonError, _on_daemon_error)  # type: ignore[arg-type]
    for kind in (store.NotFoundError, *_STORE_REQUEST_ERRORS):
        app.add_exception_handler(kind, _on_store_error)  # type: ignore[arg-type]
