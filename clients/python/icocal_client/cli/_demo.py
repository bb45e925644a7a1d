"""`icocal-ctl demo`: a whole calibration on a simulated bench, start to finish.

Starts `icocal serve --simulate N` on a free loopback port with a throw-away
state directory (so the registry is a fresh embedded SQLite file), calibrates
every device through the client with the live display, compares each fit with
the simulator's ground truth, and always stops the daemon again: on success,
on error, on Ctrl-C and on SIGTERM.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from types import FrameType
from typing import Any

from rich.console import Console
from rich.table import Table

from icocal_client._client import Client
from icocal_client._exceptions import TransportError, UnavailableError
from icocal_client._models import Session, SessionDevice, SimulatedDevice
from icocal_client.cli._commands import positive, session_exit
from icocal_client.cli._exit import CtlError, ExitCode
from icocal_client.cli._render import parameters_view, print_json, results_view
from icocal_client.cli._watch import watch_live

STARTUP_TIMEOUT_S = 90.0  # a cold start imports numpy/scipy and starts worker processes
STOP_TIMEOUT_S = 15.0
LOG_TAIL_LINES = 20


def daemon_command() -> list[str]:
    """How to run the server: its console script next to this Python, on PATH, or -m."""
    here = Path(sys.executable).parent / "icocal"
    if here.exists():
        return [str(here)]
    found = shutil.which("icocal")
    if found:
        return [found]
    if importlib.util.find_spec("icocal") is not None:
        return [sys.executable, "-m", "icocal"]
    raise CtlError(
        "the demo runs the icocal daemon, which is not installed here; "
        "install it (pip install -e . in the icocal repository) or run scripts/demo"
    )


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _daemon_env(state_dir: Path) -> dict[str, str]:
    # The user's own ICOCAL_* settings (tokens, a PostgreSQL URL, ...) must not leak in:
    # the demo always runs the embedded default.
    env = {k: v for k, v in os.environ.items() if not k.startswith("ICOCAL_")}
    env.pop("CREDENTIALS_DIRECTORY", None)
    env.pop("NOTIFY_SOCKET", None)
    env["ICOCAL_STATE_DIR"] = str(state_dir)
    return env


def stop_daemon(process: subprocess.Popen[bytes], timeout_s: float = STOP_TIMEOUT_S) -> int:
    """SIGTERM, wait, SIGKILL if it will not go; returns the exit status."""
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            return process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
    return process.wait()


@contextlib.contextmanager
def running_daemon(
    devices: int, speed: float, console: Console, seed: int | None = None
) -> Iterator[tuple[str, subprocess.Popen[bytes]]]:
    """Yield (base URL, process) of a simulated daemon; stop it however the block ends."""
    command = daemon_command()
    with tempfile.TemporaryDirectory(prefix="icocal-demo-") as tmp:
        state = Path(tmp)
        port = free_port()
        args = [
            *command, "serve", "--simulate", str(devices), "--speed", f"{speed:g}",
            "--host", "127.0.0.1", "--port", str(port), "--log-level", "warning",
        ]  # fmt: skip
        env = _daemon_env(state)
        if seed is not None:
            env["ICOCAL_SIMULATION__SEED"] = str(seed)
        log_path = state / "daemon.log"
        console.print(f"Starting the daemon: {' '.join(args[len(command) - 1 :])}")
        console.print(f"  state and SQLite registry in {state} (deleted afterwards)")
        with log_path.open("wb") as log:
            # Own session: a Ctrl-C in the terminal reaches only us, and we stop the daemon.
            process = subprocess.Popen(
                args, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=tmp,
                start_new_session=True,
            )  # fmt: skip
        try:
            url = f"http://127.0.0.1:{port}"
            _wait_ready(url, process, log_path)
            yield url, process
        finally:
            code = stop_daemon(process)
            how = "by SIGTERM" if code == -signal.SIGTERM else f"with status {code}"
            # uvicorn re-raises the SIGTERM after its graceful shutdown, hence "by SIGTERM".
            console.print(f"Daemon stopped {how} (pid {process.pid}).")


def _wait_ready(url: str, process: subprocess.Popen[bytes], log_path: Path) -> None:
    started = time.monotonic()
    with Client(url, timeout_s=2.0) as client:
        while True:
            if process.poll() is not None:
                tail = log_path.read_text(errors="replace").splitlines()[-LOG_TAIL_LINES:]
                raise CtlError(
                    f"the daemon exited with status {process.returncode} during startup:\n"
                    + "\n".join(tail),
                    ExitCode.ERROR,
                )
            try:
                client.health()
                return
            except (TransportError, UnavailableError):
                if time.monotonic() - started > STARTUP_TIMEOUT_S:
                    raise CtlError(
                        f"the daemon was not ready within {STARTUP_TIMEOUT_S:g} s", ExitCode.ERROR
                    ) from None
                time.sleep(0.2)


def _vector_diff(a: Sequence[float], b: Sequence[float]) -> float:
    return max(abs(x - y) for x, y in zip(a, b, strict=True))


def _matrix_diff(a: Sequence[Sequence[float]], b: Sequence[Sequence[float]]) -> float:
    return max(_vector_diff(x, y) for x, y in zip(a, b, strict=True))


def truth_errors(device: SessionDevice, truth: SimulatedDevice) -> dict[str, float | None]:
    """Largest element error of K and b per sensor; the gyro's bias (and K) error."""
    out: dict[str, float | None] = {
        "accel_K": None, "accel_b": None, "mag_K": None, "mag_b": None, "gyro_bias": None,
        "gyro_K": None,
    }  # fmt: skip
    for r in device.results:
        if r.K is None or r.b is None:
            continue
        if r.sensor in ("accel", "mag"):
            t = truth.accel if r.sensor == "accel" else truth.mag
            out[f"{r.sensor}_K"] = _matrix_diff(r.K, t.K)
            out[f"{r.sensor}_b"] = _vector_diff(r.b, t.b)
        else:
            # calibrated = raw + b, so the bias a still gyro reads is -b.
            out["gyro_bias"] = _vector_diff([-v for v in r.b], truth.gyro_bias)
            if r.model != "bias" and truth.gyro is not None:
                out["gyro_K"] = _matrix_diff(r.K, truth.gyro.K)
    return out


def _errors_table(session: Session, errors: dict[str, dict[str, float | None]]) -> Table:
    table = Table(
        title="Error against the simulator's ground truth (largest element)",
        title_justify="left",
    )
    columns = (
        ("accel_K", "accel |K-Kt|"),
        ("accel_b", "accel |b-bt| m/s²"),
        ("mag_K", "mag |K-Kt|"),
        ("mag_b", "mag |b-bt| µT"),
        ("gyro_bias", "gyro |bias-bt| rad/s"),
        ("gyro_K", "gyro |K-Kt|"),
    )
    table.add_column("serial", no_wrap=True)
    table.add_column("device", no_wrap=True)
    for _, title in columns:
        table.add_column(title, justify="right", no_wrap=True)
    for dev in session.devices:
        row = errors.get(dev.device_id, {})
        cells = [f"{row[k]:.2e}" if row.get(k) is not None else "-" for k, _ in columns]
        table.add_row(dev.serial, dev.device_id, *cells)
    return table


def _raise_interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def run_demo(args: argparse.Namespace, out: Console) -> int:
    # SIGTERM (e.g. from a CI timeout) unwinds like Ctrl-C, so the daemon is stopped too.
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    info = Console(stderr=True) if args.json else out
    try:
        with running_daemon(args.devices, args.speed, info, args.seed) as (url, process):
            with Client(url) as client:
                devices = [d for d in client.devices() if d.status == "ok"]
                if not devices:
                    raise CtlError("the simulated bench reported no working device", ExitCode.ERROR)
                serials = {d.id: f"DEMO-{i:04d}" for i, d in enumerate(devices, start=1)}
                info.print(
                    f"Calibrating {len(serials)} units (accel, gyro, mag), hold {args.hold:g} s, "
                    f"simulated time x{args.speed:g}; the virtual operator turns the fixture."
                )
                session = client.create_session(serials, hold_s=args.hold)
                if args.json:
                    final = client.wait_session(session.id)
                else:
                    final = watch_live(client, session, out, bell=not args.no_bell)
                truth = {t.device_id: t for t in client.simulation_devices()}
            errors = {
                d.device_id: truth_errors(d, truth[d.device_id])
                for d in final.devices
                if d.device_id in truth
            }
            if args.json:
                print_json(
                    out,
                    {
                        "session": final.model_dump(mode="json"),
                        "errors": errors,
                        "daemon_pid": process.pid,
                        "passed": final.passed,
                    },
                )
            else:
                out.print(parameters_view(final))
                out.print(results_view(final))
                out.print(_errors_table(final, errors))
        return session_exit(final)
    finally:
        signal.signal(signal.SIGTERM, previous)


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    p = sub.add_parser(
        "demo",
        parents=[common],
        help="start a simulated daemon, calibrate 4 units live, compare with truth, stop",
    )
    p.add_argument("--devices", type=int, default=4, choices=range(1, 9), metavar="N",
                   help="simulated IMUs, 1-8 (default 4)")  # fmt: skip
    p.add_argument("--speed", type=positive, default=10.0, metavar="X",
                   help="simulated seconds per wall second (default 10)")  # fmt: skip
    p.add_argument("--hold", type=positive, default=2.0, metavar="S",
                   help="hold time per face in simulated seconds (default 2)")  # fmt: skip
    p.add_argument("--seed", type=int, default=None, help="simulation seed (default the daemon's)")
    p.add_argument("--json", action="store_true", help="a JSON summary on stdout, no live view")
    p.add_argument("--no-bell", action="store_true", help="no terminal bell on a capture")
    p.set_defaults(run=run_demo)
