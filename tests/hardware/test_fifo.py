"""FIFO draining, overflow handling and timestamps."""

from __future__ import annotations

import numpy as np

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
