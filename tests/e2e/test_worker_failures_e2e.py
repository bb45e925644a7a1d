"""Worker processes killed while a session needs them: fits retried once, actors restarted."""

from __future__ import annotations

import os
import re
import signal
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.e2e.harness import (
    TERMINAL,
    LiveDaemon,
    device_ids,
    live_daemon,
    session_body,
    wait_for,
    wait_until,
)
from tests.e2e.hooks import GatedFit, RaisingFit, close_gate, open_gate, worker_pids

SENSORS = ["accel", "gyro"]  # the fit pool's behaviour does not depend on the sensor


@pytest.fixture(scope="module")
def fit_markers() -> Iterator[Path]:
    """Where the gated fit records which worker took each device's job, and its gate:
    open unless a test holds the fits (the actor test's fits just run)."""
    with tempfile.TemporaryDirectory(prefix="icocal-fits-") as tmp:
        open_gate(Path(tmp))
        yield Path(tmp)


@pytest.fixture(scope="module")
def daemon(fit_markers: Path) -> Iterator[LiveDaemon]:
    # Every fit of this daemon goes through the gated fit: it says which worker runs
    # it and waits for the gate, so a test can kill exactly that worker mid-fit.
    with live_daemon(2, fit=GatedFit(str(fit_markers))) as d:
        yield d


@pytest.fixture
def held_fits(fit_markers: Path) -> Iterator[Path]:
    """The gated fits' markers, empty (each test sees only its own session's fits), and
    the gate closed: fits wait until the test opens it, and at the latest its end."""
    for marker in fit_markers.iterdir():
        marker.unlink()
    close_gate(fit_markers)
    try:
        yield fit_markers
    finally:
        open_gate(fit_markers)


def _restarts(daemon: LiveDaemon) -> float:
    with daemon.client() as client:
        text = client.get("/metrics").text
    match = re.search(r'^icocal_worker_restarts_total\{pool="fit"\} (\S+)$', text, re.M)
    return float(match.group(1)) if match else 0.0


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_a_fit_worker_killed_once_is_replaced_and_the_job_retried(
    daemon: LiveDaemon, held_fits: Path
) -> None:
    before = _restarts(daemon)
    with daemon.client() as client:
        devices = device_ids(client)
        response = client.post("/v1/sessions", json=session_body(devices, "KILL1", sensors=SENSORS))
        session_id = response.json()["id"]
        victim = devices[0]
        (pid,) = wait_until(lambda: worker_pids(held_fits, victim), 60, "the fit to start")
        try:
            assert client.get(f"/v1/sessions/{session_id}").json()["state"] == "fitting"
            os.kill(pid, signal.SIGKILL)
        finally:
            open_gate(held_fits)  # the retry, and the other device's fit, go on
        session = wait_for(client, session_id, TERMINAL)
    assert session["state"] == "completed", session["reason"]
    for device in session["devices"]:
        assert device["state"] == "done", device["reason"]
        assert all(r["accepted"] for r in device["results"])
    retried = worker_pids(held_fits, victim)
    assert len(retried) == 2 and retried[1] != pid  # ran again, on a fresh worker
    assert len(worker_pids(held_fits, devices[1])) == 1
    assert _restarts(daemon) == before + 1
    assert not _pid_alive(pid)


def test_a_fit_worker_killed_twice_fails_only_that_device_naming_the_signal(
    daemon: LiveDaemon, held_fits: Path
) -> None:
    with daemon.client() as client:
        devices = device_ids(client)
        response = client.post("/v1/sessions", json=session_body(devices, "KILL2", sensors=SENSORS))
        session_id = response.json()["id"]
        victim, survivor = devices
        try:
            for attempt in (1, 2):
                pids = wait_until(
                    lambda n=attempt: (
                        len(worker_pids(held_fits, victim)) >= n and worker_pids(held_fits, victim)
                    ),
                    60,
                    f"fit attempt {attempt}",
                )
                os.kill(pids[attempt - 1], signal.SIGKILL)
        finally:
            open_gate(held_fits)  # the survivor's fit goes on
        session = wait_for(client, session_id, TERMINAL)
        stored = client.get("/v1/units/KILL2-0/calibrations").json()
    # One unit failing does not fail the session, nor the other unit.
    assert session["state"] == "completed", session["reason"]
    by_id = {d["device_id"]: d for d in session["devices"]}
    assert by_id[victim]["state"] == "failed"
    assert "SIGKILL" in by_id[victim]["reason"]
    assert by_id[victim]["results"] == []
    assert stored == []
    assert by_id[survivor]["state"] == "done"
    assert all(r["accepted"] for r in by_id[survivor]["results"])


def test_the_segmenter_actor_killed_mid_collection_restarts_from_its_snapshot(
    daemon: LiveDaemon,
) -> None:
    with daemon.client() as client:
        devices = device_ids(client)
        response = client.post("/v1/sessions", json=session_body(devices, "ACTOR"))
        session_id = response.json()["id"]

        def some_faces() -> bool:
            body = client.get(f"/v1/sessions/{session_id}").json()
            return all(len(d["faces_captured"]) >= 3 for d in body["devices"])

        wait_until(some_faces, 60, "three faces per device")
        actor = daemon.sessions._actors[session_id]
        pid = actor.pid
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        session = wait_for(client, session_id, TERMINAL)
    assert session["state"] == "completed", session["reason"]
    assert actor.restarts == 1
    assert not _pid_alive(pid)
    for device in session["devices"]:
        assert device["faces_captured"] == list(range(1, 21)), device["reason"]
        assert device["state"] == "done"
        assert all(r["accepted"] for r in device["results"]), device["results"]


def test_a_session_cannot_be_cancelled_while_it_stores_its_fits(
    daemon: LiveDaemon, held_fits: Path
) -> None:
    with daemon.client() as client:
        devices = device_ids(client)
        response = client.post("/v1/sessions", json=session_body(devices, "LATE", sensors=SENSORS))
        session_id = response.json()["id"]
        wait_until(lambda: worker_pids(held_fits, devices[0]), 60, "the fit to start")
        try:
            refused = client.post(f"/v1/sessions/{session_id}/cancel")
        finally:
            open_gate(held_fits)
        session = wait_for(client, session_id, TERMINAL)
    assert refused.status_code == 409
    assert refused.json()["code"] == "session-state" and "fitting" in refused.json()["detail"]
    assert session["state"] == "completed"
    assert all(d["state"] == "done" for d in session["devices"])


# A simulated bench puts its first two devices on i2c-1 at 0x68 and 0x69 (SimBench.create).
RAISING_DEVICE = "i2c-1/0x68"


@pytest.fixture
def raising_daemon() -> Iterator[LiveDaemon]:
    # For one test, and last in the module: two live benches at once would share the
    # machine's cores.
    with live_daemon(2, fit=RaisingFit(RAISING_DEVICE)) as d:
        yield d


def test_a_fit_that_raises_fails_only_its_device_and_the_others_are_stored(
    raising_daemon: LiveDaemon,
) -> None:
    with raising_daemon.client() as client:
        devices = device_ids(client)
        victim, survivor = devices
        assert victim == RAISING_DEVICE  # set-up: the fit raises for this one
        response = client.post("/v1/sessions", json=session_body(devices, "RAISE", sensors=SENSORS))
        session = wait_for(client, response.json()["id"], TERMINAL)
        victim_history = client.get("/v1/units/RAISE-0/calibrations").json()
        survivor_doc = client.get("/v1/units/RAISE-1/calibration").json()
    assert session["state"] == "completed", session["reason"]
    by_id = {d["device_id"]: d for d in session["devices"]}
    assert by_id[victim]["state"] == "failed"
    assert "ValueError" in by_id[victim]["reason"] and "simulated defect" in by_id[victim]["reason"]
    assert victim_history == []
    assert by_id[survivor]["state"] == "done"
    assert sorted(survivor_doc["sensors"]) == SENSORS
