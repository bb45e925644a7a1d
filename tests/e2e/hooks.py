"""Picklable stand-ins the worker-failure tests put in place of the daemon's fit job.

`GatedFit` runs the real fit, but first records which worker process took the job
and waits until the test opens a gate, so a test can SIGKILL exactly that process
mid-fit however loaded the machine is. It is a class (not a closure) so the pool
can pickle it to a forkserver child.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from icocal.daemon.fitjob import FitJob, SensorOutcome, run_fit_job
from tests.daemon.workloads import wait_for_gate


def marker(directory: Path, device_id: str) -> Path:
    return directory / device_id.replace("/", "_")


def gate(directory: Path) -> Path:
    """The file whose existence lets the gated fits go on (no device id has a dot)."""
    return directory / "gate.open"


def open_gate(directory: Path) -> None:
    gate(directory).touch()


def close_gate(directory: Path) -> None:
    gate(directory).unlink(missing_ok=True)


@dataclass(frozen=True)
class GatedFit:
    directory: str

    def __call__(self, job: FitJob) -> list[SensorOutcome]:
        directory = Path(self.directory)
        with marker(directory, job.device_id).open("a") as f:
            f.write(f"{os.getpid()}\n")
        wait_for_gate(str(gate(directory)))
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
