"""Run an ASGI app under a real uvicorn server on 127.0.0.1 for the length of a `with` block."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import uvicorn

STARTUP_TIMEOUT_S = 30.0


@contextmanager
def live_server(app: Any, *, timeout_s: float = STARTUP_TIMEOUT_S) -> Iterator[str]:
    """Yield the base URL (``http://127.0.0.1:PORT``) of `app` served on an ephemeral port.

    The lifespan runs for real. Raises RuntimeError if the server does not come
    up (e.g. the lifespan failed). On exit the server drains and the lifespan's
    shutdown half runs before this returns.
    """
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    config = uvicorn.Config(
        app, lifespan="on", log_level="warning", timeout_graceful_shutdown=5, ws="none"
    )
    server = uvicorn.Server(config)
    failure: list[SystemExit] = []

    def serve() -> None:
        try:
            server.run(sockets=[sock])
        except SystemExit as exc:  # uvicorn exits with 3 when the lifespan startup fails
            failure.append(exc)

    thread = threading.Thread(target=serve, name=f"live-server-{port}", daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + timeout_s
        while not server.started:
            if not thread.is_alive():
                code = failure[0].code if failure else None
                raise RuntimeError(f"live server exited during startup (exit code {code})")
            if time.monotonic() > deadline:
                raise RuntimeError(f"live server did not start within {timeout_s:g} s")
            time.sleep(0.01)
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=timeout_s)
        sock.close()
        if thread.is_alive():
            raise RuntimeError("live server did not shut down")
