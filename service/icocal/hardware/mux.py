"""TCA9548A / PCA9548A channel selection.

The mux has one control register: bit n set connects downstream channel n
(TI TCA9548A datasheet 8.6; the Linux pca954x driver writes the same mask).
Without the kernel mux driver the host writes the mask itself before it
talks to a device behind the mux.
"""

from __future__ import annotations

from dataclasses import dataclass

from icocal.hardware.bus import I2CBus

MUX_ADDRESSES = tuple(range(0x70, 0x78))  # TCA9548A: A2..A0 select 0x70-0x77
# Any 7-bit address outside the ranges the I2C specification reserves (NXP UM10204
# rev 7, 3.1.12) may be given as a mux address; `hardware.mux_addresses` uses the same.
VALID_MUX_ADDRESSES = range(0x08, 0x78)
MUX_CHANNELS = 8


@dataclass(frozen=True, slots=True)
class MuxPath:
    """Channel `channel` of the mux at `address`."""

    address: int
    channel: int

    def __post_init__(self) -> None:
        if self.address not in VALID_MUX_ADDRESSES:
            raise ValueError(f"mux address must be 0x08-0x77, got 0x{self.address:02x}")
        if not 0 <= self.channel < MUX_CHANNELS:
            raise ValueError(f"mux channel must be 0..7, got {self.channel}")

    @property
    def label(self) -> str:
        return f"mux{self.address:02x}.{self.channel}"

    def select(self, bus: I2CBus) -> None:
        bus.write_byte(self.address, 1 << self.channel)


def device_id(bus_name: str, address: int, mux: MuxPath | None = None) -> str:
    """Stable id: `i2c-1/0x68` or `i2c-1/mux70.3/0x69`."""
    middle = f"/{mux.label}" if mux is not None else ""
    return f"{bus_name}{middle}/0x{address:02x}"
