"""Triggered mode: a client follows the simulated fixture and declares each face once it rests."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import httpx
import pytest

from tests.e2e.harness import (
    TERMINAL,
    LiveDaemon,
    Sse,
    device_ids,
    live_daemon,
    read_events,
    session_body,
    wait_for,
    wait_until,
)

# The virtual operator leaves a face only once every device has captured it (or after
# waiting several more holds, over 4 s of wall time here), so no declaration has to land
# within a tight window. Slower than the other modules all the
# same: the daemon's samples lag the simulated fixture by up to one poll (0.1 s of wall
# time, 0.8 s simulated at 8x), and that lag must stay under a turn (1.5 s) so that a
# face declared on seeing the fixture rest never reaches the segmenters before the
# turn that brought it there.
SPEED = 8.0
WRONG_FACE = 20  # face 1 points down when face 20 points up: as wrong as it gets
# The boards sit at random orientations and nothing says how: the first two declared
# faces (1 and 2, neighbours) give each device's mounting, so the wrong declaration is
# made on the third face, when the daemon can tell which face gravity says is down.
WRONG_ON = 2  # faces declared before the wrong one


@pytest.fixture(scope="module")
def daemon() -> Iterator[LiveDaemon]:
    with live_daemon(2, speed=SPEED) as d:
        yield d


def _start_followed(
    daemon: LiveDaemon, client: httpx.Client, devices: list[str], serial_prefix: str
) -> tuple[str, list[Sse], threading.Thread]:
    """A triggered session, collecting, with a thread reading its events into a list."""
    body = session_body(devices, serial_prefix, mode="triggered", sensors=["accel", "gyro"])
    response = client.post("/v1/sessions", json=body)
    assert response.status_code == 201, response.text
    session_id: str = response.json()["id"]
    events: list[Sse] = []

    def follow() -> None:
        with daemon.client() as sse:
            read_events(sse, session_id, sink=events)

    reader = threading.Thread(target=follow, daemon=True)
    reader.start()
    wait_for(client, session_id, ("collecting",))
    return session_id, events, reader


def test_declared_faces_are_captured_and_a_wrong_face_is_refused(daemon: LiveDaemon) -> None:
    with daemon.client() as client:
        devices = device_ids(client)
        session_id, events, reader = _start_followed(daemon, client, devices, "TRIG")

        def captured(face: int) -> bool:
            session = client.get(f"/v1/sessions/{session_id}").json()
            return all(face in d["faces_captured"] for d in session["devices"])

        declared: list[int] = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            state = client.get(f"/v1/sessions/{session_id}").json()["state"]
            if state != "collecting":
                break
            face = client.get("/v1/simulation/fixture").json()["face"]
            if face is None or face in declared:
                time.sleep(0.02)
                continue
            if len(declared) == WRONG_ON:
                wait_until(lambda: captured(declared[-1]), 10, f"face {declared[-1]} captured")
                _declare_wrong(client, session_id, face, events)
            answer = client.post(f"/v1/sessions/{session_id}/captures", json={"face": face})
            assert answer.status_code == 200, answer.text
            assert {d: a["status"] for d, a in answer.json()["devices"].items()} == dict.fromkeys(
                devices, "pending"
            )
            declared.append(face)
            if len(declared) == 1:
                _declare_again(client, session_id, face, captured)
        state = wait_for(client, session_id, TERMINAL)
        reader.join(30)
    assert state["state"] == "completed", state["reason"]
    assert declared == list(range(1, 21))  # the operator's sequential script
    for device in state["devices"]:
        assert device["faces_captured"] == list(range(1, 21)), device["reason"]
        assert all(r["accepted"] for r in device["results"]), device["results"]
    captured_events = [(e.data["device_id"], e.data["face"]) for e in events if e.type == "face"]
    assert sorted(captured_events) == sorted((d, f) for d in devices for f in range(1, 21))
    assert events[-1].data["state"] in TERMINAL


def _declare_wrong(client: httpx.Client, session_id: str, face: int, events: list[Sse]) -> None:
    """While the fixture rests on `face` (the operator stays until it is captured), claim
    another face."""
    url = f"/v1/sessions/{session_id}/captures"
    wrong = client.post(url, json={"face": WRONG_FACE}).json()
    assert {a["status"] for a in wrong["devices"].values()} == {"pending"}
    refused = wait_until(
        lambda: [e for e in events if e.type == "refused" and e.data["face"] == WRONG_FACE],
        10,
        "the wrong face refused",
    )
    for event in refused:
        assert event.data["code"] == "wrong_face"
        assert event.data["measured_face"] == face
        assert f"gravity says face {face} is down" in event.data["reason"]


def _declare_again(client: httpx.Client, session_id: str, face: int, captured: object) -> None:
    """Declaring a face that is already captured is refused in the response itself."""
    wait_until(lambda: captured(face), 10, f"face {face} captured")  # type: ignore[operator]
    url = f"/v1/sessions/{session_id}/captures"
    again = client.post(url, json={"face": face}).json()
    for answer in again["devices"].values():
        assert (answer["status"], answer["code"]) == ("refused", "already_captured")


def test_a_client_that_declares_for_one_device_and_stops_ends_incomplete(
    daemon: LiveDaemon,
) -> None:
    # The operator waits for every device to capture the face it placed, but not for
    # ever: it gives up, and the session ends incomplete instead of waiting for its
    # timeout (an hour).
    with daemon.client() as client:
        devices = device_ids(client)
        declared_for, other = devices
        session_id, events, reader = _start_followed(daemon, client, devices, "HALF")
        wait_until(
            lambda: client.get("/v1/simulation/fixture").json()["face"] == 1, 30, "face 1 placed"
        )
        answer = client.post(
            f"/v1/sessions/{session_id}/captures", json={"face": 1, "devices": [declared_for]}
        )
        assert answer.status_code == 200, answer.text
        assert list(answer.json()["devices"]) == [declared_for]
        # The stream ends after the session's terminal state event: that is the signal.
        # The operator's hold, its patience and the grace take about 5 s here; the
        # session's timeout is an hour.
        reader.join(60)
        assert not reader.is_alive(), "the session did not end within a minute"
        session = client.get(f"/v1/sessions/{session_id}").json()
    assert events[-1].type == "state" and events[-1].data["state"] == "failed"
    assert session["state"] == "failed", session["reason"]
    by_id = {d["device_id"]: d for d in session["devices"]}
    assert by_id[declared_for]["faces_captured"] == [1], [e for e in events if e.type != "pose"]
    assert by_id[other]["faces_captured"] == []
    for device in session["devices"]:
        assert device["state"] == "failed"
        assert device["reason"].startswith("incomplete: "), device["reason"]
