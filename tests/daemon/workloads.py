"""Importable job functions and hosted objects for the worker tests (run in child processes)."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import numpy as np


def square_sum(values: list[float]) -> float:
    return float(np.sum(np.square(values)))


def report_pid_then_sleep(pid_file: str, seconds: float, value: int) -> int:
    """Append this worker's pid to `pid_file`, sleep, return `value` (lets a test kill it)."""
    with Path(pid_file).open("a") as f:
        f.write(f"{os.getpid()}\n")
    time.sleep(seconds)
    return value


def report_pid_then_wait(pid_file: str, gate: str, value: int) -> int:
    """Append this worker's pid to `pid_file`, wait until the file `gate` exists, return
    `value`: a test kills the worker mid-job, or opens the gate, when it chooses."""
    report_pid(pid_file)
    wait_for_gate(gate)
    return value


def report_pid(pid_file: str) -> None:
    with Path(pid_file).open("a") as f:
        f.write(f"{os.getpid()}\n")


# A gate nobody opens fails the job after this long rather than hang the suite.
GATE_LIMIT_S = 60.0


def wait_for_gate(gate: str) -> None:
    deadline = time.monotonic() + GATE_LIMIT_S
    while not Path(gate).exists():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{gate} was not opened within {GATE_LIMIT_S:g} s")
        time.sleep(0.005)


def raise_value_error(message: str) -> None:
    raise ValueError(message)


def exit_with(code: int) -> None:
    os._exit(code)


def segfault_self() -> None:
    os.kill(os.getpid(), signal.SIGSEGV)
    time.sleep(5)


def return_unpicklable() -> object:
    return lambda: None


def worker_pid() -> int:
    return os.getpid()


class RunningTotal:
    """A deterministic hosted object: the actor tests check its state survives a restart."""

    def __init__(self) -> None:
        self.total = 0
        self.calls = 0

    def add(self, x: int) -> int:
        self.total += x
        self.calls += 1
        return self.total

    def add_when_released(self, x: int, pid_file: str, gate: str) -> int:
        """`add`, once the file `gate` exists; reports its pid first, so a test can kill
        the child mid-call."""
        report_pid(pid_file)
        wait_for_gate(gate)
        return self.add(x)

    def state(self) -> tuple[int, int]:
        return self.total, self.calls

    def linger(self, seconds: float, stopping_file: str | None = None) -> None:
        """Start a non-daemon thread: the child's exit then waits for it, as a polite stop does.

        With `stopping_file`, the thread creates that file once the child's main thread
        has finished (it was asked to exit and now waits for this thread): a test's
        signal that a polite stop is under way.
        """

        def stay() -> None:
            deadline = time.monotonic() + seconds
            if stopping_file is not None:
                while threading.main_thread().is_alive() and time.monotonic() < deadline:
                    time.sleep(0.005)
                Path(stopping_file).touch()
            time.sleep(max(0.0, deadline - time.monotonic()))

        threading.Thread(target=stay).start()

    def fail(self) -> None:
        raise KeyError("no such thing")


def own_niceness() -> int:
    return os.getpriority(os.PRIO_PROCESS, 0)
