from __future__ import annotations

import pytest

from tests.support.env import isolate_icocal_environment


@pytest.fixture(autouse=True)
def _clean_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    isolate_icocal_environment(monkeypatch)
