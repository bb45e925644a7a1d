"""Running mean and variance without keeping the samples.

The mean follows the paper's recursive form, Peng et al. 2022 eq. 28,
mu_k = ((k-1)/k) mu_{k-1} + x_k / k, applied a batch at a time: adding m
samples with batch mean b gives mu <- mu + (b - mu) m / (k + m), which equals
m successive applications of eq. 28. The spread uses the matching pairwise
update of the sum of squared deviations: squares are taken about the running
mean, so for still data they stay at noise size and nothing large cancels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class ChannelStats:
    """Mean, unbiased variance (ddof = 1) and count of one vector channel."""

    mean: FloatArray
    var: FloatArray
    n: int

    @property
    def std_error(self) -> FloatArray:
        """Standard error of the mean per component (white-noise assumption)."""
        if self.n < 2:
            return np.full_like(self.mean, np.inf)
        se: FloatArray = np.sqrt(self.var / self.n)
        return se


class RunningStats:
    """Batch-wise recursive mean (eq. 28) and sum of squared deviations."""

    def __init__(self, dim: int) -> None:
        self.n = 0
        self.mean = np.zeros(dim)
        self.m2 = np.zeros(dim)

    def add(self, batch: FloatArray) -> None:
        m = int(batch.shape[0])
        if m == 0:
            return
        if self.n == 0:
            # Centre the first batch on a sample so the squares stay small.
            self.mean = batch[0].copy()
        total = self.n + m
        # Eq. 28 applied m times at once: mu += (sum(x) - m mu) / (k + m).
        step = (batch.sum(axis=0) - m * self.mean) / total
        dev = batch - self.mean
        # Squared deviations about the old mean, less what the mean's move explains.
        self.m2 += np.einsum("ij,ij->j", dev, dev) - total * step * step
        self.mean += step
        self.n = total

    def result(self, columns: slice = slice(None)) -> ChannelStats:
        mean = self.mean[columns].copy()
        # ddof = 1; undefined for a single sample.
        # The update subtracts two nearly equal sums; for a channel that barely moves
        # (a quantised magnetometer axis, the temperature) rounding can leave m2 a hair
        # below zero, and a variance is never negative.
        m2 = np.maximum(self.m2[columns], 0.0)
        var = m2 / (self.n - 1) if self.n >= 2 else np.full_like(mean, np.nan)
        return ChannelStats(mean, var, self.n)
