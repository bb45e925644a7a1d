"""The simulated bench: buses, chips, a fixture, an operator and the truth."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from icocal.geometry import Icosahedron
from icocal.hardware import registers as reg
from icocal.hardware.bus import I2CBus
from icocal.hardware.config import DriverConfig
from icocal.hardware.mpu9255 import Mpu9255
from icocal.hardware.mux import MuxPath, device_id
from icocal.hardware.sim.bus import SimMux, SimulatedBus
from icocal.hardware.sim.chip import BATCH_PHASE_STEP, SimMpu9255
from icocal.hardware.sim.clock import RealTimeClock, SimClock, SteppedClock
from icocal.hardware.sim.faults import Faults
from icocal.hardware.sim.motion import Motion
from icocal.hardware.sim.operator import FIXTURE_INRADIUS_M, Operator
from icocal.hardware.sim.perturbations import PerturbationTrack
from icocal.hardware.sim.sensor import Environment
from icocal.hardware.sim.truth import GroundTruth, TruthSpread, random_truth
from icocal.units import STANDARD_GRAVITY

FloatArray = NDArray[np.float64]
# Earth's field (world frame, z up, x magnetic north): 20 uT horizontal, 43 uT down,
# roughly central Europe (WMM2020 order of magnitude).
DEFAULT_FIELD_UT = (20.0, 0.0, -43.0)
MAX_DEVICES_PER_MUX = 16  # 8 channels x 2 addresses


@dataclass(frozen=True, slots=True)
class SimDeviceRef:
    device_id: str
    bus_name: str
    address: int
    mux: MuxPath | None


@dataclass(frozen=True, slots=True)
class DeliveredTruth:
    """Noise-free truth of every frame the driver has read so far, in read order."""

    t: FloatArray  # simulation seconds of each frame
    accel: FloatArray  # (N, 3) true specific force, accelerometer frame
    gyro: FloatArray
    mag: FloatArray  # (N, 3) true field of the measurement the frame carries (nan if none)
    mag_fresh: NDArray[np.bool_]  # frame carries a new measurement


class SimBench:
    def __init__(
        self,
        *,
        clock: SimClock,
        buses: dict[str, SimulatedBus],
        chips: dict[str, SimMpu9255],
        refs: dict[str, SimDeviceRef],
        env: Environment,
        operator: Operator,
    ) -> None:
        self.clock = clock
        self._buses = buses
        self.chips = chips
        self.refs = refs
        self.env = env
        self.operator = operator

    @classmethod
    def create(
        cls,
        n_devices: int,
        *,
        seed: int = 0,
        speed: float = 1.0,
        clock: SimClock | None = None,
        use_mux: bool = False,
        who_am_i: Mapping[str, int] | Sequence[int] | None = None,
        spread: TruthSpread | None = None,
        noise: bool = True,
        gravity_ms2: float = STANDARD_GRAVITY,
        field_ut: tuple[float, float, float] = DEFAULT_FIELD_UT,
        start_face: int = 1,
        record_truth: bool = False,
        bus_hz: float | None = None,
    ) -> SimBench:
        """N devices, two per bus (i2c-1, i2c-2, ...), or up to 16 behind one mux per bus.

        who_am_i picks the chip variant per device (by id or by position; default 0x73).
        bus_hz makes each simulated transfer take its wire time at that SCL rate.
        """
        if n_devices < 1:
            raise ValueError(f"a bench needs at least one device, got {n_devices}")
        sim_clock: SimClock = clock if clock is not None else RealTimeClock(speed)
        root = np.random.SeedSequence(seed)
        truth_rng, motion_rng, *device_seeds = (
            np.random.default_rng(s) for s in root.spawn(2 + n_devices)
        )
        geometry = Icosahedron()
        centre = np.array([0.0, 0.0, FIXTURE_INRADIUS_M])
        motion = Motion(geometry.resting_rotation(start_face, 0.0), centre, start_face)
        track = PerturbationTrack()
        env = Environment(motion, track, gravity_ms2, np.array(field_ut, dtype=np.float64))
        operator = Operator(
            sim_clock, motion, track, motion_rng, geometry, field_world_ut=env.field_world_ut
        )
        buses: dict[str, SimulatedBus] = {}
        chips: dict[str, SimMpu9255] = {}
        refs: dict[str, SimDeviceRef] = {}
        per_bus = MAX_DEVICES_PER_MUX if use_mux else 2
        for i in range(n_devices):
            bus_name = f"i2c-{1 + i // per_bus}"
            if bus_name not in buses:
                buses[bus_name] = SimulatedBus(bus_name, sim_clock, bus_hz=bus_hz)
            bus = buses[bus_name]
            slot = i % per_bus
            address = reg.MPU_ADDRESSES[slot % 2]
            path = MuxPath(0x70, slot // 2) if use_mux else None
            dev_id = device_id(bus_name, address, path)
            variant = reg.WHO_AM_I_MPU9255
            if isinstance(who_am_i, Mapping):
                variant = who_am_i.get(dev_id, variant)
            elif who_am_i is not None and i < len(who_am_i):
                variant = who_am_i[i]
            truth = random_truth(dev_id, truth_rng, spread or TruthSpread())
            chip = SimMpu9255(
                dev_id,
                variant,
                truth,
                env,
                device_seeds[i],
                noise=noise,
                record=record_truth,
                batch_phase=i * BATCH_PHASE_STEP,
            )
            mux = bus.muxes.get(0x70, SimMux(0x70)) if path is not None else None
            bus.attach(address, chip, mux, path.channel if path is not None else 0)
            chips[dev_id] = chip
            refs[dev_id] = SimDeviceRef(dev_id, bus_name, address, path)
        return cls(clock=sim_clock, buses=buses, chips=chips, refs=refs, env=env, operator=operator)

    @classmethod
    def stepped(cls, n_devices: int, **kwargs: object) -> SimBench:
        """Shorthand for tests: a stepped clock starting at 0."""
        return cls.create(n_devices, clock=SteppedClock(), **kwargs)  # type: ignore[arg-type]

    # --- the seam --------------------------------------------------------------
    @property
    def buses(self) -> dict[str, I2CBus]:
        """Bus name -> simulated bus, ready for `discovery.scan` or `Mpu9255`."""
        return dict(self._buses)

    @property
    def sim_buses(self) -> dict[str, SimulatedBus]:
        return self._buses

    @property
    def device_ids(self) -> list[str]:
        return list(self.chips)

    def make_driver(self, dev_id: str, config: DriverConfig | None = None) -> Mpu9255:
        ref = self._ref(dev_id)
        return Mpu9255(
            self._buses[ref.bus_name], ref.address, bus_name=ref.bus_name, mux=ref.mux,
            config=config, timebase=self.clock,
        )  # fmt: skip

    def make_drivers(self, config: DriverConfig | None = None) -> list[Mpu9255]:
        return [self.make_driver(d, config) for d in self.chips]

    # --- truth and faults ------------------------------------------------------
    def _ref(self, dev_id: str) -> SimDeviceRef:
        if dev_id not in self.refs:
            raise KeyError(f"no simulated device {dev_id!r}; known: {', '.join(self.refs)}")
        return self.refs[dev_id]

    def truth(self, dev_id: str) -> GroundTruth:
        self._ref(dev_id)
        return self.chips[dev_id].truth

    def move_in_holder(self, dev_id: str, at_s: float, turn: FloatArray) -> None:
        """From simulation time at_s on, the board sits turned by `turn` (fixture frame).

        Call it before the chip computes frames past at_s (it computes a little ahead).
        """
        chip = self.chips[self._ref(dev_id).device_id]
        moved = np.asarray(turn, dtype=np.float64) @ chip.truth.mounting
        chip.truth = replace(chip.truth, moved_at_s=at_s, moved_mounting=moved)

    def inject(self, dev_id: str, faults: Faults) -> None:
        self._ref(dev_id)
        self.chips[dev_id].faults = faults

    def delivered_truth(self, dev_id: str) -> DeliveredTruth:
        """Needs record_truth=True at creation."""
        chip = self.chips[self._ref(dev_id).device_id]
        if not chip.record:
            raise ValueError("create the bench with record_truth=True to keep per-frame truth")
        rows = chip.delivered
        if not rows:
            z = np.zeros((0, 3))
            return DeliveredTruth(np.zeros(0), z, z.copy(), z.copy(), np.zeros(0, bool))
        return DeliveredTruth(
            np.array([r[0] for r in rows]),
            np.array([r[1] for r in rows]),
            np.array([r[2] for r in rows]),
            np.array([r[3] for r in rows]),
            np.array([r[4] for r in rows]),
        )

    @property
    def field_world_ut(self) -> FloatArray:
        return self.env.field_world_ut

    @property
    def gravity_ms2(self) -> float:
        return self.env.gravity_ms2
