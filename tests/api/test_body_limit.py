"""Request bodies over server.max_body_bytes get 413 before anything reads them."""

from __future__ import annotations

import socket
from collections.abc import Iterator

import httpx
import pytest

from icocal.api.app import create_app
from icocal.settings import load_settings
from tests.support.live_server import live_server

LIMIT = 4096


@pytest.fixture(scope="module")
def url() -> Iterator[str]:
    settings = load_settings(bench_id="t", server={"max_body_bytes": LIMIT})
    with live_server(create_app(settings, runtime_factory=lambda s: [])) as base:
        yield base


def test_a_declared_length_over_the_limit_is_answered_unread(url: str) -> None:
    host, port = url.removeprefix("http://").split(":")
    with socket.create_connection((host, int(port)), timeout=10) as sock:
        # Ten megabytes announced, not one byte of them sent: an answer now proves
        # that nothing waited for (or parsed) the body.
        sock.sendall(
            b"POST /v1/sessions HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            b"Content-Length: 10000000\r\n\r\n"
        )
        answer = b""
        while b"\r\n\r\n" not in answer or not answer.rstrip().endswith(b"}"):
            chunk = sock.recv(4096)
            if not chunk:
                break
            answer += chunk
    head, _, body = answer.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 413 "), head
    assert b"application/problem+json" in head
    assert b'"code":"body-too-large"' in body and b'"max_body_bytes":4096' in body


def test_chunked_bodies_are_cut_at_the_limit_and_smaller_ones_pass(url: str) -> None:
    big = b'{"devices": [' + b" " * LIMIT + b"]}"
    with httpx.Client(base_url=url) as client:
        chunked = client.post("/v1/sessions", content=iter([big[:1000], big[1000:]]))
        assert chunked.status_code == 413, chunked.text
        assert chunked.json()["code"] == "body-too-large"
        # Under the limit the body reaches the route, chunked or not: this app runs no
        # sessions, so the route's 503 is the answer.
        small = b'{"devices": [{"device_id": "d", "serial": "S"}]}'
        for content in (small, iter([small[:5], small[5:]])):
            answer = client.post("/v1/sessions", content=content)
            assert answer.status_code == 503, answer.text
            assert answer.json()["code"] == "service-unavailable"


def test_the_document_declares_413_on_every_operation_with_a_body(url: str) -> None:
    document = httpx.get(f"{url}/v1/openapi.json").json()
    operations = [op for item in document["paths"].values() for op in item.values()]
    with_body = [op for op in operations if "requestBody" in op]
    assert with_body and all("413" in op["responses"] for op in with_body)
    assert all("413" not in op["responses"] for op in operations if op not in with_body)
