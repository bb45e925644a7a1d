"""A real simulated daemon (`icocal serve` subprocess), shared by the client and CLI tests."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from icocal_client import Client
from tests.clients.helpers import Daemon, start_daemon, stop_daemon


@pytest.fixture(scope="session")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Daemon]:
    d = start_daemon(tmp_path_factory.mktemp("daemon"), devices=4)
    yield d
    stop_daemon(d)


@pytest.fixture(scope="session")
def device_ids(daemon: Daemon) -> list[str]:
    with Client(daemon.url) as client:
        return [d.id for d in client.devices()]


@pytest.fixture
def client(daemon: Daemon) -> Iterator[Client]:
    with Client(daemon.url) as c:
        yield c
