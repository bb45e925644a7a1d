"""The emulated MPU-9255 beyond icocal's FIFO path, register by register.

Facts from RM-000008 and the AK8963C datasheet (shared/reference/mpu9255-driver-notes.md).
"""

from __future__ import annotations

import errno
import struct

import numpy as np
import pytest
from smbus2 import i2c_msg

from icocal.hardware.sim import SimBench, TruthSpread
from icocal.hardware.sim.bus import SimulatedBus
from icocal.hardware.sim.master import swap_words

MPU, AK = 0x68, 0x0C
SMPLRT_DIV, CONFIG, GYRO_CONFIG, ACCEL_CONFIG, ACCEL_CONFIG2 = 0x19, 0x1A, 0x1B, 0x1C, 0x1D
FIFO_EN, SLV0_ADDR, I2C_MST_STATUS, INT_PIN_CFG, INT_STATUS = 0x23, 0x25, 0x36, 0x37, 0x3A
ACCEL_XOUT_H, EXT_SENS_DATA_00, USER_CTRL, PWR_MGMT_1, FIFO_COUNTH = 0x3B, 0x49, 0x6A, 0x6B, 0x72
ST1, HXL, ST2, CNTL1 = 0x02, 0x03, 0x09, 0x0A


def _awake(bench: SimBench, *, div: int = 1, dlpf: int = 2) -> SimulatedBus:
    bus = bench.sim_buses["i2c-1"]
    bus.write_byte_data(MPU, PWR_MGMT_1, 0x01)
    bus.write_byte_data(MPU, CONFIG, dlpf)
    bus.write_byte_data(MPU, SMPLRT_DIV, div)
    return bus


def _data(bus: SimulatedBus) -> tuple[np.ndarray, np.ndarray]:
    raw = struct.unpack(">7h", bytes(bus.read_i2c_block_data(MPU, ACCEL_XOUT_H, 14)))
    return np.array(raw[0:3]), np.array(raw[4:7])


def _slave(bus: SimulatedBus, index: int, address: int, register: int, ctrl: int) -> None:
    base = SLV0_ADDR + 3 * index
    for offset, value in enumerate((address, register, ctrl)):
        bus.write_byte_data(MPU, base + offset, value)


@pytest.fixture
def bench() -> SimBench:
    return SimBench.stepped(1, seed=4)


@pytest.fixture
def quiet() -> SimBench:
    """Sensor errors but no noise: every reading is exactly reproducible."""
    return SimBench.stepped(1, seed=4, noise=False)


def test_data_ready_follows_the_sample_clock_and_clears_on_read(bench: SimBench) -> None:
    bus = _awake(bench, div=1)  # 500 Hz: a tick every 2 ms
    bench.clock.advance(0.0015)
    assert bus.read_byte_data(MPU, INT_STATUS) & 0x01 == 0
    bench.clock.advance(0.001)
    assert bus.read_byte_data(MPU, INT_STATUS) & 0x01
    assert bus.read_byte_data(MPU, INT_STATUS) & 0x01 == 0  # read-to-clear


def test_any_read_clears_int_status_with_int_anyrd_2clear(bench: SimBench) -> None:
    bus = _awake(bench)
    bus.write_byte_data(MPU, INT_PIN_CFG, 0x10)
    bench.clock.advance(0.01)
    bus.read_byte_data(MPU, ACCEL_XOUT_H)
    assert bus.read_byte_data(MPU, INT_STATUS) == 0


def test_data_registers_hold_the_newest_sample_only(bench: SimBench) -> None:
    bus = _awake(bench)
    accel, _ = _data(bus)
    assert not accel.any()  # no sample tick yet: the reset value
    bench.clock.advance(0.01)
    first, _ = _data(bus)
    assert first == pytest.approx(_data(bus)[0])  # same tick, same sample
    assert np.linalg.norm(first) / 16384 == pytest.approx(1.0, rel=0.05)  # reset: +-2 g
    bench.clock.advance(0.002)
    assert (first != _data(bus)[0]).any()  # a new tick, new noise


def test_full_scale_settings_change_the_lsb(quiet: SimBench) -> None:
    bus = _awake(quiet)
    quiet.clock.advance(0.01)
    accel_2g, gyro_250 = _data(bus)
    bus.write_byte_data(MPU, ACCEL_CONFIG, 3 << 3)  # +-16 g
    bus.write_byte_data(MPU, GYRO_CONFIG, 3 << 3)  # +-2000 dps
    quiet.clock.advance(0.01)
    accel_16g, gyro_2000 = _data(bus)
    assert np.linalg.norm(accel_2g) == pytest.approx(16384, rel=0.03)  # about 1 g, DS 3.2
    np.testing.assert_allclose(accel_2g / 8, accel_16g, atol=1)
    np.testing.assert_allclose(gyro_250 * 16.4 / 131, gyro_2000, atol=1)  # DS 3.1
    assert np.abs(gyro_250).max() > 50  # the gyro's bias, enough counts to compare


def _gyro_noise(bench: SimBench, dlpf: int) -> float:
    bus = _awake(bench, div=0, dlpf=dlpf)
    rows = []
    for _ in range(1500):
        bench.clock.advance(0.001)
        rows.append(_data(bus)[1])
    return float(np.std(np.array(rows), axis=0).mean())


def test_dlpf_bandwidth_sets_the_noise() -> None:
    spread = TruthSpread(gyro_noise=0.02)  # well above one LSB at +-250 dps
    wide = _gyro_noise(SimBench.stepped(1, seed=5, spread=spread), dlpf=1)  # 184 Hz
    narrow = _gyro_noise(SimBench.stepped(1, seed=5, spread=spread), dlpf=5)  # 10 Hz
    assert wide / narrow == pytest.approx(np.sqrt(184 / 10), rel=0.15)


def _fifo_frames(bus: SimulatedBus, size: int) -> float:
    high, low = bus.read_i2c_block_data(MPU, FIFO_COUNTH, 2)
    return ((high << 8) | low) / size


def test_dlpf_off_runs_at_8_khz_and_ignores_the_divider(bench: SimBench) -> None:
    bus = _awake(bench, div=4, dlpf=0)  # RM 4.2: SMPLRT_DIV acts only with 0 < DLPF_CFG < 7
    bus.write_byte_data(MPU, FIFO_EN, 0x08)  # accel: 6-byte frames
    bus.write_byte_data(MPU, USER_CTRL, 0x40)
    bench.clock.advance(0.01)
    assert abs(_fifo_frames(bus, 6) - 80) <= 1  # 8 kHz (the chip's clock is within 1 %)
    bus.write_byte_data(MPU, CONFIG, 1)  # 1 kHz / 5 = 200 Hz from now on
    bus.write_byte_data(MPU, USER_CTRL, 0x44)  # FIFO reset
    bench.clock.advance(0.0201)
    assert _fifo_frames(bus, 6) == 4


def _bypass_ak(bench: SimBench, mode: int) -> SimulatedBus:
    bus = _awake(bench)
    bus.write_byte_data(MPU, INT_PIN_CFG, 0x02)
    bus.write_byte_data(AK, CNTL1, mode)
    return bus


def test_st2_ends_a_measurement_and_a_data_read_locks_it(bench: SimBench) -> None:
    bus = _bypass_ak(bench, 0x16)  # 16-bit, 100 Hz
    bench.clock.advance(0.015)
    assert bus.read_byte_data(AK, ST1) == 0x01  # DRDY, nothing skipped yet
    first = bus.read_i2c_block_data(AK, HXL, 6)
    assert bus.read_byte_data(AK, ST1) == 0  # the data read cleared DRDY
    bench.clock.advance(0.035)  # three more measurements finish meanwhile
    assert bus.read_i2c_block_data(AK, HXL, 6) == first  # locked until ST2
    assert bus.read_byte_data(AK, ST2) == 0x10  # BITM, no overflow; releases the lock
    # auto-increment from ST1 through ST2: DRDY and DOR (measurements were skipped)
    w, r = i2c_msg.write(AK, [ST1]), i2c_msg.read(AK, 8)
    bus.i2c_rdwr(w, r)
    block = bytes(r)
    assert block[0] == 0x03
    assert list(block[1:7]) != first
    assert block[7] == 0x10
    assert bus.read_byte_data(AK, ST1) == 0  # that read ended the newest measurement


def test_single_measurement_mode_finishes_and_powers_down(bench: SimBench) -> None:
    bus = _bypass_ak(bench, 0x00)
    bus.i2c_rdwr(i2c_msg.write(AK, [CNTL1, 0x11]))  # 16-bit single measurement
    bench.clock.advance(0.005)
    assert bus.read_byte_data(AK, ST1) == 0
    assert bus.read_byte_data(AK, CNTL1) == 0x11
    bench.clock.advance(0.003)  # 7.2 ms typical (AK8963C 6.4.3)
    assert bus.read_byte_data(AK, ST1) == 0x01
    assert bus.read_byte_data(AK, CNTL1) == 0x10  # back in power-down
    h = struct.unpack("<3h", bytes(bus.read_i2c_block_data(AK, HXL, 6)))
    assert any(h)


def test_bypass_needs_the_master_off(bench: SimBench) -> None:
    bus = _awake(bench)
    bus.write_byte_data(MPU, INT_PIN_CFG, 0x02)
    bus.write_byte_data(MPU, USER_CTRL, 0x20)  # I2C_MST_EN wins over BYPASS_EN
    with pytest.raises(OSError) as caught:
        bus.read_byte_data(AK, 0x00)
    assert caught.value.errno == errno.EREMOTEIO


def test_two_magnetometers_in_bypass_collide() -> None:
    bench = SimBench.stepped(2)
    bus = bench.sim_buses["i2c-1"]
    for address in (0x68, 0x69):
        bus.write_byte_data(address, INT_PIN_CFG, 0x02)
    with pytest.raises(OSError) as caught:
        bus.read_byte_data(AK, 0x00)
    assert caught.value.errno == errno.EIO


def test_ext_sens_data_is_filled_in_slave_order_and_nacks_are_flagged(bench: SimBench) -> None:
    bus = _awake(bench)
    bus.write_byte_data(MPU, USER_CTRL, 0x20)
    _slave(bus, 0, 0x80 | AK, 0x00, 0x81)  # WIA, 1 byte
    _slave(bus, 1, 0x80 | 0x0D, 0x00, 0x82)  # nobody at 0x0D on the aux bus
    _slave(bus, 2, 0x80 | AK, CNTL1, 0x81)
    _slave(bus, 3, AK, CNTL1, 0x81)  # a writing slave: CNTL1 = I2C_SLV3_DO
    bus.write_byte_data(MPU, 0x63 + 3, 0x16)
    bench.clock.advance(0.01)
    ext = bus.read_i2c_block_data(MPU, EXT_SENS_DATA_00, 4)
    assert ext[0] == 0x48
    assert ext[3] == 0x16  # slave 2 starts after slave 1's two bytes; it saw slave 3's write
    status = bus.read_byte_data(MPU, I2C_MST_STATUS)
    assert status & 0x02 and not status & 0x0D  # only slave 1 was NACKed
    assert bench.chips["i2c-1/0x68"].ak is not None
    assert bench.chips["i2c-1/0x68"].ak.cntl1 == 0x16


def _slave_zero_mag(bench: SimBench, length: int) -> list[list[int]]:
    bus = _awake(bench)
    bus.write_byte_data(MPU, USER_CTRL, 0x20)
    _slave(bus, 1, AK, CNTL1, 0x81)
    bus.write_byte_data(MPU, 0x63 + 1, 0x16)  # slave 1 keeps CNTL1 at 100 Hz continuous
    _slave(bus, 0, 0x80 | AK, HXL, 0x80 | length)
    reads = []
    for _ in range(10):
        bench.clock.advance(0.011)
        reads.append(bus.read_i2c_block_data(MPU, EXT_SENS_DATA_00, 6))
    return reads


def test_a_slave_read_that_ends_on_st2_sees_every_measurement(bench: SimBench) -> None:
    assert len({tuple(r) for r in _slave_zero_mag(bench, 7)}) == 10


def test_a_slave_read_that_stops_before_st2_is_stuck_on_one_measurement(bench: SimBench) -> None:
    # AK8963C 6.4.3.2: the data stay locked until ST2 is read
    assert len({tuple(r) for r in _slave_zero_mag(bench, 6)}) == 1


def test_byte_swap_pairs_follow_grp() -> None:
    data = bytes([1, 2, 3, 4, 5])
    assert swap_words(data, 0x03, groups_start_odd=True) == bytes([2, 1, 4, 3, 5])
    # RM 4.10's example: from register 1, GRP = 0: 1 | (2,3) swapped | 4
    assert swap_words(bytes([1, 2, 3, 4]), 0x01, groups_start_odd=False) == bytes([1, 3, 2, 4])
