"""Code that runs inside worker processes: the request loops of pool workers and actors.

Protocol on the duplex pipe (parent -> child): ``(request_id, kind, payload)``;
``None`` asks the child to exit. Replies: ``(request_id, ok, body, snapshot)``
where `body` is pickled separately, so a reply that cannot be unpickled in the
parent fails only that request instead of the whole channel.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import multiprocessing
import pickle
import signal
import traceback
from multiprocessing.connection import Connection
from typing import Any

from icocal.daemon.workers.errors import RemoteError

PR_SET_NAME = 15  # linux/prctl.h; the kernel keeps the first 15 bytes of the name


def _set_up_child() -> None:
    # Ctrl-C in a terminal reaches the whole process group; the parent decides when
    # workers stop, so they must not die half-way through a job on SIGINT.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _name_process(multiprocessing.current_process().name)


def _name_process(name: str) -> None:
    """Best effort: show the worker's name (icocal-fit-N, icocal-segmenter-...) in
    /proc/PID/comm and ps, so that a benchmark can tell its processes apart (every
    worker comes from the same fork server, with the same command line)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        libc.prctl(PR_SET_NAME, name.encode()[:15], 0, 0, 0)
    except (OSError, AttributeError):
        pass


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
    _set_up_child()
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
    _set_up_child()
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
