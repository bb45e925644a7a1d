"""Hardware: the I2C bus seam, the MPU-9255 driver and discovery.

The simulated bench lives in `icocal.hardware.sim` and plugs into the same seam.
"""

from icocal.hardware.bus import (
    BusOpener,
    DevBusOpener,
    I2CBus,
    SystemTimebase,
    Timebase,
    open_bus,
)
from icocal.hardware.config import DriverConfig
from icocal.hardware.device_state import DeviceHandle, DeviceState
from icocal.hardware.discovery import DeviceInfo, scan
from icocal.hardware.errors import (
    BusError,
    DeviceFaultyError,
    HardwareError,
    MagnetometerError,
    UnknownChipError,
)
from icocal.hardware.mpu9255 import Mpu9255
from icocal.hardware.mux import MuxPath, device_id

__all__ = [
    "BusError",
    "BusOpener",
    "DevBusOpener",
    "DeviceFaultyError",
    "DeviceHandle",
    "DeviceInfo",
    "DeviceState",
    "DriverConfig",
    "HardwareError",
    "I2CBus",
    "MagnetometerError",
    "Mpu9255",
    "MuxPath",
    "SystemTimebase",
    "Timebase",
    "UnknownChipError",
    "device_id",
    "open_bus",
    "scan",
]
