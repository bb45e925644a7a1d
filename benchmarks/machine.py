"""One line naming the machine a benchmark ran on, for the tables' headers."""

from __future__ import annotations

import os
import platform

import numpy as np


def describe() -> str:
    """CPU model (from /proc/cpuinfo where there is one), cores, Python and numpy versions."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return (
        f"{cpu}, {os.cpu_count()} CPUs, Python {platform.python_version()}, numpy {np.__version__}"
    )
