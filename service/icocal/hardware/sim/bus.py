"""A simulated /dev/i2c-N: the other implementation of `icocal.hardware.bus.I2CBus`.

It routes each transaction to the emulated chips (directly, behind a simulated
TCA9548A, or an AK8963 exposed by bypass mode), raises the OSErrors a Linux
adapter raises, and counts the bits each transaction puts on the wire.
"""

from __future__ import annotations

import ctypes
import errno
import functools
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

from smbus2 import i2c_msg

from icocal.hardware import registers as reg
from icocal.hardware.bus import Timebase
from icocal.hardware.sim.chip import SimMpu9255

SMBUS_BLOCK_MAX = 32
I2C_M_RD = 0x0001
# Bit-times per transaction shape: start/stop/repeated start 1 bit, each byte 9 (8 + ACK).
READ_OVERHEAD_BITS = 29  # S, addr+W, reg, Sr, addr+R, P
WRITE_BYTE_DATA_BITS = 29  # S, addr+W, reg, data, P
SHORT_BITS = 20  # S, addr, one byte, P
FAST_MODE_HZ = 400_000.0  # fast-mode I2C, the MPU-9255's fastest (DS 7.2)


F = TypeVar("F", bound=Callable[..., Any])


def _timed(method: F) -> F:
    """Add the CPU time of a bus call to `sim_time_s`: the simulator's own cost.

    Thread CPU time rather than wall time, so that other processes on the machine
    do not count as simulator cost. On a bus with `bus_hz` set, the call also
    lasts as long as its bits take on the wire (`_hold_the_wire`).
    """

    @functools.wraps(method)
    def wrapper(self: SimulatedBus, *args: Any, **kwargs: Any) -> Any:
        if self.bus_hz is not None:
            return self._hold_the_wire(method, *args, **kwargs)
        start = time.thread_time()
        try:
            return method(self, *args, **kwargs)
        finally:
            self.sim_time_s += time.thread_time() - start

    return wrapper  # type: ignore[return-value]


def _nack() -> OSError:
    return OSError(errno.EREMOTEIO, "Remote I/O error")


@dataclass
class SimMux:
    """A TCA9548A: one control register, a channel mask."""

    address: int = 0x70
    channels: dict[int, dict[int, SimMpu9255]] = field(default_factory=dict)
    mask: int = 0


class SimulatedBus:
    def __init__(self, name: str, clock: Timebase, *, bus_hz: float | None = None) -> None:
        """bus_hz: make every transfer last its bit count at this SCL rate (None: instant)."""
        if bus_hz is not None and bus_hz <= 0:
            raise ValueError(f"bus_hz must be > 0, got {bus_hz}")
        self.name = name
        self._clock = clock
        self.bus_hz = bus_hz
        self.devices: dict[int, SimMpu9255] = {}
        self.muxes: dict[int, SimMux] = {}
        self.bits: defaultdict[int, int] = defaultdict(int)
        self.transactions = 0
        self.sim_time_s = 0.0  # time spent emulating (the kernel ioctl's place on hardware)
        self.wire_wait_s = 0.0  # time spent waiting for the wire (bus_hz only)
        self._wire = threading.Lock()  # one transfer at a time, as on one adapter

    def _hold_the_wire(self, method: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        """Run a transfer so that it takes at least its bits' time at `bus_hz`.

        On hardware a thread blocked in the I2C ioctl waits without the
        interpreter lock; `time.sleep` waits the same way, so other bus threads
        and the event loop run meanwhile. The simulator's own work counts
        towards the transfer's time (it stands where the kernel's would be), so
        the wait is what remains of the wire time after it.
        """
        assert self.bus_hz is not None
        with self._wire:
            start, start_cpu = time.perf_counter(), time.thread_time()
            bits_before = sum(self.bits.values())
            try:
                return method(self, *args, **kwargs)
            finally:
                self.sim_time_s += time.thread_time() - start_cpu
                wire_s = (sum(self.bits.values()) - bits_before) / self.bus_hz
                remaining = start + wire_s - time.perf_counter()
                if remaining > 0:
                    time.sleep(remaining)
                    self.wire_wait_s += remaining

    # --- wiring ------------------------------------------------------------
    def attach(
        self, address: int, chip: SimMpu9255, mux: SimMux | None = None, channel: int = 0
    ) -> None:
        """Put chip at address, directly or on a mux channel (the mux is added if new)."""
        if mux is None:
            self.devices[address] = chip
        else:
            self.muxes.setdefault(mux.address, mux).channels.setdefault(channel, {})[address] = chip

    def _chip(self, address: int) -> SimMpu9255:
        found = []
        if address in self.devices:
            found.append(self.devices[address])
        for mux in self.muxes.values():
            for ch, chips in mux.channels.items():
                if mux.mask & (1 << ch) and address in chips:
                    found.append(chips[address])
        if not found:
            raise _nack()
        if len(found) > 1:  # two chips drive SDA at once
            raise OSError(errno.EIO, f"bus contention at 0x{address:02x}")
        return found[0]

    def _start(self, address: int, bits: int, fifo_bytes: int = 0) -> SimMpu9255:
        self.transactions += 1
        self.bits[address] += bits
        chip = self._chip(address)
        now = self._clock.now()
        chip.fail_maybe(now, fifo_bytes)
        chip.sync(now)
        chip.service_master(now)
        return chip

    def _bypassed(self, bits: int = 0) -> SimMpu9255:
        """The one chip whose AK8963 answers at 0x0C (bypass mode), else NACK or contention."""
        self.transactions += 1
        self.bits[reg.AK8963_ADDRESS] += bits
        chips = [c for c in self._all_chips() if c.bypass_on and c.ak is not None]
        if not chips:
            raise _nack()
        if len(chips) > 1:  # every AK8963 answers at 0x0C in bypass mode
            raise OSError(errno.EIO, "bus contention at 0x0c: several magnetometers in bypass")
        return chips[0]

    def _all_chips(self) -> list[SimMpu9255]:
        out = list(self.devices.values())
        for mux in self.muxes.values():
            for chips in mux.channels.values():
                out.extend(chips.values())
        return out

    # --- the I2CBus protocol -----------------------------------------------
    @_timed
    def read_byte(self, i2c_addr: int, force: bool | None = None) -> int:
        self.transactions += 1
        self.bits[i2c_addr] += SHORT_BITS
        if i2c_addr in self.muxes:
            return self.muxes[i2c_addr].mask
        raise _nack()

    @_timed
    def write_byte(self, i2c_addr: int, value: int, force: bool | None = None) -> None:
        self.transactions += 1
        self.bits[i2c_addr] += SHORT_BITS
        if i2c_addr in self.muxes:
            self.muxes[i2c_addr].mask = value & 0xFF
            return
        self._start(i2c_addr, 0)  # sets the register pointer only

    @_timed
    def read_byte_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int:
        if i2c_addr == reg.AK8963_ADDRESS:
            chip = self._bypassed(READ_OVERHEAD_BITS + 9)
            return chip.bypass_read(register, 1, self._clock.now())[0]
        return self._start(i2c_addr, READ_OVERHEAD_BITS + 9).read(register)

    @_timed
    def write_byte_data(
        self, i2c_addr: int, register: int, value: int, force: bool | None = None
    ) -> None:
        if i2c_addr == reg.AK8963_ADDRESS:
            chip = self._bypassed(WRITE_BYTE_DATA_BITS)
            chip.bypass_write(register, bytes([value & 0xFF]), self._clock.now())
            return
        self._start(i2c_addr, WRITE_BYTE_DATA_BITS).write(register, value, self._clock.now())

    @_timed
    def read_i2c_block_data(
        self, i2c_addr: int, register: int, length: int, force: bool | None = None
    ) -> list[int]:
        if length > SMBUS_BLOCK_MAX:  # the same limit smbus2 enforces
            raise ValueError("Desired block length over 32 bytes")
        if i2c_addr == reg.AK8963_ADDRESS:
            chip = self._bypassed(READ_OVERHEAD_BITS + 9 * length)
            return list(chip.bypass_read(register, length, self._clock.now()))
        fifo = length if register == reg.FIFO_R_W else 0
        chip = self._start(i2c_addr, READ_OVERHEAD_BITS + 9 * length, fifo)
        return list(chip.read_burst(register, length))

    @_timed
    def i2c_rdwr(self, *i2c_msgs: i2c_msg) -> None:
        reads = [m for m in i2c_msgs if m.flags & I2C_M_RD]
        if len(reads) > 1 or (reads and i2c_msgs[-1] is not reads[0]):
            # i2c-bcm2835: "only one read message supported, has to be last"
            raise OSError(errno.EOPNOTSUPP, "Operation not supported")
        writes = [m for m in i2c_msgs if not m.flags & I2C_M_RD]
        if not writes or writes[0].len < 1:
            raise OSError(errno.EOPNOTSUPP, "a register address must be written first")
        address = writes[0].addr
        payload = bytes(writes[0])
        if address == reg.AK8963_ADDRESS:
            self._ak_rdwr(payload, reads[0] if reads else None)
            return
        if not reads:
            chip = self._start(address, 11 + 9 * len(payload))
            for offset, value in enumerate(payload[1:]):
                chip.write(payload[0] + offset, value, self._clock.now())
            return
        read = reads[0]
        fifo = read.len if payload[0] == reg.FIFO_R_W else 0
        chip = self._start(address, READ_OVERHEAD_BITS + 9 * read.len, fifo)
        data = chip.read_burst(payload[0], read.len)
        ctypes.memmove(read.buf, data, read.len)

    def _ak_rdwr(self, payload: bytes, read: i2c_msg | None) -> None:
        """`i2c_rdwr` at 0x0C: a register write with auto-increment, or a pointer and a read."""
        if read is None:
            chip = self._bypassed(11 + 9 * len(payload))
            chip.bypass_write(payload[0], payload[1:], self._clock.now())
            return
        chip = self._bypassed(READ_OVERHEAD_BITS + 9 * read.len)
        data = chip.bypass_read(payload[0], read.len, self._clock.now())
        ctypes.memmove(read.buf, data, read.len)

    def close(self) -> None:
        """Nothing to release; present for parity with smbus2.SMBus."""
