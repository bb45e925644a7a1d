"""Devices of one bench share a sample timeline: holds are matched across devices by time."""

from __future__ import annotations

import numpy as np

from icocal.hardware import Mpu9255
from icocal.hardware.sim import SimBench
from icocal.hardware.sim.truth import TruthSpread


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


def test_devices_with_fast_and_slow_sample_clocks_stay_on_the_hosts_clock() -> None:
    # The MPU-9255's sample clock is good to +-1 % (DS 4.15): counting samples at the
    # nominal rate would put these devices 0.25-0.6 s apart within a minute, and a
    # shared hold lasts a few seconds; an hour of it lost them their shared holds.
    bench = SimBench.stepped(
        3, spread=TruthSpread(rate_error_ppm=8000.0), seed=3, record_truth=True
    )
    errors = [bench.chips[d].truth.rate_error_ppm for d in bench.device_ids]
    assert max(errors) - min(errors) > 5000  # fast and slow chips, well apart
    epoch = bench.clock.now()
    drivers = _drivers(bench, epoch)
    for d in drivers:
        d.initialise()
    for d in drivers:
        d.restart_stream()
    last: list[float] = [0.0] * len(drivers)
    for _ in range(3000):  # 60 s of 20 ms polls
        bench.clock.advance(0.02)
        for i, d in enumerate(drivers):
            block = d.read_block()
            if len(block):
                last[i] = float(block.t[-1])
                # Within a block the samples keep the nominal spacing exactly.
                np.testing.assert_allclose(np.diff(block.t), 1 / 500, rtol=1e-9)
    for dev, d, t in zip(bench.device_ids, drivers, last, strict=True):
        true_time = bench.delivered_truth(dev).t[-1] - epoch  # when the chip took it
        assert d.fifo_overflows == 0
        assert abs(t - true_time) < 0.005, (dev, t, true_time)
