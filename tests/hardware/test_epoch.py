"""Devices of one bench share a sample timeline: holds are matched across devices by time."""

from __future__ import annotations

import numpy as np

from icocal.hardware import Mpu9255
from icocal.hardware.sim import SimBench


def _drivers(bench: SimBench, epoch: float | None) -> list[Mpu9255]:
    return [
        Mpu9255(
            bench.sim_buses[ref.bus_name],
            ref.address,
            bus_name=ref.bus_name,
            timebase=bench.clock,
            epoch=epoch,
        )
        for ref in bench.refs.values()
    ]


def _last_sample_times(bench: SimBench, drivers: list[Mpu9255]) -> np.ndarray:
    for d in drivers:  # initialised one after another, as a bench does
        d.initialise()
    for d in drivers:
        d.restart_stream()
    bench.clock.advance(0.02)
    return np.array([d.read_block().t[-1] for d in drivers])


def test_devices_initialised_one_after_another_share_the_benchs_epoch() -> None:
    bench = SimBench.stepped(4)
    times = _last_sample_times(bench, _drivers(bench, bench.clock.now()))
    # Drained within the same 20 ms: the same time to within a few sample periods.
    assert np.ptp(times) < 3 / 500.0


def test_without_an_epoch_each_device_counts_from_its_own_start() -> None:
    bench = SimBench.stepped(4)
    times = _last_sample_times(bench, _drivers(bench, None))
    # Each initialisation takes simulated time (reset, PLL, AK8963 set-up): the last
    # device's timeline starts that much later.
    assert np.ptp(times) > 0.3
