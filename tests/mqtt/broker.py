"""A real Mosquitto broker per test, on a free port, and a subscriber that records what it gets.

Everything here waits on explicit signals: the broker's own "running" log line, the
subscriber's CONNACK and SUBACK, each message as it arrives (a queue with a deadline).
"""

from __future__ import annotations

import contextlib
import getpass
import queue
import shutil
import socket
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import paho.mqtt.client as mqtt
from paho.mqtt.enums import CallbackAPIVersion

WAIT_S = 60.0  # the longest any single signal may take on a loaded 2-core machine


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


class Mosquitto:
    """One broker process; `stop` and `start` again keep its port (a broker restart).

    With `persistence` the broker keeps persistent sessions and their queued QoS 1
    messages across a restart, as a plant's broker does.
    """

    def __init__(
        self,
        folder: Path,
        *,
        users: dict[str, str] | None = None,
        persistence: bool = False,
    ) -> None:
        binary = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
        if not Path(binary).exists():
            raise RuntimeError("mosquitto is not installed: scripts/bootstrap.sh installs it")
        self.binary = binary
        self.folder = folder
        self.port = free_port()
        self.process: subprocess.Popen[str] | None = None
        self.log: list[str] = []
        lines = [
            f"listener {self.port} 127.0.0.1",
            f"allow_anonymous {'false' if users else 'true'}",
            "log_dest stderr",
            "log_type error",
            "log_type warning",
            "log_type notice",
            "log_type information",
            "connection_messages true",
            # Started as root, mosquitto would switch to its own user, which cannot read
            # the test's files (the password file): stay whoever runs the tests.
            f"user {getpass.getuser()}",
        ]
        if persistence:
            lines += ["persistence true", f"persistence_location {folder}/"]
        if users:
            passwords = folder / "passwords"
            for i, (user, password) in enumerate(users.items()):
                create = ["-c"] if i == 0 else []
                subprocess.run(
                    ["mosquitto_passwd", "-b", *create, str(passwords), user, password],
                    check=True,
                    capture_output=True,
                )
            lines.append(f"password_file {passwords}")
        self.config = folder / "mosquitto.conf"
        self.config.write_text("\n".join(lines) + "\n")

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    def start(self) -> None:
        assert self.process is None, "the broker runs already"
        running = threading.Event()
        process = subprocess.Popen(
            [self.binary, "-c", str(self.config)],
            stderr=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
            text=True,
        )
        self.process = process

        def drain() -> None:
            assert process.stderr is not None
            for line in process.stderr:
                self.log.append(line.rstrip())
                if " running" in line:  # "mosquitto version 2.0.11 running"
                    running.set()
            running.set()  # it exited: start() reports that below

        self._drain = threading.Thread(target=drain, name=f"mosquitto-{self.port}", daemon=True)
        self._drain.start()
        if not running.wait(WAIT_S) or process.poll() is not None:
            self.stop()
            raise RuntimeError(f"mosquitto did not start: {self.log[-5:]}")

    def stop(self) -> None:
        process, self.process = self.process, None
        if process is None:
            return
        process.terminate()  # SIGTERM: a persistent broker saves its sessions first
        process.wait(WAIT_S)
        self._drain.join(WAIT_S)  # it reads to the end of the broker's stderr
        assert process.stderr is not None
        process.stderr.close()


@contextlib.contextmanager
def mosquitto(folder: Path, **options: object) -> Iterator[Mosquitto]:
    broker = Mosquitto(folder, **options)  # type: ignore[arg-type]
    broker.start()
    try:
        yield broker
    finally:
        broker.stop()


@dataclass(frozen=True)
class Received:
    topic: str
    payload: bytes
    retain: bool
    qos: int


class Subscriber:
    """A paho client subscribed to `topics` (QoS 1); `get` waits for the next message.

    `client_id` with `persistent=True` makes a persistent session: the broker queues
    QoS 1 messages while the subscriber is away (or the broker restarts) and paho
    reconnects by itself.
    """

    def __init__(
        self,
        port: int,
        topics: list[str],
        *,
        client_id: str = "",
        persistent: bool = False,
    ) -> None:
        self.messages: queue.Queue[Received] = queue.Queue()
        self._subscribed = threading.Event()
        self._topics = topics
        self.client = mqtt.Client(
            CallbackAPIVersion.VERSION2,
            client_id=client_id,
            clean_session=not persistent,
            protocol=mqtt.MQTTv311,
        )
        self.client.reconnect_delay_set(1, 1)
        self.client.on_connect = self._on_connect
        self.client.on_subscribe = self._on_subscribe
        self.client.on_message = self._on_message
        self.client.connect_async("127.0.0.1", port, keepalive=30)
        self.client.loop_start()
        if not self._subscribed.wait(WAIT_S):
            self.close()
            raise RuntimeError(f"no SUBACK from the broker on port {port}")

    def _on_connect(self, client: mqtt.Client, *args: object) -> None:
        client.subscribe([(t, 1) for t in self._topics])

    def _on_subscribe(self, client: mqtt.Client, *args: object) -> None:
        self._subscribed.set()

    def _on_message(self, client: mqtt.Client, userdata: object, msg: mqtt.MQTTMessage) -> None:
        self.messages.put(Received(msg.topic, bytes(msg.payload), bool(msg.retain), msg.qos))

    def get(self, timeout_s: float = WAIT_S) -> Received:
        try:
            return self.messages.get(timeout=timeout_s)
        except queue.Empty:
            raise AssertionError(f"no MQTT message within {timeout_s} s") from None

    def until(self, done: Callable[[Received], bool], timeout_s: float = 180.0) -> list[Received]:
        """Every message up to and including the first for which `done` is true."""
        got: list[Received] = []
        deadline = time.monotonic() + timeout_s
        while True:
            message = self.get(max(0.0, deadline - time.monotonic()))
            got.append(message)
            if done(message):
                return got

    def close(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()


@contextlib.contextmanager
def subscriber(port: int, topics: list[str], **options: object) -> Iterator[Subscriber]:
    sub = Subscriber(port, topics, **options)  # type: ignore[arg-type]
    try:
        yield sub
    finally:
        sub.close()
