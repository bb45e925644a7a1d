"""Helpers for the client tests: a real `icocal serve` subprocess and icocal-ctl runs."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from icocal_client import Client, Session

BIN = Path(sys.executable).parent
STARTUP_TIMEOUT_S = 60.0
SPEED = 10


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ICOCAL_")}
    for name in ("CREDENTIALS_DIRECTORY", "STATE_DIRECTORY", "NOTIFY_SOCKET"):
        env.pop(name, None)
    env.update(extra)
    return env


@dataclass
class Daemon:
    url: str
    process: subprocess.Popen[bytes]
    log: Path


def start_daemon(state_dir: Path, devices: int, **env: str) -> Daemon:
    port = free_port()
    log = state_dir / "daemon.log"
    command = [str(BIN / "icocal"), "serve", "--simulate", str(devices), "--speed", str(SPEED)]
    with log.open("wb") as out:
        process = subprocess.Popen(
            [*command, "--port", str(port), "--log-level", "warning"],
            stdout=out,
            stderr=subprocess.STDOUT,
            env=clean_env(ICOCAL_STATE_DIR=str(state_dir), **env),
        )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    with Client(url, timeout_s=2) as client:
        while True:
            if process.poll() is not None:
                raise RuntimeError(f"daemon exited during startup:\n{log.read_text()}")
            try:
                client.health()
                break
            except Exception:
                if time.monotonic() > deadline:
                    process.kill()
                    raise
                time.sleep(0.2)
    return Daemon(url, process, log)


def stop_daemon(daemon: Daemon) -> None:
    daemon.process.send_signal(signal.SIGTERM)
    try:
        daemon.process.wait(20)
    except subprocess.TimeoutExpired:
        daemon.process.kill()
        daemon.process.wait()
        raise AssertionError("the daemon ignored SIGTERM for 20 s") from None


def quick_session(
    client: Client, devices: dict[str, str], *, faces: int = 12, wait: bool = True
) -> Session:
    """A short accepted accel+gyro session (about 4 s at speed 10)."""
    session = client.create_session(
        devices, sensors=["accel", "gyro"], faces_required=faces, hold_s=0.5
    )
    return client.wait_session(session.id) if wait else session


def ctl(
    url: str | None, *args: str, env: dict[str, str] | None = None, timeout: float = 120
) -> subprocess.CompletedProcess[str]:
    """Run icocal-ctl as a subprocess, as a line script would."""
    extra = {"COLUMNS": "200", "ICOCAL_URL": url} if url else {"COLUMNS": "200"}
    return subprocess.run(
        [str(BIN / "icocal-ctl"), *args],
        capture_output=True,
        text=True,
        env=clean_env(**extra, **(env or {})),
        timeout=timeout,
        check=False,
    )


def json_lines(text: str) -> Sequence[dict[str, object]]:
    return [json.loads(line) for line in text.splitlines() if line.strip()]


class CuttingRelay:
    """A real TCP relay to the daemon that breaks event streams part-way.

    The first `cuts` connections whose request asks for an event stream are closed
    after `cut_after` bytes of the answer, the way a flaky network or a restarting
    proxy would. Everything else is passed through untouched.
    """

    def __init__(self, target_port: int, cuts: int, cut_after: int = 4000) -> None:
        self.target_port, self.cuts, self.cut_after = target_port, cuts, cut_after
        self.cut_count = 0
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.url = f"http://127.0.0.1:{self._listener.getsockname()[1]}"
        self._lock = threading.Lock()
        threading.Thread(target=self._accept, daemon=True).start()

    def close(self) -> None:
        self._listener.close()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self._listener.accept()
            except OSError:
                return
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        upstream = socket.create_connection(("127.0.0.1", self.target_port))
        # Per connection: clients keep connections alive, so the events request may be
        # the second one on a connection. The pump marks when it passes one through.
        state = {"cut": False, "sent": 0}
        threading.Thread(target=self._pump, args=(conn, upstream, state), daemon=True).start()
        try:
            while data := upstream.recv(65536):
                if state["cut"] and state["sent"] + len(data) > self.cut_after:
                    conn.sendall(data[: self.cut_after - int(state["sent"])])
                    break
                conn.sendall(data)
                state["sent"] += len(data)
        except OSError:
            pass
        finally:
            # shutdown() first: a plain close() would not wake the pump thread's recv,
            # and the half-dead socket would keep the client waiting.
            for sock in (conn, upstream):
                with contextlib.suppress(OSError):
                    sock.shutdown(socket.SHUT_RDWR)
                sock.close()

    def _pump(self, src: socket.socket, dst: socket.socket, state: dict[str, int]) -> None:
        try:
            while data := src.recv(65536):
                if b"/events" in data.split(b"\r\n", 1)[0]:
                    with self._lock:
                        if self.cut_count < self.cuts:
                            self.cut_count += 1
                            state["cut"], state["sent"] = True, 0
                dst.sendall(data)
        except OSError:
            pass
