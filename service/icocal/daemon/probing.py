"""Probe the buses and set up a driver for every chip found; put them to sleep at the end.

Run by whichever process owns the buses: the acquisition process on a real or realtime
bench, the daemon itself on a paced simulated one.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Collection, Iterable, Mapping, Sequence

from icocal.hardware import DeviceInfo, DriverConfig, HardwareError, I2CBus, Mpu9255, scan
from icocal.hardware.bus import Timebase

log = logging.getLogger(__name__)


def _initialise(drivers: Iterable[Mpu9255]) -> dict[str, Mpu9255]:
    ready: dict[str, Mpu9255] = {}
    for driver in drivers:
        try:
            driver.initialise()
        except HardwareError as exc:
            # Kept: a faulty device is listed with its reason and retried by the driver.
            log.warning("%s failed to initialise: %s", driver.device_id, exc)
        ready[driver.device_id] = driver
    return ready


def scan_and_initialise(
    buses: Mapping[str, I2CBus],
    clock: Timebase,
    config: DriverConfig,
    mux_addresses: Sequence[int],
) -> tuple[dict[str, DeviceInfo], dict[str, Mpu9255]]:
    """Probe the buses, then make and initialise a driver for every known chip found.

    The drivers share one epoch, the time before the scan: their sample times then
    agree across devices however long each one's initialisation took (Mpu9255)."""
    epoch = clock.now()
    found = {
        info.id: info
        for info in scan(buses, config=config, timebase=clock, mux_addresses=mux_addresses)
    }
    drivers = _initialise(
        Mpu9255(
            buses[info.bus],
            info.address,
            bus_name=info.bus,
            mux=info.mux,
            config=config,
            timebase=clock,
            epoch=epoch,
        )
        for info in found.values()
        if info.status != "unknown-chip"
    )
    return found, drivers


def release(
    drivers: Iterable[Mpu9255], buses: Mapping[str, object], in_use: Collection[str]
) -> None:
    """Put every device to sleep and close its bus, except on the buses `in_use`: an
    acquisition thread never came back from a transfer there, and acting under it could
    interleave two transactions on one adapter."""
    for driver in drivers:
        if driver.bus_name in in_use:
            continue
        with contextlib.suppress(HardwareError, OSError):
            driver.sleep()
    for name, bus in buses.items():
        if name in in_use:
            log.warning("leaving %s open: its acquisition thread is still in a transfer", name)
            continue
        close = getattr(bus, "close", None)
        if close is not None:
            with contextlib.suppress(OSError):
                close()
