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


_MAPPING: dict[type[daemon.DaemonError], type[ProblemError]] = {
    daemon.UnknownDeviceError: UnknownDeviceProblemError,
    daemon.SessionNotFoundError: SessionNotFoundProblemError,
    daemon.DeviceBusyError: DeviceBusyProblemError,
    daemon.DeviceUnavailableError: DeviceUnavailableProblemError,
    daemon.SessionStateError: SessionStateProblemError,
    daemon.InvalidSessionRequestError: InvalidSessionProblemError,
    daemon.NoFieldReferenceError: NoFieldReferenceProblemError,
}


def _extensions(exc: Exception) -> dict[str, Any]:
    """The ids an error names, as the problem's extension members."""
    return {
        k: v for k, v in vars(exc).items() if k in ("device_id", "session_id") and v is not None
    }


def as_problem(exc: daemon.DaemonError) -> ProblemError:
    return _MAPPING.get(type(exc), ConflictError)(str(exc), **_extensions(exc))


async def _on_daemon_error(request: Request, exc: Exception) -> object:
    assert isinstance(exc, daemon.DaemonError)
    handler = request.app.exception_handlers[ProblemError]
    return await handler(request, as_problem(exc))


# The registry's lookups each name what is missing; an unknown device is not an unknown unit.
# Benches, calibrations and raw archives have no problem type of their own: not-found.
_STORE_MAPPING: dict[type[store.NotFoundError], type[ProblemError]] = {
    store.UnknownDeviceError: UnknownDeviceProblemError,
    store.UnknownSessionError: SessionNotFoundProblemError,
    store.UnknownUnitError: UnitNotFoundProblemError,
}


def store_problem(exc: store.NotFoundError) -> ProblemError:
    # The same extensions as the daemon's errors: a session the daemon no longer holds
    # answers with its session_id whichever of the two looked it up.
    return _STORE_MAPPING.get(type(exc), NotFoundError)(str(exc), **_extensions(exc))


async def _on_store_not_found(request: Request, exc: Exception) -> object:
    assert isinstance(exc, store.NotFoundError)
    handler = request.app.exception_handlers[ProblemError]
    return await handler(request, store_problem(exc))


def install_domain_handlers(app: FastAPI) -> None:
    app.add_exception_handler(daemon.DaemonError, _on_daemon_error)  # type: ignore[arg-type]
    app.add_exception_handler(store.NotFoundError, _on_store_not_found)  # type: ignore[arg-type]
