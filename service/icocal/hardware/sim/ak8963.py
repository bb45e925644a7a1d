"""Register-level AK8963 as seen through the MPU's internal I2C master."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from icocal.hardware import registers as reg

AK_IMAGE_REGISTERS = 0x0D  # WIA .. ASTC: what a slave-0 read can reach


class SimAk8963:
    def __init__(self, asa: tuple[int, int, int], rate_error_ppm: float) -> None:
        self.asa = asa
        self.rate_hz = reg.AK_RATE_HZ * (1.0 + rate_error_ppm * 1e-6)
        self.cntl1 = 0
        self.mode_since = 0.0
        self.last_m = 0  # measurement index last handed out by a data read
        self.write_log: list[tuple[int, int]] = []

    @property
    def continuous(self) -> bool:
        return (self.cntl1 & 0x0F) == reg.AK_MODE_CONTINUOUS_100HZ

    @property
    def bits16(self) -> bool:
        return bool(self.cntl1 & reg.AK_CNTL1_16BIT)

    def measurement_index(self, t: NDArray[np.float64]) -> NDArray[np.int64]:
        """Index of the latest finished measurement at each t (0 = none yet)."""
        if not self.continuous:
            return np.zeros(t.shape[0], np.int64)
        out: NDArray[np.int64] = np.floor((t - self.mode_since) * self.rate_hz).astype(np.int64)
        return np.maximum(out, 0)

    def measurement_at(self, t: float) -> int:
        """`measurement_index` for one time, without numpy's per-call cost."""
        if not self.continuous:
            return 0
        return max(math.floor((t - self.mode_since) * self.rate_hz), 0)

    def measurement_time(self, m: NDArray[np.int64]) -> NDArray[np.float64]:
        out: NDArray[np.float64] = self.mode_since + m / self.rate_hz
        return out

    def power_on(self) -> None:
        self.cntl1 = 0
        self.last_m = 0

    def read(self, register: int) -> int:
        if register == reg.AK_WIA:
            return reg.AK_WIA_VALUE
        if register == reg.AK_CNTL1:
            return self.cntl1
        if reg.AK_ASAX <= register <= reg.AK_ASAX + 2:
            # the fuse ROM is readable only in fuse-ROM access mode (AK8963C 8.3.11)
            fuse = (self.cntl1 & 0x0F) == reg.AK_CNTL1_FUSE_ROM
            return self.asa[register - reg.AK_ASAX] if fuse else 0
        return 0

    def write(self, register: int, value: int, now: float) -> None:
        self.write_log.append((register, value))
        if register == reg.AK_CNTL1:
            self.cntl1 = value & 0x1F
            self.mode_since = now
            self.last_m = 0
        elif register == reg.AK_CNTL2 and value & reg.AK_CNTL2_SRST:
            self.power_on()

    def counts_per_ut(self) -> NDArray[np.float64]:
        """LSB per uT of the unadjusted output (the ASA undoes the sensitivity spread)."""
        lsb = reg.AK_UT_PER_LSB_16BIT if self.bits16 else 4.0 * reg.AK_UT_PER_LSB_16BIT
        factors = np.array([(a - 128) * 0.5 / 128.0 + 1.0 for a in self.asa])
        out: NDArray[np.float64] = 1.0 / (lsb * factors)
        return out

    @staticmethod
    def overflowing(mag_chip_ut: NDArray[np.float64]) -> NDArray[np.bool_]:
        out: NDArray[np.bool_] = np.abs(mag_chip_ut).sum(axis=1) >= reg.AK_OVERFLOW_UT
        return out

    @staticmethod
    def full_scale(bits16: bool) -> int:
        return 32760 if bits16 else 8190  # AK8963C 8.3.4
