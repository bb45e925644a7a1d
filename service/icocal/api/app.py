"""The FastAPI app factory: routes, problem details and auth over a daemon runtime.

The runtime (what it opens, in which order) is built in `icocal.daemon.runtime`; the
app's lifespan only runs it, and routes reach its resources through `AppState`.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import AbstractAsyncContextManager, asynccontextmanager

from fastapi import FastAPI
from fastapi.routing import APIRoute

from icocal.api.dashboard import install_dashboard
from icocal.api.domain_errors import install_domain_handlers
from icocal.api.openapi import install_openapi
from icocal.api.problems import BodyLimitMiddleware, install_problem_handlers, problem_openapi
from icocal.api.routes import devices, refit, sessions, simulation, system, units
from icocal.api.state import AppState
from icocal.api.tokens import TokenVerifier
from icocal.api.versioning import API_PREFIX, API_VERSION, ApiVersionHeader
from icocal.daemon.runtime import Runtime, RuntimeFactory, infrastructure_runtime
from icocal.settings import Settings


def operation_id(route: APIRoute) -> str:
    """Stable ids (`system-get_health`) so generated clients keep their method names."""
    return f"{route.tags[0]}-{route.name}" if route.tags else route.name


def _lifespan(runtime: Runtime) -> AbstractAsyncContextManager[None]:
    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        async with runtime.running():
            yield

    return lifespan  # type: ignore[return-value]


def create_app(settings: Settings, *, runtime_factory: RuntimeFactory | None = None) -> FastAPI:
    """Build the app; nothing is opened until the lifespan runs (no import-time state).

    `runtime_factory` lists what the daemon opens (`icocal.daemon.runtime.daemon_runtime`
    for `icocal serve`); by default only a worker pool.
    """
    runtime = Runtime(settings, (runtime_factory or infrastructure_runtime)(settings))
    state = AppState(runtime=runtime, verifier=TokenVerifier(settings.auth.tokens))
    app = FastAPI(
        title="icocal",
        summary="Calibrate many MPU-9255 IMUs at once on an icosahedron fixture.",
        version=API_VERSION,
        openapi_url=f"{API_PREFIX}/openapi.json",
        docs_url=f"{API_PREFIX}/docs",
        redoc_url=None,
        lifespan=_lifespan(runtime),  # type: ignore[arg-type]
        generate_unique_id_function=operation_id,
    )
    app.state.icocal = state
    app.state.token_verifier = state.verifier
    install_problem_handlers(app)
    install_domain_handlers(app)
    app.add_middleware(units.LineFetch)  # the line's fetch, before routing (routes/units.py)
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.server.max_body_bytes)
    app.add_middleware(ApiVersionHeader)  # outermost: every answer carries the version
    app.include_router(system.router, prefix=API_PREFIX)
    for module in (devices, sessions, units, refit, simulation):
        app.include_router(module.router, prefix=API_PREFIX)
    app.include_router(system.metrics_router)
    install_dashboard(app)  # the page at / and its files under /ui/
    problem_openapi(app)
    install_openapi(app, settings)
    return app
