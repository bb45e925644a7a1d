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


def _run(delay_s: float) -> tuple[list[np.ndarray], bool, bool]:
    """Accel, gyro and mag of every frame delivered over 1 s, a script planned, and 3 s
    more; whether the batch held when the script was planned was still held after it;
    whether that batch ended before the script's first move."""
    bench = SimBench.stepped(1, seed=5, spread=TruthSpread.ideal(), noise=False)
    driver = bench.make_driver(DEVICE)
    driver.initialise()
    blocks = []
    for _ in range(round(1.0 / POLL_S)):
        bench.clock.advance(POLL_S)
        blocks.append(driver.read_block())
    chip = bench.chips[DEVICE]
    held = chip._cache
    assert held is not None
    script = bench.operator.run([2], hold_s=1.0, transition_s=1.0, perturbations=BUMPY,
                                start_delay_s=delay_s)  # fmt: skip
    bench.clock.advance(0.001)
    blocks.append(driver.read_block())
    kept = chip._cache is not None and chip._cache.frames is held.frames
    for _ in range(round(3.0 / POLL_S)):
        bench.clock.advance(POLL_S)
        blocks.append(driver.read_block())
    readings = [
        np.concatenate([getattr(b, name) for b in blocks]) for name in ("accel", "gyro", "mag")
    ]
    return readings, kept, held.t_last < script.t_start


@pytest.mark.parametrize("delay_s", [0.1, 0.5])
def test_a_script_shows_in_the_fifo_from_its_start_whatever_was_computed_ahead(
    delay_s: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    batched, kept, ended_before = _run(delay_s)
    monkeypatch.setattr(chip_module, "FRAME_LOOKAHEAD", 1)  # every drain computes its own
    alone, _, _ = _run(delay_s)
    for got, want in zip(batched, alone, strict=True):
        np.testing.assert_array_equal(got, want)
    # and the script moved the fixture: the frames are not the resting ones throughout
    assert np.ptp(batched[0][:, 0]) > 1.0
    # a batch that ends before the script's first move is kept, one that ends after is not
    assert kept == ended_before
    # 0.1 s is inside a batch (0.256 s), 0.5 s past it
    assert ended_before == (delay_s == 0.5)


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
