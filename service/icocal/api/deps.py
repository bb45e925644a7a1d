"""Typed access to app state and the runtime's resources for route functions, as
`Annotated` aliases (each a 503 problem while its resource is not open)."""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import Annotated, TypeVar

from fastapi import Depends, Request

from icocal.api.state import AppState
from icocal.daemon.bench import HardwareBench
from icocal.daemon.metrics import Metrics
from icocal.daemon.read_threads import ReadThreads
from icocal.daemon.sessions.lifecycle import SessionManager
from icocal.daemon.unit_cache import UnitDocumentCache
from icocal.daemon.workers import WorkerPool
from icocal.settings import Settings
from icocal.store import Registry

T = TypeVar("T")


async def get_app_state(request: Request) -> AppState:
    state = getattr(request.app.state, "icocal", None)
    if not isinstance(state, AppState):
        raise RuntimeError("app was not built by icocal.api.app.create_app")
    return state


async def get_settings(state: Annotated[AppState, Depends(get_app_state)]) -> Settings:
    return state.settings


async def get_metrics(state: Annotated[AppState, Depends(get_app_state)]) -> Metrics:
    return state.metrics


def resource_dependency(name: str, kind: type[T]) -> Callable[[AppState], Awaitable[T]]:
    """A dependency returning the lifespan resource `name` (503 problem while absent).

    Async on purpose: FastAPI runs a plain `def` dependency in a worker thread, and a
    thread hop per dependency per request costs more than everything else these do.
    """

    async def dependency(state: Annotated[AppState, Depends(get_app_state)]) -> T:
        return state.resource(name, kind)

    dependency.__name__ = f"get_{name}"
    return dependency


AppStateDep = Annotated[AppState, Depends(get_app_state)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
MetricsDep = Annotated[Metrics, Depends(get_metrics)]
WorkersDep = Annotated[WorkerPool, Depends(resource_dependency("workers", WorkerPool))]
SessionsDep = Annotated[SessionManager, Depends(resource_dependency("sessions", SessionManager))]
BenchDep = Annotated[HardwareBench, Depends(resource_dependency("hardware", HardwareBench))]
RegistryDep = Annotated[Registry, Depends(resource_dependency("registry", Registry))]
ReadThreadsDep = Annotated[ReadThreads, Depends(resource_dependency("read_threads", ReadThreads))]
UnitCacheDep = Annotated[
    UnitDocumentCache, Depends(resource_dependency("unit_cache", UnitDocumentCache))
]
