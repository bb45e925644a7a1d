"""The run's magnetometer samples on their way into the coverage reservoir.

Samples are held in two lists of (times, vectors) chunks, as the blocks
brought them:

- the batch: samples not yet in the reservoir. They enter it in one call when
  the segmenter flushes (on a coverage report, about every MAG_BATCH samples,
  and on every query): per-call numpy overhead, not arithmetic, dominates
  small blocks.
- the recent chunks: samples a current or future hold may still claim for
  its magnetometer statistics. Pruning keeps this list bounded.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from icocal.segmentation.coverage import MagCoverage, MagReservoir

FloatArray = NDArray[np.float64]
Chunk = tuple[FloatArray, FloatArray]  # (times, (n, 3) vectors)

MAG_BATCH = 256  # about 2.5 s of AK8963 samples at 100 Hz (AK8963 datasheet, continuous mode 2)


class MagBuffer:
    """Batches samples into a MagReservoir and keeps the recent ones for holds."""

    def __init__(self, reservoir: MagReservoir) -> None:
        self.reservoir = reservoir
        self._batch: list[Chunk] = []
        # Recent magnetometer chunks (time, vectors), kept while a hold might need them.
        self._recent: list[Chunk] = []

    def add(self, t: FloatArray, mag: FloatArray) -> None:
        self._batch.append((t, mag))
        self._recent.append((t, mag))

    def flush(self) -> None:
        if not self._batch:
            return
        if len(self._batch) == 1:
            t, mag = self._batch[0]
        else:
            t = np.concatenate([b[0] for b in self._batch])
            mag = np.concatenate([b[1] for b in self._batch])
        self.reservoir.add(t, mag)
        self._batch = []

    def coverage(self) -> MagCoverage:
        self.flush()
        return self.reservoir.coverage()

    def filled_cells(self) -> NDArray[np.bool_]:
        self.flush()
        return self.reservoir.filled_cells()

    def samples(self) -> FloatArray:
        """Kept samples of the whole run, (M, 3) uT, in time order."""
        self.flush()
        return self.reservoir.samples()[1]

    def recent_since(self, t0: float) -> Chunk | None:
        """The recent chunks that reach t0 or later, joined; None if there are none."""
        chunks = [c for c in self._recent if c[0].shape[0] and c[0][-1] >= t0]
        if not chunks:
            return None
        return np.concatenate([c[0] for c in chunks]), np.concatenate([c[1] for c in chunks])

    def prune(self, keep_from: float) -> None:
        """Drop the recent chunks that end before keep_from (bounds this buffer)."""
        recent = self._recent
        drop = 0
        while drop < len(recent) and (
            recent[drop][0].shape[0] == 0 or recent[drop][0][-1] < keep_from
        ):
            drop += 1
        if drop:
            del recent[:drop]
