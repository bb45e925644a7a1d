"""The value the driver hands to everything downstream: a block of decoded samples.

Kept outside `hardware/` so that the segmenter, the daemon and the tests can
name it without importing any bus code.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class SampleBlock:
    """Samples of one device from one FIFO drain, in physical units.

    All vectors are in the accelerometer frame of the chip (the magnetometer is
    already mapped into it by the driver).

    t:        (N,) seconds since the bench's epoch on the host's clock: the first row
              where the device's sample clock puts it, the rest 1 / rate_hz apart.
    accel:    (N, 3) specific force in m/s^2 (reads +g upwards when still).
    gyro:     (N, 3) angular rate in rad/s.
    temp:     (N,) die temperature in degC.
    mag_t:    (M,) seconds of the frames that carried a new magnetometer sample.
    mag:      (M, 3) magnetic field in uT (overflowed samples already dropped).
    first_index: sample index of the first row since acquisition start.
    rate_hz:  output data rate the timestamps were derived from.
    discontinuity: samples were lost right before this block (FIFO reset,
        bus error); windowed state downstream must not bridge the gap.
    """

    device_id: str
    t: FloatArray
    accel: FloatArray
    gyro: FloatArray
    temp: FloatArray
    mag_t: FloatArray
    mag: FloatArray
    first_index: int
    rate_hz: float
    discontinuity: bool = False

    def __post_init__(self) -> None:
        n = self.t.shape[0]
        if self.accel.shape != (n, 3) or self.gyro.shape != (n, 3) or self.temp.shape != (n,):
            raise ValueError(
                f"SampleBlock {self.device_id}: accel/gyro/temp shapes "
                f"{self.accel.shape}/{self.gyro.shape}/{self.temp.shape} do not match t ({n},)"
            )
        m = self.mag_t.shape[0]
        if self.mag.shape != (m, 3):
            raise ValueError(
                f"SampleBlock {self.device_id}: mag shape {self.mag.shape} does not match "
                f"mag_t ({m},)"
            )

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @classmethod
    def empty(cls, device_id: str, first_index: int, rate_hz: float) -> SampleBlock:
        z1 = np.zeros(0)
        z3 = np.zeros((0, 3))
        return cls(
            device_id, z1, z3, z3.copy(), z1.copy(), z1.copy(), z3.copy(), first_index, rate_hz
        )
