"""Exceptions raised by the icocal client.

    IcocalError                    base of everything this package raises
     +-- ApiError                  the daemon answered with a problem document (status, code, ...)
     |    +-- AuthError            401 unauthorized, 403 forbidden (see `status`)
     |    +-- NotFoundError        404: unknown device, session or unit serial
     |    +-- ConflictError        409: device busy, session in the wrong state
     |    +-- ValidationError      422: the request body or a parameter was rejected
     |    +-- UnavailableError     503: the daemon is starting or stopping (`retry_after_s`)
     +-- TransportError            the daemon could not be reached, or the connection broke
     +-- ResponseError             a 2xx answer this client could not understand

Catch `ApiError` and switch on `code` (the problem's short code, e.g.
"device-busy") for finer distinctions than the class gives.
"""

from __future__ import annotations

from typing import Any

from icocal_client._models import Problem


class IcocalError(Exception):
    """Base class of every error the client raises."""


class TransportError(IcocalError):
    """No answer from the daemon: refused connection, DNS failure, timeout, broken stream."""

    def __init__(self, message: str, url: str) -> None:
        super().__init__(message)
        self.url = url


class ResponseError(IcocalError):
    """The daemon answered 2xx with a body that does not match the API."""


class ApiError(IcocalError):
    """The daemon answered with an RFC 9457 problem document."""

    def __init__(self, problem: Problem) -> None:
        self.problem = problem
        self.status = problem.status
        self.code = problem.code
        self.title = problem.title
        self.detail = problem.detail
        super().__init__(f"{problem.status} {problem.code or problem.title}: {self.message}")

    @property
    def message(self) -> str:
        return self.detail or self.title or f"HTTP {self.status}"

    @property
    def extensions(self) -> dict[str, Any]:
        return self.problem.extensions


class AuthError(ApiError):
    """401 (no or unknown token) or 403 (the token lacks the scope)."""


class NotFoundError(ApiError):
    pass


class ConflictError(ApiError):
    pass


class ValidationError(ApiError):
    pass


class UnavailableError(ApiError):
    @property
    def retry_after_s(self) -> float | None:
        value = self.extensions.get("retry_after_s")
        return float(value) if isinstance(value, int | float) else None


_BY_STATUS: dict[int, type[ApiError]] = {
    401: AuthError,
    403: AuthError,
    404: NotFoundError,
    409: ConflictError,
    422: ValidationError,
    503: UnavailableError,
}


def error_for(problem: Problem) -> ApiError:
    """The exception class that matches the problem's status."""
    return _BY_STATUS.get(problem.status, ApiError)(problem)
