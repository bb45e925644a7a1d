"""Vectorised decoding of whole FIFO frames into physical units.

Frame layout (register order, RM-000008 4.7):
    0..5   ACCEL_X/Y/Z  big-endian int16
    6..7   TEMP         big-endian int16
    8..13  GYRO_X/Y/Z   big-endian int16
    14     AK8963 ST1   (only with the magnetometer)
    15..20 HX, HY, HZ   little-endian int16, magnetometer axes
    21     AK8963 ST2
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icocal.hardware import registers as reg
from icocal.hardware.config import (
    IMU_FRAME_BYTES,
    MAG_FRAME_BYTES,
    TEMP_LSB_PER_DEGC,
    TEMP_OFFSET_DEGC,
)

FloatArray = NDArray[np.float64]

# Magnetometer axes -> accelerometer axes: (x, y, z)_accel = (m_y, m_x, -m_z)
# (kernel inv_mpu_magn_set_orient; MPU-9255 DS 9.1 axis figures).
MAG_TO_ACCEL = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass(frozen=True, slots=True)
class DecodedFrames:
    accel: FloatArray  # (N, 3) m/s^2
    gyro: FloatArray  # (N, 3) rad/s
    temp: FloatArray  # (N,) degC
    mag_rows: NDArray[np.intp]  # frame indices that carry a new, valid magnetometer sample
    mag: FloatArray  # (M, 3) uT in the accelerometer frame
    mag_overflows: int  # new samples dropped because HOFL was set


def frame_bytes(with_magnetometer: bool) -> int:
    return IMU_FRAME_BYTES + (MAG_FRAME_BYTES if with_magnetometer else 0)


def decode_frames(
    data: bytes,
    *,
    with_magnetometer: bool,
    accel_scale: float,
    gyro_scale: float,
    mag_scale: FloatArray,
) -> DecodedFrames:
    """Decode len(data) // frame_bytes whole frames in one pass.

    mag_scale holds uT/LSB per magnetometer axis (ASA-adjusted), in chip axes.
    """
    size = frame_bytes(with_magnetometer)
    if len(data) % size:
        raise ValueError(f"{len(data)} bytes is not a whole number of {size}-byte frames")
    raw = np.frombuffer(data, dtype=np.uint8).reshape(-1, size)
    imu = raw[:, :IMU_FRAME_BYTES].copy().view(">i2").astype(np.float64)
    accel = imu[:, 0:3] * accel_scale
    temp = imu[:, 3] / TEMP_LSB_PER_DEGC + TEMP_OFFSET_DEGC
    gyro = imu[:, 4:7] * gyro_scale
    if not with_magnetometer:
        return DecodedFrames(accel, gyro, temp, np.zeros(0, np.intp), np.zeros((0, 3)), 0)
    st1 = raw[:, IMU_FRAME_BYTES]
    st2 = raw[:, size - 1]
    fresh = (st1 & reg.AK_ST1_DRDY) != 0
    overflow = fresh & ((st2 & reg.AK_ST2_HOFL) != 0)
    rows = np.flatnonzero(fresh & ~overflow)
    counts = raw[rows, IMU_FRAME_BYTES + 1 : size - 1].copy().view("<i2").astype(np.float64)
    mag = (counts * mag_scale) @ MAG_TO_ACCEL.T
    return DecodedFrames(accel, gyro, temp, rows, mag, int(np.count_nonzero(overflow)))
