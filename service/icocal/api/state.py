"""The HTTP layer's view of the daemon's runtime: what routes read, 503 while it is not there."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, TypeVar

from icocal.api.problems import UnavailableError
from icocal.api.tokens import TokenVerifier
from icocal.daemon.metrics import Metrics
from icocal.daemon.runtime import Runtime
from icocal.settings import Settings

T = TypeVar("T")


@dataclass
class AppState:
    runtime: Runtime
    verifier: TokenVerifier

    @property
    def settings(self) -> Settings:
        return self.runtime.settings

    @property
    def metrics(self) -> Metrics:
        return self.runtime.metrics

    @property
    def resources(self) -> dict[str, Any]:
        return self.runtime.resources

    @property
    def started_at(self) -> float:
        return self.runtime.started_at

    @property
    def ready(self) -> bool:
        return self.runtime.ready

    def resource(self, name: str, kind: type[T]) -> T:
        """The resource opened under `name`; 503 while it is not (or no longer) open."""
        value = self.runtime.resources.get(name)
        if value is None:
            raise UnavailableError(f"The {name} are not available yet.", retry_after_s=2)
        if not isinstance(value, kind):
            raise TypeError(f"resource {name!r} is a {type(value).__name__}, not {kind.__name__}")
        return value
