"""Centred sliding-window stillness test, vectorised per block.

Each sample is judged by the window of W = 2h + 1 samples centred on it, so a
bump taints the h samples before it as well as the h after it: samples just
before a bump are not trusted merely because the trailing window had not seen
it yet. The price is a fixed latency of h samples (0.1 s by default): the
detector releases a sample only once its h successors have arrived.

Window sums come from cumulative sums of the deviations from the first row of
the block, recomputed every block, so rounding does not grow with run length.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icocal.segmentation.errors import SegmentationError

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# Column layout of the carried rows: accel xyz, gyro xyz, temperature, time.
ACCEL = slice(0, 3)
GYRO = slice(3, 6)
TEMP = 6
TIME = 7
CAPTURE_CHANNELS = slice(0, 7)
COLUMNS = 8


@dataclass(frozen=True, slots=True)
class JudgedSamples:
    """Samples released by the detector, each with its stillness verdict.

    rows:    (n, 8) accel, gyro, temp, t of the released samples.
    still:   (n,) True where the centred window is quiet.
    gravity: (n, 3) windowed mean accelerometer reading (sensor frame).
    """

    rows: FloatArray
    still: BoolArray
    gravity: FloatArray

    @property
    def t(self) -> FloatArray:
        col: FloatArray = self.rows[:, TIME]
        return col

    def __len__(self) -> int:
        return int(self.rows.shape[0])


class StillnessDetector:
    """Carries the last 2h rows between blocks; `reset` forgets them (a gap)."""

    def __init__(self, half_window: int, accel_var_limit: float, gyro_var_limit: float) -> None:
        if half_window < 1:
            raise SegmentationError(f"half_window must be >= 1 sample, got {half_window}")
        self.half_window = half_window
        self.accel_var_limit = accel_var_limit
        self.gyro_var_limit = gyro_var_limit
        self._tail = np.empty((0, COLUMNS))

    @property
    def window(self) -> int:
        return 2 * self.half_window + 1

    def reset(self) -> None:
        self._tail = np.empty((0, COLUMNS))

    def push(
        self,
        t: FloatArray,
        accel: FloatArray,
        gyro: FloatArray,
        temp: FloatArray,
        *,
        gyro_bias: FloatArray,
        rate_limit: float,
    ) -> JudgedSamples:
        """Append a block and judge every sample whose full window is now known.

        gyro_bias is subtracted before the rate test |mean gyro| <= rate_limit
        (rad/s); the variance tests do not depend on it.
        """
        nt = self._tail.shape[0]
        n = t.shape[0]
        rows = np.empty((nt + n, COLUMNS))
        rows[:nt] = self._tail
        rows[nt:, ACCEL] = accel
        rows[nt:, GYRO] = gyro
        rows[nt:, TEMP] = temp
        rows[nt:, TIME] = t
        w = self.window
        if rows.shape[0] < w:
            self._tail = rows
            return JudgedSamples(np.empty((0, COLUMNS)), np.empty(0, dtype=bool), np.empty((0, 3)))
        self._tail = rows[-(w - 1) :].copy()

        offset = rows[0, :6]
        length = rows.shape[0]
        # One cumulative sum over [deviation, deviation^2] of accel and gyro.
        sums = np.empty((length + 1, 12))
        sums[0] = 0.0
        body = sums[1:]
        np.subtract(rows[:, :6], offset, out=body[:, :6])
        np.multiply(body[:, :6], body[:, :6], out=body[:, 6:])
        np.cumsum(body, axis=0, out=body)
        win = sums[w:] - sums[:-w]
        win *= 1.0 / w
        mean_dev = win[:, :6]
        # Windowed variance per axis, then summed per sensor: columns (accel, gyro).
        var = (win[:, 6:] - mean_dev * mean_dev).reshape(-1, 2, 3).sum(axis=2)
        rate = mean_dev[:, GYRO] + (offset[GYRO] - gyro_bias)
        rate_sq = np.einsum("ij,ij->i", rate, rate)
        still = (var[:, 0] <= self.accel_var_limit) & (var[:, 1] <= self.gyro_var_limit)
        still &= rate_sq <= rate_limit * rate_limit
        h = self.half_window
        gravity = mean_dev[:, ACCEL] + offset[ACCEL]
        return JudgedSamples(rows[h : rows.shape[0] - h], still, gravity)
