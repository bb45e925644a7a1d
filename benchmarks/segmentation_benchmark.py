"""Throughput of the face segmenter, against a naive per-sample loop.

Run from the repository root:

    .venv/bin/python -m benchmarks.segmentation_benchmark [--quick]

Feeds a realistic session (20 faces held 12 s each, edge rolls of 1.5 s, a
tumble for the magnetometer, bumps; 500 Hz, magnetometer at 100 Hz) in blocks
of several sizes and prints samples per second of CPU time on one core
(best of 5). Baseline: the
same stillness test written the obvious way, a Python loop per sample with
running window sums (`NaiveStillness`); it does less than the segmenter (no
capture, no coverage) and is still the slower one.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import deque
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from icocal.geometry import Icosahedron  # noqa: E402
from icocal.segmentation import FaceSegmenter, SegmenterConfig  # noqa: E402
from icocal.segmentation.stillness import StillnessDetector  # noqa: E402
from tests.segmentation.stream import Stream, StreamBuilder  # noqa: E402


class NaiveStillness:
    """Per-sample loop: centred-equivalent trailing window of running sums."""

    def __init__(self, window: int, accel_var_limit: float, gyro_var_limit: float) -> None:
        self.window = window
        self.la = accel_var_limit
        self.lg = gyro_var_limit
        self.buf: deque[tuple[float, ...]] = deque()
        self.s1 = [0.0] * 6
        self.s2 = [0.0] * 6

    def push(self, accel: np.ndarray, gyro: np.ndarray) -> list[bool]:
        out = []
        w = self.window
        for a, g in zip(accel.tolist(), gyro.tolist(), strict=True):
            row = (*a, *g)
            self.buf.append(row)
            for k in range(6):
                self.s1[k] += row[k]
                self.s2[k] += row[k] * row[k]
            if len(self.buf) > w:
                old = self.buf.popleft()
                for k in range(6):
                    self.s1[k] -= old[k]
                    self.s2[k] -= old[k] * old[k]
            if len(self.buf) < w:
                out.append(False)
                continue
            var = [self.s2[k] / w - (self.s1[k] / w) ** 2 for k in range(6)]
            out.append(sum(var[:3]) <= self.la and sum(var[3:]) <= self.lg)
        return out


def session(seed: int = 1) -> Stream:
    fx = Icosahedron()
    rng = np.random.default_rng(seed)
    builder = StreamBuilder(seed=seed)
    order = [int(f) for f in rng.permutation(20) + 1]
    builder.rest(order[0], 12.0)
    for face in order[1:]:
        builder.roll_to(face, 1.5).rest(face, 12.0)
    for k in range(10):
        builder.bump(5.0 + 25.0 * k, seconds=0.1, peak=1.5)
    builder.tumble(60.0)
    builder.roll_to(fx.neighbours(order[-1])[0], 1.5).rest(fx.neighbours(order[-1])[0], 2.0)
    return builder.build()


def best_rate(run: object, samples: int, repeats: int) -> float:
    assert callable(run)
    best = math.inf
    for _ in range(repeats):
        # CPU time of this process: "per core", and robust to other load.
        t0 = time.process_time()
        run()
        best = min(best, time.process_time() - t0)
    return samples / best


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one repeat, fewer block sizes")
    args = parser.parse_args(argv)
    repeats = 1 if args.quick else 5
    sizes = [50, 500] if args.quick else [25, 50, 100, 250, 500, 2000, 10000]
    stream = session()
    n = stream.t.shape[0]
    config = SegmenterConfig()
    print(
        f"session: {n} samples ({n / stream.rate_hz:.0f} s at {stream.rate_hz:.0f} Hz), "
        f"{stream.mag.shape[0]} magnetometer samples"
    )

    naive_n = 50_000
    half = round(config.window_s * stream.rate_hz / 2)

    def run_naive() -> None:
        det = NaiveStillness(2 * half + 1, config.accel_var_limit, config.gyro_var_limit)
        det.push(stream.accel[:naive_n], stream.gyro[:naive_n])

    naive = best_rate(run_naive, naive_n, repeats)

    rows = []
    for size in sizes:
        blocks = list(stream.blocks(size))
        captured: list[int] = []

        def run_segmenter(blocks: list = blocks, captured: list[int] = captured) -> None:  # type: ignore[type-arg]
            seg = FaceSegmenter(config)
            for b in blocks:
                seg.feed(b)
            captured[:] = [len(seg.captures)]

        def run_detector(blocks: list = blocks) -> None:  # type: ignore[type-arg]
            det = StillnessDetector(half, config.accel_var_limit, config.gyro_var_limit)
            zero = np.zeros(3)
            for b in blocks:
                det.push(b.t, b.accel, b.gyro, b.temp, gyro_bias=zero, rate_limit=0.2)

        def run_coalesced(blocks: list = blocks, captured: list[int] = captured) -> None:  # type: ignore[type-arg]
            # A worker draining a backlog: 10 blocks per feed_many call.
            seg = FaceSegmenter(config)
            for k in range(0, len(blocks), 10):
                seg.feed_many(blocks[k : k + 10])
            captured.append(len(seg.captures))

        seg_rate = best_rate(run_segmenter, n, repeats)
        det_rate = best_rate(run_detector, n, repeats)
        many_rate = best_rate(run_coalesced, n, repeats) if size <= 500 else math.nan
        rows.append((size, seg_rate, many_rate, det_rate, captured[0]))

    print()
    head = ("block", "feed", "ratio", "feed_many x10", "ratio", "detector only", "ratio", "faces")
    unit = ("samples", "samples/s", "/naive", "samples/s", "/naive", "samples/s", "/naive", "")
    fmt = "{:>7} {:>13} {:>7} {:>14} {:>7} {:>14} {:>7} {:>6}"
    print(fmt.format(*head))
    print(fmt.format(*unit))
    for size, seg_rate, many_rate, det_rate, faces in rows:
        many = "-" if math.isnan(many_rate) else f"{many_rate:,.0f}"
        many_ratio = "-" if math.isnan(many_rate) else f"{many_rate / naive:.1f}"
        print(
            fmt.format(
                size,
                f"{seg_rate:,.0f}",
                f"{seg_rate / naive:.1f}",
                many,
                many_ratio,
                f"{det_rate:,.0f}",
                f"{det_rate / naive:.1f}",
                faces,
            )
        )
    print(fmt.format("naive", f"{naive:,.0f}", "1.0", "", "", "", "", ""))
    print("naive = per-sample Python loop of the stillness test alone (the baseline)")
    print()
    print("target: >= 1,000,000 samples/s per core (issue 4)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
