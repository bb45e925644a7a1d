"""Drive the simulated bench the way the daemon will, and feed one segmenter per device.

Every step advances the stepped clock by 20-40 ms, drains every driver with
`read_block`, and hands each device's blocks to its own segmenter. A device's
queue is flushed through `feed_many` at random moments, so the segmenters also
see backlogs of several merged drains, as a busy worker would.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from icocal.hardware import Mpu9255
from icocal.hardware.sim import SimBench
from icocal.samples import SampleBlock
from icocal.segmentation import FaceCaptured, FaceSegmenter, ProgressEvent

FloatArray = NDArray[np.float64]


@dataclass
class DeviceRun:
    """What one device produced: its blocks, its segmenter and every event, in order."""

    driver: Mpu9255
    segmenter: FaceSegmenter
    blocks: list[SampleBlock] = field(default_factory=list)
    events: list[ProgressEvent] = field(default_factory=list)
    queue: list[SampleBlock] = field(default_factory=list)

    @property
    def captured_events(self) -> list[FaceCaptured]:
        return [e for e in self.events if isinstance(e, FaceCaptured)]

    def flush(self) -> None:
        if len(self.queue) == 1:
            self.events.extend(self.segmenter.feed(self.queue[0]))
        elif self.queue:
            self.events.extend(self.segmenter.feed_many(self.queue))
        self.queue.clear()

    def samples(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Driver time, accel and gyro of every sample read, concatenated."""
        t = np.concatenate([b.t for b in self.blocks])
        accel = np.concatenate([b.accel for b in self.blocks])
        gyro = np.concatenate([b.gyro for b in self.blocks])
        return t, accel, gyro


class Session:
    """A bench, initialised drivers and one segmenter per device."""

    def __init__(
        self,
        bench: SimBench,
        make_segmenter: Callable[[str], FaceSegmenter],
        *,
        seed: int = 0,
    ) -> None:
        self.bench = bench
        self._rng = np.random.default_rng(seed)
        drivers = bench.make_drivers()
        for d in drivers:
            d.initialise()
        for d in drivers:  # the first FIFOs filled up while the others initialised
            d.read_block()
        self.devices = {d.device_id: DeviceRun(d, make_segmenter(d.device_id)) for d in drivers}

    def step(self) -> None:
        self.bench.clock.advance(float(self._rng.uniform(0.02, 0.04)))
        for run in self.devices.values():
            block = run.driver.read_block()
            run.blocks.append(block)
            run.queue.append(block)
            if self._rng.random() < 0.4:  # otherwise the backlog grows
                run.flush()

    def run_until(self, t_sim: float) -> None:
        while self.bench.clock.now() < t_sim:
            self.step()
        self.flush()

    def run_to_end(self) -> None:
        self.run_until(self.bench.operator.end_time + 0.3)

    def flush(self) -> None:
        for run in self.devices.values():
            run.flush()

    def to_sim_time(self, dev_id: str, t_driver: FloatArray | float) -> FloatArray:
        """Map driver sample time to simulation time through the frames actually read.

        The driver counts samples at the nominal 500 Hz from its own start, while the
        chip ticks at its true rate (a few hundred ppm off) from its own anchor, so the
        two clocks differ by an offset and a slope; the delivered-truth record holds
        the simulation time of every frame the driver decoded.
        """
        t, _, _ = self.devices[dev_id].samples()
        truth = self.bench.delivered_truth(dev_id)
        assert truth.t.shape == t.shape, "every decoded frame must have its truth"
        out: FloatArray = np.asarray(np.interp(t_driver, t, truth.t), dtype=np.float64)
        return out


def true_raw_accel(bench: SimBench, dev_id: str, t_sim: float) -> FloatArray:
    """The accelerometer reading a perfect still hold would average to at t_sim.

    raw = K^-1 (R^T g_up) - b: gravity's reaction (+g up in the world) seen in the
    sensor frame, with R = fixture-to-world rotation times the device mounting.
    """
    truth = bench.truth(dev_id)
    to_world = bench.operator.rotation(t_sim) @ truth.mounting
    specific_force = to_world.T @ np.array([0.0, 0.0, bench.gravity_ms2])
    out: FloatArray = np.linalg.solve(truth.accel_K, specific_force) - truth.accel_b
    return out
