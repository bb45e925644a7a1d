"""Every error is an RFC 9457 problem document, over real HTTP, and OpenAPI says so."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from fastapi import APIRouter, FastAPI

from icocal.api.app import create_app
from icocal.api.problems import (
    PROBLEM_MEDIA_TYPE,
    ConflictError,
    ForbiddenError,
    InvalidError,
    NotFoundError,
    UnauthorisedError,
    UnavailableError,
    problem_responses,
)
from icocal.settings import load_settings
from tests.support.live_server import live_server

SECRET = "password=hunter2 at /etc/icocal/secret.toml"


class DeviceBusyError(ConflictError):
    code = "device-busy"
    title = "Device busy"


def build_app() -> FastAPI:
    app = create_app(load_settings(bench_id="t"), runtime_factory=lambda settings: [])
    router = APIRouter(prefix="/v1/test", tags=["test"])

    @router.get("/missing/{device_id}", responses=problem_responses(404))
    async def missing(device_id: str) -> None:
        raise NotFoundError(f"No device {device_id!r}.", device_id=device_id)

    @router.get("/busy", responses=problem_responses(409))
    async def busy() -> None:
        raise DeviceBusyError("Device imu-3 is in session 12.", session_id=12)

    @router.get("/invalid")
    async def invalid() -> None:
        raise InvalidError("faces_required must not exceed the faces of the fixture.")

    @router.get("/unauthorised")
    async def unauthorised() -> None:
        raise UnauthorisedError("Token needed.")

    @router.get("/forbidden")
    async def forbidden() -> None:
        raise ForbiddenError("Needs operator.", required_scope="operator")

    @router.get("/unavailable")
    async def unavailable() -> None:
        raise UnavailableError("Buses are being probed.", retry_after_s=7)

    @router.get("/crash")
    async def crash() -> None:
        raise RuntimeError(SECRET)

    @router.get("/typed")
    async def typed(count: int, ratio: float = 0.5) -> dict[str, float]:
        return {"product": count * ratio}

    app.include_router(router)
    return app


@pytest.fixture(scope="module")
def client() -> Iterator[httpx.Client]:
    with live_server(build_app()) as url, httpx.Client(base_url=url) as client:
        yield client


def problem(response: httpx.Response, status: int, code: str) -> dict[str, Any]:
    assert response.status_code == status
    assert response.headers["content-type"] == PROBLEM_MEDIA_TYPE
    body: dict[str, Any] = response.json()
    assert body["status"] == status
    assert body["code"] == code
    assert body["type"] == f"https://icocal.dev/problems/{code}"
    assert body["title"]
    assert body["instance"] == response.request.url.path
    return body


def test_domain_errors_map_to_their_status_code_and_extensions(client: httpx.Client) -> None:
    body = problem(client.get("/v1/test/missing/imu-9"), 404, "not-found")
    assert body["detail"] == "No device 'imu-9'." and body["device_id"] == "imu-9"
    body = problem(client.get("/v1/test/busy"), 409, "device-busy")
    assert body["title"] == "Device busy" and body["session_id"] == 12
    problem(client.get("/v1/test/invalid"), 422, "invalid")
    response = client.get("/v1/test/unauthorised")
    problem(response, 401, "unauthorized")
    assert response.headers["www-authenticate"].startswith("Bearer")
    response = client.get("/v1/test/forbidden")
    assert problem(response, 403, "forbidden")["required_scope"] == "operator"
    assert 'error="insufficient_scope"' in response.headers["www-authenticate"]
    response = client.get("/v1/test/unavailable")
    assert problem(response, 503, "service-unavailable")["retry_after_s"] == 7
    assert response.headers["retry-after"] == "7"


def test_routing_errors_are_problems_too(client: httpx.Client) -> None:
    problem(client.get("/v1/no-such-thing"), 404, "not-found")
    response = client.delete("/v1/test/busy")
    problem(response, 405, "method-not-allowed")
    assert response.headers["allow"] == "GET"


def test_validation_errors_list_each_field(client: httpx.Client) -> None:
    body = problem(client.get("/v1/test/typed", params={"ratio": "lots"}), 422, "validation-failed")
    locations = sorted(tuple(e["loc"]) for e in body["errors"])
    assert locations == [("query", "count"), ("query", "ratio")]
    assert "query.count" in body["detail"]
    assert client.get("/v1/test/typed", params={"count": 4}).json() == {"product": 2.0}


def test_an_unexpected_error_is_a_500_without_its_message_or_traceback(
    client: httpx.Client,
) -> None:
    response = client.get("/v1/test/crash")
    body = problem(response, 500, "internal-error")
    assert "hunter2" not in response.text and "Traceback" not in response.text
    assert "secret.toml" not in response.text and "RuntimeError" not in response.text
    assert body["error_id"] in body["detail"]
    assert response.headers["API-Version"]
    # The keep-alive connection survives the error: the next request on it is answered.
    assert client.get("/v1/info").status_code == 200


def test_openapi_declares_problem_documents_instead_of_fastapis_422(client: httpx.Client) -> None:
    document = client.get("/v1/openapi.json").json()
    assert "HTTPValidationError" not in document["components"]["schemas"]
    assert "Problem" in document["components"]["schemas"]
    problem_ref = {"$ref": "#/components/schemas/Problem"}
    for path, item in document["paths"].items():
        for method, operation in item.items():
            responses = operation["responses"]
            assert responses["500"]["content"][PROBLEM_MEDIA_TYPE]["schema"] == problem_ref, (
                method,
                path,
            )
            for status, response in responses.items():
                if status.startswith(("4", "5")):
                    assert set(response["content"]) == {PROBLEM_MEDIA_TYPE}, (method, path, status)
    typed = document["paths"]["/v1/test/typed"]["get"]["responses"]
    assert typed["422"]["content"][PROBLEM_MEDIA_TYPE]["schema"] == problem_ref
    missing = document["paths"]["/v1/test/missing/{device_id}"]["get"]["responses"]
    assert "404" in missing and "422" in missing
    assert "409" in document["paths"]["/v1/test/busy"]["get"]["responses"]
