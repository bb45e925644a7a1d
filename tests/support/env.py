"""Keep the developer's environment out of settings tests."""

from __future__ import annotations

import os

import pytest

ISOLATED_VARIABLES = ("CREDENTIALS_DIRECTORY", "STATE_DIRECTORY", "NOTIFY_SOCKET")


def isolate_icocal_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    """Unset every ICOCAL_* variable and the systemd ones settings and notify read."""
    for name in list(os.environ):
        if name.startswith("ICOCAL_") or name in ISOLATED_VARIABLES:
            monkeypatch.delenv(name)
