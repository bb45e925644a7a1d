"""GET /v1/units/{serial}/calibration answers from the registry's stored document, over
real HTTP: the same bytes (or the same problem) as the slow path renders, current after
every store, rendered again when another renderer stored it."""

from __future__ import annotations

import json
from collections.abc import AsyncIterator, Iterator
from contextlib import asynccontextmanager
from typing import Any

import httpx
import pytest

from icocal.api.app import create_app
from icocal.api.tokens import generate_token, hash_token
from icocal.daemon.read_threads import ReadThreads
from icocal.daemon.runtime import Resource, Runtime
from icocal.daemon.unit_cache import UnitDocumentCache
from icocal.exports import calibration_set_document, refusal, render
from icocal.settings import Settings, load_settings
from icocal.store import Registry, Renderer
from tests.store.conftest import db_url  # noqa: F401 (the two-backend fixture)
from tests.store.factories import BENCH, calibration, seed
from tests.support.live_server import live_server

SENSORS = ("accel", "gyro", "mag")


def _runtime(registry: Registry) -> Any:
    def factory(settings: Settings) -> list[Resource]:
        @asynccontextmanager
        async def open_registry(runtime: Runtime) -> AsyncIterator[Registry]:
            yield registry

        @asynccontextmanager
        async def open_threads(runtime: Runtime) -> AsyncIterator[ReadThreads]:
            threads = ReadThreads()
            try:
                yield threads
            finally:
                threads.close()

        @asynccontextmanager
        async def open_cache(runtime: Runtime) -> AsyncIterator[UnitDocumentCache]:
            yield UnitDocumentCache(0.0)

        return [
            Resource("registry", open_registry),
            Resource("read_threads", open_threads),
            Resource("unit_cache", open_cache),
        ]

    return factory


@pytest.fixture
def served(db_url: str) -> Iterator[tuple[Registry, str]]:  # noqa: F811
    with Registry.open(db_url) as registry:
        seed(registry)
        app = create_app(load_settings(), runtime_factory=_runtime(registry))
        with live_server(app) as url:
            yield registry, url


def _store(registry: Registry, session_id: str, hours: float, failed: tuple[str, ...] = ()) -> None:
    registry.create_session(BENCH, {}, session_id=session_id)
    registry.store_calibrations(
        [
            calibration(
                f"{session_id}/{s}",
                sensor=s,  # type: ignore[arg-type]
                hours=hours,
                accepted=s not in failed,
                session_id=session_id,
            )
            for s in SENSORS
        ]
    )


def test_the_fetch_serves_the_slow_paths_bytes_and_problem(served: tuple[Registry, str]) -> None:
    registry, url = served
    path = "/v1/units/SN-1/calibration"
    missing = httpx.get(url + path)
    assert missing.status_code == 404 and missing.json()["code"] == "no-calibration"

    _store(registry, "S1", 1)
    answer = httpx.get(url + path)
    assert answer.status_code == 200
    assert answer.headers["content-type"] == "application/json"
    assert answer.headers["content-disposition"] == 'inline; filename="SN-1-calibration.json"'
    slow = render(calibration_set_document(registry.current_calibration("SN-1")), "json")
    assert answer.content == slow.encode()

    _store(registry, "S2", 2, failed=("accel",))
    refused = httpx.get(url + path)
    assert refused.status_code == 409
    assert refused.headers["content-type"] == "application/problem+json"
    facts = refusal(registry.current_calibration("SN-1"))
    assert facts is not None
    assert refused.json() == {
        "type": "https://icocal.dev/problems/latest-calibration-failed",
        "title": "The unit's latest calibration failed",
        "status": 409,
        "code": "latest-calibration-failed",
        "detail": facts["detail"],
        "instance": path,
        **facts["extensions"],
    }
    # The other selections and formats keep the slow path, unchanged.
    earlier = httpx.get(url + path, params={"session": "S1"})
    assert earlier.status_code == 200 and earlier.json()["selection"] == "session"
    assert httpx.get(url + path, params={"format": "yaml"}).status_code == 409


def test_a_stale_rendering_is_replaced_on_its_first_fetch(db_url: str) -> None:  # noqa: F811
    old = Renderer("format 1; icocal 0.0.1", lambda chosen: (200, "{}\n"))
    with Registry.open(db_url, renderer=old) as registry:
        seed(registry)
        _store(registry, "S1", 1)
    with Registry.open(db_url) as registry:
        app = create_app(load_settings(), runtime_factory=_runtime(registry))
        with live_server(app) as url:
            answer = httpx.get(url + "/v1/units/SN-1/calibration")
            assert answer.status_code == 200 and json.loads(answer.content)["serial"] == "SN-1"
            stored = registry.current_document("SN-1")
            assert stored is not None and stored.renderer == registry.renderer.stamp
            assert answer.content == stored.body.encode()


def test_tokens_admit_the_stored_answer_exactly_as_the_route_does(db_url: str) -> None:  # noqa: F811
    tokens = {name: generate_token() for name in ("line", "ops", "root")}
    scopes = {"line": ["reader"], "ops": ["operator"], "root": ["admin"]}
    entries = [{"name": n, "sha256": hash_token(t), "scopes": scopes[n]} for n, t in tokens.items()]
    with Registry.open(db_url) as registry:
        seed(registry)
        _store(registry, "S1", 1)
        expected = registry.current_document("SN-1")
        assert expected is not None
        settings = load_settings(auth={"tokens": entries})
        app = create_app(settings, runtime_factory=_runtime(registry))
        with live_server(app) as url:
            path = url + "/v1/units/SN-1/calibration"

            def get(authorization: str | None, **params: str) -> httpx.Response:
                headers = {} if authorization is None else {"Authorization": authorization}
                return httpx.get(path, headers=headers, params=params)

            for accepted in (f"Bearer {tokens['line']}", f"bearer  {tokens['root']}"):
                answer = get(accepted)
                assert answer.status_code == 200, answer.text
                assert answer.content == expected.body.encode()
                assert answer.headers["content-length"] == str(len(answer.content))
            # Through the route (a query): the same bytes and headers.
            routed = get(f"Bearer {tokens['line']}", format="json")
            assert routed.content == answer.content
            assert {k: v for k, v in routed.headers.items() if k != "date"} == {
                k: v for k, v in answer.headers.items() if k != "date"
            }
            assert answer.headers["api-version"]
            assert get(None).status_code == 401
            assert get("Basic dXNlcjpwdw==").status_code == 401
            assert get(f"Bearer {tokens['line']}x").status_code == 401
            refused = get(f"Bearer {tokens['ops']}")
            assert refused.status_code == 403 and refused.json()["code"] == "forbidden"
            bad = httpx.get(url + "/v1/units/-bad/calibration")
            assert bad.status_code == 401  # tokens are checked before the serial
