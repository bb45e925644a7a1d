"""A daemon subprocess SIGKILLed mid-session, then restarted on the same state directory."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from icocal.store import Registry
from icocal_client._events import SSEDecoder
from tests.e2e.harness import TERMINAL, device_ids, session_body, wait_for, wait_until

SENSORS = ["accel", "gyro"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@contextlib.contextmanager
def daemon_process(state_dir: Path) -> Iterator[tuple[subprocess.Popen[bytes], str]]:
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("ICOCAL_")}
    env["ICOCAL_STATE_DIR"] = str(state_dir)
    env["ICOCAL_BENCH_ID"] = "restart-bench"
    command = [sys.executable, "-m", "icocal", "serve", "--simulate", "2", "--speed", "20"]
    command += ["--port", str(port), "--log-level", "warning"]
    # Its own process group, so that whatever a SIGKILLed daemon leaves behind can be
    # reaped by group id afterwards.
    process = subprocess.Popen(command, env=env, start_new_session=True)
    url = f"http://127.0.0.1:{port}"

    def up() -> bool:
        assert process.poll() is None, f"daemon exited with {process.returncode}"
        with contextlib.suppress(httpx.HTTPError):
            return httpx.get(f"{url}/v1/health", timeout=1).status_code == 200
        return False

    try:
        wait_until(up, 30, "the daemon to start")
        yield process, url
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            process.wait(20)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)


@pytest.fixture
def state_dir(tmp_path: Path) -> Path:
    return tmp_path / "state"


def test_a_restart_keeps_stored_calibrations_and_marks_the_interrupted_session(
    state_dir: Path,
) -> None:
    with daemon_process(state_dir) as (process, url), httpx.Client(base_url=url) as client:
        devices = device_ids(client)
        done = client.post("/v1/sessions", json=session_body(devices, "KEEP", sensors=SENSORS))
        completed_id = done.json()["id"]
        assert wait_for(client, completed_id, TERMINAL)["state"] == "completed"
        stored = {
            f"KEEP-{i}": client.get(f"/v1/units/KEEP-{i}/calibration").json()
            for i in range(len(devices))
        }
        assert all(sorted(doc["sensors"]) == SENSORS for doc in stored.values())

        running = client.post("/v1/sessions", json=session_body(devices, "LOST"))
        interrupted_id = running.json()["id"]

        def some_faces() -> bool:
            body = client.get(f"/v1/sessions/{interrupted_id}").json()
            return all(len(d["faces_captured"]) >= 2 for d in body["devices"])

        wait_until(some_faces, 60, "collection to be under way")
        process.send_signal(signal.SIGKILL)
        process.wait(10)

    url_db = f"sqlite:///{state_dir / 'registry.sqlite3'}"
    with daemon_process(state_dir) as (_, url), httpx.Client(base_url=url) as client:
        for serial, document in stored.items():
            response = client.get(f"/v1/units/{serial}/calibration")
            assert response.status_code == 200
            assert response.json() == document
        # The new daemon answers for the old sessions from the registry.
        lost = client.get(f"/v1/sessions/{interrupted_id}").json()
        assert lost["state"] == "interrupted" and "restart" in lost["reason"]
        assert all(d["state"] == "failed" and not d["results"] for d in lost["devices"])
        assert all(len(d["faces_captured"]) >= 2 for d in lost["devices"])
        kept = client.get(f"/v1/sessions/{completed_id}").json()
        assert kept["state"] == "completed"
        assert all(
            sorted(r["sensor"] for r in d["results"]) == SENSORS and d["state"] == "done"
            for d in kept["devices"]
        )
        # The session list comes from the registry: it survives the restart too.
        listed = client.get("/v1/sessions").json()
        assert [s["id"] for s in listed] == [interrupted_id, completed_id]
        assert [s["state"] for s in listed] == ["interrupted", "completed"]
        assert listed[1]["serials"] == sorted(stored)
        assert client.get("/v1/sessions/no-such-session").status_code == 404
        assert client.get("/v1/sessions/no-such-session/events").status_code == 404
        # Their event streams replay what was stored, then end.
        replay = _read_events(client, completed_id)
        assert replay[-1][0] == "state" and replay[-1][1]["state"] == "completed"
        faces = [data for kind, data in replay if kind == "face"]
        assert len(faces) == sum(len(d["faces_captured"]) for d in kept["devices"])
        results = {data["serial"]: data["sensors"] for kind, data in replay if kind == "result"}
        assert sorted(results) == sorted(stored)
        assert all(sorted(sensors) == SENSORS for sensors in results.values())
        # A client resuming with an id from the live stream still gets the whole outcome.
        assert _read_events(client, completed_id, last_id=10_000) == replay
        lost_replay = _read_events(client, interrupted_id)
        assert lost_replay[-1][1]["state"] == "interrupted"
        assert sum(kind == "device" for kind, _ in lost_replay) == len(devices)
        assert not any(kind == "result" for kind, _ in lost_replay)
        # The devices are free for a new session.
        fresh = client.post("/v1/sessions", json=session_body(devices, "NEW", sensors=SENSORS))
        assert fresh.status_code == 201
        client.post(f"/v1/sessions/{fresh.json()['id']}/cancel")
        with Registry.open(url_db) as registry:
            interrupted = registry.get_session(interrupted_id)
            assert interrupted.state == "interrupted"
            assert interrupted.state_reason and "restart" in interrupted.state_reason
            assert registry.get_session(completed_id).state == "completed"
            assert registry.by_session(interrupted_id) == []
            # The faces captured before the crash were stored as they came.
            assert len(registry.face_captures(interrupted_id)) >= 2 * len(devices)


def _read_events(
    client: httpx.Client, session_id: str, last_id: int | None = None
) -> list[tuple[str, dict[str, Any]]]:
    """The whole event stream of a session that is over (the server closes it); with
    last_id, resumed as a client that had followed it live would (Last-Event-ID)."""
    decoder = SSEDecoder()
    events = []
    headers = {} if last_id is None else {"Last-Event-ID": str(last_id)}
    url = f"/v1/sessions/{session_id}/events"
    with client.stream("GET", url, headers=headers, timeout=30) as response:
        assert response.status_code == 200
        for line in response.iter_lines():
            event = decoder.feed(line)
            if event is not None:
                assert last_id is None or event.id > last_id
                events.append((event.type, event.data))
    return events
