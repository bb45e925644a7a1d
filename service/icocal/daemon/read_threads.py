"""Two threads of their own for the production line's fetches from the registry.

`asyncio.to_thread` runs on the loop's default executor, min(32, CPUs + 4) threads: six
on a two-core board. Under the line's load (hundreds of fetches a second), six threads
each holding part of a fetch contend with one another, with the bus threads and with the
event loop for the interpreter lock, and each hand-over of the lock costs CPU. On the
API benchmark's distinct-unit phase (SQLite, 2-core VM, 2026-12-17) two threads of
their own cut the daemon's CPU per fetch from 2.3-2.6 ms to 1.7-2.0 ms and let it keep
up with 500 requests/s (docs/api.md). Two rather than one: on PostgreSQL one fetch's
round trip then overlaps the other's Python work.
"""

from __future__ import annotations

import asyncio
import contextvars
import functools
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import ParamSpec, TypeVar

P = ParamSpec("P")
T = TypeVar("T")
READ_THREADS = 2


class ReadThreads:
    """Runs blocking registry reads (with their document building) off the event loop."""

    def __init__(self, threads: int = READ_THREADS) -> None:
        self._executor = ThreadPoolExecutor(threads, thread_name_prefix="icocal-read")

    async def run(self, read: Callable[P, T], *args: P.args, **kwargs: P.kwargs) -> T:
        """`read(*args)` on one of the threads, in the caller's context (as to_thread)."""
        context = contextvars.copy_context()
        loop = asyncio.get_running_loop()
        call = functools.partial(context.run, read, *args, **kwargs)
        return await loop.run_in_executor(self._executor, call)

    def close(self) -> None:
        """Wait for the reads under way, then stop the threads."""
        self._executor.shutdown(wait=True)
