"""A short-lived cache of rendered unit documents for the production line's fetches.

Only the `yaml` and `c` exports use it: the default JSON fetch serves the document the
registry keeps rendered (store/_current_document.py), which costs less than this cache's
lookup plus its staleness. A line fetches the same unit's parameters several times while
it builds it, and the registry answer only changes when a calibration of that unit is
stored. This
daemon drops a unit's entry the moment it stores one; the time limit bounds how
stale an entry can be when another bench writes to a shared PostgreSQL registry.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

from icocal.exports import ExportFormat, render

MAX_ENTRIES = 4096  # units; about 4 kB each rendered in one format


class UnitDocumentCache:
    def __init__(self, ttl_s: float, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.ttl_s = ttl_s
        self._clock = clock
        self._entries: collections.OrderedDict[str, tuple[float, Mapping[str, Any], dict[str, str]]]
        self._entries = collections.OrderedDict()
        self._lock = threading.Lock()
        # Bumped by every invalidate: a document read before a store (its reader saw an
        # older generation) must not be cached after that store.
        self._generation: dict[str, int] = collections.defaultdict(int)
        self.hits = 0
        self.misses = 0

    @property
    def enabled(self) -> bool:
        return self.ttl_s > 0

    def generation(self, serial: str) -> int:
        with self._lock:
            return self._generation[serial]

    def get(self, serial: str, fmt: ExportFormat) -> str | None:
        if not self.enabled:
            return None
        with self._lock:
            entry = self._entries.get(serial)
            if entry is None or entry[0] <= self._clock():
                self.misses += 1
                return None
            self._entries.move_to_end(serial)
            _, document, rendered = entry
            if fmt not in rendered:
                rendered[fmt] = render(document, fmt)
            self.hits += 1
            return rendered[fmt]

    def put(
        self,
        serial: str,
        document: Mapping[str, Any],
        fmt: ExportFormat,
        generation: int,
        body: str | None = None,
    ) -> str:
        """Keep `document` and its rendering in `fmt` (`body`, rendered here if not given)
        if no store of the unit happened since `generation`; the rendering is returned."""
        if body is None:
            body = render(document, fmt)
        if self.enabled:
            with self._lock:
                if self._generation[serial] != generation:
                    return body
                self._entries[serial] = (self._clock() + self.ttl_s, document, {fmt: body})
                self._entries.move_to_end(serial)
                while len(self._entries) > MAX_ENTRIES:
                    self._entries.popitem(last=False)
        return body

    def invalidate(self, serial: str) -> None:
        with self._lock:
            self._generation[serial] += 1
            self._entries.pop(serial, None)
