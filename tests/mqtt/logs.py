"""Waiting for a log record: the explicit signal that the daemon has said something."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable


class RecordWaiter(logging.Handler):
    """Sets `seen` when a record at `level` or above whose message matches arrives."""

    def __init__(self, level: int, matches: Callable[[str], bool]) -> None:
        super().__init__(level)
        self.matches = matches
        self.seen = threading.Event()
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        message = record.getMessage()
        if self.matches(message):
            self.messages.append(message)
            self.seen.set()
