"""Cancelling sessions and every kind of bad input, through real HTTP on a 2-device bench."""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import threading
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from icocal.daemon.sessions.events import PoseEvent
from icocal.daemon.sessions.lifecycle import CANCEL_WAIT_S, FINISHED_SESSIONS_WHOLE
from icocal.daemon.workers import ProcessActor
from icocal.store import Registry
from tests.e2e.harness import (
    LiveDaemon,
    Sse,
    device_ids,
    live_daemon,
    read_events,
    session_body,
    wait_for,
    wait_until,
)
from tests.support.processes import process_gone, process_stopped

PROBLEM = "application/problem+json"


@pytest.fixture(scope="module")
def daemon() -> Iterator[LiveDaemon]:
    with live_daemon(2) as d:
        yield d


@pytest.fixture
def client(daemon: LiveDaemon) -> Iterator[httpx.Client]:
    with daemon.client() as c:
        yield c


def _problem(response: httpx.Response, status: int, code: str) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    body: dict[str, Any] = response.json()
    assert body["status"] == status
    assert body["code"] == code, body
    assert body["type"].endswith("/" + code)
    return body


def _start(client: httpx.Client, devices: list[str], prefix: str, **extra: Any) -> str:
    response = client.post("/v1/sessions", json=session_body(devices, prefix, **extra))
    assert response.status_code == 201, response.text
    session_id: str = response.json()["id"]
    return session_id


def _cancel(client: httpx.Client, session_id: str) -> dict[str, Any]:
    response = client.post(f"/v1/sessions/{session_id}/cancel")
    assert response.status_code == 200, response.text
    body: dict[str, Any] = response.json()
    return body


def test_cancel_frees_the_devices_and_stores_nothing(
    daemon: LiveDaemon, client: httpx.Client
) -> None:
    devices = device_ids(client)
    session_id = _start(client, devices, "CANCEL")
    wait_for(client, session_id, ("collecting",))
    busy = {d["id"]: d["session_id"] for d in client.get("/v1/devices").json()}
    assert busy == dict.fromkeys(devices, session_id)

    cancelled = _cancel(client, session_id)
    assert cancelled["state"] == "cancelled"
    assert cancelled["reason"]
    assert client.get(f"/v1/sessions/{session_id}").json()["state"] == "cancelled"
    assert all(d["session_id"] is None for d in client.get("/v1/devices").json())
    # The stream of a cancelled session ends with that state.
    events = client.get(f"/v1/sessions/{session_id}/events").text
    assert events.rstrip().endswith('"state":"cancelled","reason":"cancelled by a client"}')

    # Nothing was stored as accepted (nor at all) for the cancelled units ...
    for i in range(len(devices)):
        _problem(client.get(f"/v1/units/CANCEL-{i}/calibration"), 404, "no-calibration")
        assert client.get(f"/v1/units/CANCEL-{i}/calibrations").json() == []
    with Registry.open(daemon.app.state.icocal.settings.store.url) as registry:
        assert registry.by_session(session_id) == []
        assert registry.get_session(session_id).state == "cancelled"

    # ... and the devices are free again: a new session on them starts collecting.
    again = _start(client, devices, "AGAIN")
    wait_for(client, again, ("collecting",))
    assert _cancel(client, again)["state"] == "cancelled"


def _fewest_poses(daemon: LiveDaemon, session_id: str, devices: list[str]) -> int:
    logged = daemon.sessions.get(session_id).events.since(0)
    poses = [e.data.device_id for e in logged if isinstance(e.data, PoseEvent)]
    return min(poses.count(d) for d in devices)


def _without_superseded(events: list[Sse]) -> list[tuple[int, str, Any]]:
    """The events less every pose or coverage update a later one of the device replaces."""
    last = {(e.type, e.data["device_id"]): e.id for e in events if e.type in ("pose", "coverage")}
    return [
        (e.id, e.type, e.data)
        for e in events
        if e.type not in ("pose", "coverage") or last[(e.type, e.data["device_id"])] == e.id
    ]


def test_an_older_finished_session_answers_its_state_and_outcome_as_when_it_ended(
    daemon: LiveDaemon, client: httpx.Client
) -> None:
    # A finished session past the newest FINISHED_SESSIONS_WHOLE keeps only each
    # device's last pose and coverage update in memory: its GET must answer as when it
    # had just ended, and its events must still hold every other event, the last update
    # per device (what the dashboard shows) and the final state, with the same ids.
    devices = device_ids(client)
    sessions = []
    for n in range(FINISHED_SESSIONS_WHOLE + 1):
        session_id = _start(client, devices, f"OLDER{n}")
        wait_for(client, session_id, ("collecting",))
        wait_until(
            lambda sid=session_id: _fewest_poses(daemon, sid, devices) >= 3, 60.0, "pose events"
        )
        _cancel(client, session_id)
        sessions.append(session_id)
        if n == 0:
            at_end = client.get(f"/v1/sessions/{session_id}").json()
            whole = read_events(client, session_id)
    oldest = sessions[0]
    assert client.get(f"/v1/sessions/{oldest}").json() == at_end
    kept = [(e.id, e.type, e.data) for e in read_events(client, oldest)]
    assert kept == _without_superseded(whole)
    assert len(kept) < len(whole)  # the earlier updates of each device are gone
    assert kept[-1][1:] == ("state", {"state": "cancelled", "reason": "cancelled by a client"})
    middle = whole[len(whole) // 2].id
    resumed = read_events(client, oldest, last_event_id=middle)
    assert [(e.id, e.type, e.data) for e in resumed] == [k for k in kept if k[0] > middle]
    # The newest keep their whole log.
    newest = read_events(client, sessions[-1])
    assert sum(e.type == "pose" for e in newest) >= 3 * len(devices)


def test_a_cancel_answers_promptly_when_the_segmenter_process_hangs(
    daemon: LiveDaemon, client: httpx.Client
) -> None:
    devices = device_ids(client)
    session_id = _start(client, devices, "HUNG")
    wait_for(client, session_id, ("collecting",))
    pid = daemon.sessions._actors[session_id].pid  # the session's segmenter process
    assert pid is not None
    # A stopped process neither answers the segmenter's calls nor exits when asked to;
    # only SIGKILL moves it.
    os.kill(pid, signal.SIGSTOP)
    try:
        # The stop is delivered asynchronously; the next poll's call then meets a
        # process that cannot answer, which is what the cancel has to get past.
        wait_until(lambda: process_stopped(pid), 5.0, "the segmenter to stop")
        started = time.monotonic()
        cancelled = _cancel(client, session_id)
        took_s = time.monotonic() - started
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGCONT)
    assert cancelled["state"] == "cancelled"
    assert took_s < CANCEL_WAIT_S, f"the cancel took {took_s:.1f} s"
    wait_until(lambda: process_gone(pid), 5.0, "the hung segmenter to be reaped")
    assert all(d["session_id"] is None for d in client.get("/v1/devices").json())


def test_a_cancel_whose_clean_up_is_stuck_still_answers_and_frees_the_devices(
    daemon: LiveDaemon, client: httpx.Client, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The session's clean-up (closing its segmenter) ignores cancels until the test
    # releases it, as a wedged one would: the cancel answers on its own anyway.
    stuck_actor: dict[str, str] = {}
    release = threading.Event()
    close_actor = ProcessActor.aclose

    async def stuck_aclose(self: ProcessActor[Any], grace_s: float = 5.0) -> None:
        if self.name == stuck_actor.get("name"):
            while not release.is_set():
                with contextlib.suppress(asyncio.CancelledError):
                    await asyncio.sleep(0.01)
        await close_actor(self, grace_s)

    monkeypatch.setattr(ProcessActor, "aclose", stuck_aclose)
    try:
        _cancel_with_a_stuck_clean_up(daemon, client, stuck_actor, release)
    finally:
        release.set()  # whatever failed, the daemon must still be able to stop
        for left in daemon.sessions.recent():  # and the next tests get the devices free
            if not left.state.terminal:
                client.post(f"/v1/sessions/{left.session_id}/cancel")


def _cancel_with_a_stuck_clean_up(
    daemon: LiveDaemon,
    client: httpx.Client,
    stuck_actor: dict[str, str],
    release: threading.Event,
) -> None:
    devices = device_ids(client)
    session_id = _start(client, devices, "STUCK")
    wait_for(client, session_id, ("collecting",))
    actor = daemon.sessions._actors[session_id]
    stuck_actor["name"] = actor.name
    pid = actor.pid

    started = time.monotonic()
    cancelled = _cancel(client, session_id)
    took_s = time.monotonic() - started
    assert cancelled["state"] == "cancelled"
    assert CANCEL_WAIT_S - 0.5 < took_s < CANCEL_WAIT_S + 1.5, f"the cancel took {took_s:.1f} s"
    assert all(d["session_id"] is None for d in client.get("/v1/devices").json())
    # The devices take a new session while the old task is still closing.
    again = _start(client, devices, "UNSTUCK")
    wait_for(client, again, ("collecting",))
    task = daemon.sessions.sessions[session_id].task
    assert task is not None and not task.done()

    release.set()
    wait_until(task.done, 10.0, "the stuck session task to end")
    assert pid is not None
    wait_until(lambda: process_gone(pid), 5.0, "the old segmenter to be reaped")
    # The old task ended without moving its session on or writing after its end.
    assert client.get(f"/v1/sessions/{session_id}").json()["state"] == "cancelled"
    events = client.get(f"/v1/sessions/{session_id}/events").text
    assert events.rstrip().endswith('"state":"cancelled","reason":"cancelled by a client"}')
    with Registry.open(daemon.app.state.icocal.settings.store.url) as registry:
        assert registry.get_session(session_id).state == "cancelled"
        assert registry.by_session(session_id) == []
    assert client.get(f"/v1/sessions/{again}").json()["state"] == "collecting"
    assert _cancel(client, again)["state"] == "cancelled"


def test_unknown_device_is_404(client: httpx.Client) -> None:
    body = _problem(
        client.post("/v1/sessions", json=session_body(["i2c-9/0x68"], "X")), 404, "unknown-device"
    )
    assert "i2c-9/0x68" in body["detail"]


def test_device_busy_in_another_session_is_409(client: httpx.Client) -> None:
    devices = device_ids(client)
    first = _start(client, devices[:1], "BUSY")
    try:
        body = _problem(
            client.post("/v1/sessions", json=session_body(devices, "BUSY2")), 409, "device-busy"
        )
        assert devices[0] in body["detail"]
        assert body["session_id"] == first
    finally:
        _cancel(client, first)


@pytest.mark.parametrize(
    ("body", "where"),
    [
        ({"devices": []}, "devices"),
        (
            {
                "devices": [
                    {"device_id": "i2c-1/0x68", "serial": "SAME"},
                    {"device_id": "i2c-1/0x69", "serial": "SAME"},
                ]
            },
            "SAME",
        ),
        ({"devices": [{"device_id": "i2c-1/0x68", "serial": "S1"}], "colour": "red"}, "colour"),
        ({"devices": [{"device_id": "i2c-1/0x68", "serial": "S1"}], "hold_s": -1}, "hold_s"),
        # The smallest positive double was once accepted as a hold.
        ({"devices": [{"device_id": "i2c-1/0x68", "serial": "S1"}], "hold_s": 5e-324}, "0.2"),
        ({"devices": [{"device_id": "i2c-1/0x68", "serial": "S1"}], "timeout_s": 0.5}, "timeout"),
        # Strict: JSON false is no coverage fraction, "3" no face count.
        (
            {"devices": [{"device_id": "i2c-1/0x68", "serial": "S1"}], "faces_required": "3"},
            "faces_required",
        ),
        (
            {
                "devices": [{"device_id": "i2c-1/0x68", "serial": "S1"}],
                "mag_coverage_required": False,
            },
            "mag_coverage_required",
        ),
        ({"devices": [{"device_id": "i2c-1/0x68", "serial": "bad serial!"}]}, "serial"),
        # a serial with a slash could be stored but never fetched under /v1/units/{serial}
        ({"devices": [{"device_id": "i2c-1/0x68", "serial": "A/B"}]}, "serial"),
    ],
    ids=[
        "empty-devices",
        "duplicate-serial",
        "unknown-field",
        "negative-hold",
        "tiny-hold",
        "short-timeout",
        "string-count",
        "bool-fraction",
        "bad-serial",
        "slash-serial",
    ],
)
def test_invalid_session_bodies_are_422_naming_the_problem(
    client: httpx.Client, body: dict[str, Any], where: str
) -> None:
    problem = _problem(client.post("/v1/sessions", json=body), 422, "validation-failed")
    assert where in problem["detail"]


def test_unknown_session_is_404_everywhere(client: httpx.Client) -> None:
    missing = "0" * 32
    for response in (
        client.get(f"/v1/sessions/{missing}"),
        client.post(f"/v1/sessions/{missing}/cancel"),
        client.post(f"/v1/sessions/{missing}/captures", json={"face": 3}),
        client.get(f"/v1/sessions/{missing}/events"),
    ):
        assert missing in _problem(response, 404, "session-not-found")["detail"]


def test_captures_face_21_is_422_and_in_auto_mode_409(client: httpx.Client) -> None:
    devices = device_ids(client)
    session_id = _start(client, devices, "AUTO")
    try:
        url = f"/v1/sessions/{session_id}/captures"
        problem = _problem(client.post(url, json={"face": 21}), 422, "validation-failed")
        assert "face" in problem["detail"]
        problem = _problem(client.post(url, json={"face": 3}), 409, "session-state")
        assert "auto mode" in problem["detail"]
    finally:
        cancelled = _cancel(client, session_id)
    # Cancelling a session that has already finished is a conflict, not a no-op.
    problem = _problem(client.post(f"/v1/sessions/{session_id}/cancel"), 409, "session-state")
    assert cancelled["state"] in problem["detail"]


def test_unknown_serial_is_404(client: httpx.Client) -> None:
    for url in ("/v1/units/NO-SUCH-UNIT/calibration", "/v1/units/NO-SUCH-UNIT/calibrations"):
        assert "NO-SUCH-UNIT" in _problem(client.get(url), 404, "unit-not-found")["detail"]
    _problem(client.get("/v1/units/NO-SUCH-UNIT/calibration?format=pdf"), 422, "validation-failed")


def test_an_integral_number_is_an_integer_and_a_fraction_is_not(client: httpx.Client) -> None:
    # JSON Schema counts 3.0 as an integer; strict validation must agree, so this
    # passes validation and reaches the (unknown) session.
    missing = "0" * 32
    _problem(
        client.post(f"/v1/sessions/{missing}/captures", json={"face": 3.0}),
        404,
        "session-not-found",
    )
    problem = _problem(
        client.post(f"/v1/sessions/{missing}/captures", json={"face": 3.5}),
        422,
        "validation-failed",
    )
    assert "face" in problem["detail"]
