"""Picklable stand-ins the worker-failure tests put in place of the daemon's fit job.

`SlowFit` runs the real fit, but first records which worker process took the job
and waits, so a test has time to SIGKILL exactly that process mid-fit. It is a
class (not a closure) so the pool can pickle it to a forkserver child.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

from icocal.daemon.fitjob import FitJob, SensorOutcome, run_fit_job


def marker(directory: Path, device_id: str) -> Path:
    return directory / device_id.replace("/", "_")


@dataclass(frozen=True)
class SlowFit:
    directory: str
    delay_s: float

    def __call__(self, job: FitJob) -> list[SensorOutcome]:
        with marker(Path(self.directory), job.device_id).open("a") as f:
            f.write(f"{os.getpid()}\n")
        time.sleep(self.delay_s)
        return run_fit_job(job)


def worker_pids(directory: Path, device_id: str) -> list[int]:
    """The pid of every worker that started this device's fit, in order."""
    path = marker(directory, device_id)
    if not path.exists():
        return []
    return [int(line) for line in path.read_text().split()]


@dataclass(frozen=True)
class RaisingFit:
    """The real fit, except that one device's job raises as a bug in the math would."""

    device_id: str

    def __call__(self, job: FitJob) -> list[SensorOutcome]:
        if job.device_id == self.device_id:
            raise ValueError(f"simulated defect fitting {job.device_id}")
        return run_fit_job(job)
