"""sd_notify over a real datagram socket, and the lifespan's READY/STOPPING."""

from __future__ import annotations

import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from icocal.api.app import create_app
from icocal.daemon.notify import notify
from icocal.settings import load_settings
from tests.support.live_server import live_server


@pytest.fixture
def notify_socket(monkeypatch: pytest.MonkeyPatch) -> Iterator[socket.socket]:
    # Short path: AF_UNIX addresses are limited to 108 bytes, pytest's tmp_path can be longer.
    with tempfile.TemporaryDirectory(dir="/tmp") as directory:
        path = str(Path(directory) / "notify")
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
            sock.bind(path)
            sock.settimeout(5)
            monkeypatch.setenv("NOTIFY_SOCKET", path)
            yield sock


def test_without_a_service_manager_nothing_is_sent() -> None:
    assert notify("READY=1") is False


def test_message_reaches_the_socket(notify_socket: socket.socket) -> None:
    assert notify("STATUS=probing buses") is True
    assert notify_socket.recv(4096) == b"STATUS=probing buses"


def test_abstract_socket_address(monkeypatch: pytest.MonkeyPatch) -> None:
    name = f"icocal-test-{id(monkeypatch)}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind("\0" + name)
        sock.settimeout(5)
        monkeypatch.setenv("NOTIFY_SOCKET", "@" + name)
        assert notify("READY=1")
        assert sock.recv(64) == b"READY=1"


def test_a_dead_socket_is_reported_not_raised(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("NOTIFY_SOCKET", "/tmp/icocal-no-such-socket")
    assert notify("READY=1") is False


def test_lifespan_sends_ready_after_startup_and_stopping_at_shutdown(
    notify_socket: socket.socket,
) -> None:
    app = create_app(load_settings(), runtime_factory=lambda s: [])
    with live_server(app) as url:
        assert notify_socket.recv(64) == b"READY=1"
        assert httpx.get(f"{url}/v1/health").status_code == 200
    assert notify_socket.recv(64) == b"STOPPING=1"
