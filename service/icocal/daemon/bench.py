"""The hardware the daemon runs on: real I2C buses, or the simulated bench.

Both paths end in the same thing, a set of initialised `Mpu9255` drivers, read by the
rest of the daemon as `DeviceHandle`s. On a real or realtime bench the drivers run in the
acquisition process (daemon/acquisition_process.py), which opens and owns the buses; on
a paced simulated bench they run here. A simulated bench also brings its own operator,
reached through the `FixtureOperator` hook, and its ground truth (`HardwareBench.sim`)
for the simulation routes; this module's `open_simulated` is the one place in the
daemon that builds from the simulator.
"""

from __future__ import annotations

import logging
import re
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Protocol, cast

import numpy as np

from icocal.calibration.reference import earth_field, normal_gravity
from icocal.daemon.acquisition_process import AcquisitionProcess, AcquisitionSpec
from icocal.daemon.pacing import PacedClock
from icocal.daemon.probing import release, scan_and_initialise
from icocal.daemon.workers.context import worker_context
from icocal.hardware import (
    BusOpener,
    DevBusOpener,
    DeviceHandle,
    DeviceInfo,
    DriverConfig,
    Mpu9255,
    SystemTimebase,
)
from icocal.hardware.bus import Timebase
from icocal.settings import Settings

if TYPE_CHECKING:  # imported by open_simulated only: a real bench never loads the simulator
    from icocal.hardware.sim import SimBench
    from icocal.hardware.sim.process import BenchProcess
    from icocal.hardware.sim.truth import TruthSpread

    # The paced bench runs in the daemon's process; the realtime one in its own.
    SimulatedBench = SimBench | BenchProcess

log = logging.getLogger(__name__)
_BUS_PATH = re.compile(r"^(?:/dev/)?i2c-(\d+)$")


class OperatorSession(Protocol):
    """What the bench's own operator does for one session."""

    @property
    def finished(self) -> bool:
        """True once the operator is done and the devices had their grace to finish,
        in the samples the session has seen."""
        ...

    def faces_captured(self, captures: Mapping[int, float], seen_until: float) -> None:
        """The faces every device still collecting has captured from its samples up to
        seen_until (s, the bench's clock), each with when its last capture ended, after
        each poll."""
        ...


class FixtureOperator(Protocol):
    """Whoever turns the fixture, when the bench brings its own: the simulated bench's
    virtual operator. On real hardware a person does it and there is none."""

    def session_started(
        self, *, hold_s: float, triggered: bool, magnetometer: bool
    ) -> OperatorSession: ...


@dataclass
class HardwareBench:
    """Every device by id, the scan that found them, and the simulator if any.

    `devices` is what sessions and the API read. Where the drivers run depends on the
    bench: in `acquisition`, a process of its own, on a real or realtime bench (the
    API must not hold the bus threads' interpreter lock); in this process, listed in
    `drivers`, on a paced simulated bench, whose clock steps with the bus threads."""

    devices: Mapping[str, DeviceHandle]
    found: dict[str, DeviceInfo]
    timebase: Timebase
    drivers: dict[str, Mpu9255] = field(default_factory=dict)
    acquisition: AcquisitionProcess | None = None
    sim: SimulatedBench | None = None
    operator: FixtureOperator | None = None
    paced_clock: PacedClock | None = None
    # Run last by close(): the realtime simulator's process ends there.
    _on_close: list[Callable[[], None]] = field(default_factory=list)
    # Buses whose acquisition thread in this process never came back from a transfer
    # (Acquisition.stop): close() leaves them and their devices alone rather than act
    # under that thread. The acquisition process keeps its own such set.
    in_use: set[str] = field(default_factory=set)

    @property
    def simulated(self) -> bool:
        return self.sim is not None

    @property
    def mag_reference_ut(self) -> float | None:
        """The simulated Earth field's magnitude; None on real hardware (from settings)."""
        if self.sim is None:
            return None
        return float(np.linalg.norm(self.sim.field_world_ut))

    @property
    def gravity_ms2(self) -> float | None:
        return None if self.sim is None else float(self.sim.gravity_ms2)

    def close(self) -> None:
        if self.acquisition is not None:
            self.acquisition.close()
        release(self.drivers.values(), {}, self.in_use)
        for action in self._on_close:
            action()


def bus_number(path: str) -> int:
    match = _BUS_PATH.match(path.strip())
    if match is None:
        raise ValueError(f"not an I2C bus device: {path!r} (expected /dev/i2c-N)")
    return int(match.group(1))


def simulated_world(settings: Settings) -> tuple[float, tuple[float, float, float]]:
    """Gravity (m/s^2) and the Earth field (uT, world frame: x north, y west, z up) at
    `simulation.location` today: normal gravity and the World Magnetic Model there."""
    loc = settings.simulation.location
    field = earth_field(loc.latitude_deg, loc.longitude_deg, loc.height_m, datetime.now(UTC).date())
    gravity = normal_gravity(loc.latitude_deg, loc.height_m)
    return gravity, (field.north_ut, -field.east_ut, -field.down_ut)


def open_simulated(settings: Settings) -> HardwareBench:
    # See the imports above: only this function loads the simulator.
    from icocal.hardware.sim import SimBench  # noqa: PLC0415
    from icocal.hardware.sim.clock import SimClock  # noqa: PLC0415
    from icocal.hardware.sim.truth import TruthSpread  # noqa: PLC0415
    from icocal.hardware.sim.virtual_operator import VirtualOperator  # noqa: PLC0415

    sim_settings = settings.simulation
    spread = TruthSpread(
        mounting="random" if sim_settings.mounting == "random" else "spread",
        temp_rise_c=sim_settings.warmup_rise_c,
        temp_tau_s=sim_settings.warmup_tau_s,
        accel_b_per_c=sim_settings.accel_bias_drift_ms2_per_c,
    )
    gravity, field = simulated_world(settings)
    op = sim_settings.operator
    if sim_settings.realtime:
        return _open_realtime(settings, spread, gravity, field)
    paced = PacedClock(sim_settings.speed)
    # PacedClock satisfies the simulator's clock protocol (now/sleep); the union
    # type only lists the simulator's own clocks.
    sim = SimBench.create(
        sim_settings.devices,
        seed=sim_settings.seed,
        clock=cast(SimClock, paced),
        spread=spread,
        gravity_ms2=gravity,
        field_ut=field,
    )
    found, drivers = scan_and_initialise(
        sim.buses, paced, _driver_config(settings), settings.hardware.mux_addresses
    )
    operator = VirtualOperator(
        sim.operator,
        paced,
        face_order=op.face_order,
        transition_s=op.transition_s,
        perturbations=op.perturbations,
    )
    return HardwareBench(
        drivers, found, paced, drivers=drivers, sim=sim, operator=operator, paced_clock=paced
    )


def _open_realtime(
    settings: Settings,
    spread: TruthSpread,
    gravity: float,
    field: tuple[float, float, float],
) -> HardwareBench:
    """The bench on the wall clock, in a process of its own (sim/process.py): nothing
    waits for acquisition, so falling behind overflows a FIFO as on hardware, and the
    chips' work and wire time stay out of the daemon's interpreter as a real bench's do."""
    from icocal.hardware.sim.process import BenchSpec, start_bench_process  # noqa: PLC0415

    sim_settings = settings.simulation
    op = sim_settings.operator
    spec = BenchSpec(
        devices=sim_settings.devices,
        seed=sim_settings.seed,
        spread=spread,
        gravity_ms2=gravity,
        field_ut=field,
        clock_origin=time.monotonic(),
        face_order=op.face_order,
        transition_s=op.transition_s,
        perturbations=op.perturbations,
        niceness=settings.hardware.acquisition_nice,
        realtime_priority=settings.hardware.acquisition_realtime_priority,
    )
    remote = start_bench_process(spec, worker_context())
    try:
        acquisition = _start_acquisition(settings, remote.bus_openers(), remote.clock)
    except BaseException:
        remote.close()
        raise
    return HardwareBench(
        acquisition.devices,
        acquisition.found,
        remote.clock,
        acquisition=acquisition,
        sim=remote,
        operator=remote.operator,
        _on_close=[remote.close],
    )


def _driver_config(settings: Settings) -> DriverConfig:
    return DriverConfig(rate_hz=settings.hardware.sample_rate_hz)


def _start_acquisition(
    settings: Settings, buses: Sequence[BusOpener], clock: Timebase
) -> AcquisitionProcess:
    """The process that opens `buses`, probes them and runs their bus threads."""
    spec = AcquisitionSpec(
        buses=tuple(buses),
        timebase=clock,
        config=_driver_config(settings),
        mux_addresses=tuple(settings.hardware.mux_addresses),
        niceness=settings.hardware.acquisition_nice,
        realtime_priority=settings.hardware.acquisition_realtime_priority,
    )
    return AcquisitionProcess(spec, worker_context())


def open_real(settings: Settings) -> HardwareBench:
    buses = [DevBusOpener(bus_number(path)) for path in settings.hardware.buses]
    acquisition = _start_acquisition(settings, buses, SystemTimebase())
    return HardwareBench(
        acquisition.devices, acquisition.found, SystemTimebase(), acquisition=acquisition
    )


def open_bench(settings: Settings) -> HardwareBench:
    return open_simulated(settings) if settings.simulated else open_real(settings)
