"""A face capture while it is being accumulated (a hold).

A hold keeps running statistics of its accepted samples, never the samples
themselves, so its memory does not grow with hold_s. It also keeps the time
spans of its accepted runs: magnetometer samples come on their own clock, and
the ones inside those spans are added when the hold ends.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from icocal.segmentation.events import FaceCapture
from icocal.segmentation.stats import RunningStats
from icocal.segmentation.stillness import ACCEL, GYRO, TEMP

FloatArray = NDArray[np.float64]


@dataclass
class Hold:
    """A capture being accumulated."""

    ident: int
    face: int
    t_start: float
    reference: FloatArray  # windowed gravity when the hold started (sensor frame)
    angle_deg: float
    # Columns of stillness.CAPTURE_CHANNELS: accel xyz, gyro xyz, temperature.
    stats: RunningStats = field(default_factory=lambda: RunningStats(7))
    mag: RunningStats = field(default_factory=lambda: RunningStats(3))
    t_end: float = math.nan
    excluded: int = 0
    # Times (first, last) of the runs of samples that went into the means; the
    # magnetometer samples falling inside them are added when the hold ends.
    runs: list[list[float]] = field(default_factory=list)
    run_open: bool = False

    def accept(self, rows: FloatArray, t_first: float, t_last: float) -> None:
        """Add still samples (CAPTURE_CHANNELS columns) spanning t_first..t_last."""
        self.stats.add(rows)
        self.t_end = t_last
        if self.run_open:
            self.runs[-1][1] = t_last
        else:
            self.runs.append([t_first, t_last])
            self.run_open = True

    def break_run(self) -> None:
        """A disturbance or a gap: the next accepted sample starts a new run."""
        self.run_open = False

    def add_mag(self, t: FloatArray, mag: FloatArray, period: float) -> None:
        """Add the magnetometer samples whose times fall inside the accepted runs.

        A run's last sample stands for one sample period, so a run covers
        first <= t < last + period.
        """
        inside = np.zeros(t.shape[0], dtype=bool)
        for first, last in self.runs:  # a few runs per hold (one more per bump)
            inside |= (t >= first) & (t < last + period)
        self.mag.add(mag[inside])

    def capture(self) -> FaceCapture:
        return FaceCapture(
            face=self.face,
            n=self.stats.n,
            t_start=self.t_start,
            t_end=self.t_end,
            accel=self.stats.result(ACCEL),
            gyro=self.stats.result(GYRO),
            mag=self.mag.result(),
            temp=self.stats.result(slice(TEMP, TEMP + 1)),
            excluded=self.excluded,
            angle_deg=self.angle_deg,
        )
