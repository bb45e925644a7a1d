"""One connection to the plant's MQTT broker, kept up by paho-mqtt's own network thread.

paho-mqtt (pure Python, so it installs on a 32-bit Raspberry Pi OS as it is) owns the
socket, the keep-alive and the reconnects: after a lost or refused connection it waits
`reconnect_min_s`, doubling each failed attempt up to `reconnect_max_s`. A QoS 1 message
handed to it stays in its queue until the broker acknowledges it, and is sent again after
a reconnect; `publish` returns a future that resolves on that acknowledgement (PUBACK).

Callbacks run on paho's thread; everything they tell the event loop goes through
`call_soon_threadsafe`. The state and the last error are what /v1/health shows.
"""

from __future__ import annotations

import asyncio
import enum
import logging
import ssl
import threading
import time
from typing import Any

import paho.mqtt.client as mqtt
from paho.mqtt.enums import CallbackAPIVersion, MQTTErrorCode
from paho.mqtt.reasoncodes import ReasonCode

from icocal.daemon.publish.errors import BrokerSetupError, PublishError
from icocal.settings import MqttSettings
from icocal.store import OutgoingMessage

log = logging.getLogger(__name__)


class BrokerState(enum.StrEnum):
    CONNECTING = "connecting"  # not connected yet, or reconnecting after a loss
    CONNECTED = "connected"
    REFUSED = "refused"  # the broker answered and said no (credentials, client id, ...)
    CLOSED = "closed"  # the daemon is stopping


class BrokerConnection:
    """A paho client bound to one asyncio loop; `start`, `publish`, then `close`."""

    def __init__(
        self,
        settings: MqttSettings,
        *,
        client_id: str,
        online: OutgoingMessage,
        will: OutgoingMessage,
        loop: asyncio.AbstractEventLoop,
    ) -> None:
        self.settings = settings
        self.address = settings.broker
        self.online = online
        self._loop = loop
        self.state = BrokerState.CONNECTING
        self.error: str | None = None
        self.changed_at = time.time()
        self.connected = asyncio.Event()  # set while CONNECTED; only touched on the loop
        # mid -> the future of a publish waiting for its acknowledgement. An ack that
        # arrives before the future is filed waits in _acked_early; mids nobody waits
        # for (the "online" sent from on_connect) are in _unawaited, so a later publish
        # that reuses the mid (they wrap at 65535) is not taken as acknowledged.
        self._waiting: dict[int, asyncio.Future[None]] = {}
        self._acked_early: set[int] = set()
        self._unawaited: set[int] = set()
        self._lock = threading.Lock()
        self._client = self._build(client_id, will)

    @property
    def broker(self) -> str:
        scheme = "mqtts" if self.address.tls else "mqtt"
        return f"{scheme}://{self.address.host}:{self.address.port}"

    def _build(self, client_id: str, will: OutgoingMessage) -> mqtt.Client:
        s = self.settings
        client = mqtt.Client(
            CallbackAPIVersion.VERSION2,
            client_id=client_id,
            protocol=mqtt.MQTTv311,
            clean_session=True,  # nothing is subscribed; the outbox is our session state
        )
        if s.username is not None:
            password = s.password.get_secret_value() if s.password is not None else None
            client.username_pw_set(s.username, password)
        if self.address.tls:
            try:
                context = ssl.create_default_context(
                    cafile=str(s.ca_file) if s.ca_file is not None else None
                )
            except (OSError, ssl.SSLError) as exc:
                raise BrokerSetupError(f"mqtt.ca_file {s.ca_file}: {exc}") from exc
            client.tls_set_context(context)
        client.will_set(will.topic, will.payload, qos=will.qos, retain=will.retain)
        client.reconnect_delay_set(s.reconnect_min_s, s.reconnect_max_s)
        client.on_connect = self._on_connect
        client.on_connect_fail = self._on_connect_fail
        client.on_disconnect = self._on_disconnect
        client.on_publish = self._on_publish
        return client

    def start(self) -> None:
        """Connect in the background; a broker that is down is retried, never raised."""
        self._client.connect_async(
            self.address.host, self.address.port, keepalive=self.settings.keepalive_s
        )
        self._client.loop_start()

    def publish(self, message: OutgoingMessage) -> asyncio.Future[None]:
        """Hand `message` to paho (on the loop's thread); the future resolves once the
        broker has it (QoS 1: its PUBACK), however many reconnects that takes."""
        future: asyncio.Future[None] = self._loop.create_future()
        # Not under our lock: paho calls on_publish holding its own message lock, so
        # holding ours around its publish() would invert the two and deadlock.
        info = self._client.publish(
            message.topic, message.payload, qos=message.qos, retain=message.retain
        )
        # NO_CONN: paho keeps the message queued and sends it once connected.
        if info.rc not in (MQTTErrorCode.MQTT_ERR_SUCCESS, MQTTErrorCode.MQTT_ERR_NO_CONN):
            reason = mqtt.error_string(info.rc)
            future.set_exception(PublishError(f"paho did not queue {message.topic}: {reason}"))
            return future
        with self._lock:
            if info.mid in self._acked_early:  # acknowledged before we got here
                self._acked_early.discard(info.mid)
                future.set_result(None)
            else:
                self._waiting[info.mid] = future
        return future

    def publish_now(self, message: OutgoingMessage) -> None:
        """Fire and forget (QoS 0 progress updates): sent if connected, else dropped."""
        if self.state is BrokerState.CONNECTED:
            self.publish(message)

    async def close(self, last: OutgoingMessage | None, timeout_s: float) -> None:
        """Send `last` (the retained "offline") if connected, then disconnect and stop
        the network thread. A graceful disconnect does not fire the will, hence `last`."""
        if last is not None and self.state is BrokerState.CONNECTED:
            try:
                async with asyncio.timeout(timeout_s):
                    await self.publish(last)
            except (TimeoutError, PublishError):
                log.warning("could not tell the broker %s that this bench is offline", self.broker)
        self._set_state(BrokerState.CLOSED, None)
        self._client.disconnect()
        await asyncio.to_thread(self._client.loop_stop)
        with self._lock:
            waiting, self._waiting = self._waiting, {}
        for future in waiting.values():
            future.cancel()  # their messages are still in the outbox for the next start

    # ------------------------------------------------------------ paho's thread
    def _on_connect(
        self,
        client: mqtt.Client,
        userdata: Any,
        flags: mqtt.ConnectFlags,
        reason: ReasonCode,
        properties: Any,
    ) -> None:
        if reason.is_failure:
            # Bad credentials, a client id the broker rejects, ...: paho retries with
            # backoff, and the reason stays visible until a connection succeeds.
            self._set_state(
                BrokerState.REFUSED, f"the broker {self.broker} refused the connection: {reason}"
            )
            return
        self._set_state(BrokerState.CONNECTED, None)
        online = self.online
        info = client.publish(online.topic, online.payload, qos=online.qos, retain=online.retain)
        with self._lock:
            if info.mid in self._acked_early:
                self._acked_early.discard(info.mid)
            else:
                self._unawaited.add(info.mid)

    def _on_connect_fail(self, client: mqtt.Client, userdata: Any) -> None:
        self._set_state(BrokerState.CONNECTING, f"cannot reach the broker {self.broker}")

    def _on_disconnect(
        self,
        client: mqtt.Client,
        userdata: Any,
        flags: mqtt.DisconnectFlags,
        reason: ReasonCode,
        properties: Any,
    ) -> None:
        if self.state in (BrokerState.CLOSED, BrokerState.REFUSED):
            return  # our own disconnect, or the close after a refused CONNACK
        self._set_state(BrokerState.CONNECTING, f"lost the connection to {self.broker}: {reason}")

    def _on_publish(
        self, client: mqtt.Client, userdata: Any, mid: int, reason: ReasonCode, properties: Any
    ) -> None:
        with self._lock:
            if mid in self._unawaited:
                self._unawaited.discard(mid)
                return
            future = self._waiting.pop(mid, None)
            if future is None:
                self._acked_early.add(mid)
                return
        self._loop.call_soon_threadsafe(_resolve, future)

    def _set_state(self, state: BrokerState, error: str | None) -> None:
        previous, previous_error = self.state, self.error
        self.state, self.error = state, error
        if state is not previous:
            self.changed_at = time.time()
        # One line per change, not one per reconnect attempt against a broker that is down.
        if state is BrokerState.CONNECTED and previous is not BrokerState.CONNECTED:
            log.info("connected to the MQTT broker %s", self.broker)
        elif state is BrokerState.REFUSED and error != previous_error:
            log.error("%s; retrying with backoff (check mqtt.username and mqtt.password)", error)
        elif state is BrokerState.CONNECTING and error is not None and error != previous_error:
            log.warning("%s; results wait in the outbox, retrying with backoff", error)
        if self._loop.is_closed():
            return
        self._loop.call_soon_threadsafe(self._sync_connected, state)

    def _sync_connected(self, state: BrokerState) -> None:
        if state is BrokerState.CONNECTED and self.state is BrokerState.CONNECTED:
            self.connected.set()
        elif self.state is not BrokerState.CONNECTED:
            self.connected.clear()


def _resolve(future: asyncio.Future[None]) -> None:
    if not future.done():
        future.set_result(None)
