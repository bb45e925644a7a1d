"""AK8963 set-up through the MPU's internal I2C master (never bypass mode).

Single-byte transfers go through slave 4, which runs once per sample tick:
the host writes address, register (and data), enables SLV4, then polls
I2C_MST_STATUS for SLV4_DONE (RM-000008 4.15, 4.16). Bypass would put every
AK8963 at 0x0C on the host bus, so two MPUs could not share a bus.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icocal.hardware import registers as reg
from icocal.hardware.errors import MagnetometerError

SLV4_TIMEOUT_S = 0.05  # 25 sample ticks at 500 Hz; a transfer needs one
SLV4_POLL_S = 0.001
AK_MODE_SWITCH_S = 0.001  # >= 100 us power-down before a mode change (AK8963C 7.4, Twat)
AK_RESET_S = 0.01


@dataclass(frozen=True, slots=True)
class MagnetometerSetup:
    asa: tuple[int, int, int]
    scale: NDArray[np.float64]  # uT/LSB per chip axis, ASA applied

    @property
    def fingerprint(self) -> str:
        return "".join(f"{v:02x}" for v in self.asa)


def asa_factor(asa: int) -> float:
    """Sensitivity adjustment (AK8963C 8.3.11): Hadj = H * ((ASA - 128) * 0.5 / 128 + 1)."""
    return (asa - 128) * 0.5 / 128.0 + 1.0


class InternalMaster:
    """Slave-4 transfers to the AK8963 via register callbacks of the driver."""

    def __init__(
        self,
        read: Callable[[int], int],
        write: Callable[[int, int], None],
        sleep: Callable[[float], None],
        now: Callable[[], float],
        device_id: str,
    ) -> None:
        self._read = read
        self._write = write
        self._sleep = sleep
        self._now = now
        self._device_id = device_id

    def _transfer(self, register: int, *, value: int | None) -> int:
        address = reg.AK8963_ADDRESS | (reg.I2C_SLV_READ if value is None else 0)
        self._write(reg.I2C_SLV4_ADDR, address)
        self._write(reg.I2C_SLV4_REG, register)
        if value is not None:
            self._write(reg.I2C_SLV4_DO, value)
        self._write(reg.I2C_SLV4_CTRL, reg.I2C_SLV_EN)
        deadline = self._now() + SLV4_TIMEOUT_S
        while True:
            # The clock is read before the status, so the status that ends the wait was
            # read after the deadline: a thread descheduled between a poll and its
            # deadline check (a loaded board) must not call a finished transfer late.
            expired = self._now() >= deadline
            status = self._read(reg.I2C_MST_STATUS)
            if status & reg.I2C_MST_STATUS_SLV4_NACK:
                raise MagnetometerError(
                    f"{self._device_id}: AK8963 NACKed register 0x{register:02x} "
                    "through the internal I2C master"
                )
            if status & reg.I2C_MST_STATUS_SLV4_DONE:
                return self._read(reg.I2C_SLV4_DI) if value is None else 0
            if expired:
                raise MagnetometerError(
                    f"{self._device_id}: internal I2C master did not finish a transfer to the "
                    f"AK8963 within {SLV4_TIMEOUT_S * 1000:.0f} ms"
                )
            self._sleep(SLV4_POLL_S)

    def read_ak(self, register: int) -> int:
        return self._transfer(register, value=None)

    def write_ak(self, register: int, value: int) -> None:
        self._transfer(register, value=value)

    def set_up(self) -> MagnetometerSetup:
        """WIA check, soft reset, fuse-ROM ASA, 16-bit continuous 100 Hz, slave-0 read."""
        wia = self.read_ak(reg.AK_WIA)
        if wia != reg.AK_WIA_VALUE:
            raise MagnetometerError(
                f"{self._device_id}: AK8963 WIA reads 0x{wia:02x}, expected 0x48"
            )
        self.write_ak(reg.AK_CNTL2, reg.AK_CNTL2_SRST)
        self._sleep(AK_RESET_S)
        self.write_ak(reg.AK_CNTL1, reg.AK_CNTL1_POWER_DOWN)
        self._sleep(AK_MODE_SWITCH_S)
        self.write_ak(reg.AK_CNTL1, reg.AK_CNTL1_FUSE_ROM)
        self._sleep(AK_MODE_SWITCH_S)
        asa = (
            self.read_ak(reg.AK_ASAX),
            self.read_ak(reg.AK_ASAX + 1),
            self.read_ak(reg.AK_ASAX + 2),
        )
        self.write_ak(reg.AK_CNTL1, reg.AK_CNTL1_POWER_DOWN)
        self._sleep(AK_MODE_SWITCH_S)
        self.write_ak(reg.AK_CNTL1, reg.AK_CNTL1_CONT_100HZ_16BIT)
        # Slave 0 copies ST1..ST2 into EXT_SENS_DATA (and the FIFO) every sample tick;
        # ST1.DRDY marks the ticks that carry a new measurement, ST2 releases the data lock.
        self._write(reg.I2C_SLV0_ADDR, reg.I2C_SLV_READ | reg.AK8963_ADDRESS)
        self._write(reg.I2C_SLV0_REG, reg.AK_ST1)
        self._write(reg.I2C_SLV0_CTRL, reg.I2C_SLV_EN | reg.AK_READ_LENGTH)
        scale = np.array([asa_factor(a) for a in asa]) * reg.AK_UT_PER_LSB_16BIT
        return MagnetometerSetup(asa, scale)
