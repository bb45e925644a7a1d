"""`icocal serve --simulate` as a subprocess for the benchmarks that measure a whole daemon.

Imported as `daemon_process` by the benchmarks run as scripts (benchmarks/ on the path)
and as `benchmarks.daemon_process` by those run with -m.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

import httpx


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@contextlib.contextmanager
def running_daemon(
    state_dir: Path,
    serve_args: Sequence[str],
    *,
    env: Mapping[str, str] | None = None,
    port: int | None = None,
    ready_timeout_s: float = 60.0,
    stop_timeout_s: float = 30.0,
) -> Iterator[tuple[str, subprocess.Popen[bytes]]]:
    """(base URL, process) of `icocal serve <serve_args>` on a state directory of its own,
    ready when /v1/health answers 200; the user's ICOCAL_* settings are left out (only
    `env` adds some). SIGTERM on the way out, SIGKILL if it will not stop."""
    port = free_port() if port is None else port
    child = {k: v for k, v in os.environ.items() if not k.startswith("ICOCAL_")}
    child["ICOCAL_STATE_DIR"] = str(state_dir)
    child.update(env or {})
    command = [sys.executable, "-m", "icocal", "serve", *serve_args]
    command += ["--port", str(port), "--log-level", "warning"]
    process = subprocess.Popen(command, env=child)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + ready_timeout_s
        while True:
            if process.poll() is not None:
                raise RuntimeError(f"daemon exited with {process.returncode}")
            with contextlib.suppress(httpx.HTTPError):
                if httpx.get(f"{url}/v1/health", timeout=1).status_code == 200:
                    break
            if time.monotonic() > deadline:
                raise RuntimeError(f"daemon did not come up within {ready_timeout_s:g} s")
            time.sleep(0.2)  # a benchmark's start-up, not a test: polling is fine here
        yield url, process
    finally:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(stop_timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
