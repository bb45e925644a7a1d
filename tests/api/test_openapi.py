"""The OpenAPI document describes the app that serves it, over real HTTP."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from icocal.api.app import create_app
from icocal.api.problems import PROBLEM_MEDIA_TYPE
from icocal.api.tokens import generate_token, hash_token
from icocal.daemon.sessions.events import SESSION_EVENT_MODELS, event_type
from icocal.settings import Settings, load_settings
from tests.support.live_server import live_server

TOKEN = generate_token()
EVENTS = "/v1/sessions/{session_id}/events"


def _settings(tokens: bool) -> Settings:
    if not tokens:
        return load_settings()
    return load_settings(
        auth={"tokens": [{"name": "root", "sha256": hash_token(TOKEN), "scopes": ["admin"]}]}
    )


@pytest.fixture(scope="module", params=[False, True], ids=["no-tokens", "tokens"])
def served(request: pytest.FixtureRequest) -> Iterator[tuple[httpx.Client, dict[str, Any], bool]]:
    tokens: bool = request.param
    # No runtime: routes that need the session manager answer 503, which is enough here.
    app = create_app(_settings(tokens), runtime_factory=lambda settings: [])
    with live_server(app) as url, httpx.Client(base_url=url, timeout=10.0) as client:
        document = client.get("/v1/openapi.json").json()
        yield client, document, tokens


def _operations(document: dict[str, Any]) -> Iterator[tuple[str, str, dict[str, Any]]]:
    for path, item in document["paths"].items():
        for method, operation in item.items():
            yield method.upper(), path, operation


def test_bearer_security_is_declared_exactly_when_tokens_are_configured(
    served: tuple[httpx.Client, dict[str, Any], bool],
) -> None:
    client, document, tokens = served
    secured = {(method, path) for method, path, op in _operations(document) if op.get("security")}
    with_auth_statuses = {
        (method, path)
        for method, path, op in _operations(document)
        if {"401", "403"} & set(op["responses"])
    }
    if tokens:
        assert ("GET", "/v1/sessions") in secured and ("POST", "/v1/sessions") in secured
        assert ("GET", "/v1/health") not in secured  # probes never need a token
        assert with_auth_statuses == secured
        assert "HTTPBearer" in document["components"]["securitySchemes"]
        answer = client.get("/v1/sessions")
        assert answer.status_code == 401
        assert answer.headers["WWW-Authenticate"].startswith("Bearer")
    else:
        assert secured == set() and with_auth_statuses == set()
        assert "securitySchemes" not in document["components"]
        # Admitted without a token: the 503 says the (absent) runtime, not auth, answered.
        assert client.get("/v1/sessions").status_code == 503


def test_a_body_that_is_not_even_text_is_a_declared_400(
    served: tuple[httpx.Client, dict[str, Any], bool],
) -> None:
    client, document, _ = served
    with_body = [(m, p, op) for m, p, op in _operations(document) if "requestBody" in op]
    assert {(m, p) for m, p, _ in with_body} >= {("POST", "/v1/sessions")}
    for _, _, operation in with_body:
        declared = operation["responses"]["400"]["content"][PROBLEM_MEDIA_TYPE]["schema"]
        assert declared == {"$ref": "#/components/schemas/Problem"}
    answer = client.post(
        "/v1/sessions",
        content=b"\xff\x15\xfe",
        headers={"Content-Type": "application/json", "Authorization": f"Bearer {TOKEN}"},
    )
    assert answer.status_code == 400
    assert answer.headers["Content-Type"] == PROBLEM_MEDIA_TYPE
    assert answer.json()["code"] == "bad-request"


def test_the_event_stream_declares_one_schema_per_event_type(
    served: tuple[httpx.Client, dict[str, Any], bool],
) -> None:
    _, document, _ = served
    schemas = document["components"]["schemas"]
    content = document["paths"][EVENTS]["get"]["responses"]["200"]["content"]
    assert list(content) == ["text/event-stream"]
    declared: dict[str, str] = {}
    for alternative in content["text/event-stream"]["schema"]["oneOf"]:
        message = schemas[alternative["$ref"].rsplit("/", 1)[1]]
        assert set(message["required"]) == {"event", "id", "data"}
        data = message["properties"]["data"]
        assert data["contentMediaType"] == "application/json"
        model = data["contentSchema"]["$ref"].rsplit("/", 1)[1]
        assert schemas[model]["type"] == "object"
        declared[message["properties"]["event"]["const"]] = model
    assert declared == {event_type(m): m.__name__ for m in SESSION_EVENT_MODELS}
    # The discriminator travels in the SSE event: line, never inside data.
    assert all("event" not in schemas[model]["properties"] for model in declared.values())


def test_a_405_allows_every_method_the_path_serves(
    served: tuple[httpx.Client, dict[str, Any], bool],
) -> None:
    client, _, _ = served
    # GET and POST /v1/sessions are two routes; Starlette's own header named one.
    answer = client.request("OPTIONS", "/v1/sessions")
    assert answer.status_code == 405
    assert answer.headers["Allow"] == "GET, POST"
    assert client.delete("/v1/health").headers["Allow"] == "GET"
