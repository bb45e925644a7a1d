"""`icocal serve` as a real subprocess: the bind rule, settings errors, and a real start/stop."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx


def clean_env(tmp_path: Path) -> dict[str, str]:
    env = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith("ICOCAL_") and k not in ("CREDENTIALS_DIRECTORY", "NOTIFY_SOCKET")
    }
    env["STATE_DIRECTORY"] = str(tmp_path / "state")
    return env


def serve(tmp_path: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "icocal", "serve", *args],
        env=clean_env(tmp_path),
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def test_public_host_without_tokens_is_refused_in_one_line(tmp_path: Path) -> None:
    result = serve(tmp_path, "--host", "0.0.0.0")
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("icocal serve: refusing to listen on '0.0.0.0'")
    assert "token" in lines[0]


def test_settings_errors_are_one_line_naming_the_key(tmp_path: Path) -> None:
    config = tmp_path / "c.toml"
    config.write_text("[server]\nprot = 1\n")
    result = serve(tmp_path, "--config", str(config))
    assert result.returncode == 2
    assert result.stderr.strip() == "icocal serve: invalid settings: unknown key 'server.prot'"


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def test_serve_answers_health_and_stops_cleanly_on_sigterm(tmp_path: Path) -> None:
    port = free_port()
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "icocal",
            "serve",
            "--port",
            str(port),
            "--simulate",
            "4",
            "--speed",
            "5",
            "--log-level",
            "info",
        ],
        env=clean_env(tmp_path),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 30
        info = None
        while time.monotonic() < deadline and process.poll() is None:
            try:
                info = httpx.get(f"http://127.0.0.1:{port}/v1/info", timeout=1).json()
                break
            except httpx.TransportError:
                time.sleep(0.1)
        assert info is not None, process.stderr.read() if process.stderr else ""
        assert info["simulation"] == {"enabled": True, "devices": 4, "speed": 5.0}
        health = httpx.get(f"http://127.0.0.1:{port}/v1/health").json()
        assert health["resources"] == [
            "registry",
            "read_threads",
            "unit_cache",
            "workers",
            "hardware",
            "acquisition",
            "sessions",
        ]
        devices = httpx.get(f"http://127.0.0.1:{port}/v1/devices").json()
        assert [d["id"] for d in devices] == [
            "i2c-1/0x68",
            "i2c-1/0x69",
            "i2c-2/0x68",
            "i2c-2/0x69",
        ]
        process.send_signal(signal.SIGTERM)
        # uvicorn re-raises the signal after a graceful shutdown; systemd counts
        # death by SIGTERM as a clean stop.
        assert process.wait(timeout=20) in (0, -signal.SIGTERM)
        assert process.stderr is not None
        assert "Application shutdown complete" in process.stderr.read()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        for stream in (process.stdout, process.stderr):
            if stream is not None:
                stream.close()
