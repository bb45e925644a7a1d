"""What the tests need to know about real processes, read from /proc."""

from __future__ import annotations

from pathlib import Path


def process_state(pid: int) -> str | None:
    """The kernel's one-letter state of `pid` (R, S, T, Z, ...), None once it is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return None


def process_gone(pid: int) -> bool:
    """True once `pid` is neither running nor a zombie waiting to be reaped."""
    return process_state(pid) in (None, "X")


def process_stopped(pid: int) -> bool:
    """True once a SIGSTOP has taken effect (state T, or t under a tracer)."""
    return process_state(pid) in ("T", "t")
