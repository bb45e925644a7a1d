"""What the rest of the daemon reads of a device, wherever its driver runs.

The driver (`Mpu9255`) lives in the process that owns the buses: the acquisition
process on a real or realtime bench, the daemon itself on a paced simulated one. The
sessions, the API and the exports read the same few facts either way, through
`DeviceHandle`; `DeviceState` is those facts at one moment, small enough to send
between processes several times a second.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from icocal.hardware.config import DriverConfig
from icocal.hardware.mpu9255 import Mpu9255


class DeviceHandle(Protocol):
    """The read-only face of one device: identity, health, set-up and counters."""

    @property
    def device_id(self) -> str: ...

    @property
    def bus_name(self) -> str: ...

    @property
    def status(self) -> str:
        """ "ok", "faulty" or "uninitialised" (Mpu9255.status)."""
        ...

    @property
    def fault_reason(self) -> str | None: ...

    @property
    def who_am_i(self) -> int | None: ...

    @property
    def chip(self) -> str | None: ...

    @property
    def fingerprint(self) -> str | None: ...

    @property
    def has_magnetometer(self) -> bool: ...

    @property
    def config(self) -> DriverConfig: ...

    @property
    def counters(self) -> dict[str, int]: ...


@dataclass(frozen=True)
class DeviceState:
    """A `DeviceHandle`'s values at one moment (it satisfies `DeviceHandle` itself)."""

    device_id: str
    bus_name: str
    status: str
    fault_reason: str | None
    who_am_i: int | None
    chip: str | None
    fingerprint: str | None
    has_magnetometer: bool
    config: DriverConfig
    counters: dict[str, int]

    @classmethod
    def of(cls, driver: Mpu9255) -> DeviceState:
        return cls(
            device_id=driver.device_id,
            bus_name=driver.bus_name,
            status=driver.status,
            fault_reason=driver.fault_reason,
            who_am_i=driver.who_am_i,
            chip=driver.chip,
            fingerprint=driver.fingerprint,
            has_magnetometer=driver.has_magnetometer,
            config=driver.config,
            counters=driver.counters,
        )
