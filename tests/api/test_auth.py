"""Bearer tokens and scopes over real HTTP, the constant-time lookup, and the loopback rule."""

from __future__ import annotations

import hmac
import io
import re
import tomllib
from collections.abc import Iterator
from contextlib import redirect_stdout
from pathlib import Path

import httpx
import pytest
from fastapi import APIRouter, FastAPI

from icocal.api.app import create_app
from icocal.api.auth import (
    AdminDep,
    BindRefusedError,
    OperatorDep,
    ReaderDep,
    check_bind_allowed,
    is_loopback,
)
from icocal.api.problems import PROBLEM_MEDIA_TYPE
from icocal.api.tokens import TokenVerifier, generate_token, hash_token
from icocal.cli import main as cli_main
from icocal.settings import Settings, TokenEntry, load_settings
from tests.support.live_server import live_server

TOKENS = {name: generate_token() for name in ("line", "ops", "root")}
SCOPES = {"line": ["reader"], "ops": ["operator"], "root": ["admin"]}


def auth_settings() -> Settings:
    entries = [{"name": n, "sha256": hash_token(TOKENS[n]), "scopes": SCOPES[n]} for n in TOKENS]
    return load_settings(auth={"tokens": entries})


def build_app(settings: Settings) -> FastAPI:
    app = create_app(settings, runtime_factory=lambda s: [])
    router = APIRouter(prefix="/v1/test", tags=["test"])

    @router.get("/sessions")
    async def sessions(who: OperatorDep) -> dict[str, str]:
        return {"name": who.name}

    @router.get("/units")
    async def units(who: ReaderDep) -> dict[str, str]:
        return {"name": who.name}

    @router.get("/config")
    async def config(who: AdminDep) -> dict[str, str]:
        return {"name": who.name}

    app.include_router(router)
    return app


@pytest.fixture(scope="module")
def client() -> Iterator[httpx.Client]:
    with live_server(build_app(auth_settings())) as url, httpx.Client(base_url=url) as client:
        yield client


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


@pytest.mark.parametrize("headers", [{}, {"Authorization": "Bearer"}, {"Authorization": "Basic x"}])
def test_missing_token_is_401_with_a_bearer_challenge(
    client: httpx.Client, headers: dict[str, str]
) -> None:
    response = client.get("/v1/test/units", headers=headers)
    assert response.status_code == 401
    assert response.headers["content-type"] == PROBLEM_MEDIA_TYPE
    assert response.headers["www-authenticate"] == 'Bearer realm="icocal"'
    assert response.json()["code"] == "unauthorized"


def test_wrong_token_is_401_invalid_token(client: httpx.Client) -> None:
    response = client.get("/v1/test/units", headers=bearer(TOKENS["line"] + "x"))
    assert response.status_code == 401
    assert 'error="invalid_token"' in response.headers["www-authenticate"]


def test_insufficient_scope_is_403_naming_the_scope(client: httpx.Client) -> None:
    response = client.get("/v1/test/sessions", headers=bearer(TOKENS["line"]))
    assert response.status_code == 403
    assert response.json()["required_scope"] == "operator"
    assert 'scope="operator"' in response.headers["www-authenticate"]
    assert client.get("/v1/test/units", headers=bearer(TOKENS["ops"])).status_code == 403
    assert client.get("/v1/test/config", headers=bearer(TOKENS["ops"])).status_code == 403


def test_each_scope_reaches_its_routes_and_admin_reaches_all(client: httpx.Client) -> None:
    assert client.get("/v1/test/units", headers=bearer(TOKENS["line"])).json() == {"name": "line"}
    assert client.get("/v1/test/sessions", headers=bearer(TOKENS["ops"])).json() == {"name": "ops"}
    for path in ("/v1/test/units", "/v1/test/sessions", "/v1/test/config"):
        assert client.get(path, headers=bearer(TOKENS["root"])).json() == {"name": "root"}


def test_whoami_says_what_each_token_may_do(client: httpx.Client) -> None:
    expected = {
        "line": (["reader"], True, False),
        "ops": (["operator"], False, True),
        "root": (["admin"], True, True),
    }
    for name, (scopes, may_read, may_operate) in expected.items():
        body = client.get("/v1/auth/whoami", headers=bearer(TOKENS[name])).json()
        assert body == {
            "name": name,
            "scopes": scopes,
            "may_read": may_read,
            "may_operate": may_operate,
        }
    assert client.get("/v1/auth/whoami").status_code == 401
    assert client.get("/v1/auth/whoami", headers=bearer("nope")).status_code == 401


def test_openapi_declares_the_bearer_scheme(client: httpx.Client) -> None:
    document = client.get("/v1/openapi.json").json()
    assert document["components"]["securitySchemes"]["HTTPBearer"]["scheme"] == "bearer"
    assert document["paths"]["/v1/test/units"]["get"]["security"] == [{"HTTPBearer": []}]


def test_with_no_tokens_auth_is_off() -> None:
    with live_server(build_app(load_settings())) as url:
        assert httpx.get(f"{url}/v1/test/config").json() == {"name": "anonymous"}


def test_lookup_compares_against_every_token_even_after_a_match(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    entries = [
        TokenEntry(name=f"t{i}", sha256=hash_token(f"token-{i}"), scopes=["reader"])
        for i in range(5)
    ]
    verifier = TokenVerifier(entries)
    compared: list[bytes] = []
    real_compare = hmac.compare_digest

    def counting_compare(a: bytes, b: bytes) -> bool:
        compared.append(b)
        return real_compare(a, b)

    monkeypatch.setattr(hmac, "compare_digest", counting_compare)
    found = verifier.verify("token-0")  # matches the first entry
    assert found is not None and found.name == "t0"
    assert len(compared) == 5
    assert verifier.verify("token-4") is not None and len(compared) == 10
    assert verifier.verify("nope") is None and len(compared) == 15


@pytest.mark.parametrize("host", ["127.0.0.1", "127.0.0.53", "::1", "[::1]", "localhost"])
def test_loopback_hosts_are_allowed_without_tokens(host: str) -> None:
    assert is_loopback(host)
    check_bind_allowed(host, load_settings())


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "192.168.1.20", "bench.local", ""])
def test_other_hosts_need_a_token(host: str) -> None:
    with pytest.raises(BindRefusedError, match="no API token configured"):
        check_bind_allowed(host, load_settings())
    check_bind_allowed(host, auth_settings())


def test_token_new_prints_a_token_whose_snippet_configures_it(tmp_path: Path) -> None:
    out = io.StringIO()
    with redirect_stdout(out):
        code = cli_main(
            ["token", "new", "--name", "line-4", "--scope", "reader", "--scope", "operator"]
        )
    assert code == 0
    text = out.getvalue()
    token = re.search(r"^\s+(icocal_\S+)$", text, re.MULTILINE)
    assert token is not None
    snippet = text[text.index("[[auth.tokens]]") :]
    assert token.group(1) not in snippet  # only the hash is meant to be stored
    config = tmp_path / "icocal.toml"
    config.write_text(snippet)
    assert tomllib.loads(snippet)["auth"]["tokens"][0]["name"] == "line-4"
    settings = load_settings(config)
    principal = TokenVerifier(settings.auth.tokens).verify(token.group(1))
    assert principal is not None
    assert principal.name == "line-4" and principal.scopes == {"reader", "operator"}
    with live_server(build_app(settings)) as url:
        response = httpx.get(f"{url}/v1/test/sessions", headers=bearer(token.group(1)))
        assert response.json() == {"name": "line-4"}


def test_token_new_rejects_a_bad_name(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["token", "new", "--name", "bad name", "--scope", "reader"]) == 2
    assert "--name 'bad name'" in capsys.readouterr().err
