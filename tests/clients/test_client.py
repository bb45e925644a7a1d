"""The sync and async clients against a real simulated daemon over HTTP, every endpoint."""

from __future__ import annotations

import asyncio
import json
import re
import time

import pytest
import yaml

from icocal_client import (
    ApiError,
    AsyncClient,
    Client,
    ConflictError,
    FacePayload,
    IcocalError,
    NotFoundError,
    StatePayload,
    TransportError,
    ValidationError,
)
from tests.clients.helpers import CuttingRelay, Daemon, free_port, quick_session


def _max_diff(a: list[float], b: list[float]) -> float:
    return max(abs(x - y) for x, y in zip(a, b, strict=True))


def test_health_and_info(client: Client) -> None:
    health = client.health()
    assert health.status == "ok"
    assert "sessions" in health.resources
    info = client.info()
    assert info.simulation.enabled and info.simulation.devices == 4
    assert info.simulation.speed == 10
    assert not info.auth_enabled


def test_devices_match_the_simulated_truth(client: Client) -> None:
    devices = client.devices()
    truth = client.simulation_devices()
    assert sorted(d.id for d in devices) == [t.device_id for t in truth]
    assert all(d.status == "ok" and d.has_magnetometer for d in devices)
    assert all(d.counters is not None and d.counters.samples > 0 for d in devices)
    fixture = client.simulation_fixture()
    assert fixture.sim_time_s > 0


def test_unknown_ids_raise_not_found_with_the_problem(client: Client) -> None:
    with pytest.raises(NotFoundError) as exc:
        client.create_session({"i2c-9/0x68": "SN-X"})
    assert (exc.value.status, exc.value.code) == (404, "unknown-device")
    assert exc.value.extensions["device_id"] == "i2c-9/0x68"
    with pytest.raises(NotFoundError) as exc:
        client.session("no-such-session")
    assert exc.value.code == "session-not-found"
    for call in (client.unit_calibration, client.calibration_history):
        with pytest.raises(NotFoundError) as exc:
            call("NEVER-SEEN-1")
        assert exc.value.code == "unit-not-found"
        assert "NEVER-SEEN-1" in (exc.value.detail or "")


def test_bad_bodies_raise_validation_error(client: Client, device_ids: list[str]) -> None:
    with pytest.raises(ValidationError) as exc:
        client.create_session({device_ids[0]: "SN-1"}, hold_s=-1)
    assert exc.value.status == 422
    assert exc.value.problem.errors
    assert exc.value.problem.errors[0].loc[-1] == "hold_s"
    with pytest.raises(ValidationError):
        client.create_session({device_ids[0]: "bad serial with spaces"})
    with pytest.raises(ValidationError):
        client.export_calibration("bad serial")
    with pytest.raises(ValueError, match="unknown format"):
        client.export_calibration("SN-1", "xml")  # type: ignore[arg-type]


def test_unreachable_daemon_raises_transport_error() -> None:
    with (
        Client(f"http://127.0.0.1:{free_port()}", timeout_s=2) as dead,
        pytest.raises(TransportError) as exc,
    ):
        dead.health()
    assert isinstance(exc.value, IcocalError) and not isinstance(exc.value, ApiError)


def test_url_and_token_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ICOCAL_URL", "http://127.0.0.1:9/")
    monkeypatch.setenv("ICOCAL_TOKEN", "icocal_secret")
    with Client() as c:
        assert c.url == "http://127.0.0.1:9"
        assert c._http.headers["Authorization"] == "Bearer icocal_secret"
    monkeypatch.delenv("ICOCAL_URL")
    with Client(token="explicit") as c:
        assert c.url == "http://127.0.0.1:8155"
        assert c._http.headers["Authorization"] == "Bearer explicit"
    with pytest.raises(ValueError, match="http://"):
        Client("127.0.0.1:8155")


def test_session_events_results_and_unit_exports(client: Client, device_ids: list[str]) -> None:
    serials = {device_ids[0]: "CL-0001", device_ids[1]: "CL-0002"}
    session = quick_session(client, serials, wait=False)
    assert session.state == "created" and {d.serial for d in session.devices} == set(
        serials.values()
    )
    # While it runs, its devices are busy.
    with pytest.raises(ConflictError) as exc:
        client.create_session({device_ids[1]: "CL-9999"})
    assert exc.value.code == "device-busy"
    assert exc.value.extensions["session_id"] == session.id
    busy = {d.id: d.session_id for d in client.devices()}
    assert busy[device_ids[0]] == session.id and busy[device_ids[2]] is None
    assert session.id in [s.id for s in client.sessions()]

    events = list(client.events(session.id))
    ids = [e.id for e in events]
    assert ids == list(range(1, len(events) + 1)), "events arrive in order, none missing"
    # Every event is of a type this client knows and decodes into its typed payload.
    assert all(e.payload() is not None for e in events)
    states = [e.payload() for e in events if e.type == "state"]
    assert all(isinstance(s, StatePayload) for s in states)
    assert [s.state for s in states if isinstance(s, StatePayload)] == [
        "created",
        "collecting",
        "fitting",
        "completed",
    ]
    faces = [p for e in events if isinstance(p := e.payload(), FacePayload)]
    for device_id in serials:
        assert len({f.face for f in faces if f.device_id == device_id}) == 12

    # Resume after an id: exactly the rest, the same events.
    mid = len(ids) // 2
    tail = list(client.events(session.id, last_event_id=ids[mid]))
    assert tail == events[mid + 1 :]

    final = client.session(session.id)
    assert final.state == "completed" and final.passed
    truth = {t.device_id: t for t in client.simulation_devices()}
    for dev in final.devices:
        accel = next(r for r in dev.results if r.sensor == "accel")
        t = truth[dev.device_id].accel
        assert accel.K is not None and accel.b is not None
        assert max(map(_max_diff, accel.K, t.K)) < 2e-3
        assert _max_diff(accel.b, t.b) < 0.02

        unit = client.unit_calibration(dev.serial)
        assert unit.serial == dev.serial and set(unit.sensors) == {"accel", "gyro"}
        assert unit.sensors["accel"]["calibration_id"] == accel.calibration_id
        assert unit.sensors["accel"]["K"] == accel.K
        assert json.loads(client.export_calibration(dev.serial, "json")) == unit.model_dump()
        assert yaml.safe_load(client.export_calibration(dev.serial, "yaml"))["serial"] == (
            dev.serial
        )
        header = client.export_calibration(dev.serial, "c")
        ident = re.sub(r"[^A-Za-z0-9]", "_", dev.serial)
        assert f"icocal_{ident}_accel_matrix" in header and header.rstrip().endswith("*/")
        history = client.calibration_history(dev.serial)
        assert [(c.sensor, c.accepted) for c in history] == [("accel", True), ("gyro", True)]
        assert all(c.session_id == session.id for c in history)


def test_cancel_and_wrong_state(client: Client, device_ids: list[str]) -> None:
    session = client.create_session({device_ids[3]: "CL-CANCEL"}, hold_s=2)
    with pytest.raises(ConflictError) as exc:  # auto mode takes no declared captures
        client.capture(session.id, 1)
    assert exc.value.code == "session-state"
    cancelled = client.cancel_session(session.id)
    assert cancelled.state == "cancelled"
    with pytest.raises(ConflictError):
        client.cancel_session(session.id)
    last = list(client.events(session.id))[-1]
    assert (last.type, last.data["state"]) == ("state", "cancelled")


def test_triggered_capture_of_the_face_the_fixture_shows(
    client: Client, device_ids: list[str]
) -> None:
    session = client.create_session({device_ids[2]: "CL-TRIG"}, mode="triggered", hold_s=0.5)
    try:
        deadline = time.monotonic() + 20
        face = None
        while face is None and time.monotonic() < deadline:
            if client.session(session.id).state == "collecting":
                face = client.simulation_fixture().face
            time.sleep(0.05)
        assert face is not None, "the virtual operator never put a face down"
        answer = client.capture(session.id, face)
        assert answer.face == face
        assert set(answer.devices) == {device_ids[2]}
        assert answer.devices[device_ids[2]].status in ("pending", "refused")
        with pytest.raises(NotFoundError):
            client.capture(session.id, face, devices=["i2c-9/0x68"])
    finally:
        client.cancel_session(session.id)


def test_async_client_covers_the_same_api(daemon: Daemon, device_ids: list[str]) -> None:
    async def scenario() -> None:
        async with AsyncClient(daemon.url) as ac:
            assert (await ac.health()).status == "ok"
            assert (await ac.info()).simulation.devices == 4
            assert len(await ac.devices()) == 4
            assert (await ac.simulation_fixture()).sim_time_s > 0
            assert len(await ac.simulation_devices()) == 4
            session = await ac.create_session(
                {device_ids[3]: "AS-0001"}, sensors=["accel"], faces_required=12, hold_s=0.5
            )
            ids = [e.id async for e in ac.events(session.id)]
            assert ids == list(range(1, len(ids) + 1))
            resumed = [e.id async for e in ac.events(session.id, last_event_id=3)]
            assert resumed == ids[3:]
            final = await ac.session(session.id)
            assert final.state == "completed"
            assert session.id in [s.id for s in await ac.sessions()]
            unit = await ac.unit_calibration("AS-0001")
            assert "accel" in unit.sensors
            assert "ICOCAL_AS_0001_ACCEL_ACCEPTED" in await ac.export_calibration("AS-0001", "c")
            assert len(await ac.calibration_history("AS-0001")) == 1
            with pytest.raises(ConflictError):
                await ac.cancel_session(session.id)
            with pytest.raises(NotFoundError):
                await ac.capture("nope", 3)
            with pytest.raises(NotFoundError):
                [e async for e in ac.events("nope")]

    asyncio.run(scenario())


def test_events_resume_after_a_broken_connection(
    daemon: Daemon, client: Client, device_ids: list[str]
) -> None:
    session = quick_session(client, {device_ids[2]: "CL-RESUME"}, faces=9)
    direct = list(client.events(session.id))
    port = int(daemon.url.rsplit(":", 1)[1])
    relay = CuttingRelay(port, cuts=1)
    try:
        with Client(relay.url) as flaky:
            through = list(flaky.events(session.id))
        assert relay.cut_count == 1
        assert through == direct  # resumed with Last-Event-ID: no gap, no repeat
        relay.cuts = 10
        with Client(relay.url) as flaky, pytest.raises(TransportError):
            list(flaky.events(session.id, reconnect=False))
    finally:
        relay.close()
