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

    def slow_add(self, x: int, seconds: float) -> int:
        time.sleep(seconds)
        return self.add(x)

    def pid(self) -> int:
        return os.getpid()

    def linger(self, seconds: float) -> None:
        """Start a non-daemon thread: the child's exit then waits for it, as a polite stop does."""
        threading.Thread(target=time.sleep, args=(seconds,)).start()

    def fail(self) -> None:
        raise KeyError("no such thing")
