from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from icocal.hardware import Mpu9255
from icocal.hardware.sim import SimBench, TruthSpread


@pytest.fixture
def ideal_bench() -> SimBench:
    """Two devices on one bus, no sensor errors, no noise."""
    return SimBench.stepped(2, seed=3, spread=TruthSpread.ideal(), noise=False, record_truth=True)


def collect(bench: SimBench, driver: Mpu9255, seconds: float, step: float = 0.02) -> Collected:
    """Poll like the daemon does (every `step` s of sim time) and join the blocks."""
    blocks = []
    for _ in range(round(seconds / step)):
        bench.clock.advance(step)
        blocks.append(driver.read_block())
    return Collected(
        np.concatenate([b.accel for b in blocks]),
        np.concatenate([b.gyro for b in blocks]),
        np.concatenate([b.mag for b in blocks]),
        np.concatenate([b.t for b in blocks]),
    )


@dataclass
class Collected:
    accel: np.ndarray
    gyro: np.ndarray
    mag: np.ndarray
    t: np.ndarray
