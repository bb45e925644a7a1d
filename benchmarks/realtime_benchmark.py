"""The daemon on a real clock: FIFO overflows and samples from its own /metrics.

    .venv/bin/python benchmarks/realtime_benchmark.py                 # 16 devices, 60 s
    .venv/bin/python benchmarks/realtime_benchmark.py --seconds 20    # shorter
    .venv/bin/python benchmarks/realtime_benchmark.py --soak 3600     # 8 devices, 1 hour

Real-time run (issue 14, part 2): `icocal serve --simulate 16 --realtime` (16 devices
on 8 buses, 500 Hz, chips on the wall clock, every transfer taking its 400 kHz bus
time) while a session collects on all devices and the API is offered 200 GET/s.
Measured over the window: samples read (icocal_samples_total) against 500 Hz x
devices x seconds, FIFO overflows (icocal_fifo_overflows_total), drains that found a
FIFO at least 3/4 full (icocal_fifo_near_full_total: how close the schedule ran), the
host's steal time and the overflows within a second of a burst of it, the daemon's CPU
time and, apart, that of its acquisition process (`icocal-acq`: the buses, drivers and
bus threads) and of the simulated bench's own process (`icocal-sim`: on a real bench the
chips do that work), request latency. The named baseline, in the same run:
the same daemon with paced simulated time (`--speed 1`, no --realtime), where a FIFO
cannot overflow by construction and the sample rate shows how much the pacing slowed
time instead.

Targets: 0 overflows and >= 99 % of the expected samples. On a shared machine the
figures depend on the load of other jobs: the table prints the load average. In a
virtual machine an idle vCPU halts, and the host can be slow to wake it: --keep-cpus-awake
runs a SCHED_IDLE spinner per CPU, which takes nothing from the daemon and keeps the
vCPUs from halting (cpu_stalls.cpus_kept_awake).

Acquisition only (--acquisition-only): the same 16 devices on the realtime bench process,
drained by the acquisition process alone (no daemon, no API, no sessions, no load): the
most the daemon's acquisition can get on this machine.

Soak (--soak S): 8 devices --realtime, back-to-back sessions (hold 1 s) for S
seconds with 50 GET/s, resident memory of the daemon and its worker processes
sampled every 30 s; targets: growth under 5 %, 0 errors, every session completed
and its calibrations stored (fetched back per unit).
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import contextlib
import os
import platform
import re
import subprocess
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import httpx
import numpy as np
from api_benchmark import offer_load
from cpu_stalls import (
    FIFO_FILLING_STALL_S,
    OverflowTimeline,
    cpus_kept_awake,
    steal_s,
    watching,
)
from daemon_process import running_daemon

from icocal import __version__

RATE_HZ = 500.0  # the daemon's default sample rate
REALTIME_DEVICES = 16  # two per bus: 8 buses
SOAK_DEVICES = 8
API_RATE = 200.0  # requests/s during the real-time window (issue 14)
SOAK_API_RATE = 50.0
SOAK_SESSION_TIMEOUT_S = 300.0  # a session that cannot finish ends and counts as not stored
TARGET_SAMPLE_SHARE = 0.99
SOAK_MEMORY_GROWTH = 0.05
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")
# Settings the daemon under test gets (--acquisition-nice); running_daemon passes no
# other ICOCAL_* variable through.
DAEMON_ENV: dict[str, str] = {}
SIM_PROCESS_NAME = "icocal-sim"  # icocal.hardware.sim.process names its child so
ACQ_PROCESS_NAME = "icocal-acq"  # and icocal.daemon.acquisition_process its own
# /proc/PID/comm prefix -> role in the soak's memory table (the kernel keeps 15 bytes of
# the names icocal.daemon.workers gives its processes: icocal-fit-N, icocal-segmenter-ID).
PROCESS_ROLES = (
    (SIM_PROCESS_NAME, SIM_PROCESS_NAME),
    (ACQ_PROCESS_NAME, ACQ_PROCESS_NAME),
    ("icocal-fit", "fit workers"),
    ("icocal-segment", "segmenters"),
)
SOAK_WARM_S = 300.0  # memory growth is taken from the first sample after this


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS  # utime + stime


def scheduling(pid: int) -> str:
    """How `pid`'s threads are scheduled, e.g. "SCHED_FIFO 10" or "nice -10", each
    distinct setting once (proc(5): fields 19 nice, 40 rt_priority, 41 policy)."""
    seen = set()
    for stat in Path(f"/proc/{pid}/task").glob("*/stat"):
        with contextlib.suppress(OSError):
            fields = stat.read_text().rsplit(")", 1)[1].split()  # fields[0] is field 3
            policy, rt_priority, nice = int(fields[38]), int(fields[37]), int(fields[16])
            seen.add(f"SCHED_FIFO {rt_priority}" if policy == os.SCHED_FIFO else f"nice {nice}")
    return ", ".join(sorted(seen)) or "gone"


@dataclass
class Daemon:
    url: str
    process: subprocess.Popen[bytes]

    def metrics(self) -> tuple[float, float]:
        """(samples, FIFO overflows) summed over all devices."""
        samples, overflows, _ = self.fifo_metrics()
        return samples, overflows

    def fifo_metrics(self) -> tuple[float, float, float]:
        """(samples, FIFO overflows, drains that found a FIFO near full), all devices."""
        text = httpx.get(f"{self.url}/metrics", timeout=30).text

        def total(name: str) -> float:
            return sum(float(v) for v in re.findall(rf"^{name}\{{[^}}]*\}} (\S+)$", text, re.M))

        return (
            total("icocal_samples_total"),
            total("icocal_fifo_overflows_total"),
            total("icocal_fifo_near_full_total"),
        )

    def _family(self) -> list[int]:
        """The daemon and every process below it (the workers and the simulated bench
        come from a fork server, so they are its grandchildren)."""
        parent: dict[int, int] = {}
        for stat in Path("/proc").glob("[0-9]*/stat"):
            with contextlib.suppress(OSError, IndexError, ValueError):
                fields = stat.read_text().rsplit(")", 1)[1].split()
                parent[int(stat.parent.name)] = int(fields[1])
        family = {self.process.pid}
        grew = True
        while grew:
            below = {pid for pid, ppid in parent.items() if ppid in family} - family
            family |= below
            grew = bool(below)
        return sorted(family)

    def cpu_s(self) -> float:
        """CPU seconds of the daemon's own process."""
        return _cpu_s(self.process.pid)

    def child_cpu_s(self, name: str) -> float:
        """CPU seconds of the daemon's process called `name`, 0 if there is none:
        `icocal-sim` (on a real bench the chips do that work), `icocal-acq`."""
        for pid in self._family():
            with contextlib.suppress(OSError):
                if Path(f"/proc/{pid}/comm").read_text().strip() == name:
                    return _cpu_s(pid)
        return 0.0

    def child_scheduling(self, name: str) -> str:
        """`scheduling` of the daemon's process called `name`."""
        for pid in self._family():
            with contextlib.suppress(OSError):
                if Path(f"/proc/{pid}/comm").read_text().strip() == name:
                    return scheduling(pid)
        return "none"

    def rss_mib(self) -> dict[str, float]:
        """Resident memory of the daemon and each process below it, MiB, by role
        (`process_role`): the fit workers and the segmenters are summed per role."""
        out: dict[str, float] = {}
        for pid in self._family():
            with contextlib.suppress(OSError):
                role = process_role(pid, daemon_pid=self.process.pid)
                for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                    if line.startswith("VmRSS:"):
                        out[role] = out.get(role, 0.0) + int(line.split()[1]) / 1024.0
        return out


def process_role(pid: int, *, daemon_pid: int) -> str:
    """What one process of the daemon's family is: the workers name themselves in
    /proc/PID/comm (icocal.daemon.workers.child), the fork server and the resource
    tracker are told by their command line."""
    if pid == daemon_pid:
        return "daemon"
    comm = Path(f"/proc/{pid}/comm").read_text().strip()
    for prefix, role in PROCESS_ROLES:
        if comm.startswith(prefix):
            return role
    cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    if "forkserver" in cmdline:
        return "fork server"
    if "resource_tracker" in cmdline:
        return "resource tracker"
    return f"other ({comm})"


@contextlib.contextmanager
def daemon(state_dir: Path, devices: int, *, realtime: bool) -> Iterator[Daemon]:
    serve = ["--simulate", str(devices), *(["--realtime"] if realtime else ["--speed", "1"])]
    with running_daemon(
        state_dir, serve, env=DAEMON_ENV, ready_timeout_s=120, stop_timeout_s=60
    ) as (url, p):
        yield Daemon(url, p)


def start_session(
    url: str, tag: str, hold_s: float | None = None, timeout_s: float | None = None
) -> tuple[str, dict[str, str]]:
    devices = [d["id"] for d in httpx.get(f"{url}/v1/devices", timeout=30).json()]
    serials = {d: f"{tag}-{i}" for i, d in enumerate(devices)}
    body: dict[str, object] = {
        "devices": [{"device_id": d, "serial": s} for d, s in serials.items()]
    }
    if hold_s is not None:
        body["hold_s"] = hold_s
    if timeout_s is not None:
        body["timeout_s"] = timeout_s
    deadline = time.monotonic() + 60
    while (response := httpx.post(f"{url}/v1/sessions", json=body, timeout=60)).status_code == 409:
        # the previous session's devices are released just after it ends
        if time.monotonic() > deadline:
            raise RuntimeError(f"devices stayed busy: {response.text}")
        time.sleep(0.5)
    response.raise_for_status()
    return str(response.json()["id"]), serials


def session_state(url: str, session_id: str) -> str:
    return str(httpx.get(f"{url}/v1/sessions/{session_id}", timeout=30).json()["state"])


def wait_collecting(url: str, session_id: str) -> None:
    deadline = time.monotonic() + 60
    while session_state(url, session_id) != "collecting":
        if time.monotonic() > deadline:
            raise RuntimeError("session did not start collecting")
        time.sleep(0.1)


@dataclass(frozen=True)
class Window:
    mode: str
    seconds: float
    samples: float
    overflows: float
    near_full: float  # drains that found a FIFO at least 3/4 full (late, nothing lost)
    cpu_share: float  # of one core
    acq_cpu_share: float  # the acquisition process, of one core
    sim_cpu_share: float  # the simulated bench's own process, of one core
    requests: int
    errors: int
    p99_ms: float
    load: float
    acq_scheduling: str = ""  # the acquisition and bench processes' (`scheduling`)
    stalls: int = 0  # CPU stalls of FIFO_FILLING_STALL_S or more (cpu_stalls)
    longest_stall_ms: float = 0.0
    steal_s: float = 0.0  # all CPUs' steal time over the window
    overflows_near_stalls: float = 0.0  # within ATTRIBUTION_S after such a stall
    probe_policy: str = ""

    @property
    def share(self) -> float:
        return self.samples / (REALTIME_DEVICES * RATE_HZ * self.seconds)


def measure(
    seconds: float, *, realtime: bool, hold_s: float | None = None, watch_cpus: bool = False
) -> Window:
    mode = "realtime" if realtime else "paced (baseline)"
    with (
        tempfile.TemporaryDirectory(prefix="icocal-rt-") as tmp,
        daemon(Path(tmp), REALTIME_DEVICES, realtime=realtime) as d,
    ):
        time.sleep(3.0)  # past start-up: the first drains after initialisation
        session_id, _ = start_session(d.url, "RT", hold_s=hold_s)
        wait_collecting(d.url, session_id)
        samples0, overflows0, near_full0 = d.fifo_metrics()
        cpu0, t0 = d.cpu_s(), time.monotonic()
        acq0, sim0 = d.child_cpu_s(ACQ_PROCESS_NAME), d.child_cpu_s(SIM_PROCESS_NAME)
        # The probes cost 5-10 points of every process's CPU on 2 CPUs (2026-12-18), so
        # they run only when asked for: they explain a window, they are not part of it.
        # Without probes the overflow counter and each CPU's steal are still polled
        # (cheap, as in the soak), so that every window says how much the host took.
        watched = watching(lambda: d.metrics()[1]) if watch_cpus else None
        timeline = OverflowTimeline(lambda: d.metrics()[1]) if not watch_cpus else None
        cpus = sorted(os.sched_getaffinity(0))
        steal0 = steal_s(cpus)
        with watched or contextlib.nullcontext() as probes, timeline or contextlib.nullcontext():
            latencies, errors = asyncio.run(offer_load(d.url, ["/v1/devices"], API_RATE, seconds))
        samples1, overflows1, near_full1 = d.fifo_metrics()
        stolen = steal_s(cpus) - steal0
        long_stalls = probes[0].long() if probes is not None else []
        near_stalls = probes[1].split(long_stalls)[0] if probes is not None else 0.0
        if timeline is not None:
            near_stalls = timeline.split([])[0]
        elapsed = time.monotonic() - t0
        cpu = d.cpu_s() - cpu0
        acq_cpu = d.child_cpu_s(ACQ_PROCESS_NAME) - acq0
        sim_cpu = d.child_cpu_s(SIM_PROCESS_NAME) - sim0
        scheduled = ", ".join(
            f"{name} {d.child_scheduling(name)}" for name in (ACQ_PROCESS_NAME, SIM_PROCESS_NAME)
        )
        still = session_state(d.url, session_id)
        if still != "collecting":
            print(f"note: the session was {still!r} at the end of the {mode} window")
    return Window(
        mode,
        elapsed,
        samples1 - samples0,
        overflows1 - overflows0,
        near_full1 - near_full0,
        cpu / elapsed,
        acq_cpu / elapsed,
        sim_cpu / elapsed,
        len(latencies),
        errors,
        float(np.percentile(np.array(latencies) * 1000.0, 99)) if latencies else float("nan"),
        os.getloadavg()[0],
        scheduled,
        len(long_stalls),
        max((st.gap_s for st in probes[0].stalls), default=0.0) * 1000.0 if probes else 0.0,
        stolen,
        near_stalls,
        probes[0].policy if probes is not None else "",
    )


def print_windows(windows: list[Window]) -> None:
    print(
        f"\n{REALTIME_DEVICES} devices on {REALTIME_DEVICES // 2} buses at {RATE_HZ:g} Hz, "
        f"a session collecting, {API_RATE:g} GET /v1/devices per s offered"
    )
    head = (
        f"{'mode':<18}{'s':>6}{'samples':>10}{'of expected':>12}{'FIFO ovf':>9}{'3/4 full':>9}"
        f"{'CPU':>7}{'acq CPU':>8}{'sim CPU':>8}{'req':>7}{'err':>5}{'p99 ms':>8}{'load 1m':>9}"
    )
    print(head)
    print("-" * len(head))
    for w in windows:
        print(
            f"{w.mode:<18}{w.seconds:>6.1f}{w.samples:>10.0f}{w.share:>11.1%} {w.overflows:>9.0f}"
            f"{w.near_full:>9.0f}"
            f"{w.cpu_share:>6.0%} {w.acq_cpu_share:>7.0%} {w.sim_cpu_share:>7.0%}"
            f" {w.requests:>7}{w.errors:>5}"
            f"{w.p99_ms:>8.1f}{w.load:>9.1f}"
        )
    for w in windows:
        if w.acq_scheduling:
            print(f"{w.mode}: {w.acq_scheduling}")
        if w.probe_policy:
            print(
                f"{w.mode}: {w.stalls} CPU stalls of {FIFO_FILLING_STALL_S * 1000:.0f} ms or more "
                f"(longest {w.longest_stall_ms:.0f} ms; probes {w.probe_policy}), steal "
                f"{w.steal_s:.2f} s; {w.overflows_near_stalls:.0f} of {w.overflows:.0f} "
                "overflows within 1 s after one or after 30 ms of steal on one CPU"
            )
        elif w.mode == "realtime":
            print(
                f"{w.mode}: steal {w.steal_s:.2f} s (all CPUs); {w.overflows_near_stalls:.0f} of "
                f"{w.overflows:.0f} overflows within 1 s after 30 ms of steal on one CPU"
            )
    by = {w.mode: w for w in windows}
    rt, base = by.get("realtime"), by.get("paced (baseline)")
    if rt is not None and base is not None:
        ratio = (rt.samples / rt.seconds) / (base.samples / base.seconds)
        print(f"\nsample rate realtime / paced: {ratio:.3f}")
    if rt is not None:
        ok = rt.overflows == 0 and rt.share >= TARGET_SAMPLE_SHARE
        print(
            f"target 0 overflows and >= {TARGET_SAMPLE_SHARE:.0%} of samples: "
            f"{'met' if ok else 'MISSED'} ({rt.overflows:.0f} overflows, {rt.share:.1%})"
        )


@dataclass(frozen=True)
class MemorySample:
    t_s: float  # since the soak's start
    sessions_finished: int
    by_role: dict[str, float]  # MiB (Daemon.rss_mib)

    @property
    def total_mib(self) -> float:
        return sum(self.by_role.values())


def print_memory_by_process(memory: list[MemorySample]) -> None:
    """RSS per process role every 5 minutes and at the end, and each role's growth from
    the first sample after SOAK_WARM_S to the last: which process grows."""
    if not memory:
        return
    order = ["daemon", SIM_PROCESS_NAME, "fit workers", "segmenters", "fork server"]
    seen = {role for m in memory for role in m.by_role}
    roles = [r for r in order if r in seen] + sorted(seen - set(order))
    rows = memory[::10] + ([memory[-1]] if (len(memory) - 1) % 10 else [])
    width = {r: max(8, len(r) + 2) for r in roles}
    head = f"{'t s':>9}{'sessions':>10}" + "".join(f"{r:>{width[r]}}" for r in roles)
    print("\nRSS by process, MiB (fit workers and segmenters summed; sessions = finished)")
    print(head + f"{'total':>9}")
    print("-" * (len(head) + 9))
    for m in rows:
        cells = "".join(f"{m.by_role.get(r, 0.0):>{width[r]}.1f}" for r in roles)
        print(f"{m.t_s:>9.0f}{m.sessions_finished:>10}{cells}{m.total_mib:>9.1f}")
    warm = next((m for m in memory if m.t_s >= SOAK_WARM_S), memory[0])
    last = memory[-1]
    cells = "".join(
        f"{last.by_role.get(r, 0.0) - warm.by_role.get(r, 0.0):>+{width[r]}.1f}" for r in roles
    )
    label = f"{warm.t_s:.0f}-{last.t_s:.0f}"
    print(
        f"{label:>9}{last.sessions_finished - warm.sessions_finished:>10}{cells}"
        f"{last.total_mib - warm.total_mib:>+9.1f}  growth"
    )


def soak(seconds: float) -> int:
    with (
        tempfile.TemporaryDirectory(prefix="icocal-soak-") as tmp,
        daemon(Path(tmp), SOAK_DEVICES, realtime=True) as d,
    ):
        stop = threading.Event()
        load_result: list[tuple[list[float], int]] = []

        def background_load() -> None:
            while not stop.is_set():
                load_result.append(
                    asyncio.run(
                        offer_load(d.url, ["/v1/devices", "/v1/health"], SOAK_API_RATE, 30.0)
                    )
                )

        memory: list[MemorySample] = []
        loader = threading.Thread(target=background_load, daemon=True)
        start = time.monotonic()
        loader.start()
        states: list[str] = []
        serials: list[str] = []
        next_sample = start
        overflows0 = d.metrics()[1]
        # The overflow counter and each CPU's steal every 0.5 s (no probes: they cost
        # CPU), to count apart the overflows that came with a burst of the host's steal.
        timeline = OverflowTimeline(lambda: d.metrics()[1])
        cpus = sorted(os.sched_getaffinity(0))
        steal0 = steal_s(cpus)
        with timeline:
            n = 0
            while time.monotonic() - start < seconds:
                session_id, assigned = start_session(
                    d.url, f"SOAK{n:04d}", hold_s=1.0, timeout_s=SOAK_SESSION_TIMEOUT_S
                )
                n += 1
                while (state := session_state(d.url, session_id)) not in (
                    "completed", "failed", "cancelled", "interrupted",
                ):  # fmt: skip
                    if time.monotonic() >= next_sample:
                        now = time.monotonic() - start
                        memory.append(MemorySample(now, len(states), d.rss_mib()))
                        next_sample += 30.0
                    time.sleep(0.5)
                states.append(state)
                print(f"{time.monotonic() - start:7.0f} s  session {n}: {state}", flush=True)
                serials.extend(assigned.values())
            stop.set()
            loader.join()
        stolen = steal_s(cpus) - steal0
        with_steal = timeline.split([])[0]
        overflows = d.metrics()[1] - overflows0
        # Stored: the unit's history holds the session's calibrations. Served: the fetch
        # answers 200 (a stored calibration whose verdict failed answers 409 instead).
        missing = [
            s
            for s in serials
            if not httpx.get(f"{d.url}/v1/units/{s}/calibrations", timeout=30).json()
        ]
        refused: list[str] = []
        why: collections.Counter[str] = collections.Counter()
        for s in serials:
            answer = httpx.get(f"{d.url}/v1/units/{s}/calibration", timeout=30)
            if answer.status_code != 200:
                refused.append(s)
                detail = str(answer.json().get("detail", answer.status_code))
                failed = re.search(r"failed \((.*?)\)", detail)  # the verdict, not the unit
                why[failed.group(1) if failed else detail[:120]] += 1
    requests = sum(len(lat) for lat, _ in load_result)
    errors = sum(e for _, e in load_result)
    totals = [(m.t_s, m.total_mib) for m in memory]
    warm = [m for t, m in totals if t >= SOAK_WARM_S] or [m for _, m in totals]
    growth = (warm[-1] - warm[0]) / warm[0] if warm else float("nan")
    # The end points move with the phase a session is in at that moment (segmenters
    # come and go: 0-90 MiB in the 1-hour soak of 2026-12-18); a least-squares line
    # through every warm sample gives the trend.
    warm_t = [t for t, _ in totals if t >= SOAK_WARM_S] or [t for t, _ in totals]
    trend = float("nan")
    if len(warm) >= 3:
        slope, start_mib = np.polyfit(warm_t, warm, 1)
        first = slope * warm_t[0] + start_mib
        trend = slope * (warm_t[-1] - warm_t[0]) / first
    print(f"\nsoak: {SOAK_DEVICES} devices --realtime, {seconds:.0f} s, {SOAK_API_RATE:g} GET/s")
    print(f"{'sessions':<34}{len(states)}")
    print(f"{'completed':<34}{states.count('completed')}")
    print(f"{'units without a stored calibration':<34}{len(missing)}")
    print(f"{'units stored but refused (verdict)':<34}{len(refused)}")
    for reason, count in why.most_common(3):
        print(f"{'  refused because':<34}{count} x {reason}")
    print(f"{'API requests / errors':<34}{requests} / {errors}")
    print(f"{'FIFO overflows':<34}{overflows:.0f}")
    print(f"{'  of them with the host steal':<34}{with_steal:.0f} (steal {stolen:.1f} s, all CPUs)")
    print(f"{'RSS MiB (after 5 min, end)':<34}{warm[0]:.1f}, {warm[-1]:.1f}" if warm else "")
    print(f"{'RSS growth (first to last sample)':<34}{growth:.1%}")
    print(f"{'RSS trend (least squares)':<34}{trend:+.1%}")
    print(
        f"{'RSS samples (t s, MiB)':<34}" + ", ".join(f"{t:.0f}:{m:.0f}" for t, m in totals[::10])
    )
    print_memory_by_process(memory)
    ok = growth < SOAK_MEMORY_GROWTH and errors == 0 and not missing
    ok = ok and states.count("completed") == len(states)
    print(f"targets (growth < 5 %, 0 errors, every session stored): {'met' if ok else 'MISSED'}")
    if states:
        print(f"{'mean session length':<34}{seconds / len(states):.0f} s")
    return 0


def measure_acquisition_only(seconds: float) -> Window:
    """The acquisition process alone against the realtime bench process: no daemon."""
    from icocal.daemon.bench import open_bench  # noqa: PLC0415
    from icocal.settings import load_settings  # noqa: PLC0415

    with tempfile.TemporaryDirectory(prefix="icocal-acq-") as tmp:
        settings = load_settings(
            state_dir=tmp, simulation={"devices": REALTIME_DEVICES, "realtime": True}
        )
        bench = open_bench(settings)
        acquisition = bench.acquisition
        assert acquisition is not None and acquisition.pid is not None
        acq_pid = acquisition.pid
        sim_pid = getattr(bench.sim, "pid", None)
        devices = list(bench.devices.values())

        def totals() -> tuple[int, int, int]:
            return (
                sum(d.counters["samples"] for d in devices),
                sum(d.counters["fifo_overflows"] for d in devices),
                sum(d.counters["fifo_near_full"] for d in devices),
            )

        try:
            acquisition.start()
            time.sleep(3.0)  # past start-up, as in `measure`
            samples0, overflows0, near_full0 = totals()
            acq0, sim0 = _cpu_s(acq_pid), _cpu_s(sim_pid) if sim_pid else 0.0
            t0 = time.monotonic()
            time.sleep(seconds)
            elapsed = time.monotonic() - t0
            samples1, overflows1, near_full1 = totals()
            acq_cpu = _cpu_s(acq_pid) - acq0
            sim_cpu = (_cpu_s(sim_pid) if sim_pid else 0.0) - sim0
        finally:
            bench.close()
    return Window(
        "acquisition only",
        elapsed,
        samples1 - samples0,
        overflows1 - overflows0,
        near_full1 - near_full0,
        0.0,
        acq_cpu / elapsed,
        sim_cpu / elapsed,
        0,
        0,
        float("nan"),
        os.getloadavg()[0],
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="measured window")
    parser.add_argument("--soak", type=float, metavar="S", help="run the soak for S seconds")
    parser.add_argument("--no-baseline", action="store_true", help="skip the paced run")
    parser.add_argument(
        "--acquisition-only",
        action="store_true",
        help="also drain the realtime bench with Acquisition alone in this process",
    )
    parser.add_argument(
        "--acquisition-nice",
        type=int,
        metavar="N",
        help="hardware.acquisition_nice for the daemon (default: the daemon's, -10)",
    )
    parser.add_argument(
        "--watch-cpus",
        action="store_true",
        help="run a SCHED_FIFO probe on every CPU (cpu_stalls.py) and count apart the "
        "overflows that came with a CPU stall or the host's steal; costs some CPU",
    )
    parser.add_argument(
        "--keep-cpus-awake",
        action="store_true",
        help="run a SCHED_IDLE spinner on every CPU for the whole run (cpu_stalls.py), so "
        "that no vCPU of a virtual machine halts and waits for the host to wake it",
    )
    parser.add_argument(
        "--hold",
        type=float,
        metavar="S",
        help="the session's hold time (default: the daemon's, 3 s); 1 s brings the "
        "magnetometer rotation, after the 20 faces, inside a 120 s window",
    )
    parser.add_argument(
        "--acquisition-realtime-priority",
        type=int,
        metavar="P",
        help="hardware.acquisition_realtime_priority for the daemon, 0 for none "
        "(default: the daemon's, 10)",
    )
    args = parser.parse_args()
    if args.acquisition_nice is not None:
        DAEMON_ENV["ICOCAL_HARDWARE__ACQUISITION_NICE"] = str(args.acquisition_nice)
    if args.acquisition_realtime_priority is not None:
        priority = str(args.acquisition_realtime_priority)
        DAEMON_ENV["ICOCAL_HARDWARE__ACQUISITION_REALTIME_PRIORITY"] = priority
    print(
        f"icocal {__version__}, {platform.node()}, {platform.machine()}, "
        f"{os.cpu_count()} CPUs, Python {platform.python_version()}, "
        f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC, load average {os.getloadavg()[0]:.1f}"
    )
    awake = cpus_kept_awake() if args.keep_cpus_awake else contextlib.nullcontext()
    with awake:
        return run(args)


def run(args: argparse.Namespace) -> int:
    if args.keep_cpus_awake:
        print("every CPU kept awake by a SCHED_IDLE spinner (--keep-cpus-awake)")
    if args.soak is not None:
        return soak(args.soak)
    windows = [measure(args.seconds, realtime=True, hold_s=args.hold, watch_cpus=args.watch_cpus)]
    if args.acquisition_only:
        windows.append(measure_acquisition_only(args.seconds))
    if not args.no_baseline:
        windows.append(measure(args.seconds, realtime=False, hold_s=args.hold))
    print_windows(windows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
