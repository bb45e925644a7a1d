"""Driver settings and the conversions they imply."""

from __future__ import annotations

import math
from dataclasses import dataclass

from icocal.hardware import registers as reg
from icocal.units import STANDARD_GRAVITY

# Full-scale code -> LSB per unit (MPU-9255 DS 3.1 and 3.2)
ACCEL_LSB_PER_G = {2: 16384.0, 4: 8192.0, 8: 4096.0, 16: 2048.0}
ACCEL_FS_SEL = {2: 0, 4: 1, 8: 2, 16: 3}
GYRO_LSB_PER_DPS = {250: 131.0, 500: 65.5, 1000: 32.8, 2000: 16.4}
GYRO_FS_SEL = {250: 0, 500: 1, 1000: 2, 2000: 3}
TEMP_LSB_PER_DEGC = 333.87  # MPU-9255 DS 3.4.2
TEMP_OFFSET_DEGC = 21.0  # 0 LSB at 21 degC (RM-000008 4.22)

INTERNAL_RATE_HZ = 1000.0  # sample clock with 0 < DLPF_CFG < 7 (RM-000008 4.2)
# Gyro/temp DLPF bandwidth by DLPF_CFG (RM-000008 4.3 table); the accel table matches for 1..6.
DLPF_BANDWIDTH_HZ = {1: 184.0, 2: 92.0, 3: 41.0, 4: 20.0, 5: 10.0, 6: 5.0}

# Frame: ACCEL(6) TEMP(2) GYRO(6) then SLV0's 8 bytes ST1 HX HY HZ ST2 (register order, RM 4.7)
IMU_FRAME_BYTES = 14
MAG_FRAME_BYTES = reg.AK_READ_LENGTH


@dataclass(frozen=True, slots=True)
class DriverConfig:
    """What the driver programs into the chip and how it reacts to errors.

    rate_hz must be 1 kHz / (1 + div) for div 0..255; 400 Hz (the paper's
    rate) is not reachable with the DLPF on, so the default is 500 Hz.
    """

    rate_hz: float = 500.0
    dlpf_cfg: int = 2  # 92 Hz: well below the 250 Hz Nyquist limit at 500 Hz
    accel_range_g: int = 4
    gyro_range_dps: int = 500
    use_magnetometer: bool = True  # ignored for chips without one
    retries: int = 3  # per transaction, for errno 121/110/5
    retry_backoff_s: float = 0.001  # doubled after every failed attempt
    failures_before_faulty: int = 3  # consecutive failed drains
    recover_interval_s: float = 2.0  # how often a faulty device is re-initialised
    health_interval_s: float = 1.0  # INT_STATUS and configuration read-back
    stuck_timeout_s: float = 0.5  # no new frame for this long -> FIFO reset
    # Fewer than this many frames still fit when counted: after the burst, the
    # overflow flag says whether the FIFO filled up meanwhile.
    fifo_margin_frames: int = 2

    def __post_init__(self) -> None:
        if self.accel_range_g not in ACCEL_LSB_PER_G:
            raise ValueError(
                f"accel_range_g must be one of {sorted(ACCEL_LSB_PER_G)}, got {self.accel_range_g}"
            )
        if self.gyro_range_dps not in GYRO_LSB_PER_DPS:
            raise ValueError(
                f"gyro_range_dps must be one of {sorted(GYRO_LSB_PER_DPS)}, "
                f"got {self.gyro_range_dps}"
            )
        if self.dlpf_cfg not in DLPF_BANDWIDTH_HZ:
            raise ValueError(f"dlpf_cfg must be 1..6 (1 kHz internal rate), got {self.dlpf_cfg}")
        _ = self.sample_rate_div  # validates rate_hz
        if self.retries < 0 or self.failures_before_faulty < 1:
            raise ValueError("retries must be >= 0 and failures_before_faulty >= 1")

    @property
    def sample_rate_div(self) -> int:
        div = round(INTERNAL_RATE_HZ / self.rate_hz) - 1
        if not 0 <= div <= 255 or abs(INTERNAL_RATE_HZ / (1 + div) - self.rate_hz) > 1e-6:
            near = [round(INTERNAL_RATE_HZ / (1 + d), 3) for d in (0, 1, 2, 3, 4)]
            raise ValueError(
                f"rate_hz {self.rate_hz} is not 1 kHz/(1+div); reachable rates include {near}"
            )
        return div

    @property
    def accel_scale(self) -> float:
        """m/s^2 per LSB."""
        return STANDARD_GRAVITY / ACCEL_LSB_PER_G[self.accel_range_g]

    @property
    def gyro_scale(self) -> float:
        """rad/s per LSB."""
        return math.radians(1.0) / GYRO_LSB_PER_DPS[self.gyro_range_dps]
