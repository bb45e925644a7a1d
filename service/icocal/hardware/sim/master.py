"""The MPU's internal I2C master, slaves 0-3: how their registers are read.

Register layout: RM-000008 4.9-4.14 (I2C_SLVx_ADDR/REG/CTRL), 4.24 (I2C_SLVx_DO),
4.26 (I2C_MST_DELAY_CTRL), via the driver notes' register table.
"""

from __future__ import annotations

from dataclasses import dataclass

from icocal.hardware import registers as reg

SLAVE_COUNT = 4  # slaves 0-3 run every sample tick; slave 4 is the one-shot slave
SLAVE_STRIDE = 3  # ADDR, REG, CTRL per slave
I2C_SLV0_DO = 0x63  # slave x writes I2C_SLV0_DO + x
EXT_SENS_BYTES = 24  # EXT_SENS_DATA_00..23
SLV_BYTE_SW = 0x40
SLV_REG_DIS = 0x20
SLV_GRP = 0x10
MST_DLY_MASK = 0x1F  # I2C_SLV4_CTRL b4:0
I2C_MST_STATUS_SLV_NACK = (0x01, 0x02, 0x04, 0x08)  # slaves 0-3


@dataclass(frozen=True, slots=True)
class Slave:
    index: int
    address: int  # 7-bit
    reads: bool
    register: int
    length: int
    byte_swap: bool
    groups_start_odd: bool  # GRP = 1: registers 1&2, 3&4 ... form the words
    delayed: bool  # runs every 1 + I2C_MST_DLY ticks

    @property
    def write_value_register(self) -> int:
        return I2C_SLV0_DO + self.index


def enabled_slaves(regs: bytearray) -> list[Slave]:
    """Slaves 0-3 with EN set, in the order the master serves them."""
    out = []
    delay_ctrl = regs[reg.I2C_MST_DELAY_CTRL]
    for i in range(SLAVE_COUNT):
        base = reg.I2C_SLV0_ADDR + SLAVE_STRIDE * i
        address, register, ctrl = regs[base], regs[base + 1], regs[base + 2]
        if not ctrl & reg.I2C_SLV_EN:
            continue
        out.append(
            Slave(
                index=i,
                address=address & 0x7F,
                reads=bool(address & reg.I2C_SLV_READ),
                register=register,
                length=ctrl & reg.I2C_SLV_LEN_MASK,
                byte_swap=bool(ctrl & SLV_BYTE_SW),
                groups_start_odd=bool(ctrl & SLV_GRP),
                delayed=bool(delay_ctrl & (1 << i)),
            )
        )
    return out


def master_delay(regs: bytearray) -> int:
    """Delayed slaves run on ticks that are multiples of 1 + I2C_MST_DLY."""
    return 1 + (regs[reg.I2C_SLV4_CTRL] & MST_DLY_MASK)


def swap_words(data: bytes, start_register: int, groups_start_odd: bool) -> bytes:
    """BYTE_SW: swap the two bytes of every complete word in the window.

    A word starts at an even register (GRP = 0) or an odd one (GRP = 1); a lone
    byte at either end of the window stays where it is (RM-000008 4.10).
    """
    out = bytearray(data)
    first = 1 if groups_start_odd else 0
    i = 0
    while i < len(out):
        if (start_register + i) % 2 == first and i + 1 < len(out):
            out[i], out[i + 1] = out[i + 1], out[i]
            i += 2
        else:
            i += 1
    return bytes(out)
