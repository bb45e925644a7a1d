"""Exit codes of icocal-ctl, stable so that line scripts can branch on them."""

from __future__ import annotations

import enum

from icocal_client._exceptions import (
    ApiError,
    AuthError,
    ConflictError,
    IcocalError,
    NotFoundError,
    TransportError,
    ValidationError,
)


class ExitCode(enum.IntEnum):
    OK = 0
    ERROR = 1  # the daemon failed (5xx) or answered something unexpected
    USAGE = 2  # bad command line or input the daemon rejected (422)
    NOT_FOUND = 3  # unknown device, session or unit serial (404)
    FAILED = 4  # a rejected verdict, a failed or cancelled session, a refused capture
    UNREACHABLE = 5  # no answer from the daemon
    AUTH = 6  # missing or unknown token (401), or not enough scope (403)
    CONFLICT = 7  # device busy, session in the wrong state or not finished (409)
    INTERRUPTED = 130  # Ctrl-C


class CtlError(Exception):
    """A user-facing failure: one line on stderr, then exit with `code`."""

    def __init__(self, message: str, code: ExitCode = ExitCode.USAGE) -> None:
        super().__init__(message)
        self.code = code


# Conflicts that are a failed verdict, not a busy device: a line script stops the unit.
FAILED_VERDICT_CODES = frozenset({"latest-calibration-failed", "calibration-failed"})


def exit_code_for(error: IcocalError) -> ExitCode:
    if isinstance(error, ApiError) and error.code in FAILED_VERDICT_CODES:
        return ExitCode.FAILED
    if isinstance(error, TransportError):
        return ExitCode.UNREACHABLE
    if isinstance(error, AuthError):
        return ExitCode.AUTH
    if isinstance(error, NotFoundError):
        return ExitCode.NOT_FOUND
    if isinstance(error, ConflictError):
        return ExitCode.CONFLICT
    if isinstance(error, ValidationError):
        return ExitCode.USAGE
    if isinstance(error, ApiError) and error.status < 500:
        return ExitCode.USAGE
    return ExitCode.ERROR
