"""CPU per step of one distinct-unit fetch, in this process, without HTTP or acquisition.

    .venv/bin/python benchmarks/fetch_components.py [--db sqlite | --db postgresql://...]

Stores the 400 units of benchmarks/unit_fleet.py, then times the three steps of the
slow path of GET /v1/units/{serial}/calibration for every unit in turn (the registry's
current set: query and rows to records; the document; its JSON rendering), the line's
fetch of the stored document (one SELECT), and whole requests through the ASGI app
(no socket, no acquisition): GET /v1/health and the fetch of each unit. CPU time of this
process (time.process_time, so a busy machine inflates it less than wall time), best
of 5 passes over the 400 units. Run it with another tree first on PYTHONPATH to
compare code versions on the same machine back to back.
"""

from __future__ import annotations

import argparse
import asyncio
import tempfile
import time
from collections.abc import AsyncIterator, Callable, Sequence
from contextlib import asynccontextmanager
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from api_benchmark import registry_url  # run as a script: benchmarks/ is on the path
from machine import describe
from unit_fleet import seed_registry, unit_serials

from icocal import __version__
from icocal.api.app import create_app
from icocal.daemon.read_threads import ReadThreads
from icocal.daemon.runtime import Resource, Runtime
from icocal.daemon.unit_cache import UnitDocumentCache
from icocal.exports import calibration_set_document, render
from icocal.settings import Settings, load_settings
from icocal.store import Registry

PASSES = 5


def best_ms(step: Callable[[Any], object], items: Sequence[Any]) -> float:
    """Least CPU per item over PASSES passes, in ms."""
    per_item = []
    for _ in range(PASSES):
        t0 = time.process_time()
        for item in items:
            step(item)
        per_item.append((time.process_time() - t0) / len(items) * 1000.0)
    return min(per_item)


def _resources(registry: Registry) -> Callable[[Settings], list[Resource]]:
    """What the fetch's route needs, and nothing else of the daemon."""

    @asynccontextmanager
    async def open_registry(runtime: Runtime) -> AsyncIterator[Registry]:
        yield registry

    @asynccontextmanager
    async def open_threads(runtime: Runtime) -> AsyncIterator[ReadThreads]:
        threads = ReadThreads()
        try:
            yield threads
        finally:
            threads.close()

    @asynccontextmanager
    async def open_cache(runtime: Runtime) -> AsyncIterator[UnitDocumentCache]:
        yield UnitDocumentCache(0.0)  # off, as in the API benchmark

    def factory(settings: Settings) -> list[Resource]:
        return [
            Resource("registry", open_registry),
            Resource("read_threads", open_threads),
            Resource("unit_cache", open_cache),
        ]

    return factory


async def _asgi_ms(registry: Registry, serials: Sequence[str]) -> tuple[float, float]:
    """CPU ms per whole request through the app: (GET /v1/health, the unit's fetch)."""
    app = create_app(load_settings(), runtime_factory=_resources(registry))
    runtime = app.state.icocal.runtime

    async def call(path: str) -> None:
        sent: list[dict[str, Any]] = []
        scope = {
            "type": "http",
            "asgi": {"version": "3.0"},
            "http_version": "1.1",
            "method": "GET",
            "scheme": "http",
            "path": path,
            "raw_path": path.encode(),
            "query_string": b"",
            "root_path": "",
            "headers": [(b"host", b"127.0.0.1")],
            "client": ("127.0.0.1", 40000),
            "server": ("127.0.0.1", 8155),
            "app": app,
        }

        async def receive() -> dict[str, Any]:
            return {"type": "http.request", "body": b"", "more_body": False}

        async def send(message: dict[str, Any]) -> None:
            sent.append(message)

        await app(scope, receive, send)
        assert sent[0]["status"] == 200, sent

    async def best(paths: Sequence[str]) -> float:
        per_item = []
        for _ in range(PASSES):
            t0 = time.process_time()
            for path in paths:
                await call(path)
            per_item.append((time.process_time() - t0) / len(paths) * 1000.0)
        return min(per_item)

    async with runtime.running():
        fetches = [f"/v1/units/{s}/calibration" for s in serials]
        for path in fetches:
            await call(path)  # warm: connections opened
        return await best(["/v1/health"] * len(serials)), await best(fetches)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--db", default="sqlite", help='"sqlite" or a PostgreSQL URL')
    args = parser.parse_args()
    print(f"icocal {__version__}, {describe()}, {datetime.now(UTC):%Y-%m-%d %H:%M} UTC")
    serials = unit_serials(400)
    with (
        tempfile.TemporaryDirectory(prefix="icocal-bench-") as tmp,
        registry_url(args.db, Path(tmp)) as (backend, url),
    ):
        seed_registry(url, serials)
        with Registry.open(url) as registry:
            sets = [registry.current_calibration(s) for s in serials]  # warm
            documents = [calibration_set_document(c) for c in sets]
            query = best_ms(registry.current_calibration, serials)
            document = best_ms(calibration_set_document, sets)
            json_ms = best_ms(lambda d: render(d, "json"), documents)
            # None for a tree from before the stored documents (a "before" run).
            stored = (
                best_ms(registry.current_document, serials)
                if hasattr(registry, "current_document")
                else None
            )
            health_app, fetch_app = asyncio.run(_asgi_ms(registry, serials))
    size = len(render(documents[0], "json"))
    print(f"\n{backend}, {len(serials)} units, JSON document {size} bytes")
    print(f"{'step':<38}{'CPU ms/fetch':>13}")
    print("-" * 51)
    for name, ms in (
        ("current set (query, rows)", query),
        ("document", document),
        ("JSON rendering", json_ms),
        ("total, slow path", query + document + json_ms),
        *([("stored document (the line's fetch)", stored)] if stored is not None else []),
        ("request via ASGI: GET /v1/health", health_app),
        ("request via ASGI: the unit's fetch", fetch_app),
    ):
        print(f"{name:<38}{ms:>13.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
