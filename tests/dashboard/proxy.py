"""A TCP relay between the browser and the daemon that a test can cut, as a network would.

The browser talks to the relay's port; every connection is piped to the daemon. `drop_all`
shuts down every open connection at once (both directions), so the page sees what it
would see when Wi-Fi drops: a stream that ends mid-way. The relay also keeps the request
heads it relayed, so a test can read which Last-Event-ID a reconnect sent.
"""

from __future__ import annotations

import re
import socket
import threading
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from urllib.parse import urlsplit

_REQUEST_HEAD = re.compile(
    rb"(GET|POST|PUT|DELETE|PATCH|HEAD|OPTIONS) (\S+) HTTP/1\.1\r\n(.*?)\r\n\r\n", re.S
)


@dataclass
class RequestHead:
    method: str
    path: str
    headers: dict[str, str]


@dataclass
class Relay:
    upstream: tuple[str, int]
    listener: socket.socket
    heads: list[RequestHead] = field(default_factory=list)
    _open: set[socket.socket] = field(default_factory=set)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _stopping: bool = False

    @property
    def url(self) -> str:
        host, port = self.listener.getsockname()
        return f"http://{host}:{port}"

    def drop_all(self) -> int:
        """Cut every open connection; returns how many were cut."""
        with self._lock:
            victims = list(self._open)
            self._open.clear()
        for sock in victims:
            with suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
        return len(victims) // 2

    def event_stream_heads(self) -> list[RequestHead]:
        with self._lock:
            return [h for h in self.heads if h.path.split("?")[0].endswith("/events")]

    def _serve(self) -> None:
        while not self._stopping:
            try:
                client, _ = self.listener.accept()
            except OSError:
                return
            try:
                server = socket.create_connection(self.upstream)
            except OSError:
                client.close()
                continue
            with self._lock:
                self._open.update((client, server))
            threading.Thread(target=self._pipe, args=(client, server, True), daemon=True).start()
            threading.Thread(target=self._pipe, args=(server, client, False), daemon=True).start()

    def _pipe(self, src: socket.socket, dst: socket.socket, requests: bool) -> None:
        pending = b""
        try:
            while chunk := src.recv(65536):
                if requests:
                    pending = self._note_heads(pending + chunk)
                dst.sendall(chunk)
        except OSError:
            pass
        finally:
            with self._lock:
                self._open.discard(src)
                self._open.discard(dst)
            for sock in (src, dst):
                with suppress(OSError):
                    sock.shutdown(socket.SHUT_RDWR)
            src.close()

    def _note_heads(self, data: bytes) -> bytes:
        end = 0
        for match in _REQUEST_HEAD.finditer(data):
            headers = {}
            for line in match.group(3).split(b"\r\n"):
                name, _, value = line.partition(b":")
                headers[name.decode().strip().lower()] = value.decode().strip()
            with self._lock:
                self.heads.append(
                    RequestHead(match.group(1).decode(), match.group(2).decode(), headers)
                )
            end = match.end()
        return data[end:][-65536:]  # a body or a head split across reads waits for more


@contextmanager
def relay_to(url: str) -> Iterator[Relay]:
    parts = urlsplit(url)
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    listener.bind(("127.0.0.1", 0))
    listener.listen(64)
    relay = Relay((parts.hostname or "127.0.0.1", parts.port or 80), listener)
    thread = threading.Thread(target=relay._serve, name="dashboard-relay", daemon=True)
    thread.start()
    try:
        yield relay
    finally:
        relay._stopping = True
        listener.close()
        relay.drop_all()
        thread.join(timeout=5)
