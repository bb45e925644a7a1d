"""The daemon's MQTT publisher: what a session tells, through the registry's outbox, in order.

Two tasks on the event loop:

- the *writer* takes what the hooks handed over (in the order they did) and appends it
  to the outbox in the registry; a unit's calibration document is read at this point,
  after the store that made it, so the message is the document the REST fetch gives;
- the *sender*, while the broker is connected, publishes the outbox's oldest messages
  (QoS 1), waits for the broker's acknowledgements and only then removes them.

So a broker that is down, a connection lost mid-batch, or a daemon stopped meanwhile
loses nothing; what is left goes out, in order, on the next connection. Pose and
coverage updates are the exception: they say again what the next one says newer
(EventLog trims them the same way), so they are sent at QoS 0 only while nothing
older is waiting, and are dropped otherwise instead of filling the outbox.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from icocal.daemon.publish.connection import BrokerConnection, BrokerState
from icocal.daemon.publish.topics import Topics
from icocal.daemon.sessions.events import ResultEvent
from icocal.daemon.sessions.model import EventLog, SessionEvent
from icocal.exports import render
from icocal.settings import Settings
from icocal.store import OutgoingMessage, Registry

log = logging.getLogger(__name__)

BATCH = 100  # messages in flight at once; paho sends them in order
# How long a stopping daemon keeps trying to empty the outbox before it leaves the
# rest for its next start, and waits for the broker to take its "offline".
FLUSH_S = 3.0
CLOSE_S = 2.0
RETRY_S = 1.0  # after a registry error in the writer or sender
ONLINE, OFFLINE = b"online", b"offline"

# The unit's document as GET /v1/units/{serial}/calibration answers it, or None when
# that answers no document (then the retained message is cleared). Blocking.
UnitDocument = Callable[[str], Mapping[str, Any] | None]


@dataclass(frozen=True)
class _UnitDue:
    """A unit whose calibration was stored: its document is read when it is queued."""

    serial: str
    topic: str


@dataclass(frozen=True)
class PublisherStatus:
    state: BrokerState
    broker: str
    error: str | None
    since: datetime
    outbox: int  # messages not yet acknowledged by the broker
    sent: int  # acknowledged since the daemon started


class Publisher:
    """Opened once per daemon (`async with`); the session manager calls `session_event`."""

    def __init__(self, settings: Settings, registry: Registry, document: UnitDocument) -> None:
        mqtt = settings.mqtt
        self.bench_id = settings.bench_id
        self.topics = Topics(mqtt.topic_prefix, settings.bench_id)
        self.registry = registry
        self.document = document
        status = self.topics.status
        self.connection = BrokerConnection(
            mqtt,
            client_id=mqtt.client_id or f"icocal-{settings.bench_id}",
            online=OutgoingMessage(status, ONLINE, qos=1, retain=True),
            will=OutgoingMessage(status, OFFLINE, qos=1, retain=True),
            loop=asyncio.get_running_loop(),
        )
        self._handed: collections.deque[OutgoingMessage | _UnitDue] = collections.deque()
        self._handed_more = asyncio.Event()
        self._outbox_more = asyncio.Event()
        self._queued = 0  # rows in the outbox, counted here so health needs no query
        self.sent = 0
        self._progress = asyncio.Event()  # replaced on every tick of either task
        self._tasks: list[asyncio.Task[None]] = []

    async def __aenter__(self) -> Publisher:
        self._queued = await asyncio.to_thread(self.registry.outbox.count, self.bench_id)
        if self._queued:
            log.info("%d MQTT messages wait in the outbox from before", self._queued)
        self.connection.start()
        self._tasks = [
            asyncio.create_task(self._write(), name="mqtt-outbox-writer"),
            asyncio.create_task(self._send(), name="mqtt-outbox-sender"),
        ]
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    # ------------------------------------------------------------ the hooks
    def session_event(self, session_id: str, event: SessionEvent) -> None:
        """Called by a session's EventLog for every event it appends (on the loop)."""
        message = OutgoingMessage(
            self.topics.session_events(session_id),
            _event_payload(session_id, event),
            qos=0 if event.type in EventLog.TRANSIENT else 1,
        )
        if message.qos == 0:
            if not self._handed and not self._queued:
                self.connection.publish_now(message)
            return
        self._hand(message)
        if isinstance(event.data, ResultEvent):
            # The device's calibrations are all stored by the time its result is told.
            self.unit_stored(event.data.serial)

    def unit_stored(self, serial: str) -> None:
        """Publish the unit's current calibration document (retained)."""
        # The topic now, so a serial no topic can hold fails here, in the caller's log,
        # rather than in the writer over and over.
        self._hand(_UnitDue(serial, self.topics.unit_calibration(serial)))

    def _hand(self, item: OutgoingMessage | _UnitDue) -> None:
        self._handed.append(item)
        self._handed_more.set()

    # ------------------------------------------------------------ status
    def status(self) -> PublisherStatus:
        c = self.connection
        return PublisherStatus(
            state=c.state,
            broker=c.broker,
            error=c.error,
            since=datetime.fromtimestamp(c.changed_at, UTC),
            outbox=self._queued + len(self._handed),
            sent=self.sent,
        )

    # ------------------------------------------------------------ the tasks
    async def _write(self) -> None:
        while True:
            await self._handed_more.wait()
            self._handed_more.clear()
            while self._handed:
                items = list(self._handed)
                try:
                    messages = [await self._message(item) for item in items]
                    await asyncio.to_thread(self.registry.outbox.append, self.bench_id, messages)
                except Exception:
                    log.exception("could not queue %d MQTT messages; retrying", len(items))
                    await asyncio.sleep(RETRY_S)
                    continue
                for _ in items:
                    self._handed.popleft()
                self._queued += len(messages)
                self._outbox_more.set()
                self._tick()

    async def _message(self, item: OutgoingMessage | _UnitDue) -> OutgoingMessage:
        if isinstance(item, OutgoingMessage):
            return item
        document = await asyncio.to_thread(self.document, item.serial)
        # The REST answer's bytes exactly; an empty retained payload deletes the
        # retained message (MQTT 3.1.1, 3.3.1.3), so no stale document lingers.
        payload = render(document, "json").encode() if document is not None else b""
        return OutgoingMessage(item.topic, payload, qos=1, retain=True)

    async def _send(self) -> None:
        outbox = self.registry.outbox
        while True:
            await self.connection.connected.wait()
            self._outbox_more.clear()  # before reading, so an append meanwhile is seen
            try:
                rows = await asyncio.to_thread(outbox.pending, self.bench_id, BATCH)
                if not rows:
                    await self._outbox_more.wait()
                    continue
                await asyncio.gather(*(self.connection.publish(r.message) for r in rows))
                removed = await asyncio.to_thread(
                    outbox.remove, self.bench_id, [r.message_id for r in rows]
                )
            except asyncio.CancelledError:
                raise
            except Exception:
                log.exception("could not send the MQTT outbox; retrying")
                await asyncio.sleep(RETRY_S)
                continue
            self._queued = max(0, self._queued - removed)
            self.sent += len(rows)
            self._tick()

    def _tick(self) -> None:
        self._progress.set()
        self._progress = asyncio.Event()

    async def _until(self, done: Callable[[], bool]) -> None:
        while True:
            progress = self._progress  # taken before the check, so no tick is missed
            if done():
                return
            await progress.wait()

    async def wait_queued(self) -> None:
        """Until everything handed over so far is in the outbox (in the registry)."""
        await self._until(lambda: not self._handed)

    async def wait_sent(self) -> None:
        """Until the broker has acknowledged everything handed over so far."""
        await self._until(lambda: not self._handed and not self._queued)

    async def aclose(self) -> None:
        """Queue what the hooks handed over, try briefly to send it, then say offline."""
        if self._tasks:
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(FLUSH_S):
                    await self.wait_queued()
                    if self.connection.state is BrokerState.CONNECTED:
                        await self.wait_sent()
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._tasks = []
        if self._handed:
            log.warning("%d MQTT messages were not queued before the stop", len(self._handed))
        if self._queued:
            log.info("%d MQTT messages stay in the outbox for the next start", self._queued)
        await self.connection.close(
            OutgoingMessage(self.topics.status, OFFLINE, qos=1, retain=True), CLOSE_S
        )


def _event_payload(session_id: str, event: SessionEvent) -> bytes:
    """The event as JSON: its type and id beside the SSE `data:` object."""
    envelope = {
        "session_id": session_id,
        "id": event.id,
        "event": event.type,
        "time": datetime.fromtimestamp(event.at, UTC).isoformat(),
        "data": event.data.model_dump(mode="json"),
    }
    return json.dumps(envelope, separators=(",", ":"), sort_keys=True).encode()
