"""Shared helpers for the end-to-end tests: a daemon app on a simulated bench, SSE, polling.

Every module builds its own app on its own temporary state directory (so its own
SQLite registry) and shares it between its tests; sessions inside one module run
one after another because the simulated bench has one fixture and one operator.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
from fastapi import FastAPI

from icocal.api.app import create_app
from icocal.daemon.fitjob import run_fit_job
from icocal.daemon.runtime import daemon_runtime
from icocal.daemon.sessions.lifecycle import Fit, SessionManager
from icocal.settings import load_settings
from tests.support.env import ISOLATED_VARIABLES
from tests.support.live_server import live_server

TERMINAL = ("completed", "failed", "cancelled", "interrupted")
# Fast enough to keep the suite short; the paced clock slows down by itself when the
# 2-core machine cannot keep up, so no FIFO ever overflows because of it.
SPEED = 20.0
HOLD_S = 1.5


@dataclass
class LiveDaemon:
    url: str
    app: FastAPI
    state_dir: Path

    def client(self, token: str | None = None) -> httpx.Client:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        return httpx.Client(base_url=self.url, timeout=30.0, headers=headers)

    @property
    def sessions(self) -> SessionManager:
        manager = self.app.state.icocal.resources["sessions"]
        assert isinstance(manager, SessionManager)
        return manager


@contextlib.contextmanager
def clean_environment() -> Iterator[None]:
    """Module-scoped twin of tests.support.env: no ICOCAL_* or systemd variable leaks in."""
    saved = {
        k: v for k, v in os.environ.items() if k.startswith("ICOCAL_") or k in ISOLATED_VARIABLES
    }
    for key in saved:
        del os.environ[key]
    try:
        yield
    finally:
        os.environ.update(saved)


@contextlib.contextmanager
def live_daemon(
    devices: int,
    *,
    speed: float = SPEED,
    fit: Fit = run_fit_job,
    simulation: dict[str, Any] | None = None,
    **overrides: Any,
) -> Iterator[LiveDaemon]:
    """A full daemon runtime (registry, workers, simulated bench, acquisition, sessions);
    `fit` fits each device (a test passes one that fails or waits); `simulation` adds
    simulation settings to the device count and speed."""
    with clean_environment(), tempfile.TemporaryDirectory(prefix="icocal-e2e-") as tmp:
        settings = load_settings(
            state_dir=tmp,
            bench_id="e2e-bench",
            simulation={"devices": devices, "speed": speed, **(simulation or {})},
            **overrides,
        )
        app = create_app(settings, runtime_factory=functools.partial(daemon_runtime, fit=fit))
        with live_server(app) as url:
            yield LiveDaemon(url, app, Path(tmp))


def session_body(devices: list[str], prefix: str, **extra: Any) -> dict[str, Any]:
    body: dict[str, Any] = {
        "devices": [{"device_id": d, "serial": f"{prefix}-{i}"} for i, d in enumerate(devices)],
        "hold_s": HOLD_S,
    }
    body.update(extra)
    return body


def device_ids(client: httpx.Client) -> list[str]:
    response = client.get("/v1/devices")
    assert response.status_code == 200, response.text
    return [d["id"] for d in response.json()]


def wait_for(
    client: httpx.Client, session_id: str, states: tuple[str, ...], timeout_s: float = 120.0
) -> dict[str, Any]:
    """Poll GET /v1/sessions/{id} until its state is one of `states`."""
    deadline = time.monotonic() + timeout_s
    while True:
        body: dict[str, Any] = client.get(f"/v1/sessions/{session_id}").json()
        if body["state"] in states:
            return body
        assert body["state"] not in TERMINAL, f"session ended {body['state']}: {body['reason']}"
        assert time.monotonic() < deadline, f"session still {body['state']} after {timeout_s} s"
        time.sleep(0.2)


def wait_until(predicate: Any, timeout_s: float, what: str) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        assert time.monotonic() < deadline, f"timed out after {timeout_s} s waiting for {what}"
        time.sleep(0.05)


@dataclass(frozen=True)
class Sse:
    id: int
    type: str
    data: dict[str, Any]
    received: float  # time.monotonic() when the client read it


def read_events(
    client: httpx.Client,
    session_id: str,
    *,
    last_event_id: int | None = None,
    timeout_s: float = 180.0,
    sink: list[Sse] | None = None,
) -> list[Sse]:
    """Read the session's event stream until the server ends it.

    Events are appended to `sink` (a fresh list by default) as they arrive, so another
    thread can watch them live.
    """
    headers = {"Last-Event-ID": str(last_event_id)} if last_event_id is not None else {}
    events: list[Sse] = [] if sink is None else sink
    fields: dict[str, str] = {}
    timeout = httpx.Timeout(timeout_s, connect=10.0)
    url = f"/v1/sessions/{session_id}/events"
    with client.stream("GET", url, headers=headers, timeout=timeout) as response:
        assert response.status_code == 200, response.read()
        assert response.headers["content-type"].startswith("text/event-stream")
        for line in response.iter_lines():
            if line == "":
                if "id" in fields:
                    events.append(
                        Sse(
                            int(fields["id"]),
                            fields["event"],
                            json.loads(fields["data"]),
                            time.monotonic(),
                        )
                    )
                fields = {}
                continue
            if line.startswith(":"):
                continue
            key, _, value = line.partition(":")
            fields[key] = value.removeprefix(" ")
    return events
