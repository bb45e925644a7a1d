"""The exact register traffic of `initialise()`, read from the emulator's write log."""

from __future__ import annotations

from icocal.hardware import DriverConfig
from icocal.hardware.sim import SimBench


def _slv4_read(register: int) -> list[tuple[int, int]]:
    return [(0x31, 0x8C), (0x32, register), (0x34, 0x80)]


def _slv4_write(register: int, value: int) -> list[tuple[int, int]]:
    return [(0x31, 0x0C), (0x32, register), (0x33, value), (0x34, 0x80)]


EXPECTED_MPU9255 = [
    (0x6A, 0x00),  # USER_CTRL: internal master off before the reset
    (0x6B, 0x80),  # PWR_MGMT_1: H_RESET
    (0x6B, 0x01),  # PWR_MGMT_1: PLL clock, awake
    (0x6C, 0x00),  # PWR_MGMT_2: all axes on
    (0x1A, 0x42),  # CONFIG: FIFO_MODE stop-when-full, DLPF_CFG 2 (92 Hz)
    (0x19, 0x01),  # SMPLRT_DIV 1: 500 Hz
    (0x1B, 0x08),  # GYRO_CONFIG: +-500 dps
    (0x1C, 0x08),  # ACCEL_CONFIG: +-4 g
    (0x1D, 0x02),  # ACCEL_CONFIG2: A_DLPF_CFG 2
    (0x37, 0x00),  # INT_PIN_CFG: bypass off
    (0x38, 0x00),  # INT_ENABLE
    (0x6A, 0x20),  # USER_CTRL: I2C_MST_EN
    (0x24, 0x4D),  # I2C_MST_CTRL: WAIT_FOR_ES, 400 kHz
    *_slv4_read(0x00),  # AK8963 WIA
    *_slv4_write(0x0B, 0x01),  # CNTL2 soft reset
    *_slv4_write(0x0A, 0x00),  # power down
    *_slv4_write(0x0A, 0x0F),  # fuse ROM
    *_slv4_read(0x10),
    *_slv4_read(0x11),
    *_slv4_read(0x12),
    *_slv4_write(0x0A, 0x00),
    *_slv4_write(0x0A, 0x16),  # 16 bit continuous 100 Hz
    (0x25, 0x8C),  # SLV0 reads 0x0C
    (0x26, 0x02),  # from ST1
    (0x27, 0x88),  # 8 bytes, enabled
    (0x23, 0x00),  # FIFO_EN off
    (0x6A, 0x24),  # FIFO reset, master kept on
    (0x23, 0xF9),  # TEMP, GYRO xyz, ACCEL, SLV0
    (0x6A, 0x60),  # FIFO on, master on
]


def test_mpu9255_init_sequence_is_exact() -> None:
    bench = SimBench.stepped(1)
    driver = bench.make_driver("i2c-1/0x68")
    driver.initialise()
    chip = bench.chips["i2c-1/0x68"]
    assert chip.write_log == EXPECTED_MPU9255
    assert chip.ak is not None
    assert chip.ak.write_log == [
        (0x0B, 0x01),
        (0x0A, 0x00),
        (0x0A, 0x0F),
        (0x0A, 0x00),
        (0x0A, 0x16),
    ]
    assert driver.status == "ok"
    assert driver.frame_bytes == 22


def test_mpu6500_sequence_skips_the_magnetometer() -> None:
    bench = SimBench.stepped(1, who_am_i=[0x70])
    driver = bench.make_driver("i2c-1/0x68", DriverConfig(rate_hz=250.0, accel_range_g=16))
    driver.initialise()
    log = bench.chips["i2c-1/0x68"].write_log
    assert (0x19, 0x03) in log and (0x1C, 0x18) in log
    assert not any(r in (0x24, 0x25, 0x31) for r, _ in log)  # no master, no slaves
    assert log[-2:] == [(0x23, 0xF8), (0x6A, 0x40)]
    assert driver.frame_bytes == 14
    assert driver.fingerprint is None
