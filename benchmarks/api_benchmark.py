"""Latency of GET /v1/units/{serial}/calibration under load while 8 simulated devices acquire.

    .venv/bin/python benchmarks/api_benchmark.py [--rate 500] [--seconds 15]

Starts `icocal serve --simulate 8 --speed 1` as a subprocess on a temporary state
directory, stores one calibration per sensor for a unit through the registry,
and offers an open-loop load (requests scheduled at a fixed rate, bounded in
count and in flight) from httpx async clients on loopback. Latency is measured
from each request's scheduled start, so a server that falls behind is charged for
the queueing it causes. Phases, in one run:

- health, collecting: GET /v1/health (the named baseline: no database, no export)
- calibration, idle: the target endpoint with acquisition running, no session
- calibration, collecting: the target endpoint while a session on all 8 devices
  collects (segmenters in their worker process) - the issue's target case

FIFO overflows are the change of icocal_fifo_overflows_total over each phase.
Targets (issue 6): p99 < 25 ms at 500 requests/s, 0 FIFO overflows.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import platform
import re
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import httpx
import numpy as np

from icocal import __version__
from icocal.calibration.models import PARAMETER_NAMES
from icocal.quality import FieldFitQuality, GyroBiasQuality, Quality
from icocal.store import CalibrationRecord, Provenance, Registry, as_matrix3, as_vector3
from icocal.vocabulary import SENSORS, Sensor

SERIAL = "BENCH-0001"
DEVICES = 8
TARGET_P99_MS = 25.0  # issue 6, "Shown by"
# Requests in flight at most: beyond this, scheduled requests wait (and are charged for it).
CONNECTIONS = 16
SERIALS = 400  # units of the many-units phase: most fetches miss the one-second cache


@dataclass(frozen=True)
class PhaseResult:
    name: str
    requests: int
    errors: int
    seconds: float
    p50_ms: float
    p99_ms: float
    max_ms: float
    overflows: int

    @property
    def throughput(self) -> float:
        return (self.requests - self.errors) / self.seconds


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def unit_serials(count: int) -> list[str]:
    return [SERIAL] + [f"BENCH-{i:04d}" for i in range(2, count + 1)]


def seed_registry(url: str, serials: list[str]) -> None:
    """One accepted calibration per sensor for each serial, as finished sessions would leave."""
    with Registry.open(url) as registry:
        registry.ensure_bench("benchmark")
        for serial in serials:
            registry.ensure_unit(serial)
            _seed_unit(registry, serial)


def _quality(sensor: Sensor) -> Quality:
    """A plausible report of each shape, so documents are the size real ones are."""
    if sensor == "gyro":
        return GyroBiasQuality(
            faces=20,
            bias_rad_s=(-0.1, 0.2, -0.05),
            face_scatter_rms_rad_s=0.001,
            standard_errors=(1e-4, 1e-4, 1e-4),
        )
    return FieldFitQuality(
        sensor=sensor,
        model="full",
        method="robust",
        reference=9.80665 if sensor == "accel" else 48.0,
        kappa=2.0,
        n_samples=20,
        residual_rms=0.001,
        magnitude_error_rms_pct=0.01,
        magnitude_error_max_pct=0.03,
        outlier_fraction=0.0,
        effective_sample_count=20.0,
        condition_number=12.0,
        standard_errors=dict.fromkeys(PARAMETER_NAMES["full"], 1e-4),
        outer_iterations=2,
        lm_iterations=8,
        weights_settled=True,
    )


def _seed_unit(registry: Registry, serial: str) -> None:
    # One session per unit, as the daemon stores them: the unit's current calibration is
    # the whole of its latest session (a record without a session stands alone).
    session = registry.create_session("benchmark", {}, session_id=f"bench-{serial}")
    registry.store_calibrations(
        [
            CalibrationRecord(
                idempotency_key=f"bench/{serial}/{sensor}",
                serial=serial,
                sensor=sensor,
                model="full" if sensor != "gyro" else "bias",
                K=as_matrix3(np.eye(3) * 1.01),
                b=as_vector3(np.array([0.1, -0.2, 0.05])),
                accepted=True,
                reasons=(),
                quality=_quality(sensor),
                provenance=Provenance(
                    software_version=__version__,
                    bench_id="benchmark",
                    fixture_id="default",
                    device_fingerprint="bench",
                    input_digest="0" * 64,
                ),
                calibrated_at=datetime.now(UTC),
                session_id=session.session_id,
            )
            for sensor in SENSORS
        ]
    )


@contextlib.contextmanager
def daemon(state_dir: Path, port: int) -> Iterator[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ICOCAL_")}
    env["ICOCAL_STATE_DIR"] = str(state_dir)
    command = [sys.executable, "-m", "icocal", "serve", "--simulate", str(DEVICES)]
    command += ["--speed", "1", "--port", str(port), "--log-level", "warning"]
    process = subprocess.Popen(command, env=env)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            if process.poll() is not None:
                raise RuntimeError(f"daemon exited with {process.returncode}")
            with contextlib.suppress(httpx.HTTPError):
                if httpx.get(f"{url}/v1/health", timeout=1).status_code == 200:
                    break
            if time.monotonic() > deadline:
                raise RuntimeError("daemon did not come up within 60 s")
            time.sleep(0.2)
        yield url
    finally:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(30)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def overflow_total(url: str) -> int:
    text = httpx.get(f"{url}/metrics", timeout=10).text
    return int(
        sum(
            float(v)
            for v in re.findall(r"^icocal_fifo_overflows_total\{[^}]*\} (\S+)$", text, re.M)
        )
    )


@dataclass
class LoadPlan:
    """The schedule shared by the connections: request i is due at start + i / rate."""

    requests: list[bytes]
    count: int
    rate: float
    start: float
    next_index: int = 0
    errors: int = 0
    latencies: list[float] = field(default_factory=list)

    def take(self) -> int | None:
        if self.next_index >= self.count:
            return None
        self.next_index += 1
        return self.next_index - 1


async def _connection(host: str, port: int, plan: LoadPlan) -> None:
    """One keep-alive connection taking the next scheduled request whenever it is free."""
    reader, writer = await asyncio.open_connection(host, port)
    try:
        while (i := plan.take()) is not None:
            scheduled = plan.start + i / plan.rate
            delay = scheduled - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
            writer.write(plan.requests[i % len(plan.requests)])
            await writer.drain()
            head = await reader.readuntil(b"\r\n\r\n")
            status = int(head.split(b" ", 2)[1])
            length = re.search(rb"(?i)content-length: *(\d+)", head)
            await reader.readexactly(int(length.group(1)) if length else 0)
            plan.latencies.append(time.perf_counter() - scheduled)
            if status != 200:
                plan.errors += 1
    finally:
        writer.close()


async def offer_load(
    url: str, paths: list[str], rate: float, seconds: float
) -> tuple[list[float], int]:
    """Send rate*seconds GETs on a fixed schedule; latency counted from the scheduled start.

    A small HTTP/1.1 client on raw asyncio streams: a general-purpose client costs
    more CPU per request than the server under test, and on a 2-core machine the
    load generator would measure itself.
    """
    host, port = url.removeprefix("http://").split(":")
    requests = [f"GET {p} HTTP/1.1\r\nHost: {host}\r\nAccept: */*\r\n\r\n".encode() for p in paths]
    plan = LoadPlan(requests, int(rate * seconds), rate, time.perf_counter() + 0.2)
    await asyncio.gather(*(_connection(host, int(port), plan) for _ in range(CONNECTIONS)))
    return plan.latencies, plan.errors


def run_phase(url: str, name: str, paths: list[str], rate: float, seconds: float) -> PhaseResult:
    before = overflow_total(url)
    t0 = time.perf_counter()
    latencies, errors = asyncio.run(offer_load(url, paths, rate, seconds))
    elapsed = time.perf_counter() - t0
    overflows = overflow_total(url) - before
    ms = np.array(latencies) * 1000.0
    return PhaseResult(
        name,
        len(latencies),
        errors,
        elapsed,
        float(statistics.median(ms)),
        float(np.percentile(ms, 99)),
        float(ms.max()),
        overflows,
    )


def start_session(url: str) -> str:
    devices = [d["id"] for d in httpx.get(f"{url}/v1/devices", timeout=10).json()]
    body = {"devices": [{"device_id": d, "serial": f"LOAD-{i}"} for i, d in enumerate(devices)]}
    response = httpx.post(f"{url}/v1/sessions", json=body, timeout=30)
    response.raise_for_status()
    session_id: str = response.json()["id"]
    deadline = time.monotonic() + 30
    while httpx.get(f"{url}/v1/sessions/{session_id}").json()["state"] != "collecting":
        if time.monotonic() > deadline:
            raise RuntimeError("session did not start collecting")
        time.sleep(0.1)
    return session_id


def print_table(results: list[PhaseResult], rate: float) -> None:
    print(f"\noffered load {rate:g} requests/s, {DEVICES} simulated devices at speed 1")
    header = (
        f"{'phase':<26}{'requests':>9}{'errors':>7}{'req/s':>8}"
        f"{'p50 ms':>10}{'p99 ms':>10}{'max ms':>10}{'FIFO ovf':>9}"
    )
    print(header)
    print("-" * len(header))
    for r in results:
        print(
            f"{r.name:<26}{r.requests:>9}{r.errors:>7}{r.throughput:>8.0f}"
            f"{r.p50_ms:>10.1f}{r.p99_ms:>10.1f}{r.max_ms:>10.1f}{r.overflows:>9}"
        )
    by = {r.name: r for r in results}
    target, idle, health = (
        by["calibration, collecting"],
        by["calibration, idle"],
        by["health, collecting"],
    )
    print(
        f"\np99 ratio calibration/health (both collecting): {target.p99_ms / health.p99_ms:.2f}"
        f"; p50 ratio {target.p50_ms / health.p50_ms:.2f}"
    )
    print(
        f"p99 ratio calibration collecting/idle: {target.p99_ms / idle.p99_ms:.2f}"
        f"; p50 ratio {target.p50_ms / idle.p50_ms:.2f}"
    )
    verdict = "met" if target.p99_ms < TARGET_P99_MS else "MISSED"
    print(f"target p99 < {TARGET_P99_MS:g} ms at {rate:g}/s: {verdict} ({target.p99_ms:.2f} ms)")
    total_overflows = sum(r.overflows for r in results)
    print(f"target 0 FIFO overflows during load: {'met' if total_overflows == 0 else 'MISSED'}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rate", type=float, default=500.0, help="offered requests per second")
    parser.add_argument("--seconds", type=float, default=15.0, help="length of each phase")
    args = parser.parse_args()
    print(
        f"icocal {__version__}, {platform.node()}, {platform.machine()}, "
        f"{os.cpu_count()} CPUs, Python {platform.python_version()}, "
        f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC"
    )
    with tempfile.TemporaryDirectory(prefix="icocal-bench-") as tmp:
        state = Path(tmp)
        serials = unit_serials(SERIALS)
        seed_registry(f"sqlite:///{state / 'registry.sqlite3'}", serials)
        rng = np.random.default_rng(0)
        many = [f"/v1/units/{s}/calibration" for s in rng.choice(serials, 4096)]
        with daemon(state, free_port()) as url:
            time.sleep(2.0)  # let acquisition settle past start-up
            path = f"/v1/units/{SERIAL}/calibration"
            assert httpx.get(url + path).status_code == 200
            results = [run_phase(url, "calibration, idle", [path], args.rate, args.seconds)]
            session_id = start_session(url)
            results.append(
                run_phase(url, "health, collecting", ["/v1/health"], args.rate, args.seconds)
            )
            results.append(
                run_phase(url, "calibration, collecting", [path], args.rate, args.seconds)
            )
            results.append(
                run_phase(url, f"{SERIALS} units, collecting", many, args.rate, args.seconds)
            )
            state_now = httpx.get(f"{url}/v1/sessions/{session_id}").json()["state"]
            httpx.post(f"{url}/v1/sessions/{session_id}/cancel", timeout=30)
            devices = httpx.get(f"{url}/v1/devices").json()
            counters = {d["id"]: d["counters"]["fifo_overflows"] for d in devices}
    print_table(results, args.rate)
    print(f"session still {state_now} at the end of the load (then cancelled)")
    print(f"per-device FIFO overflow counters since start-up: {counters}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
