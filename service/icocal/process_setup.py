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


def set_realtime_priority(priority: int) -> str | None:
    """Run this process's threads under SCHED_FIFO at `priority` (1-99, sched(7)); 0
    leaves the policy as it is. None on success, else why it was refused.

    Like the nice value, the policy belongs to each thread and is inherited by the
    threads started afterwards, so this too comes before any thread starts. A FIFO
    thread takes a CPU from every ordinary one the moment it wakes, which no nice
    value gives. Unprivileged it needs RLIMIT_RTPRIO (systemd's LimitRTPRIO=). Not
    with SCHED_RESET_ON_FORK: the kernel applies it to every clone, so the threads
    started afterwards would lose both the policy and a negative nice value.
    """
    if priority == 0:
        return None
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        return f"SCHED_FIFO {priority}: {exc.strerror or exc}"
    except AttributeError:  # not Linux
        return f"SCHED_FIFO {priority}: not offered by this system"
    return None


def take_priority(niceness: int, realtime_priority: int) -> list[str]:
    """Both of the above, nice first (it is what stays when SCHED_FIFO is refused, or
    0); what was refused, as sentences for the log, empty when all was granted."""
    refused = []
    nice_refused = set_niceness(niceness)
    if nice_refused is not None:
        refused.append(
            f"nice {niceness}: {nice_refused} (allow it with LimitNICE={niceness} in the "
            "systemd unit, or CAP_SYS_NICE)"
        )
    rt_refused = set_realtime_priority(realtime_priority)
    if rt_refused is not None:
        refused.append(
            f"{rt_refused} (allow it with LimitRTPRIO={realtime_priority} and "
            "RestrictRealtime=no in the systemd unit, or CAP_SYS_NICE)"
        )
    return refused
