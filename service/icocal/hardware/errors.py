"""Exceptions raised by the hardware layer.

HardwareError (an IcocalError)
├── UnknownChipError      WHO_AM_I is not an MPU-9255/9250/6500
├── MagnetometerError     the AK8963 behind the internal master does not answer
├── BusError              an I2C transaction still failed after the bounded retries
└── DeviceFaultyError     an operation that needs a working device was asked of a faulty one
"""

from __future__ import annotations

from icocal.errors import IcocalError


class HardwareError(IcocalError):
    """Base class for everything the driver raises on purpose."""


class UnknownChipError(HardwareError):
    def __init__(self, device_id: str, who_am_i: int) -> None:
        super().__init__(
            f"{device_id}: WHO_AM_I reads 0x{who_am_i:02x}, expected 0x73 (MPU-9255), "
            "0x71 (MPU-9250) or 0x70 (MPU-6500)"
        )
        self.device_id = device_id
        self.who_am_i = who_am_i


class MagnetometerError(HardwareError):
    pass


class BusError(HardwareError):
    def __init__(self, message: str, errno: int | None) -> None:
        super().__init__(message)
        self.errno = errno


class DeviceFaultyError(HardwareError):
    pass
