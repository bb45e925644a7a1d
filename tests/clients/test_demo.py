"""`icocal-ctl demo` end to end, as a new user runs it, and its clean-up on Ctrl-C."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

from tests.clients.helpers import BIN, clean_env, ctl

ROW = re.compile(r"(DEMO-\d{4})\s*│\s*(\S+)\s*│" + r"\s*([0-9.e+-]+)\s*│" * 6)
STOPPED = re.compile(r"Daemon stopped .*\(pid (\d+)\)")
STATE_DIR = re.compile(r"registry in (\S+)")
# Bounds ~10x above what a 4-device demo reaches (accel K ~7e-5, b ~5e-4 m/s^2; mag K ~1e-3,
# b ~0.025 uT; gyro bias ~3e-5 rad/s; gyro K ~2e-4), far below a broken fit (errors of order
# 1e-2 to 10; a bias-only gyro K is ~1e-2 off).
LIMITS = {
    "accel_K": 2e-3, "accel_b": 0.01, "mag_K": 0.01, "mag_b": 0.5, "gyro_bias": 1e-3,
    "gyro_K": 2e-3,
}  # fmt: skip


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


@pytest.mark.slow
def test_demo_calibrates_four_units_close_to_truth_and_stops_the_daemon() -> None:
    run = ctl(None, "demo", "--no-bell", timeout=240)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr
    rows = ROW.findall(run.stdout)
    assert [r[0] for r in rows] == ["DEMO-0001", "DEMO-0002", "DEMO-0003", "DEMO-0004"]
    for serial, _device, *errors in rows:
        for (name, limit), value in zip(LIMITS.items(), errors, strict=True):
            assert float(value) < limit, f"{serial} {name} error {value} above {limit}"
    assert "All units passed." in run.stdout
    assert run.stdout.count("accel K = [") == 4
    pid = int(STOPPED.findall(run.stdout)[-1])
    assert _gone(pid)
    state = STATE_DIR.search(run.stdout)
    assert state is not None and not Path(state.group(1)).exists()


@pytest.mark.slow
def test_ctrl_c_during_the_demo_still_stops_the_daemon() -> None:
    # Started as a shell in a terminal starts it, with SIGINT not ignored. A suite run from
    # a background job inherits SIGINT ignored, which an exec keeps: Python then installs
    # no KeyboardInterrupt handler and the Ctrl-C below is lost (the demo runs to its end).
    # A signal with a handler is reset to the default by exec, hence the handler here.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        demo = subprocess.Popen(
            [str(BIN / "icocal-ctl"), "demo", "--no-bell"],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=clean_env(COLUMNS="200", PYTHONUNBUFFERED="1"),
        )
    finally:
        signal.signal(signal.SIGINT, previous)
    assert demo.stdout is not None
    deadline = time.monotonic() + 90
    seen = ""
    while "Calibrating" not in seen and time.monotonic() < deadline:
        line = demo.stdout.readline()
        if not line:
            break
        seen += line
    assert "Calibrating" in seen, seen
    demo.send_signal(signal.SIGINT)
    rest, _ = demo.communicate(timeout=60)
    assert demo.returncode == 130, seen + rest
    pid = int(STOPPED.findall(rest)[-1])
    assert _gone(pid)
