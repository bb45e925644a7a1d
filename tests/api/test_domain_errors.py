"""A registry look-up that finds nothing names what is missing, over real HTTP.

The routes here ask a real SQLite registry for things it does not hold; what the client
reads must say which thing: an unknown device is not an unknown unit.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi import APIRouter, FastAPI

from icocal.api.app import create_app
from icocal.api.problems import PROBLEM_MEDIA_TYPE, problem_responses
from icocal.settings import load_settings
from icocal.store import Registry
from tests.support.live_server import live_server


def build_app(registry: Registry) -> FastAPI:
    app = create_app(load_settings(bench_id="t"), runtime_factory=lambda settings: [])
    router = APIRouter(prefix="/v1/test", tags=["test"])

    @router.get("/devices/{device_id}", responses=problem_responses(404))
    async def device(device_id: int) -> str:
        return registry.get_device(device_id).slot

    @router.get("/units/{serial}", responses=problem_responses(404))
    async def unit(serial: str) -> str:
        return registry.get_unit(serial).serial

    @router.get("/sessions/{session_id}", responses=problem_responses(404))
    async def session(session_id: str) -> str:
        return registry.get_session(session_id).state

    @router.get("/calibrations/{calibration_id}", responses=problem_responses(404))
    async def calibration(calibration_id: int) -> str:
        return registry.get_calibration(calibration_id).serial

    app.include_router(router)
    return app


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[httpx.Client]:
    path: Path = tmp_path_factory.mktemp("registry") / "registry.sqlite3"
    with (
        Registry.open(f"sqlite:///{path}") as registry,
        live_server(build_app(registry)) as url,
        httpx.Client(base_url=url) as client,
    ):
        yield client


def problem(response: httpx.Response, status: int, code: str) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"] == PROBLEM_MEDIA_TYPE
    body: dict[str, Any] = response.json()
    assert (body["status"], body["code"]) == (status, code)
    return body


def test_an_unknown_device_is_reported_as_an_unknown_device(client: httpx.Client) -> None:
    body = problem(client.get("/v1/test/devices/404"), 404, "unknown-device")
    assert body["title"] == "Unknown device"
    assert "404" in body["detail"]


def test_an_unknown_unit_and_session_keep_their_own_problem_types(client: httpx.Client) -> None:
    assert "SN-404" in problem(client.get("/v1/test/units/SN-404"), 404, "unit-not-found")["detail"]
    body = problem(client.get("/v1/test/sessions/s-404"), 404, "session-not-found")
    assert "s-404" in body["detail"]
    assert body["session_id"] == "s-404"  # as the daemon's own session lookup answers


def test_an_unknown_calibration_has_its_own_problem_type(client: httpx.Client) -> None:
    body = problem(client.get("/v1/test/calibrations/404"), 404, "calibration-not-found")
    assert "404" in body["detail"]
