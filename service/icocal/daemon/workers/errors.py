"""Errors raised by worker pools and process actors (tree in the package docstring)."""

from __future__ import annotations

import signal

from icocal.errors import IcocalError


class WorkerError(IcocalError):
    """Base of every failure that comes from the worker machinery itself."""


class WorkerCrashedError(WorkerError):
    """A child process died while it held the job (after the one retry)."""

    def __init__(self, message: str, *, reason: str, exitcode: int | None, attempts: int) -> None:
        super().__init__(message)
        self.reason = reason
        self.exitcode = exitcode
        self.attempts = attempts

    @property
    def signal(self) -> signal.Signals | None:
        if self.exitcode is not None and self.exitcode < 0:
            try:
                return signal.Signals(-self.exitcode)
            except ValueError:
                return None
        return None


class JobTimeoutError(WorkerError):
    """A job exceeded its timeout; the worker running it was killed and replaced."""

    def __init__(self, message: str, *, timeout_s: float) -> None:
        super().__init__(message)
        self.timeout_s = timeout_s


class RemoteError(WorkerError):
    """The job raised an exception that could not be pickled back; carries its text."""

    def __init__(self, type_name: str, message: str, remote_traceback: str) -> None:
        super().__init__(f"{type_name}: {message}")
        self.type_name = type_name
        self.remote_traceback = remote_traceback


class WorkerClosedError(WorkerError):
    """The pool or actor was shut down before or while the call ran."""


def describe_exit(exitcode: int | None) -> str:
    """Human wording for a multiprocessing exit code (negative means a signal)."""
    if exitcode is None:
        return "still running"
    if exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        return f"killed by {name} (exit code {exitcode})"
    return f"exited with code {exitcode}"
