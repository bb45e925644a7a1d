"""A fixed set of worker processes that run importable functions for the event loop."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import pickle
from collections.abc import Callable
from multiprocessing.context import BaseContext
from types import TracebackType
from typing import Any, TypeVar

from icocal.daemon.workers.channel import ChildChannel, ChildDiedError
from icocal.daemon.workers.child import pool_worker_main
from icocal.daemon.workers.context import worker_context
from icocal.daemon.workers.errors import JobTimeoutError, WorkerClosedError, WorkerCrashedError

log = logging.getLogger(__name__)
T = TypeVar("T")
ATTEMPTS = 2  # the first run plus one retry after the worker died


def job_name(fn: Callable[..., Any]) -> str:
    return f"{getattr(fn, '__module__', '?')}.{getattr(fn, '__qualname__', repr(fn))}"


def decode_reply(ok: bool, body: bytes) -> Any:
    value = pickle.loads(body)
    if ok:
        return value
    raise value


class WorkerPool:
    """`size` worker processes; ``await pool.run(fn, *args)`` runs `fn` in one of them.

    A worker that dies (SIGKILL, segfault, OOM killer) while running a job is
    replaced and the job is retried once on a fresh worker; a second death
    raises WorkerCrashedError with the reason. A job past its timeout kills its
    worker and raises JobTimeoutError (no retry: it would most likely hang
    again). Cancelling the awaiting task also kills the worker, so a cancelled
    fit stops using CPU. Exceptions raised by `fn` come back as themselves.
    """

    def __init__(
        self,
        size: int,
        *,
        name: str = "worker",
        context: BaseContext | None = None,
        job_timeout_s: float | None = None,
        on_restart: Callable[[str], None] | None = None,
    ) -> None:
        if size < 1:
            raise ValueError(f"worker pool size must be at least 1, got {size}")
        self.size = size
        self.name = name
        self.job_timeout_s = job_timeout_s
        self.restarts = 0
        self._context = context
        self._on_restart = on_restart
        self._idle: asyncio.Queue[ChildChannel | None] = asyncio.Queue()
        self._workers: set[ChildChannel] = set()
        self._background: set[asyncio.Task[None]] = set()
        self._serial = 0
        self._started = False
        self._closed = False

    @property
    def pids(self) -> list[int]:
        return sorted(w.pid for w in self._workers if w.pid is not None and w.alive)

    async def start(self) -> None:
        if self._started:
            return
        self._started = True
        if self._context is None:
            self._context = await asyncio.to_thread(worker_context)
        workers = await asyncio.gather(*(self._spawn() for _ in range(self.size)))
        for worker in workers:
            self._idle.put_nowait(worker)

    async def __aenter__(self) -> WorkerPool:
        await self.start()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.aclose()

    async def run(
        self, fn: Callable[..., T], *args: Any, timeout_s: float | None = None, **kwargs: Any
    ) -> T:
        """Run ``fn(*args, **kwargs)`` in a worker and return its result."""
        if not self._started:
            raise RuntimeError(f"worker pool {self.name!r} was not started")
        timeout = timeout_s if timeout_s is not None else self.job_timeout_s
        name = job_name(fn)
        reason, exitcode = "", None
        for attempt in range(1, ATTEMPTS + 1):
            worker = await self._checkout(name)
            try:
                # asyncio.timeout, not wait_for: on Python 3.11 wait_for drops a cancel
                # that arrives as the reply does, and the caller would not stop.
                async with asyncio.timeout(timeout):
                    ok, body, _ = await worker.request("run", (fn, args, kwargs))
            except TimeoutError:
                self._replace_soon(worker, kill=True)
                raise JobTimeoutError(
                    f"job {name} ran longer than {timeout:g} s; its worker was killed",
                    timeout_s=timeout or 0.0,
                ) from None
            except ChildDiedError as died:
                reason, exitcode = died.reason, died.exitcode
                if self._closed:
                    raise WorkerClosedError(f"pool {self.name!r} shut down during {name}") from None
                log.warning(
                    "worker %s %s during %s (attempt %d)", worker.pid, reason, name, attempt
                )
                self._replace_soon(worker, kill=False)
                continue
            except asyncio.CancelledError:
                self._replace_soon(worker, kill=True)
                raise
            except BaseException:
                # The request never reached the child (e.g. fn or args not picklable).
                self._idle.put_nowait(worker)
                raise
            self._idle.put_nowait(worker)
            return decode_reply(ok, body)  # type: ignore[no-any-return]
        raise WorkerCrashedError(
            f"job {name} failed: its worker died on both attempts, last {reason}",
            reason=reason,
            exitcode=exitcode,
            attempts=ATTEMPTS,
        )

    async def aclose(self, grace_s: float = 5.0) -> None:
        """Stop every worker (ask, then SIGTERM, then SIGKILL) and reap them."""
        if self._closed:
            return
        self._closed = True
        for task in list(self._background):
            task.cancel()
        await asyncio.gather(*self._background, return_exceptions=True)
        await asyncio.gather(*(w.close(grace_s) for w in list(self._workers)))
        self._workers.clear()
        self._idle.put_nowait(None)  # wakes every waiter in turn (see _checkout)

    async def _checkout(self, job: str) -> ChildChannel:
        if self._closed:
            raise WorkerClosedError(f"pool {self.name!r} is shut down; cannot run {job}")
        worker = await self._idle.get()
        if worker is None:
            self._idle.put_nowait(None)
            raise WorkerClosedError(f"pool {self.name!r} is shut down; cannot run {job}")
        return worker

    async def _spawn(self) -> ChildChannel:
        assert self._context is not None
        self._serial += 1
        worker = ChildChannel(
            self._context, pool_worker_main, name=f"icocal-{self.name}-{self._serial}"
        )
        await worker.start()
        self._workers.add(worker)
        return worker

    def _replace_soon(self, worker: ChildChannel, *, kill: bool) -> None:
        task = asyncio.get_running_loop().create_task(self._replace(worker, kill=kill))
        self._background.add(task)
        task.add_done_callback(self._background.discard)

    async def _replace(self, worker: ChildChannel, *, kill: bool) -> None:
        if kill:
            worker.kill()
        await worker.close(grace_s=1.0)
        self._workers.discard(worker)
        if self._closed:
            return
        self.restarts += 1
        if self._on_restart is not None:
            with contextlib.suppress(Exception):
                self._on_restart(self.name)
        try:
            replacement = await self._spawn()
        except Exception:
            # The pool runs one worker short rather than taking the daemon down.
            log.exception("could not replace a worker of pool %r", self.name)
            return
        self._idle.put_nowait(replacement)
