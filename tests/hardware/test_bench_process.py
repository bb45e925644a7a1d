"""The realtime bench in a process of its own, reached through `RemoteBus` pipes.

The daemon's code path over the proxy buses is the hardware one: these tests read the
chips through them as drivers would, against the truth and against the same bench
built in this process, and show that a late poll still overflows a FIFO.
"""

from __future__ import annotations

import errno
import time
from collections.abc import Iterator

import numpy as np
import pytest
from smbus2 import i2c_msg

from icocal.daemon.workers.context import worker_context
from icocal.hardware import DriverConfig, Mpu9255
from icocal.hardware import registers as reg
from icocal.hardware.sim import DEFAULT_FIELD_UT, SimBench, SteppedClock, TruthSpread
from icocal.hardware.sim.bus import FAST_MODE_HZ, READ_OVERHEAD_BITS
from icocal.hardware.sim.process import BenchProcess, BenchSpec, start_bench_process
from icocal.units import STANDARD_GRAVITY
from tests.hardware.test_datasheet_drivers import G, PollingBypassDriver, calibrated

SEED = 11


def spec(devices: int) -> BenchSpec:
    return BenchSpec(
        devices=devices,
        seed=SEED,
        spread=TruthSpread(),
        gravity_ms2=STANDARD_GRAVITY,
        field_ut=DEFAULT_FIELD_UT,
        clock_origin=time.monotonic(),
        face_order="sequential",
        transition_s=1.5,
        perturbations=False,
    )


@pytest.fixture
def remote() -> Iterator[BenchProcess]:
    bench = start_bench_process(spec(2), worker_context())
    try:
        yield bench
    finally:
        bench.close()


def test_a_datasheet_driver_reads_g_and_b_through_the_proxy_bus(remote: BenchProcess) -> None:
    bus = remote.buses["i2c-1"]
    driver = PollingBypassDriver(bus, remote.clock)  # type: ignore[arg-type]
    driver.start()
    imu = [driver.imu_sample() for _ in range(200)]
    mag = [driver.mag_sample() for _ in range(8)]
    truth = remote.truth("i2c-1/0x68")
    accel = calibrated(truth.accel_K, truth.accel_b, np.mean([a for a, _ in imu], axis=0))
    field = calibrated(truth.mag_K, truth.mag_b, np.mean(mag, axis=0))
    assert np.linalg.norm(accel) == pytest.approx(G, rel=0.01)
    assert np.linalg.norm(field) == pytest.approx(np.linalg.norm(remote.field_world_ut), rel=0.01)
    # The same bytes as the same bench in this process: the fuse ROM of the same seed.
    local = SimBench.create(2, seed=SEED, clock=SteppedClock(), spread=TruthSpread())
    here = PollingBypassDriver(local.sim_buses["i2c-1"], local.clock)  # type: ignore[arg-type]
    here.start()
    assert driver.asa == here.asa
    assert remote.device_ids == local.device_ids


def test_transfers_take_their_wire_time_and_raise_the_adapters_errors(
    remote: BenchProcess,
) -> None:
    bus = remote.buses["i2c-1"]
    w, r = i2c_msg.write(0x68, [reg.WHO_AM_I]), i2c_msg.read(0x68, 1)
    bus.i2c_rdwr(w, r)
    assert bytes(r)[0] == reg.WHO_AM_I_MPU9255
    w, r = i2c_msg.write(0x68, [reg.FIFO_R_W]), i2c_msg.read(0x68, 240)
    start = time.perf_counter()
    bus.i2c_rdwr(w, r)
    assert time.perf_counter() - start >= (READ_OVERHEAD_BITS + 9 * 240) / FAST_MODE_HZ
    with pytest.raises(OSError) as nack:
        bus.read_byte_data(0x50, 0x00)  # nobody at 0x50
    assert nack.value.errno == errno.EREMOTEIO
    with pytest.raises(ValueError, match="32 bytes"):
        bus.read_i2c_block_data(0x68, reg.FIFO_R_W, 33)  # smbus2's own limit
    remote.close()
    with pytest.raises(OSError) as gone:
        bus.read_byte_data(0x68, reg.WHO_AM_I)
    assert gone.value.errno == errno.EIO  # the driver counts it as a bus error


def test_a_late_poll_overflows_the_fifo_on_the_wall_clock(remote: BenchProcess) -> None:
    bus = remote.buses["i2c-1"]
    driver = Mpu9255(bus, 0x69, bus_name="i2c-1", config=DriverConfig(), timebase=remote.clock)
    driver.initialise()
    driver.restart_stream()
    assert len(driver.read_block()) >= 0 and driver.fifo_overflows == 0
    # No poll while the chip fills its FIFO past its whole frames (an overflow): the
    # signal is the chip's own FIFO count, read without draining it.
    limit = reg.FIFO_SIZE // driver.frame_bytes * driver.frame_bytes
    while True:
        hi, lo = bus.read_i2c_block_data(0x69, reg.FIFO_COUNTH, 2)
        if ((hi & 0x1F) << 8 | lo) > limit:
            break
    late = driver.read_block()
    assert len(late) == 0 and driver.fifo_overflows == 1
    # The stream goes on after the reset, flagged as a gap.
    while len(block := driver.read_block()) == 0:
        pass
    assert block.discontinuity and driver.fifo_overflows == 1


def test_the_operator_and_the_truth_answer_through_the_control_pipe(
    remote: BenchProcess,
) -> None:
    local = SimBench.create(2, seed=SEED, clock=SteppedClock(), spread=TruthSpread())
    np.testing.assert_array_equal(
        remote.truth("i2c-1/0x69").accel_K, local.truth("i2c-1/0x69").accel_K
    )
    assert remote.operator.face() == 1 and remote.operator.done
    session = remote.operator.session_started(hold_s=1.0, triggered=True, magnetometer=False)
    assert not remote.operator.done  # the first face is being placed
    session.faces_captured({}, 0.0)
    assert not session.finished
    with pytest.raises(KeyError):
        remote.truth("i2c-9/0x68")
