"""Frames computed ahead: what a scene change keeps and what it discards.

A chip computes FRAME_LOOKAHEAD ticks at once. An operator's script planned while a
batch is held must show in the FIFO from the script's first moment whether the batch
ends before it (kept, as 16 chips recomputing together stalled every bus) or after it
(discarded). Each scenario is run twice with the noise off, once with the batches and
once computing each drain's ticks alone; the FIFO must deliver the same bytes.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from icocal.hardware.sim import Perturbations, SimBench, TruthSpread
from icocal.hardware.sim import chip as chip_module
from icocal.hardware.sim.perturbations import BUMP_REACH_WIDTHS, PerturbationTrack

DEVICE = "i2c-1/0x68"
POLL_S = 0.02
BUMPY = Perturbations(bumps_per_hold=3.0, vibration_ms2=0.2, mag_disturbances_per_hold=1.0)


Timing = tuple[int, float]  # polls before the script is planned, its start delay


def _run(start: str, timing: Timing | None = None) -> tuple[list[np.ndarray], bool, bool, Timing]:
    """Accel, gyro and mag of every frame delivered over 1 s or so, a script planned to
    start `inside` the batch then held or `after` it, and 3 s more; whether the batch
    held when the script was planned was still held after it; whether that batch ended
    before the script's first move; and the timing, to run the same again."""
    bench = SimBench.stepped(1, seed=5, spread=TruthSpread.ideal(), noise=False)
    driver = bench.make_driver(DEVICE)
    driver.initialise()
    chip = bench.chips[DEVICE]
    blocks = []
    polls = 0
    while timing is None or polls < timing[0]:
        bench.clock.advance(POLL_S)
        blocks.append(driver.read_block())
        polls += 1
        held = chip._cache
        assert held is not None
        # past 1 s, at a moment when the batch held has a while to run
        if timing is None and polls >= 1.0 / POLL_S and held.t_last - bench.clock.now() > 0.05:
            left_s = held.t_last - bench.clock.now()
            timing = polls, left_s / 2 if start == "inside" else left_s + 0.2
    held = chip._cache
    assert held is not None
    script = bench.operator.run([2], hold_s=1.0, transition_s=1.0, perturbations=BUMPY,
                                start_delay_s=timing[1])  # fmt: skip
    bench.clock.advance(0.001)
    blocks.append(driver.read_block())
    kept = chip._cache is not None and chip._cache.frames is held.frames
    for _ in range(round(3.0 / POLL_S)):
        bench.clock.advance(POLL_S)
        blocks.append(driver.read_block())
    readings = [
        np.concatenate([getattr(b, name) for b in blocks]) for name in ("accel", "gyro", "mag")
    ]
    return readings, kept, held.t_last < script.t_start, timing


@pytest.mark.parametrize("start", ["inside", "after"])
def test_a_script_shows_in_the_fifo_from_its_start_whatever_was_computed_ahead(
    start: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    batched, kept, ended_before, timing = _run(start)
    monkeypatch.setattr(chip_module, "FRAME_LOOKAHEAD", 1)  # every drain computes its own
    alone, _, _, _ = _run(start, timing)
    for got, want in zip(batched, alone, strict=True):
        np.testing.assert_array_equal(got, want)
    # and the script moved the fixture: the frames are not the resting ones throughout
    assert np.ptp(batched[0][:, 0]) > 1.0
    # a batch that ends before the script's first move is kept, one that ends after is not
    assert kept == ended_before
    assert ended_before == (start == "after")


def test_perturbations_found_by_their_spans_sum_to_all_of_them() -> None:
    # Many holds' events, evaluated window by window as chips do (a batch at a time),
    # against one evaluation over the whole span, which meets every event.
    track = PerturbationTrack()
    rng = np.random.default_rng(11)
    for k in range(60):
        track.schedule_hold(4.0 * k, 4.0 * k + 3.0, BUMPY, rng)
    t = np.arange(0.0, 240.0, 1.0 / 500.0)
    whole_accel, whole_field = track.evaluate(t)
    windows = [track.evaluate(t[i : i + 128]) for i in range(0, len(t), 128)]
    # A sample's value must not depend on the samples it is evaluated with.
    np.testing.assert_array_equal(np.concatenate([w[0] for w in windows]), whole_accel)
    np.testing.assert_array_equal(np.concatenate([w[1] for w in windows]), whole_field)
    assert np.abs(whole_accel).max() > 1.0 and np.abs(whole_field).max() > 10.0


def test_the_scene_says_from_when_it_changed() -> None:
    bench = SimBench.stepped(1, seed=2)
    env = bench.env
    before = env.version()
    assert env.changed_from(before) == math.inf
    bench.clock.advance(2.0)
    script = bench.operator.run([3], hold_s=1.0, transition_s=1.0, perturbations=BUMPY,
                                start_delay_s=0.7)  # fmt: skip
    assert env.changed_from(before) == pytest.approx(script.t_start)
    assert env.changed_from(env.version()) == math.inf


def test_a_bump_changes_the_scene_from_where_its_reach_begins() -> None:
    # A bump near a hold's start acts a little before the hold: frames computed ahead
    # up to there must go, though the hold itself starts later.
    track = PerturbationTrack()
    track.schedule_hold(10.0, 10.5, Perturbations(bumps_per_hold=20.0), np.random.default_rng(3))
    reach = [centre - BUMP_REACH_WIDTHS * width for centre, _, _, width in track.bumps]
    assert min(reach) < 10.0
    assert track.first_effect_from(0, 0, 0) == min(reach)
    assert track.first_effect_from(len(track.bumps), 0, 0) == math.inf


def test_chips_drained_together_do_not_recompute_their_batches_together() -> None:
    # 16 chips drained in the same 20 ms rounds, as the bus threads drain them: each
    # round of answers should meet a batch or two, not every chip's at once.
    bench = SimBench.stepped(16, seed=3)
    drivers = bench.make_drivers()
    for d in drivers:
        d.initialise()
    chips = [bench.chips[d.device_id] for d in drivers]
    rounds = round(6.0 / POLL_S)
    computed_per_round = []
    for _ in range(rounds):
        before = [chip._cache for chip in chips]
        bench.clock.advance(POLL_S)
        for d in drivers:
            d.read_block()
        computed_per_round.append(
            sum(chip._cache is not held for chip, held in zip(chips, before, strict=True))
        )
    assert all(d.samples >= 0.95 * 500 * 6.0 for d in drivers)  # every chip delivered
    steady = computed_per_round[round(1.0 / POLL_S) :]  # past the first batches
    assert max(steady) <= 3, computed_per_round
    # and a batch still holds FRAME_LOOKAHEAD ticks on average (0.256 s at 500 Hz)
    per_chip_s = len(steady) * POLL_S / (sum(steady) / len(chips))
    assert per_chip_s == pytest.approx(chip_module.FRAME_LOOKAHEAD / 500.0, rel=0.15)
