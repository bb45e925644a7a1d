"""CPU stalls during a benchmark window, and which FIFO overflows came with them.

    .venv/bin/python benchmarks/cpu_stalls.py --probe 0    # one probe, pinned to CPU 0

A probe is a process pinned to one CPU at SCHED_FIFO 50 (above the acquisition's 10)
that sleeps 1 ms at a time and reports every wake-up that came late. On a quiet
machine it wakes within 1-3 ms; a gap of tens of milliseconds means that CPU ran
nothing at all for us, which in a virtual machine is the host running another guest
(the CPU's steal time in /proc/stat grows by as much). No schedule inside the guest
can drain a FIFO then. The real-time benchmark runs one probe per CPU beside the
daemon, polls the overflow counter and the CPUs' steal time twice a second, and counts
apart the overflows that came within a second of a stall long enough to fill a FIFO
between two polls, or of a burst of steal time that adds up to one.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

PROBE_PRIORITY = 50  # SCHED_FIFO, above hardware.acquisition_realtime_priority (10)
PROBE_SLEEP_S = 0.001
REPORT_GAP_S = 0.008  # wake-ups later than this are reported
# A FIFO holds 46 ms at 500 Hz and is drained every 20 ms: a CPU gone for 26 ms can
# overflow one (docs/hardware.md).
FIFO_FILLING_STALL_S = 0.025
OVERFLOW_POLL_S = 0.5
# The acquisition process refreshes the counters every 0.2 s and an overflow is seen at
# the first drain after the stall: an increment this long after a stall is its doing.
ATTRIBUTION_S = 1.0
USER_HZ = os.sysconf("SC_CLK_TCK")


@dataclass(frozen=True)
class Stall:
    cpu: int
    end: float  # time.monotonic() of the late wake-up
    gap_s: float


# Steal of this much on one CPU within an overflow's second also counts as the host's:
# under load the host takes the vCPUs in many 8-17 ms pieces rather than one long one
# (2026-12-18, 6 s of steal in 75 s while tests ran beside a soak). Quiet, the VM had
# about 5 ms of steal a second.
STEAL_BURST_S = 0.03


def steal_by_cpu() -> dict[int, float]:
    """Each CPU's steal time so far, seconds (proc(5): the 8th value of a cpuN line)."""
    out = {}
    for line in Path("/proc/stat").read_text().splitlines():
        name, *values = line.split()
        if name.startswith("cpu") and name[3:].isdigit():
            out[int(name[3:])] = int(values[7]) / USER_HZ
    return out


def steal_s(cpus: list[int]) -> float:
    """Steal time of `cpus` so far, seconds."""
    return sum(v for cpu, v in steal_by_cpu().items() if cpu in cpus)


def probe(cpu: int) -> None:
    """The probe process's loop: print `monotonic gap_s` for every late wake-up."""
    os.sched_setaffinity(0, {cpu})
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(PROBE_PRIORITY))
        print("policy SCHED_FIFO", flush=True)
    except OSError:
        print("policy other", flush=True)  # then a gap also counts waits for this CPU
    parent = os.getppid()
    last = time.monotonic()
    while os.getppid() == parent:  # a FIFO probe must not outlive a killed benchmark
        time.sleep(PROBE_SLEEP_S)
        now = time.monotonic()
        if now - last > REPORT_GAP_S:
            print(f"{now:.6f} {now - last:.6f}", flush=True)
        last = now


class StallWatch:
    """One probe per CPU for the duration of a `with` block; `stalls` afterwards."""

    def __init__(self) -> None:
        self.cpus = sorted(os.sched_getaffinity(0))
        self.stalls: list[Stall] = []
        self.steal_s = 0.0
        self.policy = "none"
        self._probes: list[subprocess.Popen[str]] = []
        self._readers: list[threading.Thread] = []
        self._policies: set[str] = set()

    def _read(self, cpu: int, process: subprocess.Popen[str]) -> None:
        # Read as the probe writes: a full pipe would block it, and it would stop timing.
        assert process.stdout is not None
        for line in process.stdout:
            if line.startswith("policy"):
                self._policies.add(line.split()[1])
                continue
            end, gap = line.split()
            self.stalls.append(Stall(cpu, float(end), float(gap)))

    def __enter__(self) -> StallWatch:
        self._steal0 = steal_s(self.cpus)
        for cpu in self.cpus:
            process = subprocess.Popen(
                [sys.executable, __file__, "--probe", str(cpu)], stdout=subprocess.PIPE, text=True
            )
            self._probes.append(process)
            reader = threading.Thread(target=self._read, args=(cpu, process), daemon=True)
            reader.start()
            self._readers.append(reader)
        return self

    def __exit__(self, *exc: object) -> None:
        self.steal_s = steal_s(self.cpus) - self._steal0
        for process in self._probes:
            process.terminate()
            process.wait(timeout=10)
        for reader in self._readers:
            reader.join(timeout=10)
        self.policy = ", ".join(sorted(self._policies)) or "none"

    def long(self, at_least_s: float = FIFO_FILLING_STALL_S) -> list[Stall]:
        return [s for s in self.stalls if s.gap_s >= at_least_s]


class OverflowTimeline:
    """The overflow counter every OVERFLOW_POLL_S, from a thread, inside a `with`."""

    def __init__(self, read: Callable[[], float]) -> None:
        self._read = read
        self.points: list[tuple[float, float]] = []
        self.steal: list[tuple[float, dict[int, float]]] = []  # (time, steal_by_cpu)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.steal.append((time.monotonic(), steal_by_cpu()))
            with contextlib.suppress(Exception):  # a slow answer is one point fewer
                self.points.append((time.monotonic(), self._read()))
            self._stop.wait(OVERFLOW_POLL_S)

    def __enter__(self) -> OverflowTimeline:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        with contextlib.suppress(Exception):
            self.points.append((time.monotonic(), self._read()))

    def _stolen(self, t0: float, t1: float) -> bool:
        """Whether one CPU lost STEAL_BURST_S or more to the host between t0 and t1."""
        inside = [by_cpu for t, by_cpu in self.steal if t0 <= t <= t1]
        if len(inside) < 2:
            return False
        first, last = inside[0], inside[-1]
        return any(last[cpu] - first.get(cpu, last[cpu]) >= STEAL_BURST_S for cpu in last)

    def split(self, stalls: list[Stall]) -> tuple[float, float]:
        """(overflows within ATTRIBUTION_S after a stall or a burst of steal, the others)."""
        near = other = 0.0
        for (t0, n0), (t1, n1) in zip(self.points, self.points[1:], strict=False):
            if n1 <= n0:
                continue
            after_stall = any(t0 - ATTRIBUTION_S <= s.end <= t1 for s in stalls)
            if after_stall or self._stolen(t0 - ATTRIBUTION_S, t1):
                near += n1 - n0
            else:
                other += n1 - n0
        return near, other


def spin(cpu: int) -> None:
    """A keep-awake process's loop: busy on one CPU at SCHED_IDLE, below every thread
    that wants that CPU, so the CPU is never idle and its vCPU never halts."""
    os.sched_setaffinity(0, {cpu})
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    parent = os.getppid()
    while os.getppid() == parent:  # ends with the benchmark, even a killed one
        for _ in range(100_000):
            pass


@contextlib.contextmanager
def cpus_kept_awake() -> Iterator[None]:
    """One SCHED_IDLE spinner per CPU for the duration of a `with` block.

    In a virtual machine an idle vCPU halts and the host may run something else on it;
    the wake-up that a timer or another CPU's message needs then waits for the host,
    and steal time does not always show it. On the 2-CPU VM of 2026-12-18 the real-time
    window had overflows in 8 of 21 runs without spinners, and in none of 16 with these
    or the probes (docs/hardware.md). A SCHED_IDLE thread runs only when nothing else
    wants the CPU, so the daemon's processes lose nothing to them; on a Raspberry Pi,
    whose idle cores wake at once, they are not needed.
    """
    spinners = [
        subprocess.Popen([sys.executable, __file__, "--spin", str(cpu)])
        for cpu in sorted(os.sched_getaffinity(0))
    ]
    try:
        yield
    finally:
        for process in spinners:
            process.terminate()
            process.wait(timeout=10)


@contextlib.contextmanager
def watching(read_overflows: Callable[[], float]) -> Iterator[tuple[StallWatch, OverflowTimeline]]:
    with StallWatch() as watch, OverflowTimeline(read_overflows) as timeline:
        yield watch, timeline


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    role = parser.add_mutually_exclusive_group(required=True)
    role.add_argument("--probe", type=int, metavar="CPU", help="time wake-ups on CPU")
    role.add_argument("--spin", type=int, metavar="CPU", help="keep CPU busy at SCHED_IDLE")
    args = parser.parse_args()
    if args.spin is not None:
        spin(args.spin)
    else:
        probe(args.probe)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
