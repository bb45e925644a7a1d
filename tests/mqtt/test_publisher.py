"""The publisher against a real Mosquitto and a real registry, wired as the daemon wires it."""

from __future__ import annotations

import asyncio
import json
import logging
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import pytest

from icocal.daemon.publish import BrokerSetupError, BrokerState, Publisher
from icocal.daemon.runtime import Resource, Runtime, open_publisher, open_registry
from icocal.daemon.sessions.events import StateEvent
from icocal.daemon.sessions.model import SessionEvent, SessionState
from icocal.exports import calibration_set_document, render
from icocal.settings import Settings, load_settings
from icocal.store import Registry
from tests.mqtt.broker import Mosquitto, Received, mosquitto, subscriber
from tests.mqtt.logs import RecordWaiter
from tests.store.factories import BENCH, calibration

BENCH_TOPIC = f"icocal/{BENCH}"
SESSION = "0123456789abcdef0123456789abcdef"


def settings_for(tmp_path: Path, url: str, store_url: str = "", **mqtt: Any) -> Settings:
    return load_settings(
        state_dir=tmp_path / "state",
        bench_id=BENCH,
        store={"url": store_url},
        mqtt={"url": url, "reconnect_max_s": 1, **mqtt},
    )


@asynccontextmanager
async def running(settings: Settings) -> AsyncIterator[tuple[Publisher, Registry]]:
    runtime = Runtime(
        settings, [Resource("registry", open_registry), Resource("mqtt", open_publisher)]
    )
    async with runtime.running():
        yield runtime.resource("mqtt", Publisher), runtime.resource("registry", Registry)


def state_event(n: int, state: SessionState = SessionState.COLLECTING) -> SessionEvent:
    return SessionEvent(n, StateEvent(state=state, reason=f"step {n}"), time.time())


def store_unit(registry: Registry, serial: str) -> None:
    registry.ensure_bench(BENCH)
    registry.ensure_unit(serial)
    registry.store_calibration(calibration(f"{serial}-accel", serial=serial))


def ids(messages: list[Received]) -> list[int]:
    return [json.loads(m.payload)["id"] for m in messages if "/sessions/" in m.topic]


def test_a_stored_calibration_is_retained_for_a_late_subscriber(tmp_path: Path) -> None:
    with mosquitto(tmp_path) as broker:
        settings = settings_for(tmp_path, broker.url)

        async def scenario() -> bytes:
            async with running(settings) as (publisher, registry):
                await asyncio.to_thread(store_unit, registry, "SN-1")
                publisher.unit_stored("SN-1")
                await publisher.wait_sent()
                # What GET /v1/units/SN-1/calibration renders: the unit's current set.
                current = await asyncio.to_thread(registry.current_calibration, "SN-1")
                return render(calibration_set_document(current), "json").encode()

        expected = asyncio.run(scenario())
        # Subscribed only after the daemon has gone: the broker still hands both over.
        topics = [f"{BENCH_TOPIC}/units/+/calibration", f"{BENCH_TOPIC}/status"]
        with subscriber(broker.port, topics) as late:
            got = {m.topic: m for m in (late.get(), late.get())}
    document = got[f"{BENCH_TOPIC}/units/SN-1/calibration"]
    assert document.retain and document.qos == 1
    assert document.payload == expected  # the REST fetch's bytes
    assert json.loads(document.payload)["serial"] == "SN-1"
    status = got[f"{BENCH_TOPIC}/status"]
    assert status.retain and status.payload == b"offline"  # said on the way out


def test_results_wait_in_the_outbox_while_the_broker_is_down_then_go_out_in_order(
    tmp_path: Path, store_url: str
) -> None:
    broker = Mosquitto(tmp_path, persistence=True)
    broker.start()
    events = f"{BENCH_TOPIC}/sessions/{SESSION}/events"
    topics = [events, f"{BENCH_TOPIC}/units/+/calibration"]
    # A persistent session: the broker queues what arrives while the plant system is away.
    with subscriber(broker.port, topics, client_id="plant", persistent=True) as plant:
        broker.stop()
        settings = settings_for(tmp_path, broker.url, store_url)

        async def scenario() -> tuple[int, Any, Any]:
            async with running(settings) as (publisher, registry):
                await asyncio.to_thread(store_unit, registry, "SN-2")
                for n in range(1, 6):
                    publisher.session_event(SESSION, state_event(n))
                publisher.unit_stored("SN-2")
                publisher.session_event(SESSION, state_event(6, SessionState.COMPLETED))
                await publisher.wait_queued()
                queued = await asyncio.to_thread(registry.outbox.count, BENCH)
                down = publisher.status()
                broker.start()
                await publisher.wait_sent()
                return queued, down, publisher.status()

        queued, down, up = asyncio.run(scenario())
        got = plant.until(lambda m: m.payload.endswith(b"}") and b'"completed"' in m.payload)
        broker.stop()
    assert queued == 7  # six events and one document, all in the registry
    assert down.state is BrokerState.CONNECTING and down.outbox == 7
    assert down.error is not None and "cannot reach the broker" in down.error
    assert up.state is BrokerState.CONNECTED and up.outbox == 0 and up.sent == 7
    assert ids(got) == [1, 2, 3, 4, 5, 6]
    kinds = [m.topic.rsplit("/", 1)[1] for m in got]
    assert kinds == ["events"] * 5 + ["calibration", "events"]  # in the order handed over


def test_a_daemon_stopped_before_the_broker_returns_sends_at_its_next_start(
    tmp_path: Path, store_url: str
) -> None:
    broker = Mosquitto(tmp_path)  # not started yet
    settings = settings_for(tmp_path, broker.url, store_url)

    async def first_run() -> None:
        async with running(settings) as (publisher, _):
            for n in range(1, 4):
                publisher.session_event(SESSION, state_event(n))
            await publisher.wait_queued()

    asyncio.run(first_run())
    with Registry.open(settings.store.url) as registry:
        assert registry.outbox.count(BENCH) == 3
    broker.start()
    try:
        with subscriber(broker.port, [f"{BENCH_TOPIC}/sessions/#"]) as plant:

            async def second_run() -> None:
                async with running(settings) as (publisher, _):
                    await publisher.wait_sent()

            asyncio.run(second_run())
            got = [plant.get() for _ in range(3)]
    finally:
        broker.stop()
    assert ids(got) == [1, 2, 3]


def test_wrong_credentials_are_a_clear_error_and_keep_the_messages(tmp_path: Path) -> None:
    waiter = RecordWaiter(logging.ERROR, lambda m: "refused the connection" in m)
    logging.getLogger("icocal").addHandler(waiter)
    try:
        with mosquitto(tmp_path, users={"icocal": "right"}) as broker:
            settings = settings_for(tmp_path, broker.url, username="icocal", password="wrong")

            async def scenario() -> tuple[Any, int]:
                async with running(settings) as (publisher, registry):
                    publisher.session_event(SESSION, state_event(1))
                    seen = await asyncio.to_thread(waiter.seen.wait, 60)
                    assert seen, "no error logged for the refused connection"
                    await publisher.wait_queued()
                    count = await asyncio.to_thread(registry.outbox.count, BENCH)
                    return publisher.status(), count

            status, count = asyncio.run(scenario())
    finally:
        logging.getLogger("icocal").removeHandler(waiter)
    assert status.state is BrokerState.REFUSED
    assert status.error is not None and "refused the connection" in status.error
    assert "wrong" not in " ".join(waiter.messages)  # the password is never logged
    assert count == 1  # kept for when the credentials are fixed


def test_an_unreadable_ca_file_stops_the_start_with_its_name(tmp_path: Path) -> None:
    missing = tmp_path / "no-such-ca.pem"
    settings = settings_for(tmp_path, "mqtts://127.0.0.1:1", ca_file=str(missing))

    async def scenario() -> None:
        async with running(settings):
            pass

    with pytest.raises(BrokerSetupError, match=r"no-such-ca\.pem"):
        asyncio.run(scenario())
