"""Latency of GET /v1/units/{serial}/calibration under load while 8 simulated devices acquire.

    .venv/bin/python benchmarks/api_benchmark.py [--rate 500] [--seconds 15]
        [--db sqlite] [--db postgresql://postgres@127.0.0.1:5432/test] [--unit-cache-s 0]

For each registry backend named with --db (default: SQLite only), stores a realistic
calibration of every sensor for 400 units (benchmarks/unit_fleet.py: real fit reports,
provenance, chip bindings; about 21 kB of JSON per unit), starts
`icocal serve --simulate 8 --speed 1` on it as a subprocess, starts a session on all 8
devices and offers an open-loop load (requests scheduled at a fixed rate, bounded in
flight) from a small HTTP/1.1 client on loopback. Latency is measured from each
request's scheduled start, so a server that falls behind is charged for the queueing it
causes. The daemon's unit cache is off (server.unit_cache_s = 0) unless --unit-cache-s
says otherwise, so every fetch reads the registry (since schema 0007 the JSON fetch reads
the document the registry keeps rendered; older trees build it per fetch). Phases, each
while the session collects (segmenters in their worker process):

- health: GET /v1/health, the named baseline (no database, no export)
- 1 unit: the same unit fetched again and again
- 400 units: every unit once per pass, each pass in a new shuffled order - the
  production line's case (issue 15 part 6)

A PostgreSQL URL gets a fresh schema (search_path through libpq options), dropped at
the end. FIFO overflows are the change of icocal_fifo_overflows_total over each phase.
Targets: p99 < 25 ms at 500 requests/s on both backends, 0 FIFO overflows.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import re
import secrets
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import httpx
import numpy as np
import sqlalchemy as sa
from daemon_process import free_port, running_daemon  # run as a script: benchmarks/ on path
from machine import describe
from sqlalchemy.pool import NullPool
from unit_fleet import seed_registry, unit_serials

from icocal import __version__
from icocal.store.backend import parse_url

DEVICES = 8
TARGET_P99_MS = 25.0  # issue 15 part 6
# Requests in flight at most: beyond this, scheduled requests wait (and are charged for it).
CONNECTIONS = 16
UNITS = 400
BASELINE = "health"


@dataclass(frozen=True)
class PhaseResult:
    name: str
    backend: str
    requests: int
    errors: int
    seconds: float
    p50_ms: float
    p95_ms: float
    p99_ms: float
    max_ms: float
    overflows: int
    # The daemon process's CPU over the phase per request: acquisition's share included
    # (the health phase shows it), so differences between phases are the endpoints' cost.
    cpu_ms_per_request: float

    @property
    def throughput(self) -> float:
        return (self.requests - self.errors) / self.seconds


@contextlib.contextmanager
def postgres_schema(url: str) -> Iterator[str]:
    """A fresh schema on the server at `url`, as a registry URL whose search_path is it."""
    parsed = parse_url(url)
    schema = f"icocal_bench_{secrets.token_hex(4)}"
    engine = sa.create_engine(parsed, poolclass=NullPool)
    try:
        with engine.begin() as connection:
            connection.execute(sa.text(f"CREATE SCHEMA {schema}"))
        scoped = parsed.update_query_dict({"options": f"-csearch_path={schema}"})
        yield scoped.render_as_string(hide_password=False)
    finally:
        with engine.begin() as connection:
            connection.execute(sa.text(f"DROP SCHEMA IF EXISTS {schema} CASCADE"))
        engine.dispose()


@contextlib.contextmanager
def registry_url(db: str, state_dir: Path) -> Iterator[tuple[str, str]]:
    """(backend name, registry URL) for one --db value: "sqlite" or a PostgreSQL URL."""
    if db == "sqlite":
        yield "sqlite", f"sqlite:///{state_dir / 'registry.sqlite3'}"
        return
    with postgres_schema(db) as url:
        yield "postgresql", url


@dataclass(frozen=True)
class Daemon:
    url: str
    pid: int

    def cpu_seconds(self) -> float:
        """User + system CPU of the daemon's process, all its threads (not its workers)."""
        fields = Path(f"/proc/{self.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@contextlib.contextmanager
def daemon(state_dir: Path, port: int, store_url: str, unit_cache_s: float) -> Iterator[Daemon]:
    env = {"ICOCAL_STORE__URL": store_url, "ICOCAL_SERVER__UNIT_CACHE_S": f"{unit_cache_s:g}"}
    serve = ["--simulate", str(DEVICES), "--speed", "1"]
    with running_daemon(state_dir, serve, env=env, port=port) as (url, process):
        yield Daemon(url, process.pid)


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


def run_phase(
    server: Daemon, name: str, backend: str, paths: list[str], *, rate: float, seconds: float
) -> PhaseResult:
    before = overflow_total(server.url)
    cpu_before = server.cpu_seconds()
    t0 = time.perf_counter()
    latencies, errors = asyncio.run(offer_load(server.url, paths, rate, seconds))
    elapsed = time.perf_counter() - t0
    cpu = server.cpu_seconds() - cpu_before
    overflows = overflow_total(server.url) - before
    ms = np.array(latencies) * 1000.0
    p50, p95, p99 = np.percentile(ms, [50, 95, 99])
    return PhaseResult(
        name,
        backend,
        len(latencies),
        errors,
        elapsed,
        float(p50),
        float(p95),
        float(p99),
        float(ms.max()),
        overflows,
        cpu * 1000.0 / max(len(latencies), 1),
    )


def distinct_unit_paths(serials: list[str], count: int, seed: int) -> list[str]:
    """Enough passes to cover `count` requests: every unit once per pass, each pass shuffled."""
    rng = np.random.default_rng(seed)
    paths: list[str] = []
    while len(paths) < count:
        paths += [f"/v1/units/{serials[i]}/calibration" for i in rng.permutation(len(serials))]
    return paths[:count]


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
    print(f"\noffered load {rate:g} requests/s, {DEVICES} simulated devices at speed 1, collecting")
    header = (
        f"{'phase':<11}{'backend':<12}{'requests':>9}{'req/s':>7}{'p50 ms':>8}{'p95 ms':>8}"
        f"{'p99 ms':>8}{'max ms':>8}{'errors':>7}{'FIFO ovf':>9}{'p99/health':>11}"
        f"{'CPU ms/req':>11}"
    )
    print(header)
    print("-" * len(header))
    baseline = {r.backend: r for r in results if r.name == BASELINE}
    for r in results:
        ratio = r.p99_ms / baseline[r.backend].p99_ms
        print(
            f"{r.name:<11}{r.backend:<12}{r.requests:>9}{r.throughput:>7.0f}{r.p50_ms:>8.1f}"
            f"{r.p95_ms:>8.1f}{r.p99_ms:>8.1f}{r.max_ms:>8.1f}{r.errors:>7}{r.overflows:>9}"
            f"{ratio:>11.2f}{r.cpu_ms_per_request:>11.2f}"
        )
    for r in results:
        if r.name == f"{UNITS} units":
            verdict = "met" if r.p99_ms < TARGET_P99_MS and r.errors == 0 else "MISSED"
            print(
                f"target p99 < {TARGET_P99_MS:g} ms, {UNITS} distinct units, {r.backend}: "
                f"{verdict} ({r.p99_ms:.1f} ms)"
            )
    total_overflows = sum(r.overflows for r in results)
    print(f"target 0 FIFO overflows during load: {'met' if total_overflows == 0 else 'MISSED'}")


def run_backend(
    db: str, state: Path, serials: list[str], args: argparse.Namespace
) -> list[PhaseResult]:
    with registry_url(db, state) as (backend, store_url):
        t0 = time.perf_counter()
        seed_registry(store_url, serials)
        print(f"{backend}: {len(serials)} units stored in {time.perf_counter() - t0:.1f} s")
        count = int(args.rate * args.seconds)
        one = f"/v1/units/{serials[0]}/calibration"
        phases = [
            (BASELINE, ["/v1/health"]),
            ("1 unit", [one]),
            (f"{UNITS} units", distinct_unit_paths(serials, count, seed=len(serials))),
        ]
        with daemon(state, free_port(), store_url, args.unit_cache_s) as server:
            url = server.url
            time.sleep(2.0)  # let acquisition settle past start-up
            response = httpx.get(url + one, timeout=10)
            assert response.status_code == 200, response.text
            assert response.json()["serial"] == serials[0]
            session_id = start_session(url)
            results = [
                run_phase(server, n, backend, p, rate=args.rate, seconds=args.seconds)
                for n, p in phases
            ]
            state_now = httpx.get(f"{url}/v1/sessions/{session_id}").json()["state"]
            httpx.post(f"{url}/v1/sessions/{session_id}/cancel", timeout=30)
        print(f"{backend}: session still {state_now} at the end of the load (then cancelled)")
    return results


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rate", type=float, default=500.0, help="offered requests per second")
    parser.add_argument("--seconds", type=float, default=15.0, help="length of each phase")
    parser.add_argument(
        "--db",
        action="append",
        help='"sqlite" (default) or a PostgreSQL URL; repeat for both',
    )
    parser.add_argument(
        "--unit-cache-s",
        type=float,
        default=0.0,
        help="the daemon's server.unit_cache_s (default 0: every fetch reads the registry)",
    )
    args = parser.parse_args()
    print(f"icocal {__version__}, {describe()}, {datetime.now(UTC):%Y-%m-%d %H:%M} UTC")
    print("load average at start: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    print(f"unit cache: server.unit_cache_s = {args.unit_cache_s:g}")
    results: list[PhaseResult] = []
    serials = unit_serials(UNITS)
    for db in args.db or ["sqlite"]:
        with tempfile.TemporaryDirectory(prefix="icocal-bench-") as tmp:
            results += run_backend(db, Path(tmp), serials, args)
    print_table(results, args.rate)
    print("load average at end: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
