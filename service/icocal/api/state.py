"""What the lifespan builds and routes read: settings, metrics and the acquired resources."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from contextlib import AbstractAsyncContextManager
from dataclasses import dataclass, field
from typing import Any, TypeVar

from icocal.api.problems import UnavailableError
from icocal.api.tokens import TokenVerifier
from icocal.daemon.metrics import Metrics
from icocal.settings import Settings

T = TypeVar("T")


@dataclass
class AppState:
    settings: Settings
    metrics: Metrics
    verifier: TokenVerifier
    started_at: float = field(default_factory=time.monotonic)
    resources: dict[str, Any] = field(default_factory=dict)
    ready: bool = False

    def resource(self, name: str, kind: type[T]) -> T:
        """The resource opened under `name`; 503 while it is not (or no longer) open."""
        value = self.resources.get(name)
        if value is None:
            raise UnavailableError(f"The {name} are not available yet.", retry_after_s=2)
        if not isinstance(value, kind):
            raise TypeError(f"resource {name!r} is a {type(value).__name__}, not {kind.__name__}")
        return value


@dataclass(frozen=True)
class Resource:
    """One thing the lifespan acquires, in list order, and releases in reverse.

    `open` gets the AppState (so later resources can use earlier ones through
    ``state.resources``) and returns an async context manager; the value it
    yields is published as ``state.resources[name]``.
    """

    name: str
    open: Callable[[AppState], AbstractAsyncContextManager[Any]]


# Builds the resource list for an app: store, workers, buses, probing, acquisition.
RuntimeFactory = Callable[[Settings], Sequence[Resource]]
