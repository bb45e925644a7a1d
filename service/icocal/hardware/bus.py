"""The bus seam: the few smbus2 calls the driver makes, and time.

`smbus2.SMBus` satisfies `I2CBus` as it is; the simulated bench provides the
other implementation. The driver also takes a `Timebase` so that its sleeps
and timeouts run on the simulator's clock when it talks to a simulated bus.
"""

from __future__ import annotations

import errno
import time
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from smbus2 import SMBus, i2c_msg

__all__ = [
    "RETRYABLE_ERRNOS",
    "BusOpener",
    "DevBusOpener",
    "I2CBus",
    "SystemTimebase",
    "Timebase",
    "describe_errno",
    "i2c_msg",
    "open_bus",
]

# NACK, adapter timeout, other bus error (i2c-bcm2835 mapping; smbus2 troubleshooting)
RETRYABLE_ERRNOS = frozenset({errno.EREMOTEIO, errno.ETIMEDOUT, errno.EIO})

_ERRNO_MEANING = {
    errno.EREMOTEIO: "NACK (errno 121)",
    errno.ETIMEDOUT: "bus timeout (errno 110)",
    errno.EIO: "bus I/O error (errno 5)",
    errno.EBUSY: "address owned by a kernel driver (errno 16)",
    errno.EOPNOTSUPP: "transfer not supported by the adapter (errno 95)",
}


def describe_errno(code: int | None) -> str:
    if code is None:
        return "OS error without errno"
    return _ERRNO_MEANING.get(code, f"errno {code}")


@runtime_checkable
class I2CBus(Protocol):
    """The subset of `smbus2.SMBus` the driver and discovery use."""

    def read_byte(self, i2c_addr: int, force: bool | None = None) -> int: ...

    def write_byte(self, i2c_addr: int, value: int, force: bool | None = None) -> None: ...

    def read_byte_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int: ...

    def write_byte_data(
        self, i2c_addr: int, register: int, value: int, force: bool | None = None
    ) -> None: ...

    def read_i2c_block_data(
        self, i2c_addr: int, register: int, length: int, force: bool | None = None
    ) -> list[int]: ...

    def i2c_rdwr(self, *i2c_msgs: i2c_msg) -> None: ...


def open_bus(number: int) -> I2CBus:
    """Open /dev/i2c-<number> with smbus2; a missing bus is a clear error."""
    if number < 0:
        raise ValueError(f"I2C bus number must be >= 0, got {number}")
    try:
        bus: I2CBus = SMBus(number)
    except FileNotFoundError as exc:
        raise FileNotFoundError(
            f"/dev/i2c-{number} does not exist (is the bus enabled, e.g. dtparam=i2c_arm=on?)"
        ) from exc
    except PermissionError as exc:
        raise PermissionError(
            f"no permission to open /dev/i2c-{number} (add the user to the i2c group)"
        ) from exc
    return bus


class BusOpener(Protocol):
    """Opens one bus by name where it is called: in the acquisition process, which owns
    the buses. It is pickled into that process, so it carries how to reach the bus
    (a /dev/i2c-N number, a pipe), never an open bus."""

    @property
    def name(self) -> str:
        """The bus's name, i2c-N, as device ids use it."""
        ...

    def open(self) -> I2CBus: ...


@dataclass(frozen=True)
class DevBusOpener:
    """/dev/i2c-<number> through smbus2: the `BusOpener` of a real bench."""

    number: int

    @property
    def name(self) -> str:
        return f"i2c-{self.number}"

    def open(self) -> I2CBus:
        return open_bus(self.number)


class Timebase(Protocol):
    """Monotonic seconds and a sleep on the same clock."""

    def now(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...


class SystemTimebase:
    """The host's monotonic clock, for real hardware."""

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)
