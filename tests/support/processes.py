"""What the tests need to know about real processes, read from /proc."""

from __future__ import annotations

from pathlib import Path


def process_gone(pid: int) -> bool:
    """True once `pid` is neither running nor a zombie waiting to be reaped."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return True
    return state in ("X",)
