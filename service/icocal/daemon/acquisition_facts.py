"""What a calibration's numbers assume about the samples: the driver's setup, as a record.

Stored in every calibration's provenance and stated by the exports, so firmware knows
it must read the chip the same way (ranges, filter, rate, axis frame, ASA) before the
parameters mean anything.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from icocal.hardware import DeviceHandle
from icocal.hardware.config import DLPF_BANDWIDTH_HZ
from icocal.hardware.decode import MAG_TO_ACCEL
from icocal.hardware.registers import AK_RATE_HZ
from icocal.store import AcquisitionSetup

# Every sensor is reported in the accelerometer's axes (the MPU-9255 package marking);
# the magnetometer's own axes are remapped onto them (decode.MAG_TO_ACCEL).
AXIS_FRAME = "accelerometer"
# AK8963C datasheet 6.4: measurement range +-4912 uT (16-bit output).
AK8963_RANGE_UT = 4912.0
# ak8963.set_up folds the fuse-ROM sensitivity adjustment (AK8963C 8.3.11) into the
# scale, so raw magnetometer samples are always ASA-adjusted before any fit.
ASA_APPLIED = True


def remap_text(matrix: NDArray[np.float64] = MAG_TO_ACCEL) -> str:
    """The remap as firmware would write it: "x = m_y, y = m_x, z = -m_z"."""
    axes = "xyz"
    parts = []
    for row, target in zip(matrix, axes, strict=True):
        terms = [
            f"{'-' if w < 0 else ''}m_{axes[i]}" if abs(w) == 1 else f"{w:g}*m_{axes[i]}"
            for i, w in enumerate(row)
            if w != 0
        ]
        parts.append(f"{target} = {' + '.join(terms)}")
    return ", ".join(parts)


def acquisition_setup(driver: DeviceHandle) -> AcquisitionSetup:
    config = driver.config
    with_mag = driver.has_magnetometer and config.use_magnetometer
    return AcquisitionSetup(
        axis_frame=AXIS_FRAME,
        mag_remap=remap_text() if with_mag else None,
        mag_asa_applied=ASA_APPLIED and with_mag,
        accel_range_g=config.accel_range_g,
        gyro_range_dps=config.gyro_range_dps,
        mag_range_ut=AK8963_RANGE_UT if with_mag else None,
        dlpf_bandwidth_hz=DLPF_BANDWIDTH_HZ[config.dlpf_cfg],
        sample_rate_hz=config.rate_hz,
        mag_rate_hz=AK_RATE_HZ if with_mag else None,
    )
