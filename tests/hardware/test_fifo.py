"""FIFO draining, overflow handling and timestamps."""

from __future__ import annotations

import numpy as np

from icocal.hardware import Mpu9255
from icocal.hardware.sim import SimBench


def _matches_truth(bench: SimBench, dev: str, accel: np.ndarray) -> None:
    truth = bench.delivered_truth(dev)
    assert len(truth.t) == len(accel)
    np.testing.assert_allclose(accel, truth.accel, atol=9.80665 / 8192)


def test_bursts_use_i2c_rdwr_and_whole_frames(ideal_bench: SimBench) -> None:
    driver = ideal_bench.make_driver("i2c-1/0x68")
    driver.initialise()
    ideal_bench.clock.advance(0.0371)  # 18.55 frame periods
    block = driver.read_block()
    assert len(block) in (18, 19)  # the sample clock's phase is the chip's own
    assert block.first_index == 0
    np.testing.assert_allclose(np.diff(block.t), 1 / 500)
    assert len(ideal_bench.chips["i2c-1/0x68"].fifo) == 0  # drained in one burst
    bus = ideal_bench.sim_buses["i2c-1"]
    before = bus.transactions
    ideal_bench.clock.advance(0.01)
    nxt = driver.read_block()
    assert bus.transactions - before == 2  # count, then one i2c_rdwr burst
    assert nxt.first_index == len(block) and not nxt.discontinuity


def test_overflow_resets_and_never_yields_a_misaligned_frame(ideal_bench: SimBench) -> None:
    dev = "i2c-1/0x68"
    driver = ideal_bench.make_driver(dev)
    driver.initialise()
    ideal_bench.operator.run([1, 2, 3], hold_s=0.3, transition_s=1.0)
    blocks = []
    for step in range(60):
        # every 7th poll comes too late: 120 ms of frames (60 x 22 B) cannot fit in 512 B
        ideal_bench.clock.advance(0.12 if step % 7 == 3 else 0.02)
        blocks.append(driver.read_block())
    assert driver.fifo_overflows == 9
    assert driver.fifo_resets == 9
    got = [b for b in blocks if len(b)]
    accel = np.concatenate([b.accel for b in got])
    _matches_truth(ideal_bench, dev, accel)  # every decoded frame is a real, aligned frame
    after_gap = [b.discontinuity for b in got]
    assert sum(after_gap) == 8  # the last late poll is the final one: no block follows
    # the index skips over the lost samples, so timestamps stay on the device's time line
    truth = ideal_bench.delivered_truth(dev)
    t = np.concatenate([b.t for b in got])
    np.testing.assert_allclose(t - t[0], truth.t - truth.t[0], atol=1.01 / 500)


def test_overflow_flag_seen_by_the_health_check(ideal_bench: SimBench) -> None:
    dev = "i2c-1/0x69"
    driver = ideal_bench.make_driver(dev)
    driver.initialise()
    ideal_bench.clock.advance(0.02)
    driver.read_block()
    chip = ideal_bench.chips[dev]
    chip.regs[0x3A] |= 0x10  # an overflow the count no longer shows
    ideal_bench.clock.advance(1.0)
    driver.read_block()
    assert driver.fifo_overflows == 1


def test_a_late_poll_that_finds_the_fifo_near_full_keeps_its_frames(ideal_bench: SimBench) -> None:
    dev = "i2c-1/0x68"
    driver = ideal_bench.make_driver(dev)
    driver.initialise()
    ideal_bench.clock.advance(0.0431)  # 22 frames (484 B): fewer than 2 more still fit
    bus = ideal_bench.sim_buses["i2c-1"]
    before = bus.transactions
    block = driver.read_block()
    assert len(block) == 22
    assert driver.fifo_overflows == driver.fifo_resets == 0
    assert bus.transactions - before == 3  # count, burst, and the overflow flag
    _matches_truth(ideal_bench, dev, block.accel)


class _LateBurst:
    """The bus, with each FIFO burst starting `delay_s` after it was asked for: the
    thread was held up between reading FIFO_COUNT and reading the frames."""

    def __init__(self, bench: SimBench, bus_name: str, delay_s: float) -> None:
        self._bench = bench
        self._bus = bench.sim_buses[bus_name]
        self.delay_s = delay_s

    def __getattr__(self, name: str) -> object:
        return getattr(self._bus, name)

    def i2c_rdwr(self, *messages: object) -> None:
        self._bench.clock.advance(self.delay_s)
        self._bus.i2c_rdwr(*messages)


def test_an_overflow_between_count_and_burst_keeps_the_counted_frames_and_resets(
    ideal_bench: SimBench,
) -> None:
    dev = "i2c-1/0x68"
    ref = ideal_bench.refs[dev]
    late = _LateBurst(ideal_bench, ref.bus_name, 0.0)
    driver = Mpu9255(late, ref.address, bus_name=ref.bus_name, timebase=ideal_bench.clock)  # type: ignore[arg-type]
    driver.initialise()
    ideal_bench.operator.run([1, 2], hold_s=0.3, transition_s=0.5)
    ideal_bench.clock.advance(0.02)
    first = driver.read_block()
    late.delay_s = 0.010  # 5 more frames arrive before the burst: 1 and a part fit
    ideal_bench.clock.advance(0.0431)  # 22 frames counted: near full
    kept = driver.read_block()
    assert len(kept) == 22 and not kept.discontinuity
    assert driver.fifo_overflows == driver.fifo_resets == 1
    late.delay_s = 0.0
    blocks = [first, kept]
    for _ in range(10):
        ideal_bench.clock.advance(0.02)
        blocks.append(driver.read_block())
    assert blocks[2].discontinuity  # the samples after the counted ones were lost
    # Every decoded frame is a real, aligned frame: none from the partial one.
    _matches_truth(ideal_bench, dev, np.concatenate([b.accel for b in blocks if len(b)]))


def test_a_late_poll_counts_as_near_full_before_it_costs_samples(ideal_bench: SimBench) -> None:
    # 23 frames of 22 bytes fit (46 ms at 500 Hz); near full is 18 or more.
    driver = ideal_bench.make_driver("i2c-1/0x68")
    driver.initialise()
    ideal_bench.clock.advance(0.02)
    driver.read_block()  # the first drain after set-up
    seen = []
    for late_s in (0.020, 0.040, 0.020, 0.034, 0.038, 0.060, 0.020):
        ideal_bench.clock.advance(late_s)
        block = driver.read_block()
        seen.append((late_s, len(block), driver.fifo_near_full, driver.fifo_overflows))
    # every drain but the overflowed one keeps all its frames (10, 20, 17, 19 ...)
    for late_s, frames, _, _ in seen[:5] + seen[6:]:
        assert abs(frames - late_s * 500) <= 1
    # 40 and 38 ms late: near full, nothing lost; 34 ms (17 frames) is not; 60 ms
    # overflowed, which counts as an overflow alone
    assert [k for _, _, k, _ in seen] == [0, 1, 1, 1, 2, 2, 2]
    assert [o for _, _, _, o in seen] == [0, 0, 0, 0, 0, 1, 1]
    assert seen[5][1] == 0
    assert driver.counters["fifo_near_full"] == 2
