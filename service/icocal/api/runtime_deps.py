"""Dependency aliases for the daemon runtime's resources (sessions, hardware, registry)."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends

from icocal.api.deps import resource_dependency
from icocal.daemon.bench import HardwareBench
from icocal.daemon.sessions.lifecycle import SessionManager
from icocal.daemon.unit_cache import UnitDocumentCache
from icocal.store import Registry

SessionsDep = Annotated[SessionManager, Depends(resource_dependency("sessions", SessionManager))]
BenchDep = Annotated[HardwareBench, Depends(resource_dependency("hardware", HardwareBench))]
RegistryDep = Annotated[Registry, Depends(resource_dependency("registry", Registry))]
UnitCacheDep = Annotated[
    UnitDocumentCache, Depends(resource_dependency("unit_cache", UnitDocumentCache))
]
