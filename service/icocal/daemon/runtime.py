"""What the daemon runs on, built here and nowhere else: the resources, opened in order
and released in reverse: registry (migrations), the threads for the line's registry
reads, unit document cache, the MQTT publisher
(when [mqtt] names a broker), worker processes, hardware (buses and probing),
acquisition, sessions.

`Runtime.running()` opens them (the HTTP layer's lifespan only enters it); a resource
is published in `Runtime.resources` under its name once open, and unpublished before
it closes.
"""

from __future__ import annotations

import asyncio
import functools
import gc
import logging
import time
from collections.abc import AsyncIterator, Callable, Sequence
from contextlib import AbstractAsyncContextManager, AsyncExitStack, asynccontextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TypeVar

from icocal.calibration.reference import (
    earth_field_magnitude_ut,
    normal_gravity,
)
from icocal.daemon.acquisition import Acquisition, BlockSource
from icocal.daemon.bench import HardwareBench, open_bench
from icocal.daemon.fitjob import run_fit_job
from icocal.daemon.metrics import Metrics
from icocal.daemon.notify import READY, STOPPING, notify
from icocal.daemon.publish import Publisher
from icocal.daemon.read_threads import ReadThreads
from icocal.daemon.sessions.lifecycle import Fit, References, SessionManager
from icocal.daemon.unit_cache import UnitDocumentCache
from icocal.daemon.workers import WorkerPool
from icocal.exports import calibration_set_document
from icocal.hardware import DeviceHandle
from icocal.settings import Settings
from icocal.store import NoCalibrationError, Registry, UnknownUnitError
from icocal.units import STANDARD_GRAVITY

log = logging.getLogger(__name__)
METRICS_INTERVAL_S = 1.0
T = TypeVar("T")


@dataclass(frozen=True)
class Resource:
    """One thing the runtime acquires, in list order, and releases in reverse.

    `open` gets the Runtime (so later resources can use earlier ones through
    `Runtime.resource`) and returns an async context manager; the value it yields
    is published as ``runtime.resources[name]``.
    """

    name: str
    open: Callable[[Runtime], AbstractAsyncContextManager[Any]]


# Builds the resource list for a runtime: registry, unit cache, MQTT publisher,
# workers, hardware, acquisition, sessions (daemon_runtime), in the order they open.
RuntimeFactory = Callable[[Settings], Sequence[Resource]]


class Runtime:
    """The daemon's settings, metrics and resources, and the order it opens them in."""

    def __init__(self, settings: Settings, resources: Sequence[Resource]) -> None:
        names = [r.name for r in resources]
        if len(set(names)) != len(names):
            raise ValueError(f"runtime resources must have unique names, got {names}")
        self.settings = settings
        self.metrics = Metrics()
        self.plan = tuple(resources)
        self.resources: dict[str, Any] = {}
        self.started_at = time.monotonic()
        self.ready = False  # every resource is open and the daemon has said so

    def resource(self, name: str, kind: type[T]) -> T:
        """The open resource `name`, for the resources opened after it."""
        value = self.resources.get(name)
        if not isinstance(value, kind):
            raise RuntimeError(
                f"resource {name!r} is {'not open' if value is None else type(value).__name__}"
                f", not a {kind.__name__}: list it before the resources that use it"
            )
        return value

    @asynccontextmanager
    async def running(self) -> AsyncIterator[None]:
        """Open every resource in order, tell systemd the daemon is ready; on leaving,
        say it is stopping and release them in reverse."""
        async with AsyncExitStack() as stack:
            for resource in self.plan:
                log.info("opening %s", resource.name)
                value = await stack.enter_async_context(resource.open(self))
                self.resources[resource.name] = value
                # Unpublished before it closes (LIFO), so late requests get a 503, not
                # a half-closed object.
                stack.callback(self.resources.pop, resource.name, None)
            # Everything built so far (modules, numpy, the runtime) lives as long as the
            # daemon; moving it out of the collector's reach keeps full collections from
            # scanning it, which otherwise pause every request for tens of milliseconds.
            gc.collect()
            gc.freeze()
            self.ready = True
            notify(READY)
            try:
                yield
            finally:
                self.ready = False
                notify(STOPPING)
                log.info("releasing %s", ", ".join(reversed([r.name for r in self.plan])))


@asynccontextmanager
async def open_worker_pool(runtime: Runtime) -> AsyncIterator[WorkerPool]:
    workers = runtime.settings.workers
    pool = WorkerPool(
        workers.count,
        name="fit",
        job_timeout_s=workers.job_timeout_s,
        on_restart=runtime.metrics.record_worker_restart,
    )
    async with pool:
        yield pool


def infrastructure_runtime(settings: Settings) -> Sequence[Resource]:
    """Only the worker pool: for an app that needs no store and no bench (tests)."""
    return [Resource("workers", open_worker_pool)]


def resolve_references(settings: Settings, bench: HardwareBench) -> References:
    """The fits' references from the settings alone, as on a real bench.

    In simulation mode the bench's place is `simulation.location`, the simulated
    world's: the daemon is told where it stands, never the simulator's values.
    """
    cal = settings.calibration
    latitude, longitude, height = cal.latitude_deg, cal.longitude_deg, cal.height_m
    if bench.sim is not None:
        loc = settings.simulation.location
        latitude, longitude, height = loc.latitude_deg, loc.longitude_deg, loc.height_m
    if cal.gravity_ms2 is not None:
        gravity = cal.gravity_ms2
    elif latitude is not None:
        gravity = normal_gravity(latitude, height)
    else:
        gravity = STANDARD_GRAVITY
    location = None
    if cal.field_ut is None and latitude is not None and longitude is not None:
        location = (latitude, longitude, height)
        # Evaluated now so that a model past its validity is reported at start-up.
        earth_field_magnitude_ut(latitude, longitude, height, datetime.now(UTC).date())
    references = References(gravity, cal.field_ut, location)
    if not references.has_field:
        log.warning(
            "the magnetometer has no field reference: set calibration.field_ut, or "
            "calibration.latitude_deg and calibration.longitude_deg; until then a session "
            'with the magnetometer must ask for "mag_reference": "estimated"'
        )
    return references


@asynccontextmanager
async def open_registry(runtime: Runtime) -> AsyncIterator[Registry]:
    url = runtime.settings.store.url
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
async def open_hardware(runtime: Runtime) -> AsyncIterator[HardwareBench]:
    bench = await asyncio.to_thread(open_bench, runtime.settings)
    log.info(
        "%s bench: %d devices (%s)",
        "simulated" if bench.simulated else "hardware",
        len(bench.devices),
        ", ".join(sorted(bench.devices)) or "none",
    )
    try:
        yield bench
    finally:
        await asyncio.to_thread(bench.close)


@asynccontextmanager
async def open_acquisition(runtime: Runtime) -> AsyncIterator[BlockSource]:
    bench = runtime.resource("hardware", HardwareBench)
    metrics = runtime.metrics
    last: dict[str, dict[str, int]] = {}

    def publish(device: DeviceHandle) -> None:
        # Called from the bus threads (or the acquisition process's receiving thread);
        # the counters are totals, so only deltas are exported (Prometheus counters
        # only go up).
        counters = device.counters
        before = last.get(device.device_id, {})
        delta = {k: v - before.get(k, 0) for k, v in counters.items()}
        last[device.device_id] = counters
        if delta["samples"]:
            metrics.record_samples(device.device_id, delta["samples"])
        if delta["fifo_overflows"]:
            metrics.record_fifo_overflow(device.device_id, delta["fifo_overflows"])
        if delta["fifo_near_full"]:
            metrics.record_fifo_near_full(device.device_id, delta["fifo_near_full"])
        if delta["i2c_errors"]:
            metrics.record_i2c_error(device.bus_name, delta["i2c_errors"])

    if bench.acquisition is not None:
        remote = bench.acquisition

        def publish_all(states: Sequence[DeviceHandle]) -> None:
            for state in states:
                publish(state)

        await asyncio.to_thread(remote.start, publish_all)
        try:
            yield remote
        finally:
            # The acquisition process keeps the buses a thread is stuck in from its close.
            await asyncio.to_thread(remote.stop)
        return
    acquisition = Acquisition(
        bench.drivers.values(),
        paced_clock=bench.paced_clock,
        on_block=lambda driver, _block: publish(driver),
    )
    acquisition.start()
    try:
        yield acquisition
    finally:
        if not await asyncio.to_thread(acquisition.stop):
            bench.in_use |= acquisition.busy_buses  # closed after us; it must not touch them


@asynccontextmanager
async def open_read_threads(runtime: Runtime) -> AsyncIterator[ReadThreads]:
    threads = ReadThreads()
    try:
        yield threads
    finally:
        await asyncio.to_thread(threads.close)


@asynccontextmanager
async def open_unit_cache(runtime: Runtime) -> AsyncIterator[UnitDocumentCache]:
    yield UnitDocumentCache(runtime.settings.server.unit_cache_s)


@asynccontextmanager
async def open_publisher(runtime: Runtime) -> AsyncIterator[Publisher]:
    registry = runtime.resource("registry", Registry)

    def current_document(serial: str) -> dict[str, Any] | None:
        # What GET /v1/units/{serial}/calibration answers (api/routes/units.py); a
        # test compares the published bytes with the fetched ones. None where the
        # fetch answers a problem (no calibration, or the latest one failed): the
        # retained document is then cleared, so the plant never flashes a stale one.
        try:
            chosen = registry.current_calibration(serial)
        except (NoCalibrationError, UnknownUnitError):
            return None
        return None if chosen.failures else calibration_set_document(chosen)

    async with Publisher(runtime.settings, registry, current_document) as publisher:
        yield publisher


@asynccontextmanager
async def open_sessions(
    runtime: Runtime, *, fit: Fit = run_fit_job
) -> AsyncIterator[SessionManager]:
    bench = runtime.resource("hardware", HardwareBench)
    publisher = runtime.resources.get("mqtt")
    manager = SessionManager(
        runtime.settings,
        registry=runtime.resource("registry", Registry),
        bench=bench,
        acquisition=runtime.resource("acquisition", BlockSource),
        workers=runtime.resource("workers", WorkerPool),
        references=resolve_references(runtime.settings, bench),
        on_stored=runtime.resource("unit_cache", UnitDocumentCache).invalidate,
        on_event=publisher.session_event if isinstance(publisher, Publisher) else None,
        fit=fit,
    )
    await manager.start()
    reporter = asyncio.create_task(_report_sessions(runtime.metrics, manager))
    try:
        yield manager
    finally:
        reporter.cancel()
        await manager.aclose()


async def _report_sessions(metrics: Metrics, manager: SessionManager) -> None:
    while True:
        metrics.set_sessions(manager.counts())
        while manager.fit_seconds:
            sensor, seconds = manager.fit_seconds.popleft()
            metrics.observe_fit(sensor, seconds)
        await asyncio.sleep(METRICS_INTERVAL_S)


def daemon_runtime(settings: Settings, *, fit: Fit = run_fit_job) -> Sequence[Resource]:
    """Everything `icocal serve` runs, in acquisition order; `fit` fits each device."""
    # The publisher opens before the sessions and closes after them, so a session's
    # last events are queued before it stops.
    publishing = [Resource("mqtt", open_publisher)] if settings.mqtt.enabled else []
    return [
        Resource("registry", open_registry),
        Resource("read_threads", open_read_threads),
        Resource("unit_cache", open_unit_cache),
        *publishing,
        Resource("workers", open_worker_pool),
        Resource("hardware", open_hardware),
        Resource("acquisition", open_acquisition),
        Resource("sessions", functools.partial(open_sessions, fit=fit)),
    ]
