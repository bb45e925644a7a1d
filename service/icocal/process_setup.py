"""How a child process sets itself up: its name in ps, and its scheduling priority."""

from __future__ import annotations

import ctypes
import ctypes.util
import os

PR_SET_NAME = 15  # linux/prctl.h
COMM_LENGTH = 15  # TASK_COMM_LEN 16 with its terminating NUL (linux/sched.h)


def set_process_name(name: str) -> None:
    """Best effort: call the process `name` in ps and /proc/PID/comm (Linux only;
    longer names are cut by the kernel to 15 bytes, so callers keep theirs short)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        libc.prctl(PR_SET_NAME, name.encode()[:COMM_LENGTH], 0, 0, 0)
    except (OSError, AttributeError):
        pass


def set_niceness(niceness: int) -> str | None:
    """Set this process's nice value; None on success, else why it was refused.

    Called before the process starts any thread: on Linux the nice value belongs to
    each thread, and threads inherit their creator's. Lowering it below the current
    value needs CAP_SYS_NICE or an RLIMIT_NICE that allows it (systemd's LimitNICE=)."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, niceness)
    except OSError as exc:
        return f"{exc.strerror or exc} (nice {os.getpriority(os.PRIO_PROCESS, 0)} kept)"
    return None
