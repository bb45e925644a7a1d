"""The short-lived cache of unit documents behind GET /v1/units/{serial}/calibration."""

from __future__ import annotations

import json

from icocal.daemon.unit_cache import UnitDocumentCache


class FakeTime:
    """A settable clock: the cache's only dependency besides its inputs."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def doc(version: int) -> dict[str, object]:
    return {"serial": "U1", "sensors": {}, "version": version}


def test_entries_expire_and_render_each_format_once() -> None:
    clock = FakeTime()
    cache = UnitDocumentCache(1.0, clock=clock)
    gen = cache.generation("U1")
    body = cache.put("U1", doc(1), "json", gen)
    assert json.loads(body)["version"] == 1
    assert cache.get("U1", "json") == body
    assert "version: 1" in (cache.get("U1", "yaml") or "")
    clock.now = 1.01
    assert cache.get("U1", "json") is None


def test_a_store_during_a_read_keeps_the_older_document_out() -> None:
    cache = UnitDocumentCache(60.0, clock=FakeTime())
    gen = cache.generation("U1")  # a GET misses and starts reading the registry
    cache.invalidate("U1")  # meanwhile the daemon stores a new calibration
    cache.put("U1", doc(1), "json", gen)  # the GET finishes with what it read
    assert cache.get("U1", "json") is None
    cache.put("U1", doc(2), "json", cache.generation("U1"))
    assert json.loads(cache.get("U1", "json") or "{}")["version"] == 2


def test_a_zero_ttl_turns_the_cache_off() -> None:
    cache = UnitDocumentCache(0.0)
    cache.put("U1", doc(1), "json", cache.generation("U1"))
    assert cache.get("U1", "json") is None
