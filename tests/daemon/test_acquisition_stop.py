"""Acquisition.stop with a bus thread stuck inside a transfer: reported, not forgotten."""

from __future__ import annotations

import threading

import pytest

from icocal.daemon.acquisition import Acquisition
from icocal.daemon.bench import open_simulated
from icocal.samples import SampleBlock
from icocal.settings import Settings


def test_a_thread_stuck_in_a_transfer_is_reported_and_still_counted_as_running() -> None:
    # Four devices: two on each of two buses, so one bus is stuck and one is not.
    bench = open_simulated(Settings.model_validate({"simulation": {"devices": 4}}))
    try:
        driver = next(iter(bench.drivers.values()))
        entered, release = threading.Event(), threading.Event()
        real_read = driver.read_block

        def hanging_read() -> SampleBlock:
            entered.set()
            release.wait(10.0)  # a transfer that does not return
            return real_read()

        driver.read_block = hanging_read  # type: ignore[method-assign]
        acquisition = Acquisition(bench.drivers.values(), paced_clock=bench.paced_clock)
        acquisition.start()
        assert entered.wait(5.0)
        assert acquisition.stop(timeout_s=0.2) is False
        assert acquisition.running  # the stuck thread is still listed
        assert acquisition.busy_buses == {driver.bus_name}
        # Closing the bench now leaves that bus's devices alone (the thread is inside one).
        slept: list[str] = []
        for other in bench.drivers.values():
            other.sleep = lambda d=other: slept.append(d.device_id)  # type: ignore[method-assign]
        bench.in_use |= acquisition.busy_buses
        bench.close()
        free = [d for d, drv in bench.drivers.items() if drv.bus_name != driver.bus_name]
        assert len(free) == 2 and slept == free
        with pytest.raises(RuntimeError, match="already running"):
            acquisition.start()  # never a second thread on the same bus
        release.set()
        assert acquisition.stop(timeout_s=5.0) is True
        assert not acquisition.running
        with pytest.raises(RuntimeError, match="was stopped"):
            acquisition.start()
    finally:
        bench.close()
