"""One long-lived child process hosting one picklable object (e.g. a per-device segmenter)."""

from __future__ import annotations

import asyncio
import logging
import pickle
from collections.abc import Callable
from multiprocessing.context import BaseContext
from types import TracebackType
from typing import Any, Concatenate, Generic, ParamSpec, TypeVar, cast

from icocal.daemon.workers.channel import ChildChannel, ChildDiedError
from icocal.daemon.workers.child import actor_main
from icocal.daemon.workers.context import worker_context
from icocal.daemon.workers.errors import JobTimeoutError, WorkerClosedError, WorkerCrashedError
from icocal.daemon.workers.pool import decode_reply

log = logging.getLogger(__name__)
T = TypeVar("T")
P = ParamSpec("P")
R = TypeVar("R")
# What crosses the pipe for one call: the method's name, its args and kwargs.
Call = tuple[str, tuple[Any, ...], dict[str, Any]]


class ProcessActor(Generic[T]):
    """Hosts `initial` in a child and calls its methods there, one at a time, in order.

    The child pickles the object back every `snapshot_every` calls. The actor
    keeps that snapshot plus the calls made since; if the child dies, a new one
    is loaded from the snapshot, the logged calls are replayed (their results
    dropped) and the interrupted call is retried once. Replay assumes the hosted
    object is deterministic given its inputs, as the segmenter is (its clock is
    the sample timestamps). A second death in one call raises WorkerCrashedError.

    Calls name the method by the hosted class's own function
    (``await actor.call(SessionTracker.feed, blocks)``), so the arguments and the
    result are typed as that method's.
    """

    def __init__(
        self,
        initial: T,
        *,
        name: str = "actor",
        snapshot_every: int = 50,
        context: BaseContext | None = None,
        call_timeout_s: float | None = None,
    ) -> None:
        if snapshot_every < 1:
            raise ValueError(f"snapshot_every must be at least 1, got {snapshot_every}")
        self.name = name
        self.snapshot_every = snapshot_every
        self.call_timeout_s = call_timeout_s
        self.restarts = 0
        self._context = context
        self._hosted_type = type(initial)
        self._snapshot = pickle.dumps(initial)
        self._since_snapshot: list[Call] = []
        self._child: ChildChannel | None = None
        self._lock = asyncio.Lock()
        self._closed = False

    @property
    def pid(self) -> int | None:
        return self._child.pid if self._child is not None and self._child.alive else None

    async def start(self) -> None:
        if self._child is None:
            if self._context is None:
                self._context = await asyncio.to_thread(worker_context)
            await self._start_child()

    async def __aenter__(self) -> ProcessActor[T]:
        try:
            await self.start()
        except BaseException:
            # __aexit__ does not run when __aenter__ fails (a session cancelled while
            # its actor starts): close here, or the child process is left behind.
            await self.aclose(grace_s=0.0)
            raise
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        # Left by an error or a cancel, nobody wants the hosted object any more, and a
        # polite stop waits for the child to finish what it is doing: kill it instead.
        await self.aclose(grace_s=5.0 if exc_type is None else 0.0)

    async def call(
        self, method: Callable[Concatenate[T, P], R], *args: P.args, **kwargs: P.kwargs
    ) -> R:
        """Run ``method(hosted, *args, **kwargs)`` in the child and return the result.

        `method` is a function of the hosted object's class (``Tracker.feed``); only its
        name crosses the pipe, so it must be that class's own attribute of that name.
        """
        name = method.__name__
        if getattr(self._hosted_type, name, None) is not method:
            raise TypeError(
                f"{method.__qualname__} is not a method of {self._hosted_type.__qualname__}"
            )
        async with self._lock:
            return cast(R, await self._call_locked((name, args, kwargs)))

    async def aclose(self, grace_s: float = 5.0) -> None:
        """Stop the child: asked politely for `grace_s`, then signalled; 0 kills at once."""
        self._closed = True
        if self._child is not None:
            await self._child.close(grace_s)

    # -- internals -----------------------------------------------------------

    async def _call_locked(self, call: Call) -> Any:
        for attempt in (1, 2):
            try:
                child = await self._live_child()  # restarts and replays after a death
                # asyncio.timeout, not wait_for: on Python 3.11 wait_for drops a cancel
                # that arrives as the reply does, so a cancelled session went on
                # collecting.
                async with asyncio.timeout(self.call_timeout_s):
                    ok, body, snap = await child.request("call", call)
            except TimeoutError:
                if self._child is not None:
                    self._child.kill()
                raise JobTimeoutError(
                    f"{self.name}.{call[0]} ran longer than {self.call_timeout_s:g} s; "
                    "the actor was killed and restarts from its snapshot",
                    timeout_s=self.call_timeout_s or 0.0,
                ) from None
            except asyncio.CancelledError:
                if self._child is not None:
                    self._child.kill()  # the call may have half-changed the object
                raise
            except ChildDiedError as died:
                self._raise_if_final(died, call[0], attempt)
                continue
            if snap is not None:
                self._snapshot, self._since_snapshot = snap, []
            else:
                self._since_snapshot.append(call)
            return decode_reply(ok, body)
        raise AssertionError("unreachable")

    def _raise_if_final(self, died: ChildDiedError, what: str, attempt: int) -> None:
        if self._closed:
            raise WorkerClosedError(f"actor {self.name!r} is shut down") from None
        log.warning("actor %s %s during %s (attempt %d)", self.name, died.reason, what, attempt)
        if attempt >= 2:
            raise WorkerCrashedError(
                f"actor {self.name} died twice during {what}, last {died.reason}",
                reason=died.reason,
                exitcode=died.exitcode,
                attempts=2,
            ) from None

    async def _live_child(self) -> ChildChannel:
        if self._closed:
            raise WorkerClosedError(f"actor {self.name!r} is shut down")
        if self._child is None:
            raise RuntimeError(f"actor {self.name!r} was not started")
        if not self._child.alive:
            await self._restart()
        assert self._child is not None
        return self._child

    async def _start_child(self) -> None:
        assert self._context is not None
        child = ChildChannel(
            self._context, actor_main, self.snapshot_every, name=f"icocal-{self.name}"
        )
        self._child = child  # before start: a cancelled start must still be closed by aclose
        await child.start()
        ok, body, _ = await child.request("load", self._snapshot)
        decode_reply(ok, body)

    async def _restart(self) -> None:
        if self._child is not None:
            await self._child.close(grace_s=1.0)
        self.restarts += 1
        await self._start_child()
        assert self._child is not None
        # Bring the new child to the state the dead one had after its last good call.
        for method, args, kwargs in self._since_snapshot:
            await self._child.request("call", (method, args, kwargs))
