"""Two drivers written from the datasheets alone, each unlike icocal's, read the bench.

icocal's driver drains the FIFO and talks to the AK8963 through slave 4. These two
take the other roads the register map documents, so the simulator is shown to be
a chip model rather than the mirror image of one driver:

* `PollingBypassDriver` waits for INT_STATUS.RAW_DATA_RDY, reads the data registers
  with SMBus block reads, and talks to the AK8963 directly at 0x0C in bypass mode.
* `SlaveZeroDriver` never leaves master mode: it configures the AK8963 with slave-0
  writes (I2C_SLV0_DO), lets slave 0 copy the magnetometer into EXT_SENS_DATA every
  tenth sample, and reads everything with `i2c_rdwr`.

Register facts: RM-000008 (MPU-9255 register map) and the AK8963C datasheet, as
summarised in shared/reference/mpu9255-driver-notes.md; decoding, scales and the
magnetometer's axes are done here independently of icocal.hardware.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from smbus2 import i2c_msg

from icocal.hardware.sim import SimBench, SteppedClock, TruthSpread
from icocal.hardware.sim.bus import SimulatedBus

G = 9.80665  # the bench's gravity, m/s^2
MPU, AK = 0x68, 0x0C
# MPU-9255 register map (RM-000008 section 3)
SMPLRT_DIV, CONFIG, GYRO_CONFIG, ACCEL_CONFIG, ACCEL_CONFIG2 = 0x19, 0x1A, 0x1B, 0x1C, 0x1D
I2C_MST_CTRL, SLV0_ADDR, SLV0_REG, SLV0_CTRL, SLV4_CTRL = 0x24, 0x25, 0x26, 0x27, 0x34
I2C_MST_STATUS, INT_PIN_CFG, INT_STATUS, ACCEL_XOUT_H = 0x36, 0x37, 0x3A, 0x3B
EXT_SENS_DATA_00, SLV0_DO, I2C_MST_DELAY_CTRL, USER_CTRL, PWR_MGMT_1 = 0x49, 0x63, 0x67, 0x6A, 0x6B
WHO_AM_I = 0x75
# AK8963 (AK8963C section 8)
WIA, ST1, HXL, ST2, CNTL1, CNTL2, ASAX = 0x00, 0x02, 0x03, 0x09, 0x0A, 0x0B, 0x10
UT_PER_LSB_16 = 0.15  # AK8963C 6.4: 0.15 uT/LSB at 16 bits
ACCEL_LSB_PER_G = {2: 16384, 4: 8192, 8: 4096, 16: 2048}  # DS 3.2
GYRO_LSB_PER_DPS = {250: 131.0, 500: 65.5, 1000: 32.8, 2000: 16.4}  # DS 3.1


def asa_factor(asa: int) -> float:
    return (asa - 128) * 0.5 / 128 + 1  # AK8963C 8.3.11


def mag_in_accel_frame(hx: float, hy: float, hz: float) -> np.ndarray:
    """Magnetometer X is accel Y, Y is accel X, Z is -accel Z (MPU-9255 DS 9.1)."""
    return np.array([hy, hx, -hz])


class PollingBypassDriver:
    """Data-register polling at 200 Hz, +-8 g, +-1000 dps; AK8963 8 Hz in bypass mode."""

    accel_g, gyro_dps = 8, 1000

    def __init__(self, bus: SimulatedBus, clock: SteppedClock) -> None:
        self.bus, self.clock = bus, clock

    def start(self) -> None:
        b = self.bus
        assert b.read_byte_data(MPU, WHO_AM_I) in (0x71, 0x73)
        b.write_byte_data(MPU, PWR_MGMT_1, 0x80)  # H_RESET, then 100 ms (DS 3.4.2)
        self.clock.sleep(0.1)
        b.write_byte_data(MPU, PWR_MGMT_1, 0x01)  # wake, PLL clock
        b.write_byte_data(MPU, CONFIG, 3)  # 41 Hz gyro DLPF, 1 kHz internal
        b.write_byte_data(MPU, SMPLRT_DIV, 4)  # 1 kHz / 5 = 200 Hz
        b.write_byte_data(MPU, GYRO_CONFIG, 2 << 3)
        b.write_byte_data(MPU, ACCEL_CONFIG, 2 << 3)
        b.write_byte_data(MPU, ACCEL_CONFIG2, 3)
        b.write_byte_data(MPU, USER_CTRL, 0x00)  # master off ...
        b.write_byte_data(MPU, INT_PIN_CFG, 0x02)  # ... so BYPASS_EN shows the AK8963
        assert b.read_byte_data(AK, WIA) == 0x48
        b.write_byte_data(AK, CNTL2, 0x01)  # soft reset
        b.write_byte_data(AK, CNTL1, 0x0F)  # fuse-ROM access
        self.asa = [asa_factor(a) for a in b.read_i2c_block_data(AK, ASAX, 3)]
        b.write_byte_data(AK, CNTL1, 0x00)
        self.clock.sleep(1e-4)
        b.write_byte_data(AK, CNTL1, 0x12)  # 16-bit, continuous mode 1 (8 Hz)
        self.clock.sleep(0.05)  # gyro start-up

    def imu_sample(self) -> tuple[np.ndarray, np.ndarray]:
        """Wait for RAW_DATA_RDY, then one 14-byte read: accel (m/s^2), gyro (rad/s)."""
        while not self.bus.read_byte_data(MPU, INT_STATUS) & 0x01:
            self.clock.advance(0.0007)
        raw = bytes(self.bus.read_i2c_block_data(MPU, ACCEL_XOUT_H, 14))
        ax, ay, az, _temp, gx, gy, gz = struct.unpack(">7h", raw)
        accel = np.array([ax, ay, az]) * G / ACCEL_LSB_PER_G[self.accel_g]
        gyro = np.radians(np.array([gx, gy, gz]) / GYRO_LSB_PER_DPS[self.gyro_dps])
        return accel, gyro

    def mag_sample(self) -> np.ndarray:
        """Wait for ST1.DRDY, read HXL..ST2 (ST2 ends the measurement): uT, accel frame."""
        while not self.bus.read_byte_data(AK, ST1) & 0x01:
            self.clock.advance(0.01)
        raw = bytes(self.bus.read_i2c_block_data(AK, HXL, 7))
        hx, hy, hz = struct.unpack("<3h", raw[:6])
        assert not raw[6] & 0x08  # HOFL
        ut = [h * UT_PER_LSB_16 * f for h, f in zip((hx, hy, hz), self.asa, strict=True)]
        return mag_in_accel_frame(*ut)


class SlaveZeroDriver:
    """1 kHz, +-2 g, +-250 dps; AK8963 100 Hz through slave 0, read with i2c_rdwr."""

    accel_g, gyro_dps = 2, 250

    def __init__(self, bus: SimulatedBus, clock: SteppedClock) -> None:
        self.bus, self.clock = bus, clock

    def _write(self, register: int, value: int) -> None:
        self.bus.i2c_rdwr(i2c_msg.write(MPU, [register, value]))

    def _read(self, register: int, n: int) -> bytes:
        w, r = i2c_msg.write(MPU, [register]), i2c_msg.read(MPU, n)
        self.bus.i2c_rdwr(w, r)
        return bytes(r)

    def _slave0(self, address: int, register: int, ctrl: int, value: int = 0) -> None:
        """One slave-0 job: it runs every sample tick; give it a few, then stop it."""
        self._write(SLV0_ADDR, address)
        self._write(SLV0_REG, register)
        self._write(SLV0_DO, value)
        self._write(SLV0_CTRL, ctrl)
        self.clock.sleep(0.005)
        assert not self._read(I2C_MST_STATUS, 1)[0] & 0x01  # SLV0_NACK

    def ak_write(self, register: int, value: int) -> None:
        self._slave0(AK, register, 0x81, value)
        self._write(SLV0_CTRL, 0x00)

    def ak_read(self, register: int, n: int) -> bytes:
        self._slave0(0x80 | AK, register, 0x80 | n)
        data = self._read(EXT_SENS_DATA_00, n)
        self._write(SLV0_CTRL, 0x00)
        return data

    def start(self) -> None:
        assert self._read(WHO_AM_I, 1)[0] in (0x71, 0x73)
        self._write(PWR_MGMT_1, 0x80)
        self.clock.sleep(0.1)
        self._write(PWR_MGMT_1, 0x01)
        self._write(CONFIG, 1)  # 184 Hz
        self._write(SMPLRT_DIV, 0)  # 1 kHz
        self._write(GYRO_CONFIG, 0)
        self._write(ACCEL_CONFIG, 0)
        self._write(ACCEL_CONFIG2, 1)
        self._write(USER_CTRL, 0x20)  # I2C_MST_EN
        self._write(I2C_MST_CTRL, 0x0D)  # 400 kHz aux bus
        assert self.ak_read(WIA, 1) == b"\x48"
        self.ak_write(CNTL2, 0x01)
        self.ak_write(CNTL1, 0x0F)
        self.asa = [asa_factor(a) for a in self.ak_read(ASAX, 3)]
        self.ak_write(CNTL1, 0x00)
        self.ak_write(CNTL1, 0x16)  # 16-bit, continuous mode 2 (100 Hz)
        # Slave 0 from then on: 7 bytes from HXL (data + ST2), words byte-swapped to
        # big-endian (BYTE_SW, GRP: HXL is odd, so odd-even pairs), every 10th tick.
        self._write(SLV4_CTRL, 9)  # I2C_MST_DLY: delayed slaves run every 1 + 9 samples
        self._write(I2C_MST_DELAY_CTRL, 0x01)  # slave 0 is delayed
        self._write(SLV0_ADDR, 0x80 | AK)
        self._write(SLV0_REG, HXL)
        self._write(SLV0_CTRL, 0x80 | 0x40 | 0x10 | 7)
        self.clock.sleep(0.05)

    def sample(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """INT_STATUS, the 14 data bytes and EXT_SENS_DATA_00..06 in one 22-byte read."""
        while True:
            raw = self._read(INT_STATUS, 22)
            if raw[0] & 0x01:
                break
            self.clock.advance(0.0003)
        ax, ay, az, _temp, gx, gy, gz, hx, hy, hz = struct.unpack(">7h3h", raw[1:21])
        assert not raw[21] & 0x08  # HOFL
        accel = np.array([ax, ay, az]) * G / ACCEL_LSB_PER_G[self.accel_g]
        gyro = np.radians(np.array([gx, gy, gz]) / GYRO_LSB_PER_DPS[self.gyro_dps])
        ut = [h * UT_PER_LSB_16 * f for h, f in zip((hx, hy, hz), self.asa, strict=True)]
        return accel, gyro, mag_in_accel_frame(*ut)


def calibrated(k: np.ndarray, b: np.ndarray, raw: np.ndarray) -> np.ndarray:
    """The truth's convention: calibrated = K (raw + b)."""
    out: np.ndarray = k @ (raw + b)
    return out


@pytest.fixture
def bench() -> SimBench:
    """One device with the usual spread of errors and noise, the fixture at rest."""
    return SimBench.stepped(1, seed=11, spread=TruthSpread())


def _field_norm(bench: SimBench) -> float:
    return float(np.linalg.norm(bench.field_world_ut))


def test_polling_driver_in_bypass_reads_g_and_b(bench: SimBench) -> None:
    driver = PollingBypassDriver(bench.sim_buses["i2c-1"], bench.clock)  # type: ignore[arg-type]
    driver.start()
    imu = [driver.imu_sample() for _ in range(400)]
    mag = [driver.mag_sample() for _ in range(16)]
    truth = bench.truth("i2c-1/0x68")
    accel = calibrated(truth.accel_K, truth.accel_b, np.mean([a for a, _ in imu], axis=0))
    gyro = calibrated(truth.gyro_K, truth.gyro_b, np.mean([w for _, w in imu], axis=0))
    field = calibrated(truth.mag_K, truth.mag_b, np.mean(mag, axis=0))
    assert np.linalg.norm(accel) == pytest.approx(G, rel=0.01)
    assert np.linalg.norm(field) == pytest.approx(_field_norm(bench), rel=0.01)
    assert np.linalg.norm(gyro) < math.radians(0.1)  # at rest
    # without the truth the errors show: the raw field is off by the hard iron
    raw_field = np.linalg.norm(np.mean(mag, axis=0))
    assert abs(raw_field - _field_norm(bench)) > 0.01 * _field_norm(bench)


def test_slave_zero_driver_reads_g_and_b(bench: SimBench) -> None:
    driver = SlaveZeroDriver(bench.sim_buses["i2c-1"], bench.clock)  # type: ignore[arg-type]
    driver.start()
    rows = [driver.sample() for _ in range(600)]
    truth = bench.truth("i2c-1/0x68")
    accel = calibrated(truth.accel_K, truth.accel_b, np.mean([r[0] for r in rows], axis=0))
    gyro = calibrated(truth.gyro_K, truth.gyro_b, np.mean([r[1] for r in rows], axis=0))
    field = calibrated(truth.mag_K, truth.mag_b, np.mean([r[2] for r in rows], axis=0))
    assert np.linalg.norm(accel) == pytest.approx(G, rel=0.01)
    assert np.linalg.norm(field) == pytest.approx(_field_norm(bench), rel=0.01)
    assert np.linalg.norm(gyro) < math.radians(0.1)
    # slave 0 runs every 10th tick of 1 kHz: 100 updates a second, not 1000
    distinct = {tuple(r[2]) for r in rows}
    assert 50 <= len(distinct) <= 70  # 600 samples at 1 kHz span 0.6 s
