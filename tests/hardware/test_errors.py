"""Injected bus errors, a vanishing device, a stuck FIFO, magnetometer overflow."""

from __future__ import annotations

import numpy as np
import pytest

from icocal.hardware import DriverConfig, HardwareError
from icocal.hardware import registers as reg
from icocal.hardware.ak8963 import InternalMaster
from icocal.hardware.errors import MagnetometerError
from icocal.hardware.sim import Faults, SimBench, TruthSpread


def _bench() -> SimBench:
    return SimBench.stepped(2, seed=8, spread=TruthSpread.ideal(), noise=False, record_truth=True)


def test_transient_nacks_are_retried_and_data_stays_true() -> None:
    bench = _bench()
    dev = "i2c-1/0x68"
    driver = bench.make_driver(dev)
    driver.initialise()
    bench.inject(dev, Faults(nack_rate=0.15, timeout_rate=0.05, eio_rate=0.05))
    blocks = []
    for _ in range(100):
        bench.clock.advance(0.02)
        blocks.append(driver.read_block())
    assert driver.status == "ok"
    assert driver.i2c_errors > 20 and driver.retries > 20
    accel = np.concatenate([b.accel for b in blocks])
    truth = bench.delivered_truth(dev)
    assert len(accel) == len(truth.t) > 600  # failed bursts cost a FIFO reset each
    np.testing.assert_allclose(accel, truth.accel, atol=9.80665 / 8192)


def test_persistent_timeouts_make_the_device_faulty_with_a_reason() -> None:
    bench = _bench()
    driver = bench.make_driver("i2c-1/0x69", DriverConfig(recover_interval_s=100.0))
    driver.initialise()
    bench.inject("i2c-1/0x69", Faults(timeout_rate=1.0))
    for _ in range(5):
        bench.clock.advance(0.02)
        assert len(driver.read_block()) == 0  # never invented samples
    assert driver.status == "faulty"
    assert driver.fault_reason is not None and "errno 110" in driver.fault_reason
    assert "4 attempts" in driver.fault_reason


def test_device_that_disappears_and_comes_back() -> None:
    bench = _bench()
    dev = "i2c-1/0x68"
    driver = bench.make_driver(dev, DriverConfig(recover_interval_s=0.5))
    driver.initialise()
    start = bench.clock.now()
    bench.inject(dev, Faults(absent=[(start + 1.0, start + 2.0)]))
    states, sizes = [], []
    for _ in range(200):
        bench.clock.advance(0.02)
        block = driver.read_block()
        states.append(driver.status)
        sizes.append(len(block))
    assert "faulty" in states
    assert "NACK (errno 121)" in (driver.fault_reason or "NACK (errno 121)")
    assert states[-1] == "ok"
    assert driver.reinitialisations >= 1
    assert sum(sizes[-50:]) >= 490  # streaming again
    truth = bench.delivered_truth(dev)
    assert len(truth.t) == driver.samples


def test_device_absent_at_start_up_is_retried_until_it_answers() -> None:
    bench = _bench()
    dev = "i2c-1/0x68"
    driver = bench.make_driver(dev, DriverConfig(recover_interval_s=0.5))
    start = bench.clock.now()
    bench.inject(dev, Faults(absent=[(start, start + 1.0)]))
    with pytest.raises(HardwareError, match="NACK"):
        driver.initialise()
    assert driver.status == "faulty"
    sizes = []
    for _ in range(150):
        bench.clock.advance(0.02)
        sizes.append(len(driver.read_block()))  # never raises: retried every 0.5 s
    assert driver.status == "ok" and driver.fault_reason is None
    assert driver.reinitialisations == 1
    assert sum(sizes[-50:]) >= 490  # streaming since it came back
    assert len(bench.delivered_truth(dev).t) == driver.samples
    # Its samples keep the timeline it would have had from the start: the last one is
    # stamped about now (since the failed start), not 1 s behind the other devices.
    last = driver.read_block()
    bench.clock.advance(0.02)
    last = driver.read_block()
    assert abs(last.t[-1] - (bench.clock.now() - start)) < 0.01


def test_power_cycle_without_errors_is_caught_by_the_health_check() -> None:
    bench = _bench()
    dev = "i2c-1/0x69"
    driver = bench.make_driver(dev, DriverConfig(health_interval_s=0.2))
    driver.initialise()
    bench.clock.advance(0.02)
    driver.read_block()
    bench.chips[dev].power_on(bench.clock.now())  # brown-out: configuration gone
    got = 0
    for _ in range(100):
        bench.clock.advance(0.02)
        got += len(driver.read_block())
    assert driver.reinitialisations == 1
    assert got > 900


def test_stuck_fifo_is_reset_then_marked_faulty() -> None:
    bench = _bench()
    dev = "i2c-1/0x68"
    driver = bench.make_driver(dev, DriverConfig(recover_interval_s=100.0))
    driver.initialise()
    now = bench.clock.now()
    bench.inject(dev, Faults(stuck_fifo=[(now + 0.2, now + 60.0)]))
    for _ in range(250):
        bench.clock.advance(0.02)
        driver.read_block()
    assert driver.fifo_resets >= 1 and driver.reinitialisations >= 1
    assert driver.status == "faulty"
    assert "FIFO stuck" in (driver.fault_reason or "")


def test_magnetometer_overflow_samples_are_dropped_and_counted() -> None:
    bench = _bench()
    dev = "i2c-1/0x68"
    driver = bench.make_driver(dev)
    driver.initialise()
    now = bench.clock.now()
    bench.inject(dev, Faults(mag_overflow=[(now + 0.1, now + 0.3)]))
    mags = []
    for _ in range(25):
        bench.clock.advance(0.02)
        mags.append(driver.read_block().mag)
    assert 19 <= driver.mag_overflows <= 21
    assert 28 <= len(np.concatenate(mags)) <= 31  # 50 measurements minus the overflowed


def test_a_transfer_that_finished_while_the_thread_was_preempted_is_no_timeout() -> None:
    """Slave-4 polling on a loaded board: the thread is descheduled past the 50 ms
    deadline right after its first status poll; the transfer finished meanwhile."""
    bench = _bench()
    dev = "i2c-1/0x68"
    driver = bench.make_driver(dev)
    driver.initialise()
    calls = 0

    def now() -> float:
        nonlocal calls
        calls += 1
        if calls == 2:  # the first look at the clock after the first poll
            bench.clock.advance(0.2)
        return bench.clock.now()

    master = InternalMaster(driver._read, driver._write, bench.clock.sleep, now, dev)
    assert master.read_ak(reg.AK_WIA) == reg.AK_WIA_VALUE
    # With the device gone, the wait still ends, with the reason.
    bench.chips[dev].regs[reg.USER_CTRL] &= ~reg.USER_CTRL_I2C_MST_EN & 0xFF
    with pytest.raises(MagnetometerError, match="did not finish a transfer"):
        InternalMaster(
            driver._read, driver._write, bench.clock.sleep, bench.clock.now, dev
        ).read_ak(reg.AK_WIA)
