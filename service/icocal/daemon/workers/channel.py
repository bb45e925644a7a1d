"""Parent side of one worker process: a duplex pipe, a reader thread, death detection.

The event loop never blocks on the child: sends go through a one-thread executor
(a large argument may fill the pipe) and a reader thread waits on both the pipe
and the process sentinel, handing replies and the exit back with
``call_soon_threadsafe``. Only the reader thread joins the process, because two
threads reaping one forkserver child can misread its exit status.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from multiprocessing.connection import wait
from multiprocessing.context import BaseContext
from multiprocessing.reduction import ForkingPickler
from typing import Any

from icocal.daemon.workers.errors import WorkerError, describe_exit

Reply = tuple[bool, bytes, bytes | None]  # ok, pickled body, pickled snapshot


class ChildDiedError(WorkerError):
    """Internal: the child exited while a request was outstanding."""

    def __init__(self, reason: str, exitcode: int | None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.exitcode = exitcode


class ChildChannel:
    def __init__(
        self,
        context: BaseContext,
        target: Callable[..., None],
        *args: Any,
        name: str,
    ) -> None:
        self.name = name
        self._conn, self._child_conn = context.Pipe(duplex=True)
        self._process = context.Process(  # type: ignore[attr-defined]
            target=target, args=(self._child_conn, *args), name=name, daemon=True
        )
        self._sender = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"{name}-send")
        self._ids = itertools.count()
        self._pending: dict[int, asyncio.Future[Reply]] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._exited: asyncio.Future[None] | None = None
        self.pid: int | None = None
        self.exitcode: int | None = None
        self.exit_reason: str | None = None

    @property
    def alive(self) -> bool:
        return self.pid is not None and self.exit_reason is None

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._exited = self._loop.create_future()
        starting = self._loop.run_in_executor(self._sender, self._process.start)
        cancelled = False
        try:
            await asyncio.shield(starting)
        except asyncio.CancelledError:
            # The start goes on in the executor whatever happens here; finish wiring the
            # child up so that close() can reap it, or it would outlive the daemon.
            cancelled = True
            await starting
        self.pid = self._process.pid
        self._child_conn.close()  # so the parent sees EOF when the child is gone
        threading.Thread(target=self._read_loop, name=f"{self.name}-read", daemon=True).start()
        if cancelled:
            raise asyncio.CancelledError

    async def request(self, kind: str, payload: Any) -> Reply:
        """Send one request and wait for its reply; ChildDiedError if the child exits first."""
        if self._loop is None or self._exited is None:
            raise RuntimeError(f"{self.name} was never started")
        if not self.alive:
            raise ChildDiedError(self.exit_reason or "not running", self.exitcode)
        request_id = next(self._ids)
        future: asyncio.Future[Reply] = self._loop.create_future()
        self._pending[request_id] = future
        try:
            sent = await self._loop.run_in_executor(
                self._sender, self._send, (request_id, kind, payload)
            )
            if not sent:
                # The pipe is broken or already closed, so the child is gone or cannot
                # hear us; killing it makes sure its exit resolves the future below.
                self.kill()
            return await future
        finally:
            self._pending.pop(request_id, None)

    def _send(self, message: Any) -> bool:
        """Send one message (in the sender thread); False if the pipe is unusable.

        Pickling happens first and outside the check, so an argument that cannot be
        pickled raises to the caller instead of looking like a dead pipe.
        """
        data = ForkingPickler.dumps(message)
        try:
            # A closed handle counts too: the reader thread closes the pipe when the
            # child exits, which can be just before the loop hears of it.
            self._conn.send_bytes(data)
        except (OSError, EOFError):
            return False
        return True

    def kill(self) -> None:
        if self.alive:
            with contextlib.suppress(ValueError, ProcessLookupError):
                self._process.kill()

    async def wait_exited(self, timeout_s: float | None) -> bool:
        assert self._exited is not None
        try:
            async with asyncio.timeout(timeout_s):  # not wait_for, which can drop a cancel
                await asyncio.shield(self._exited)
        except TimeoutError:
            return False
        return True

    async def close(self, grace_s: float = 5.0) -> None:
        """Ask the child to exit, then SIGTERM, then SIGKILL; always reaps it.

        With `grace_s` 0 the child is killed straight away.
        """
        if self._exited is None:  # never started
            self._sender.shutdown(wait=False)
            return
        try:
            if self.alive and grace_s <= 0:
                self.kill()
                await self.wait_exited(None)
            elif self.alive:
                await self._close_politely(grace_s)
        except BaseException:
            # Cancelled (or failing) half-way through a stop: nobody is left to finish
            # it, so the child goes now (the reader thread reaps it). The sender stays
            # up: a later close (the pool's, at shutdown) may still run through it.
            self.kill()
            raise
        self._sender.shutdown(wait=False)

    async def _close_politely(self, grace_s: float) -> None:
        assert self._loop is not None
        await self._loop.run_in_executor(self._sender, self._send, None)
        if not await self.wait_exited(grace_s):
            with contextlib.suppress(ValueError, ProcessLookupError):
                self._process.terminate()
            if not await self.wait_exited(grace_s):
                self.kill()
                await self.wait_exited(None)

    # -- reader thread -------------------------------------------------------

    def _read_loop(self) -> None:
        conn, sentinel = self._conn, self._process.sentinel
        while True:
            ready = wait([conn, sentinel])
            if conn not in ready:
                break
            try:
                request_id, ok, body, snapshot = conn.recv()
            except (EOFError, OSError):
                break
            self._post(self._resolve, request_id, (ok, body, snapshot))
        self._process.join()
        exitcode = self._process.exitcode
        self._process.close()
        conn.close()
        self._post(self._on_exit, exitcode)

    def _post(self, callback: Callable[..., None], *args: Any) -> None:
        assert self._loop is not None
        with contextlib.suppress(RuntimeError):  # the loop is already closed
            self._loop.call_soon_threadsafe(callback, *args)

    def _resolve(self, request_id: int, reply: Reply) -> None:
        future = self._pending.get(request_id)
        if future is not None and not future.done():
            future.set_result(reply)

    def _on_exit(self, exitcode: int | None) -> None:
        self.exitcode = exitcode
        self.exit_reason = describe_exit(exitcode)
        for future in self._pending.values():
            if not future.done():
                future.set_exception(ChildDiedError(self.exit_reason, exitcode))
        if self._exited is not None and not self._exited.done():
            self._exited.set_result(None)
