"""The whole daemon on a simulated bench, publishing to a real Mosquitto each test starts.

A plant system subscribed to the bench's topics must see every session event the
SSE stream shows (but the pose and coverage updates, which are best effort), each
unit's calibration exactly as the REST fetch gives it, and the bench's availability,
also across a broker restart in the middle of a session.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from icocal.daemon.sessions.model import EventLog
from icocal_client import Client
from tests.e2e.harness import (
    TERMINAL,
    LiveDaemon,
    Sse,
    device_ids,
    live_daemon,
    read_events,
    session_body,
)
from tests.mqtt.broker import Mosquitto, Received, free_port, mosquitto, subscriber
from tests.mqtt.logs import RecordWaiter

BENCH = "e2e-bench"
BASE = f"icocal/{BENCH}"
DEVICES = 2


@contextlib.contextmanager
def daemon_on(broker: Mosquitto, **mqtt: Any) -> Iterator[LiveDaemon]:
    settings = {"url": broker.url, "reconnect_max_s": 1, **mqtt}
    with live_daemon(DEVICES, mqtt=settings) as daemon:
        yield daemon


def start_session(daemon: LiveDaemon, prefix: str) -> tuple[str, list[str]]:
    with daemon.client() as client:
        devices = device_ids(client)
        response = client.post("/v1/sessions", json=session_body(devices, prefix))
        assert response.status_code == 201, response.text
        return str(response.json()["id"]), [f"{prefix}-{i}" for i in range(len(devices))]


def durable(events: list[Sse]) -> list[tuple[int, str, dict[str, Any]]]:
    return [(e.id, e.type, e.data) for e in events if e.type not in EventLog.TRANSIENT]


def published_events(messages: list[Received]) -> list[tuple[int, str, dict[str, Any]]]:
    """Session events as the plant saw them, first delivery of each (QoS 1 may repeat)."""
    seen: dict[int, tuple[int, str, dict[str, Any]]] = {}
    for m in messages:
        if m.topic.endswith("/events"):
            body = json.loads(m.payload)
            if body["event"] not in EventLog.TRANSIENT:
                seen.setdefault(body["id"], (body["id"], body["event"], body["data"]))
    return list(seen.values())


def event_type(message: Received) -> str | None:
    if not message.topic.endswith("/events"):
        return None
    return str(json.loads(message.payload)["event"])


def is_end(message: Received) -> bool:
    if event_type(message) != "state":
        return False
    return bool(json.loads(message.payload)["data"]["state"] in TERMINAL)


def documents(messages: list[Received]) -> dict[str, bytes]:
    """serial -> the last calibration document published for it."""
    return {m.topic.split("/")[-2]: m.payload for m in messages if m.topic.endswith("/calibration")}


def fetched(daemon: LiveDaemon, serials: list[str]) -> dict[str, bytes]:
    with daemon.client() as client:
        return {s: client.get(f"/v1/units/{s}/calibration").content for s in serials}


def test_a_session_publishes_its_events_and_each_units_calibration(tmp_path: Path) -> None:
    with (
        mosquitto(tmp_path) as broker,
        subscriber(broker.port, [f"{BASE}/#"]) as plant,
    ):
        with daemon_on(broker) as daemon:
            status = plant.until(lambda m: m.topic == f"{BASE}/status")[-1]
            assert status.payload == b"online" and status.qos == 1
            session_id, serials = start_session(daemon, "MQ")
            with daemon.client() as client:
                sse = read_events(client, session_id)
            got = plant.until(is_end)
            rest = fetched(daemon, serials)
            with daemon.client() as client:
                health = client.get("/v1/health").json()
            with subscriber(broker.port, [f"{BASE}/units/+/calibration"]) as late:
                retained = [late.get() for _ in serials]
        # The daemon has stopped: its status says so, retained for whoever asks next.
        offline = plant.until(lambda m: m.topic == f"{BASE}/status")[-1]

    assert sse[-1].data["state"] == "completed"
    assert all(
        m.topic == f"{BASE}/sessions/{session_id}/events" for m in got if "/sessions/" in m.topic
    )
    assert published_events(got) == durable(sse)  # every id, type and body, in order
    assert documents(got) == rest  # byte for byte what GET /v1/units/{serial}/calibration says
    assert all(m.retain for m in retained)
    assert documents(retained) == rest
    assert health["mqtt"]["state"] == "connected" and health["mqtt"]["error"] is None
    assert health["mqtt"]["broker"] == broker.url
    assert offline.payload == b"offline"


def test_a_broker_restart_mid_session_loses_nothing(tmp_path: Path) -> None:
    broker = Mosquitto(tmp_path, persistence=True)
    broker.start()
    topics = [f"{BASE}/sessions/+/events", f"{BASE}/units/+/calibration"]
    try:
        # The plant keeps a persistent session, so the broker queues for it while it is away.
        with (
            subscriber(broker.port, topics, client_id="plant", persistent=True) as plant,
            daemon_on(broker) as daemon,
        ):
            session_id, serials = start_session(daemon, "RS")
            before = plant.until(lambda m: event_type(m) == "face")
            broker.stop()
            with daemon.client() as client:
                sse = read_events(client, session_id)  # the session ends while it is down
                down = client.get("/v1/health").json()["mqtt"]
            broker.start()
            after = plant.until(is_end)
            rest = fetched(daemon, serials)
    finally:
        broker.stop()

    assert sse[-1].data["state"] == "completed"
    assert down["state"] == "connecting" and down["outbox"] > 0
    assert published_events(before + after) == durable(sse)
    assert documents(after) == rest


def test_wrong_credentials_are_reported_and_the_daemon_serves_on(tmp_path: Path) -> None:
    waiter = RecordWaiter(logging.ERROR, lambda m: "refused the connection" in m)
    logging.getLogger("icocal").addHandler(waiter)
    try:
        with (
            mosquitto(tmp_path, users={"icocal": "right"}) as broker,
            daemon_on(broker, username="icocal", password="wrong") as daemon,
        ):
            assert waiter.seen.wait(60), "no error logged for the refused connection"
            with Client(daemon.url) as ctl:
                health = ctl.health()  # what icocal-ctl reads
            with daemon.client() as client:
                assert client.get("/v1/devices").status_code == 200
    finally:
        logging.getLogger("icocal").removeHandler(waiter)
    assert health.status == "ok" and health.mqtt is not None
    assert health.mqtt.state == "refused"
    assert health.mqtt.error is not None and "Not authorized" in health.mqtt.error
    assert any(broker.url.removeprefix("mqtt://") in m for m in waiter.messages)


def test_a_killed_daemon_is_marked_offline_by_its_will(tmp_path: Path) -> None:
    with (
        mosquitto(tmp_path) as broker,
        subscriber(broker.port, [f"{BASE}/status"]) as plant,
    ):
        env = {k: v for k, v in os.environ.items() if not k.startswith("ICOCAL_")}
        env |= {
            "ICOCAL_STATE_DIR": str(tmp_path / "state"),
            "ICOCAL_BENCH_ID": BENCH,
            "ICOCAL_MQTT__URL": broker.url,
        }
        command = [sys.executable, "-m", "icocal", "serve", "--simulate", "1"]
        command += ["--port", str(free_port()), "--log-level", "warning"]
        process = subprocess.Popen(command, env=env, start_new_session=True)
        try:
            plant.until(lambda m: m.payload == b"online", timeout_s=60)
            os.killpg(process.pid, signal.SIGKILL)  # no goodbye: only the will can tell
            process.wait(30)
            offline = plant.get()
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(process.pid, signal.SIGKILL)
            process.wait(30)
    assert offline.topic == f"{BASE}/status" and offline.payload == b"offline"
