"""The buses and drivers in the acquisition process: what the daemon sees of them.

A realtime simulated bench (its own process) is driven by the acquisition process (a
second one); the daemon's side is this test's process. Blocks are checked against the
simulator's truth and for continuity, health against what the child reports, and the
errors a real bench can give (a missing /dev/i2c-N, a child that dies) against the
messages the daemon shows.
"""

from __future__ import annotations

import itertools
import logging
import multiprocessing
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from icocal.daemon.acquisition import BlockQueue
from icocal.daemon.acquisition_process import PROCESS_NAME, AcquisitionProcess
from icocal.daemon.bench import HardwareBench, open_bench, open_simulated
from icocal.hardware import HardwareError
from icocal.hardware.sim.process import BenchProcess
from icocal.samples import SampleBlock
from icocal.settings import Settings
from tests.hardware.test_datasheet_drivers import calibrated

SAMPLE_RATE_HZ = 500.0


@pytest.fixture
def realtime() -> Iterator[HardwareBench]:
    settings = Settings.model_validate({"simulation": {"devices": 4, "realtime": True}})
    bench = open_simulated(settings)
    try:
        yield bench
    finally:
        bench.close()


def remote_of(bench: HardwareBench) -> AcquisitionProcess:
    assert bench.acquisition is not None
    return bench.acquisition


def collect(queue: BlockQueue, samples: int, timeout_s: float = 20.0) -> list[SampleBlock]:
    """Blocks from `queue` until they hold `samples` samples (the signal), or fail."""
    blocks: list[SampleBlock] = []
    deadline = time.monotonic() + timeout_s
    while sum(len(b) for b in blocks) < samples:
        assert time.monotonic() < deadline, f"only {sum(len(b) for b in blocks)} samples"
        blocks += queue.drain()
        time.sleep(0.01)
    return blocks


def test_the_drivers_run_in_a_process_of_their_own(realtime: HardwareBench) -> None:
    remote = remote_of(realtime)
    assert remote.alive and remote.pid != os.getpid()
    comm = Path(f"/proc/{remote.pid}/comm").read_text().strip()
    assert comm == PROCESS_NAME
    # Nothing in this process talks to a bus: every device is a mirror of the child's.
    assert realtime.drivers == {}
    assert (
        sorted(realtime.devices)
        == sorted(realtime.found)
        == [
            "i2c-1/0x68",
            "i2c-1/0x69",
            "i2c-2/0x68",
            "i2c-2/0x69",
        ]
    )
    for device in realtime.devices.values():
        assert device.status == "ok" and device.chip == "MPU-9255"
        assert device.who_am_i == 0x73 and device.has_magnetometer
        assert device.fingerprint == realtime.found[device.device_id].fingerprint
        assert device.config.rate_hz == SAMPLE_RATE_HZ


def test_subscribed_blocks_arrive_whole_and_read_gravity(realtime: HardwareBench) -> None:
    remote = remote_of(realtime)
    seen_states: list[int] = []
    remote.start(lambda states: seen_states.append(len(states)))
    queue = remote.subscribe("i2c-2/0x69")
    blocks = collect(queue, samples=1000)
    assert {b.device_id for b in blocks} == {"i2c-2/0x69"}
    # One stream: each block starts where the previous one ended, and where it does
    # not (a FIFO reset on a loaded machine), the block says so.
    for before, after in itertools.pairwise(blocks):
        joined = after.first_index == before.first_index + len(before)
        assert joined or after.discontinuity
        if joined:  # a period apart, give or take the sample clock's correction
            step = after.t[0] - before.t[-1]
            assert abs(step * SAMPLE_RATE_HZ - 1.0) < 0.25, step
    for block in blocks:
        np.testing.assert_allclose(np.diff(block.t), 1.0 / SAMPLE_RATE_HZ, rtol=1e-9)
    # The fixture is at rest: the truth's calibration turns the mean reading into g.
    assert isinstance(realtime.sim, BenchProcess)
    truth = realtime.sim.truth("i2c-2/0x69")
    raw = np.concatenate([b.accel for b in blocks]).mean(axis=0)
    g = np.linalg.norm(calibrated(truth.accel_K, truth.accel_b, raw))
    assert abs(g - realtime.sim.gravity_ms2) < 0.01 * realtime.sim.gravity_ms2
    # Health and counters come back too, for every device, subscribed or not.
    assert seen_states and set(seen_states) == {4}
    counts = {d: h.counters["samples"] for d, h in realtime.devices.items()}
    assert min(counts.values()) > 0 and counts["i2c-2/0x69"] >= 1000 - 300
    assert remote.stop() is True and not remote.running


def test_an_unsubscribed_device_sends_no_blocks(realtime: HardwareBench) -> None:
    remote = remote_of(realtime)
    remote.start()
    first = remote.subscribe("i2c-1/0x68")
    second = remote.subscribe("i2c-1/0x68")  # two sessions' views of one device
    collect(second, samples=200)
    remote.unsubscribe(second)
    second.drain()  # what came in before the unsubscription
    collect(first, samples=200)  # the other subscriber still gets its blocks
    remote.unsubscribe(first)
    first.drain()
    # Another device's next 200 samples are the clock: nothing more reached the two.
    collect(remote.subscribe("i2c-2/0x68"), samples=200)
    assert first.drain() == [] and second.drain() == []
    with pytest.raises(KeyError):
        remote.subscribe("i2c-9/0x68")


def test_a_child_that_dies_leaves_every_device_faulty_with_the_reason(
    realtime: HardwareBench,
) -> None:
    remote = remote_of(realtime)
    remote.start()
    assert remote.pid is not None
    os.kill(remote.pid, signal.SIGKILL)
    assert remote.ended.wait(10.0)
    for device in realtime.devices.values():
        assert device.status == "faulty"
        assert device.fault_reason == "the acquisition process ended"
    assert not remote.running


def test_a_missing_bus_is_a_clear_error_and_leaves_no_process() -> None:
    settings = Settings.model_validate({"hardware": {"buses": ["/dev/i2c-250"]}})
    with pytest.raises(HardwareError, match=r"cannot open i2c-250: /dev/i2c-250 does not exist"):
        open_bench(settings)
    assert [p for p in multiprocessing.active_children() if p.name == PROCESS_NAME] == []


def test_close_ends_the_child_and_the_bench(realtime: HardwareBench) -> None:
    remote = remote_of(realtime)
    remote.start()
    collect(remote.subscribe("i2c-1/0x69"), samples=100)
    realtime.close()
    assert not remote.alive and remote.exitcode == 0
    assert isinstance(realtime.sim, BenchProcess) and not realtime.sim.alive


def thread_scheduling(pid: int) -> set[tuple[int, int, int]]:
    """(policy, rt_priority, nice) of every thread of `pid`: on Linux each thread has
    its own (proc(5): /proc/PID/task/TID/stat fields 41, 40 and 19)."""
    values = set()
    for stat in Path(f"/proc/{pid}/task").glob("*/stat"):
        fields = stat.read_text().rsplit(")", 1)[1].split()  # fields[0] is field 3
        values.add((int(fields[38]), int(fields[37]), int(fields[16])))
    return values


def running_threads(bench: HardwareBench) -> tuple[int, int]:
    """Start acquisition and wait for its first samples: (acquisition pid, bench pid)."""
    remote = remote_of(bench)
    remote.start()
    collect(remote.subscribe("i2c-1/0x68"), samples=50)  # the bus threads are running
    assert remote.pid is not None and len(list(Path(f"/proc/{remote.pid}/task").iterdir())) > 2
    assert isinstance(bench.sim, BenchProcess) and bench.sim.pid is not None
    return remote.pid, bench.sim.pid


def test_the_bus_threads_and_the_bench_take_the_configured_nice_value() -> None:
    # A higher nice value (lower priority) is always allowed, so this runs as any user;
    # the default, -10, needs LimitNICE= or CAP_SYS_NICE (deploy/systemd/icocal.service).
    settings = Settings.model_validate(
        {
            "hardware": {"acquisition_nice": 7, "acquisition_realtime_priority": 0},
            "simulation": {"devices": 2, "realtime": True},
        }
    )
    bench = open_simulated(settings)
    try:
        for pid in running_threads(bench):
            assert thread_scheduling(pid) == {(os.SCHED_OTHER, 0, 7)}
        assert os.getpriority(os.PRIO_PROCESS, 0) != 7  # the daemon's own is untouched
    finally:
        bench.close()


def fifo_allowed() -> bool:
    """Whether a process of this user may take SCHED_FIFO (root, CAP_SYS_NICE or
    RLIMIT_RTPRIO): asked of a throwaway child, so this process keeps its policy."""
    probe = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"
    child = subprocess.run([sys.executable, "-c", probe], check=False, capture_output=True)
    return child.returncode == 0


def test_with_a_realtime_priority_the_bus_threads_and_the_bench_run_first(
    caplog: pytest.LogCaptureFixture,
) -> None:
    settings = Settings.model_validate(
        {
            "hardware": {"acquisition_realtime_priority": 3},
            "simulation": {"devices": 2, "realtime": True},
        }
    )
    with caplog.at_level(logging.WARNING, logger="icocal.daemon.acquisition_process"):
        bench = open_simulated(settings)
    try:
        pids = running_threads(bench)
        if fifo_allowed():
            for pid in pids:
                assert {(policy, rt) for policy, rt, _ in thread_scheduling(pid)} == {
                    (os.SCHED_FIFO, 3)
                }
            assert "SCHED_FIFO" not in caplog.text
        else:  # refused: the ordinary scheduler stays, and the log says how to allow it
            for pid in pids:
                assert {policy for policy, _, _ in thread_scheduling(pid)} == {os.SCHED_OTHER}
            assert "SCHED_FIFO 3" in caplog.text and "LimitRTPRIO=3" in caplog.text
        assert os.sched_getscheduler(0) == os.SCHED_OTHER  # the daemon's own is untouched
    finally:
        bench.close()
