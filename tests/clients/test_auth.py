"""401 and 403 problems with tokens configured, through the client and icocal-ctl."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator
from pathlib import Path

import pytest

from icocal_client import AuthError, Client
from tests.clients.helpers import Daemon, ctl, start_daemon, stop_daemon

READER = "icocal_reader-token-for-tests"
OPERATOR = "icocal_operator-token-for-tests"


@pytest.fixture(scope="module")
def secured(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Daemon]:
    tokens = [
        {"name": name, "sha256": hashlib.sha256(tok.encode()).hexdigest(), "scopes": [scope]}
        for name, tok, scope in (("line", READER, "reader"), ("anna", OPERATOR, "operator"))
    ]
    state: Path = tmp_path_factory.mktemp("secured")
    daemon = start_daemon(state, devices=1, ICOCAL_AUTH__TOKENS=json.dumps(tokens))
    yield daemon
    stop_daemon(daemon)


def test_missing_wrong_and_insufficient_tokens(secured: Daemon) -> None:
    with Client(secured.url) as anonymous:
        assert anonymous.info().auth_enabled  # info needs no token
        with pytest.raises(AuthError) as exc:
            anonymous.devices()
        assert (exc.value.status, exc.value.code) == (401, "unauthorized")
    with Client(secured.url, token="icocal_wrong") as wrong, pytest.raises(AuthError) as exc:
        wrong.devices()
    assert exc.value.status == 401
    with Client(secured.url, token=READER) as reader:
        assert len(reader.devices()) == 1
        assert reader.sessions() == []  # readers see sessions and their results
        with pytest.raises(AuthError) as exc:
            reader.create_session({reader.devices()[0].id: "SN-AUTH"})
        assert (exc.value.status, exc.value.code) == (403, "forbidden")
        assert exc.value.extensions["required_scope"] == "operator"
    with Client(secured.url, token=OPERATOR) as operator:
        assert operator.sessions() == []
        # Retiring a calibration is an administrator's: not even the operator may.
        with pytest.raises(AuthError) as exc:
            operator.retire_calibration("SN-AUTH", 1, "wrong fixture")
        assert exc.value.status == 403 and exc.value.extensions["required_scope"] == "admin"


def test_token_from_the_environment(secured: Daemon, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ICOCAL_TOKEN", READER)
    with Client(secured.url) as c:
        assert len(c.devices()) == 1


def test_ctl_exit_code_six_on_auth_failures(secured: Daemon) -> None:
    denied = ctl(secured.url, "devices")
    assert denied.returncode == 6, denied.stderr
    assert "401" in denied.stderr
    forbidden = ctl(secured.url, "cancel", "some-session", env={"ICOCAL_TOKEN": READER})
    assert forbidden.returncode == 6 and "403" in forbidden.stderr
    readable = ctl(secured.url, "sessions", "--json", env={"ICOCAL_TOKEN": READER})
    assert readable.returncode == 0 and json.loads(readable.stdout) == []
    ok = ctl(secured.url, "devices", "--json", "--token", READER)
    assert ok.returncode == 0, ok.stderr
    assert len(json.loads(ok.stdout)) == 1
