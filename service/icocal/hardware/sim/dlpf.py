"""What the digital low-pass filter settings do to the emulated samples.

The model applies a setting's internal sample rate and its noise bandwidth
(white noise scales with the square root of the bandwidth); it does not filter
the motion itself or delay it by the filter's group delay.

Tables: RM-000008 4.3 (CONFIG / GYRO_CONFIG) and 4.6 (ACCEL_CONFIG2), as
quoted in the driver notes (shared/reference/mpu9255-driver-notes.md 5.1, 5.2).
"""

from __future__ import annotations

import math

from icocal.hardware import registers as reg

# Gyro/temperature bandwidth in Hz by DLPF_CFG with FCHOICE_B = 00.
GYRO_BANDWIDTH_HZ = {0: 250.0, 1: 184.0, 2: 92.0, 3: 41.0, 4: 20.0, 5: 10.0, 6: 5.0, 7: 3600.0}
GYRO_FCHOICE_B_BANDWIDTH_HZ = {1: 8800.0, 2: 3600.0, 3: 8800.0}  # FCHOICE_B x1 / 10, 32 kHz
# Accelerometer bandwidth in Hz by A_DLPF_CFG with ACCEL_FCHOICE_B = 0.
ACCEL_BANDWIDTH_HZ = {0: 460.0, 1: 184.0, 2: 92.0, 3: 41.0, 4: 20.0, 5: 10.0, 6: 5.0, 7: 460.0}
ACCEL_FCHOICE_B_BANDWIDTH_HZ = 1130.0  # ACCEL_FCHOICE_B = 1: 1.13 kHz at 4 kHz
# The noise figures of `TruthSpread` are rms values over about 90 Hz, i.e. at DLPF_CFG 2.
REFERENCE_BANDWIDTH_HZ = 92.0
FAST_INTERNAL_RATE_HZ = 8000.0  # DLPF_CFG 0 or 7
FCHOICE_INTERNAL_RATE_HZ = 32000.0  # FCHOICE_B != 00
DLPF_INTERNAL_RATE_HZ = 1000.0  # DLPF_CFG 1..6


def internal_rate_hz(config: int, gyro_config: int) -> float:
    """The sample clock before SMPLRT_DIV."""
    if gyro_config & 0x03:
        return FCHOICE_INTERNAL_RATE_HZ
    if config & 0x07 in (0, 7):
        return FAST_INTERNAL_RATE_HZ
    return DLPF_INTERNAL_RATE_HZ


def divider_applies(config: int, gyro_config: int) -> bool:
    """RM-000008 4.2: SMPLRT_DIV only acts with FCHOICE_B = 00 and 0 < DLPF_CFG < 7."""
    return internal_rate_hz(config, gyro_config) == DLPF_INTERNAL_RATE_HZ


def sample_rate_hz(config: int, gyro_config: int, smplrt_div: int) -> float:
    rate = internal_rate_hz(config, gyro_config)
    return rate / (1 + smplrt_div) if divider_applies(config, gyro_config) else rate


def gyro_noise_factor(regs: bytearray) -> float:
    fchoice_b = regs[reg.GYRO_CONFIG] & 0x03
    bandwidth = (
        GYRO_FCHOICE_B_BANDWIDTH_HZ[fchoice_b]
        if fchoice_b
        else GYRO_BANDWIDTH_HZ[regs[reg.CONFIG] & 0x07]
    )
    return math.sqrt(bandwidth / REFERENCE_BANDWIDTH_HZ)


def accel_noise_factor(regs: bytearray) -> float:
    config2 = regs[reg.ACCEL_CONFIG2]
    bandwidth = (
        ACCEL_FCHOICE_B_BANDWIDTH_HZ if config2 & 0x08 else ACCEL_BANDWIDTH_HZ[config2 & 0x07]
    )
    return math.sqrt(bandwidth / REFERENCE_BANDWIDTH_HZ)
