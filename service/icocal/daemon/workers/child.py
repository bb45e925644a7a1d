"""Code that runs inside worker processes: the request loops of pool workers and actors.

Protocol on the duplex pipe (parent -> child): ``(request_id, kind, payload)``;
``None`` asks the child to exit. Replies: ``(request_id, ok, body, snapshot)``
where `body` is pickled separately, so a reply that cannot be unpickled in the
parent fails only that request instead of the whole channel.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import pickle
import signal
import traceback
from multiprocessing.connection import Connection
from typing import Any

from icocal.daemon.workers.errors import RemoteError
from icocal.process_setup import set_process_name

# Fits and segmentation are batch work: a fit may wait, and a segmenter's blocks queue
# for 40 s (daemon/acquisition.py). Acquisition may not wait: a FIFO overflows 42 ms
# after its last drain. On the realtime bench (2-core VM, 16 devices, 2026-12-18) the
# FIFO overflows came in bursts on every device while a session's fits ran at the
# acquisition process's priority; below it, they take only what acquisition leaves.
WORKER_NICENESS = 10


def _start_child() -> None:
    # Ctrl-C in a terminal reaches the whole process group; the parent decides when
    # workers stop, so they must not die half-way through a job on SIGINT.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with contextlib.suppress(OSError):  # raising one's own niceness is always allowed
        os.nice(WORKER_NICENESS)
    # icocal-fit-N, icocal-segmenter-... in /proc/PID/comm and ps: every worker comes
    # from the same fork server with the same command line, so a benchmark can tell
    # them apart only by this.
    set_process_name(multiprocessing.current_process().name)


def _encode_error(exc: BaseException) -> bytes:
    remote_tb = "".join(traceback.format_exception(exc))
    try:
        exc.add_note(f"raised in worker process:\n{remote_tb}")
        return pickle.dumps(exc)
    except Exception:
        return pickle.dumps(RemoteError(type(exc).__qualname__, str(exc), remote_tb))


def _encode_result(value: Any) -> tuple[bool, bytes]:
    try:
        return True, pickle.dumps(value)
    except Exception as exc:
        wrapped = TypeError(f"result of type {type(value).__qualname__} cannot be pickled: {exc}")
        return False, _encode_error(wrapped)


def pool_worker_main(conn: Connection) -> None:
    """Run ``fn(*args, **kwargs)`` for each request until told to stop."""
    _start_child()
    while True:
        try:
            message = conn.recv()
        except EOFError:
            return
        if message is None:
            return
        request_id, _kind, (fn, args, kwargs) = message
        try:
            ok, body = _encode_result(fn(*args, **kwargs))
        except Exception as exc:
            ok, body = False, _encode_error(exc)
        conn.send((request_id, ok, body, None))


def actor_main(conn: Connection, snapshot_every: int) -> None:
    """Host one object: load it from a snapshot, call its methods, snapshot every k calls."""
    _start_child()
    hosted: Any = None
    calls = 0
    while True:
        try:
            message = conn.recv()
        except EOFError:
            return
        if message is None:
            return
        request_id, kind, payload = message
        snapshot: bytes | None = None
        try:
            if kind == "load":
                hosted, calls = pickle.loads(payload), 0
                ok, body = True, pickle.dumps(None)
            else:  # "call"
                method, args, kwargs = payload
                try:
                    ok, body = _encode_result(getattr(hosted, method)(*args, **kwargs))
                finally:
                    calls += 1
                    if calls % snapshot_every == 0:
                        snapshot = pickle.dumps(hosted)
        except Exception as exc:
            ok, body = False, _encode_error(exc)
        conn.send((request_id, ok, body, snapshot))
