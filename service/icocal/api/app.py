"""The FastAPI app factory and its lifespan."""

from __future__ import annotations

import gc
import logging
from collections.abc import AsyncIterator, Sequence
from contextlib import AbstractAsyncContextManager, AsyncExitStack, asynccontextmanager

from fastapi import FastAPI
from fastapi.routing import APIRoute

from icocal.api.domain_errors import install_domain_handlers
from icocal.api.metrics import Metrics
from icocal.api.openapi import install_openapi
from icocal.api.problems import install_problem_handlers, problem_openapi
from icocal.api.routes import devices, sessions, simulation, system, units
from icocal.api.state import AppState, Resource, RuntimeFactory
from icocal.api.tokens import TokenVerifier
from icocal.api.versioning import API_PREFIX, API_VERSION, ApiVersionHeader
from icocal.daemon.notify import READY, STOPPING, notify
from icocal.daemon.workers import WorkerPool
from icocal.settings import Settings

log = logging.getLogger(__name__)


def operation_id(route: APIRoute) -> str:
    """Stable ids (`system-get_health`) so generated clients keep their method names."""
    return f"{route.tags[0]}-{route.name}" if route.tags else route.name


@asynccontextmanager
async def open_worker_pool(state: AppState) -> AsyncIterator[WorkerPool]:
    workers = state.settings.workers
    pool = WorkerPool(
        workers.count,
        name="fit",
        job_timeout_s=workers.job_timeout_s,
        on_restart=state.metrics.record_worker_restart,
    )
    async with pool:
        yield pool


def infrastructure_runtime(settings: Settings) -> Sequence[Resource]:
    """The default runtime until the store, buses and acquisition are wired in."""
    return [Resource("workers", open_worker_pool)]


def _lifespan(state: AppState, resources: Sequence[Resource]) -> AbstractAsyncContextManager[None]:
    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        async with AsyncExitStack() as stack:
            for resource in resources:
                log.info("opening %s", resource.name)
                value = await stack.enter_async_context(resource.open(state))
                state.resources[resource.name] = value
                # Unpublished before it closes (LIFO), so late requests get a 503, not
                # a half-closed object.
                stack.callback(state.resources.pop, resource.name, None)
            # Everything built so far (modules, numpy, the runtime) lives as long as the
            # daemon; moving it out of the collector's reach keeps full collections from
            # scanning it, which otherwise pause every request for tens of milliseconds.
            gc.collect()
            gc.freeze()
            state.ready = True
            notify(READY)
            try:
                yield
            finally:
                state.ready = False
                notify(STOPPING)
                log.info("releasing %s", ", ".join(reversed([r.name for r in resources])))

    return lifespan  # type: ignore[return-value]


def create_app(settings: Settings, *, runtime_factory: RuntimeFactory | None = None) -> FastAPI:
    """Build the app; nothing is opened until the lifespan runs (no import-time state)."""
    resources = list((runtime_factory or infrastructure_runtime)(settings))
    names = [r.name for r in resources]
    if len(set(names)) != len(names):
        raise ValueError(f"runtime resources must have unique names, got {names}")
    state = AppState(
        settings=settings, metrics=Metrics(), verifier=TokenVerifier(settings.auth.tokens)
    )
    app = FastAPI(
        title="icocal",
        summary="Calibrate many MPU-9255 IMUs at once on an icosahedron fixture.",
        version=API_VERSION,
        openapi_url=f"{API_PREFIX}/openapi.json",
        docs_url=f"{API_PREFIX}/docs",
        redoc_url=None,
        lifespan=_lifespan(state, resources),  # type: ignore[arg-type]
        generate_unique_id_function=operation_id,
    )
    app.state.icocal = state
    app.state.token_verifier = state.verifier
    install_problem_handlers(app)
    install_domain_handlers(app)
    app.add_middleware(ApiVersionHeader)  # outermost: every answer carries the version
    app.include_router(system.router, prefix=API_PREFIX)
    for module in (devices, sessions, units, simulation):
        app.include_router(module.router, prefix=API_PREFIX)
    app.include_router(system.metrics_router)
    problem_openapi(app)
    install_openapi(app, settings)
    return app
