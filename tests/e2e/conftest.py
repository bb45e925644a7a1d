from __future__ import annotations

import multiprocessing
from collections.abc import Iterator

import pytest

from tests.support.env import isolate_icocal_environment


@pytest.fixture(autouse=True)
def _clean_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    isolate_icocal_environment(monkeypatch)


@pytest.fixture(scope="module", autouse=True)
def _no_process_outlives_its_daemon() -> Iterator[None]:
    """Set up before and torn down after each module's daemon: its children must be gone."""
    yield
    left = [(p.name, p.pid) for p in multiprocessing.active_children()]
    assert not left, f"worker processes left running after the daemon stopped: {left}"
