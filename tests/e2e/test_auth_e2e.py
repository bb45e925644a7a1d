"""Bearer tokens with scopes on the real daemon: missing, wrong, insufficient, allowed."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from icocal.api.tokens import generate_token, hash_token
from tests.e2e.harness import LiveDaemon, device_ids, live_daemon, session_body

TOKENS = {scope: generate_token() for scope in ("operator", "reader", "admin")}


@pytest.fixture(scope="module")
def daemon() -> Iterator[LiveDaemon]:
    entries = [
        {"name": f"{scope}-token", "sha256": hash_token(token), "scopes": [scope]}
        for scope, token in TOKENS.items()
    ]
    with live_daemon(1, auth={"tokens": entries}) as d:
        yield d


def test_missing_token_is_401_with_a_challenge(daemon: LiveDaemon) -> None:
    with daemon.client() as client:
        for method, url in (("GET", "/v1/devices"), ("POST", "/v1/sessions")):
            response = client.request(method, url, json=session_body(["x"], "A"))
            assert response.status_code == 401, response.text
            assert response.json()["code"] == "unauthorized"
            assert response.headers["www-authenticate"].startswith("Bearer")
        # Health stays open so that probes need no secret.
        assert client.get("/v1/health").status_code == 200


def test_wrong_token_is_401_invalid_token(daemon: LiveDaemon) -> None:
    with daemon.client(token=generate_token()) as client:
        response = client.get("/v1/devices")
    assert response.status_code == 401
    assert 'error="invalid_token"' in response.headers["www-authenticate"]


def test_reader_cannot_start_a_session_and_operator_cannot_read_units(
    daemon: LiveDaemon,
) -> None:
    with daemon.client(token=TOKENS["reader"]) as reader:
        devices = device_ids(reader)  # devices are readable with the reader scope
        response = reader.post("/v1/sessions", json=session_body(devices, "R"))
        assert response.status_code == 403, response.text
        assert response.json()["required_scope"] == "operator"
        assert 'error="insufficient_scope"' in response.headers["www-authenticate"]
        assert reader.get("/v1/units/NOPE/calibration").status_code == 404
    with daemon.client(token=TOKENS["operator"]) as operator:
        response = operator.get("/v1/units/NOPE/calibration")
        assert response.status_code == 403
        assert response.json()["required_scope"] == "reader"


@pytest.mark.parametrize("scope", ["operator", "admin"])
def test_operator_and_admin_run_sessions(daemon: LiveDaemon, scope: str) -> None:
    with daemon.client(token=TOKENS["admin"]) as admin:
        devices = device_ids(admin)
    with daemon.client(token=TOKENS[scope]) as client:
        response = client.post("/v1/sessions", json=session_body(devices, scope.upper()))
        assert response.status_code == 201, response.text
        session_id = response.json()["id"]
        assert client.get(f"/v1/sessions/{session_id}").status_code == 200
        cancelled = client.post(f"/v1/sessions/{session_id}/cancel")
        assert cancelled.status_code == 200
        assert cancelled.json()["state"] == "cancelled"
