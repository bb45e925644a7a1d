"""Worker processes that keep math and per-device state off the event loop.

- `WorkerPool`: run an importable, picklable function in a pool process
  (``await pool.run(fit, arrays)``); a dead worker is replaced and the job
  retried once.
- `ProcessActor`: one long-lived child hosting one picklable object
  (``await actor.call(Tracker.feed, block)``, typed as that method), restarted
  from its last snapshot if the child dies.

Processes come from an explicit forkserver context (spawn where forkserver is
missing), never fork: the daemon has threads, and forking a threaded process
can deadlock the child.

Error tree:

    WorkerError (an IcocalError)
     +-- WorkerCrashedError   the child died twice (reason names exit code / signal)
     +-- JobTimeoutError      a job ran past its timeout; its worker was killed
     +-- RemoteError          the job raised something that could not be sent back as itself
     +-- WorkerClosedError    the pool or actor was shut down
"""

from icocal.daemon.workers.actor import ProcessActor
from icocal.daemon.workers.context import DEFAULT_PRELOAD, worker_context
from icocal.daemon.workers.errors import (
    JobTimeoutError,
    RemoteError,
    WorkerClosedError,
    WorkerCrashedError,
    WorkerError,
    describe_exit,
)
from icocal.daemon.workers.pool import WorkerPool

__all__ = [
    "DEFAULT_PRELOAD",
    "JobTimeoutError",
    "ProcessActor",
    "RemoteError",
    "WorkerClosedError",
    "WorkerCrashedError",
    "WorkerError",
    "WorkerPool",
    "describe_exit",
    "worker_context",
]
