"""A real simulated daemon (`icocal serve` subprocess), shared by the client and CLI tests."""

from __future__ import annotations

from collections.abc import Generator, Iterator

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


DAEMON_LOG_TAIL_LINES = 60


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(
    item: pytest.Item, call: pytest.CallInfo[None]
) -> Generator[None, pytest.TestReport, None]:
    """A failed test that used the shared daemon shows the end of the daemon's log."""
    outcome = yield
    report = outcome.get_result()
    funcargs = getattr(item, "funcargs", {})
    daemon = funcargs.get("daemon")
    if report.failed and isinstance(daemon, Daemon) and daemon.log.exists():
        tail = daemon.log.read_text(errors="replace").splitlines()[-DAEMON_LOG_TAIL_LINES:]
        report.sections.append(("daemon log (last lines)", "\n".join(tail)))
