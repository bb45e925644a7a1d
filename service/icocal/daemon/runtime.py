"""The daemon's resources, acquired in order by the app's lifespan and released in reverse:
registry (migrations), worker processes, hardware (buses and probing), acquisition,
sessions.
"""

from __future__ import annotations

import asyncio
import functools
import logging
from collections.abc import AsyncIterator, Sequence
from contextlib import asynccontextmanager
from datetime import UTC, datetime
from pathlib import Path

from icocal.api.app import open_worker_pool
from icocal.api.state import AppState, Resource
from icocal.calibration.reference import (
    earth_field_magnitude_ut,
    normal_gravity,
)
from icocal.daemon.acquisition import Acquisition
from icocal.daemon.bench import HardwareBench, open_bench
from icocal.daemon.fitjob import run_fit_job
from icocal.daemon.sessions.lifecycle import Fit, References, SessionManager
from icocal.daemon.unit_cache import UnitDocumentCache
from icocal.daemon.workers import WorkerPool
from icocal.hardware import Mpu9255
from icocal.samples import SampleBlock
from icocal.settings import Settings
from icocal.store import Registry
from icocal.units import STANDARD_GRAVITY

log = logging.getLogger(__name__)
METRICS_INTERVAL_S = 1.0


def resolve_references(settings: Settings, bench: HardwareBench) -> References:
    cal = settings.calibration
    if bench.sim is not None:
        return References(bench.gravity_ms2 or STANDARD_GRAVITY, bench.mag_reference_ut)
    if cal.gravity_ms2 is not None:
        gravity = cal.gravity_ms2
    elif cal.latitude_deg is not None:
        gravity = normal_gravity(cal.latitude_deg, cal.height_m)
    else:
        gravity = STANDARD_GRAVITY
    field = cal.field_ut
    if field is None and cal.latitude_deg is not None and cal.longitude_deg is not None:
        field = earth_field_magnitude_ut(
            cal.latitude_deg, cal.longitude_deg, cal.height_m, datetime.now(UTC).date()
        )
    return References(gravity, field)


@asynccontextmanager
async def open_registry(state: AppState) -> AsyncIterator[Registry]:
    url = state.settings.store.url
    if url.startswith("sqlite:///"):
        Path(url.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
    registry = await asyncio.to_thread(Registry.open, url)
    if registry.startup.unclean_stop:
        log.warning("the registry was not closed cleanly last time; integrity check passed")
    try:
        yield registry
    finally:
        await asyncio.to_thread(registry.close)


@asynccontextmanager
async def open_hardware(state: AppState) -> AsyncIterator[HardwareBench]:
    bench = await asyncio.to_thread(open_bench, state.settings)
    log.info(
        "%s bench: %d devices (%s)",
        "simulated" if bench.simulated else "hardware",
        len(bench.drivers),
        ", ".join(sorted(bench.drivers)) or "none",
    )
    try:
        yield bench
    finally:
        await asyncio.to_thread(bench.close)


@asynccontextmanager
async def open_acquisition(state: AppState) -> AsyncIterator[Acquisition]:
    bench = state.resource("hardware", HardwareBench)
    metrics = state.metrics
    last: dict[str, dict[str, int]] = {}

    def publish(driver: Mpu9255, block: SampleBlock) -> None:
        # Called from the bus threads; counters are read from the driver, so only
        # deltas are exported (Prometheus counters only go up).
        counters = driver.counters
        before = last.get(driver.device_id, {})
        delta = {k: v - before.get(k, 0) for k, v in counters.items()}
        last[driver.device_id] = counters
        if delta["samples"]:
            metrics.record_samples(driver.device_id, delta["samples"])
        if delta["fifo_overflows"]:
            metrics.record_fifo_overflow(driver.device_id, delta["fifo_overflows"])
        if delta["i2c_errors"]:
            metrics.record_i2c_error(driver.bus_name, delta["i2c_errors"])

    acquisition = Acquisition(
        bench.drivers.values(), paced_clock=bench.paced_clock, on_block=publish
    )
    acquisition.start()
    try:
        yield acquisition
    finally:
        if not await asyncio.to_thread(acquisition.stop):
            bench.in_use |= acquisition.busy_buses  # closed after us; it must not touch them


@asynccontextmanager
async def open_unit_cache(state: AppState) -> AsyncIterator[UnitDocumentCache]:
    yield UnitDocumentCache(state.settings.server.unit_cache_s)


@asynccontextmanager
async def open_sessions(
    state: AppState, *, fit: Fit = run_fit_job
) -> AsyncIterator[SessionManager]:
    bench = state.resource("hardware", HardwareBench)
    manager = SessionManager(
        state.settings,
        registry=state.resource("registry", Registry),
        bench=bench,
        acquisition=state.resource("acquisition", Acquisition),
        workers=state.resource("workers", WorkerPool),
        references=resolve_references(state.settings, bench),
        on_stored=state.resource("unit_cache", UnitDocumentCache).invalidate,
        fit=fit,
    )
    await manager.start()
    reporter = asyncio.create_task(_report_sessions(state, manager))
    try:
        yield manager
    finally:
        reporter.cancel()
        await manager.aclose()


async def _report_sessions(state: AppState, manager: SessionManager) -> None:
    while True:
        state.metrics.set_sessions(manager.counts())
        while manager.fit_seconds:
            sensor, seconds = manager.fit_seconds.popleft()
            state.metrics.observe_fit(sensor, seconds)
        await asyncio.sleep(METRICS_INTERVAL_S)


def daemon_runtime(settings: Settings, *, fit: Fit = run_fit_job) -> Sequence[Resource]:
    """Everything `icocal serve` runs, in acquisition order; `fit` fits each device."""
    return [
        Resource("registry", open_registry),
        Resource("unit_cache", open_unit_cache),
        Resource("workers", open_worker_pool),
        Resource("hardware", open_hardware),
        Resource("acquisition", open_acquisition),
        Resource("sessions", functools.partial(open_sessions, fit=fit)),
    ]
