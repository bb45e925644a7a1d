"""The gyroscope's samples between two captured holds, for the gyroscope's K.

Between two holds the fixture turns by a rotation that the two holds' gravity
and field directions pin down; the gyroscope integrated over the same span
must reproduce it (icocal.calibration.gyro_rotation). This buffer keeps the
raw rates from the end of one capture to the start of the next, at the
driver's rate, and hands each span out with the two captures.

Memory bound: once the stillness verdicts have reached a time (`judged_until`),
a sample can still serve only the span in progress, if it lies within `max_s`
after the last capture ended (later ones could only belong to a transition too
long to use), or a span after a capture not yet made, if it is newer than that
time (such a capture ends on a sample still to be judged). In flight they are
the blocks' own float64 arrays, times and rates (no copy per block): at most
(max_s x rate + 1) x 32 bytes (20 s at 500 Hz: 320 kB), plus the samples not
yet judged (half a stillness window and the last block). A kept span is copied
out as float32 (12 bytes per sample, exact for the 16-bit counts the driver
decodes): one span per capture after the first, each within max_s, so at most
19 x 120 kB = 2.3 MB per device, typically 19 x 2.5 s of roll and settling
(0.29 MB at 500 Hz).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icocal.segmentation.events import FaceCapture

FloatArray = NDArray[np.float64]
Float32Array = NDArray[np.float32]

BYTES_PER_SAMPLE = 12  # three float32 rates, in a kept span
# A float64 time and three float64 rates, the blocks' own, until the span is cut.
IN_FLIGHT_BYTES_PER_SAMPLE = 32


@dataclass(frozen=True, slots=True)
class GyroTransition:
    """Raw rates (rad/s, sensor frame) from `before` ended to `after` started.

    Samples are evenly spaced at rate_hz (a span with lost samples is never
    made); sample i is at t_first + i / rate_hz.
    """

    before: FaceCapture
    after: FaceCapture
    t_first: float
    rate_hz: float
    gyro: Float32Array  # (n, 3)

    @property
    def duration_s(self) -> float:
        return float(self.gyro.shape[0]) / self.rate_hz


@dataclass(frozen=True, slots=True)
class TransitionCounts:
    """Spans between consecutive captures that could not be kept, by reason."""

    too_long: int = 0  # longer than max_s
    interrupted: int = 0  # samples were lost inside it


class TransitionBuffer:
    """Collects the rates after each capture; `close` cuts the span to the next one.

    Samples reach the buffer as blocks arrive, ahead of the stillness verdicts
    (the detector lags by half a window, and a segmenter that fell behind feeds a
    backlog of blocks as one, with several holds in it), so a capture is closed
    after some of the samples that follow it are already here, possibly with the
    next captures' too. The buffer keeps what lies after the latest capture's end;
    `judged_until` then lets go of what no span can use any more.
    """

    def __init__(self, max_s: float) -> None:
        self.max_s = max_s
        self._rate = 0.0
        self._last: FaceCapture | None = None
        # (times, rows, samples were lost right before it): the blocks' own arrays
        # (no copy per block: this runs on every feed); a kept span is copied out as
        # float32. The times are the blocks' own too, not t[0] + i / rate: the driver
        # keeps each device on the host's clock, so a block may start a few us off
        # where the previous one's spacing would put it, and merged blocks add those up.
        self._chunks: list[tuple[FloatArray, FloatArray, bool]] = []
        self.kept: list[GyroTransition] = []
        self.too_long = 0
        self.interrupted = 0

    @property
    def counts(self) -> TransitionCounts:
        return TransitionCounts(self.too_long, self.interrupted)

    @property
    def buffered_bytes(self) -> int:
        """Bytes of the samples held for the span in progress."""
        return int(sum(c[0].nbytes + c[1].nbytes for c in self._chunks))

    def add(self, t: FloatArray, gyro: FloatArray, rate_hz: float, *, gap: bool) -> None:
        """A block's samples; gap: samples were lost right before it."""
        self._rate = rate_hz
        if t.shape[0]:
            # Whole, even beyond the span's bound: a hold inside this block may end
            # the span before the block's later samples are judged.
            self._chunks.append((t, gyro, gap))

    def judged_until(self, t_judged: float) -> None:
        """Every capture still to close ends after t_judged: drop the samples that lie
        beyond the current span's bound and at or before t_judged."""
        if self._rate <= 0:
            return
        # Before the first capture no span is in progress, so nothing is within a bound.
        bound = -math.inf if self._last is None else self._last.t_end + self.max_s + 1 / self._rate
        if bound >= t_judged:
            return
        out: list[tuple[FloatArray, FloatArray, bool]] = []
        for t, rows, gap in self._chunks:
            lo = int(np.searchsorted(t, bound, side="right"))  # t[:lo] within the bound
            hi = int(np.searchsorted(t, t_judged, side="right"))  # t[hi:] not yet judged
            if hi <= lo:
                out.append((t, rows, gap))
                continue
            if lo > 0:
                out.append((t[:lo], rows[:lo], gap))
            if hi < t.shape[0]:
                # Only a span starting after t_judged can use these, and it starts in
                # them, so what came before (here dropped, not lost) no longer matters.
                out.append((t[hi:], rows[hi:], False))
        self._chunks = out

    def close(self, capture: FaceCapture) -> None:
        """`capture` has finished: keep the span since the previous one, start anew."""
        previous = self._last
        if previous is not None:
            self._keep_span(previous, capture)
        self._last = capture
        if self._rate > 0:  # (no sample has arrived yet otherwise: nothing to trim)
            self._trim(capture.t_end + 0.5 / self._rate)  # the samples after its last

    def _trim(self, t_from: float) -> None:
        """Drop the samples before t_from."""
        slack = 1e-6 / self._rate  # a time equal to t_from, give or take rounding, stays
        out: list[tuple[FloatArray, FloatArray, bool]] = []
        for t, rows, gap in self._chunks:
            if t[-1] < t_from - slack:
                continue
            skip = int(np.searchsorted(t, t_from - slack, side="left"))
            out.append((t[skip:], rows[skip:], gap and skip == 0))
        self._chunks = out

    def _keep_span(self, before: FaceCapture, after: FaceCapture) -> None:
        if after.t_start - before.t_end > self.max_s:
            self.too_long += 1
            return
        period = 1.0 / self._rate
        # The span runs from the sample after `before`'s last to the one before `after`'s first.
        a, b = before.t_end + 0.5 * period, after.t_start - 0.5 * period
        pieces: list[FloatArray] = []
        expect = math.nan
        t_first = math.nan
        for t, rows, gap in self._chunks:
            lo = int(np.searchsorted(t, a, side="left"))
            hi = int(np.searchsorted(t, b, side="right"))
            if hi <= lo:
                continue
            start = float(t[lo])
            if pieces and (gap or abs(start - expect) > 0.5 * period):
                self.interrupted += 1
                return
            if not pieces:
                t_first = start
            pieces.append(rows[lo:hi])
            expect = float(t[hi - 1]) + period
        if not pieces or t_first - a > period or b - expect > 0.5 * period:
            # The buffer does not reach back to the span's start (or on to its end).
            self.interrupted += 1
            return
        rates = np.concatenate(pieces).astype(np.float32)
        self.kept.append(GyroTransition(before, after, t_first, self._rate, rates))
