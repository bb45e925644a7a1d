"""Find MPUs on the given buses, directly and behind TCA9548A/PCA9548A muxes."""

from __future__ import annotations

import contextlib
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

from icocal.hardware import registers as reg
from icocal.hardware.bus import I2CBus, Timebase
from icocal.hardware.config import DriverConfig
from icocal.hardware.errors import HardwareError, UnknownChipError
from icocal.hardware.mpu9255 import Mpu9255
from icocal.hardware.mux import MUX_ADDRESSES, MUX_CHANNELS, VALID_MUX_ADDRESSES, MuxPath


@dataclass(frozen=True, slots=True)
class DeviceInfo:
    """One scan result. status: "ok", "accel-gyro-only", "unknown-chip" or "faulty"."""

    id: str
    bus: str
    address: int
    mux: MuxPath | None
    chip: str | None
    who_am_i: int | None
    fingerprint: str | None
    status: str
    detail: str | None = None

    def as_json(self) -> dict[str, object]:
        row = asdict(self)
        row["mux"] = self.mux.label if self.mux is not None else None
        row["address"] = f"0x{self.address:02x}"
        row["who_am_i"] = f"0x{self.who_am_i:02x}" if self.who_am_i is not None else None
        return row


def _answers(bus: I2CBus, address: int) -> bool:
    try:
        bus.read_byte_data(address, reg.WHO_AM_I)
    except OSError:
        return False
    return True


def find_muxes(bus: I2CBus, addresses: Sequence[int] = MUX_ADDRESSES) -> list[int]:
    """Those of `addresses` that accept a channel mask and read it back; channels left off.

    Probing writes a byte to each address, so only addresses known to hold a mux
    may be given: another device there (a BMP280 at 0x76, say) would take the
    write as a register pointer.
    """
    bad = [f"0x{a:02x}" for a in addresses if a not in VALID_MUX_ADDRESSES]
    if bad:
        raise ValueError(f"mux addresses outside 0x08-0x77: {', '.join(bad)}")
    found = []
    for address in dict.fromkeys(addresses):  # each once, in the order given
        try:
            bus.write_byte(address, 0x00)
            if bus.read_byte(address) == 0x00:
                found.append(address)
        except OSError:
            continue
    return found


def probe(
    bus: I2CBus,
    bus_name: str,
    address: int,
    *,
    mux: MuxPath | None = None,
    config: DriverConfig | None = None,
    timebase: Timebase | None = None,
) -> DeviceInfo:
    """Identify and initialise one device (the ASA fingerprint needs the master running)."""
    dev = Mpu9255(bus, address, bus_name=bus_name, mux=mux, config=config, timebase=timebase)

    def info(status: str, detail: str | None = None) -> DeviceInfo:
        return DeviceInfo(
            dev.device_id, bus_name, address, mux, dev.chip, dev.who_am_i,
            dev.fingerprint, status, detail,
        )  # fmt: skip

    try:
        dev.identify()
        dev.initialise()
    except UnknownChipError as exc:
        return DeviceInfo(
            dev.device_id, bus_name, address, mux, None, exc.who_am_i, None, "unknown-chip",
            str(exc),
        )  # fmt: skip
    except HardwareError as exc:
        return info("faulty", str(exc))
    try:
        dev.sleep()
    except HardwareError as exc:
        return info("faulty", str(exc))
    if not dev.has_magnetometer:
        return info("accel-gyro-only", f"{dev.chip} has no AK8963 magnetometer")
    return info("ok")


def scan(
    buses: Mapping[str, I2CBus],
    *,
    config: DriverConfig | None = None,
    timebase: Timebase | None = None,
    mux_addresses: Sequence[int] = MUX_ADDRESSES,
) -> list[DeviceInfo]:
    """Every MPU at 0x68/0x69 on each bus and on each channel of each mux found there.

    Only `mux_addresses` are probed for muxes (the daemon passes its
    `hardware.mux_addresses`; empty probes none); the default is the TCA9548A range.
    """
    found: list[DeviceInfo] = []
    for bus_name, bus in buses.items():
        # leaves every channel off, so upstream devices are alone
        muxes = find_muxes(bus, mux_addresses)
        upstream = [a for a in reg.MPU_ADDRESSES if _answers(bus, a)]
        for address in upstream:
            found.append(probe(bus, bus_name, address, config=config, timebase=timebase))
        for mux_address in muxes:
            for channel in range(MUX_CHANNELS):
                path = MuxPath(mux_address, channel)
                try:
                    path.select(bus)
                except OSError:
                    continue
                for address in reg.MPU_ADDRESSES:
                    # an upstream device answers on every channel: it is not behind the mux
                    if address not in upstream and _answers(bus, address):
                        info = probe(
                            bus, bus_name, address, mux=path, config=config, timebase=timebase
                        )
                        found.append(info)
            with contextlib.suppress(OSError):
                bus.write_byte(mux_address, 0x00)
    return found
