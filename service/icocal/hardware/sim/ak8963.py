"""Register-level AK8963: measurement timing, status bits and the data lock.

The same die is reached two ways: through the MPU's internal I2C master (slaves
0-4) and, in bypass mode, directly at 0x0C on the host bus. Both go through
`read_register` / `write_register`, except the FIFO path of the chip model,
which evaluates many sample ticks at once from `measurement_index`.

Measurements are numbered globally from power-on (0 = none yet), so that a mode
change keeps the last measurement readable, as the real data registers do.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from icocal.hardware import registers as reg

AK_IMAGE_REGISTERS = 0x0D  # WIA .. ASTC: what a slave read from the data area can reach
AK_LAST_REGISTER = reg.AK_ASAX + 2  # ASAZ (AK8963C 8.1 register map)
# AK8963C 6.4.3 (via the driver notes, section 3): a single measurement takes 7.2 ms typical.
SINGLE_MEASUREMENT_S = 7.2e-3
AK_MODE_SINGLE = 0x01
AK_MODE_CONTINUOUS_8HZ = 0x02  # continuous measurement mode 1
_CONTINUOUS_RATES_HZ = {AK_MODE_CONTINUOUS_8HZ: 8.0, reg.AK_MODE_CONTINUOUS_100HZ: reg.AK_RATE_HZ}
AK_ASTC = 0x0C
AK_I2CDIS = 0x0F
AK_I2CDIS_VALUE = 0x1B  # AK8963C 8.3.10: this byte turns the I2C interface off
AK_INFO = 0x01

# One measurement as the data registers hold it: (HX, HY, HZ counts, HOFL).
Sample = tuple[tuple[int, int, int], bool]
SampleSource = Callable[[int], Sample]


class SimAk8963:
    def __init__(self, asa: tuple[int, int, int], rate_error_ppm: float) -> None:
        self.asa = asa
        self._rate_scale = 1.0 + rate_error_ppm * 1e-6  # the AK8963 shares the board's error
        self.write_log: list[tuple[int, int]] = []
        self.power_on()

    def power_on(self) -> None:
        self.cntl1 = 0
        self.mode_since = 0.0
        self.base = 0  # measurements finished before the current mode started
        self.base_time = 0.0  # when the newest of those finished
        self.last_m = 0  # newest measurement a read has ended (ST2 read / slave read)
        self.held: int | None = None  # measurement locked by a data read until ST2
        self.astc = 0
        self.interface_off = False

    # --- modes and measurement timing ----------------------------------------
    @property
    def mode(self) -> int:
        return self.cntl1 & 0x0F

    @property
    def continuous(self) -> bool:
        return self.mode in _CONTINUOUS_RATES_HZ

    @property
    def measuring(self) -> bool:
        """The current mode produces measurements."""
        return self.continuous or self.mode == AK_MODE_SINGLE

    @property
    def bits16(self) -> bool:
        return bool(self.cntl1 & reg.AK_CNTL1_16BIT)

    @property
    def rate_hz(self) -> float:
        """Measurements per second in the current mode (single: one per 7.2 ms)."""
        if self.mode == AK_MODE_SINGLE:
            return 1.0 / SINGLE_MEASUREMENT_S
        return _CONTINUOUS_RATES_HZ.get(self.mode, reg.AK_RATE_HZ) * self._rate_scale

    def measurement_index(self, t: NDArray[np.float64]) -> NDArray[np.int64]:
        """Global index of the newest finished measurement at each t (0 = none yet)."""
        if not self.measuring:
            return np.full(t.shape[0], self.base, np.int64)
        local = np.maximum(np.floor((t - self.mode_since) * self.rate_hz), 0).astype(np.int64)
        if self.mode == AK_MODE_SINGLE:
            local = np.minimum(local, 1)
        out: NDArray[np.int64] = self.base + local
        return out

    def measurement_at(self, t: float) -> int:
        """`measurement_index` for one time, without numpy's per-call cost."""
        if not self.measuring:
            return self.base
        local = max(math.floor((t - self.mode_since) * self.rate_hz), 0)
        return self.base + (min(local, 1) if self.mode == AK_MODE_SINGLE else local)

    def measurement_time(self, m: NDArray[np.int64]) -> NDArray[np.float64]:
        """When measurement m finished (those of an earlier mode: the last one's time)."""
        out: NDArray[np.float64] = np.where(
            m > self.base, self.mode_since + (m - self.base) / self.rate_hz, self.base_time
        )
        return out

    def effective_cntl1(self, now: float) -> int:
        """CNTL1 as read back: a finished single measurement has returned to power-down."""
        if self.mode == AK_MODE_SINGLE and now >= self.mode_since + SINGLE_MEASUREMENT_S:
            return self.cntl1 & reg.AK_CNTL1_16BIT
        return self.cntl1

    # --- register access -----------------------------------------------------
    def read(self, register: int) -> int:
        """Registers without time dependence (the slave-4 path of icocal's driver)."""
        if register == reg.AK_WIA:
            return reg.AK_WIA_VALUE
        if register == reg.AK_CNTL1:
            return self.cntl1
        if register == AK_ASTC:
            return self.astc
        if reg.AK_ASAX <= register <= AK_LAST_REGISTER:
            # the fuse ROM is readable only in fuse-ROM access mode (AK8963C 8.3.11)
            fuse = self.mode == reg.AK_CNTL1_FUSE_ROM
            return self.asa[register - reg.AK_ASAX] if fuse else 0
        return 0

    def read_register(self, register: int, now: float, sample: SampleSource) -> int:
        """One register at time `now`, with the side effects of reading it.

        AK8963C 8.3.3-8.3.5: reading a data register or ST2 clears DRDY and DOR; a
        data read locks the measurement being read until ST2 is read, so a reader
        that stops before ST2 keeps getting the same measurement.
        """
        if register == reg.AK_ST1:
            if self.held is not None:  # a data read already cleared DRDY/DOR
                return 0
            m = self.measurement_at(now)
            drdy = reg.AK_ST1_DRDY if m > self.last_m else 0
            dor = reg.AK_ST1_DOR if self.continuous and m - self.last_m > 1 else 0
            return drdy | dor
        if reg.AK_HXL <= register < reg.AK_ST2:
            if self.held is None:
                self.held = self.measurement_at(now)
            if self.held == 0:
                return 0
            counts, _ = sample(self.held)
            axis, high = divmod(register - reg.AK_HXL, 2)
            word = counts[axis] & 0xFFFF  # little-endian int16 (AK8963C 8.3.4)
            return (word >> 8) if high else (word & 0xFF)
        if register == reg.AK_ST2:
            m = self.held if self.held is not None else self.measurement_at(now)
            self.held = None
            self.last_m = max(self.last_m, m)
            overflow = m > 0 and sample(m)[1]
            return (reg.AK_ST2_BITM if self.bits16 else 0) | (reg.AK_ST2_HOFL if overflow else 0)
        if register == reg.AK_CNTL1:
            return self.effective_cntl1(now)
        return self.read(register)

    def write(self, register: int, value: int, now: float) -> None:
        self.write_log.append((register, value))
        if register == reg.AK_CNTL1:
            value &= 0x1F
            if value == self.effective_cntl1(now):
                # rewriting the running mode (a slave that writes every tick) restarts nothing
                return
            finished = self.measurement_at(now)
            if finished > self.base:
                self.base_time = float(self.measurement_time(np.array([finished]))[0])
            self.base = finished
            self.cntl1 = value
            self.mode_since = now
            self.held = None
        elif register == reg.AK_CNTL2 and value & reg.AK_CNTL2_SRST:
            self.power_on()
        elif register == AK_ASTC:
            self.astc = value & 0x40  # only SELF is writable (AK8963C 8.3.8)
        elif register == AK_I2CDIS and value == AK_I2CDIS_VALUE:
            self.interface_off = True

    # --- conversions -----------------------------------------------------------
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
