"""The transition buffer: the rates between two captures, exactly, and within its bound."""

from __future__ import annotations

import numpy as np

from icocal.segmentation.events import FaceCapture
from icocal.segmentation.stats import ChannelStats
from icocal.segmentation.transitions import IN_FLIGHT_BYTES_PER_SAMPLE, TransitionBuffer

RATE = 100.0


def _capture(face: int, t_start: float, t_end: float) -> FaceCapture:
    s = ChannelStats(np.zeros(3), np.zeros(3), 10)
    t = ChannelStats(np.zeros(1), np.zeros(1), 10)
    return FaceCapture(face, 10, t_start, t_end, s, s, s, t, 0, 0.0)


def _feed(buf: TransitionBuffer, first: int, count: int, *, gap: bool = False) -> None:
    """Samples first..first+count-1; each rate row is (index, -index, 2 index)."""
    i = np.arange(first, first + count, dtype=np.float64)
    buf.add(i / RATE, np.stack([i, -i, 2 * i], axis=1), RATE, gap=gap)


def test_the_span_runs_from_after_one_capture_to_before_the_next() -> None:
    buf = TransitionBuffer(max_s=10.0)
    _feed(buf, 0, 150)  # the capture is closed after samples past its end arrived
    buf.close(_capture(1, 0.0, 1.0))
    for start in range(150, 500, 50):
        _feed(buf, start, 50)
    buf.close(_capture(2, 3.0, 4.0))
    (span,) = buf.kept
    # Samples 101..299: after the first capture's last sample (100), before the second's first.
    np.testing.assert_array_equal(span.gyro[:, 0], np.arange(101, 300))
    np.testing.assert_array_equal(span.gyro[:, 2], 2 * np.arange(101, 300))
    assert span.t_first == 1.01 and span.duration_s == 1.99
    assert buf.counts.too_long == buf.counts.interrupted == 0


# How far the stillness verdicts lag the newest sample in these tests (half a window).
LAG = 25


def test_a_span_longer_than_the_bound_is_counted_and_never_held_in_memory() -> None:
    buf = TransitionBuffer(max_s=1.0)
    _feed(buf, 0, 101)
    buf.close(_capture(1, 0.0, 1.0))
    peak = 0
    for start in range(101, 600, 50):
        _feed(buf, start, 50)
        buf.judged_until((start + 50 - LAG) / RATE)
        peak = max(peak, buf.buffered_bytes)
    # The bound, plus the samples not yet judged (they may follow a capture to come).
    assert peak <= (1.0 * RATE + 1 + LAG) * IN_FLIGHT_BYTES_PER_SAMPLE
    assert peak >= 1.0 * RATE * IN_FLIGHT_BYTES_PER_SAMPLE  # it was filled up to the bound
    buf.close(_capture(2, 4.0, 5.0))
    assert buf.kept == [] and buf.counts.too_long == 1


def test_before_the_first_capture_only_the_samples_not_yet_judged_are_held() -> None:
    buf = TransitionBuffer(max_s=1.0)
    for start in range(0, 1000, 50):
        _feed(buf, start, 50)
        buf.judged_until((start + 50 - LAG) / RATE)
        assert buf.buffered_bytes <= LAG * IN_FLIGHT_BYTES_PER_SAMPLE


def test_a_backlog_with_several_captures_in_one_block_keeps_every_span() -> None:
    # A segmenter that fell behind feeds its queued blocks as one: three captures
    # close after all of it arrived, the later ones more than max_s after the first
    # ended. Each span is still whole; only then are the samples let go.
    buf = TransitionBuffer(max_s=3.0)
    _feed(buf, 0, 101)
    buf.close(_capture(1, 0.0, 1.0))
    buf.judged_until(1.0)
    _feed(buf, 101, 900)  # samples 101..1000, up to 10 s
    for face, start in ((2, 3.0), (3, 5.5), (4, 8.0)):
        buf.close(_capture(face, start, start + 0.5))
    buf.judged_until(9.75)
    assert buf.counts.too_long == buf.counts.interrupted == 0
    assert [(s.before.face, s.after.face) for s in buf.kept] == [(1, 2), (2, 3), (3, 4)]
    for span, (first, end) in zip(buf.kept, ((101, 300), (351, 550), (601, 800)), strict=True):
        np.testing.assert_array_equal(span.gyro[:, 0], np.arange(first, end))
    # Capture 4 ended at 8.5: its span's bound (11.5 s) is beyond every sample, so
    # all of them after 8.5 s stay; nothing before it does.
    assert buf.buffered_bytes == (1001 - 851) * IN_FLIGHT_BYTES_PER_SAMPLE


def test_lost_samples_inside_a_span_drop_it() -> None:
    buf = TransitionBuffer(max_s=10.0)
    _feed(buf, 0, 101)
    buf.close(_capture(1, 0.0, 1.0))
    _feed(buf, 101, 50)
    _feed(buf, 200, 100, gap=True)  # 151..199 never arrived
    buf.close(_capture(2, 2.5, 2.9))
    _feed(buf, 300, 100)
    buf.close(_capture(3, 3.5, 3.9))
    assert buf.counts.interrupted == 1
    (span,) = buf.kept  # the next span, from capture 2 to 3, is whole again
    np.testing.assert_array_equal(span.gyro[:, 0], np.arange(291, 350))


def test_blocks_on_the_hosts_clock_a_little_off_nominal_spacing_still_join() -> None:
    # The driver puts each block's first sample where the device's sample clock says
    # on the host's clock: here every block of 10 starts 0.2 periods late (a chip 2 %
    # slow), and the segmenter merges the blocks that queued up, five at a time, so
    # one merged block's times stray a whole period from t[0] + i / rate; the span
    # between the captures is still cut at the right samples and kept whole.
    buf = TransitionBuffer(max_s=10.0)
    period = 1.0 / RATE
    index = np.arange(500, dtype=np.float64)
    t = index / RATE + 0.2 * period * (index // 10)
    rows = np.stack([index, -index, 2 * index], axis=1)
    for start in range(0, 500, 50):
        buf.add(t[start : start + 50], rows[start : start + 50], RATE, gap=False)
        if start == 150:
            buf.close(_capture(1, 0.0, float(t[100])))
    buf.close(_capture(2, float(t[300]), float(t[300]) + 1.0))
    (span,) = buf.kept
    np.testing.assert_array_equal(span.gyro[:, 0], np.arange(101, 300))
    assert span.t_first == t[101]
    assert buf.counts.interrupted == 0
