"""Simulator additions the integration tests rely on: random mountings, batched frames."""

from __future__ import annotations

import numpy as np
import pytest

from icocal.hardware.sim import SimBench, TruthSpread
from icocal.hardware.sim import chip as chip_module
from icocal.hardware.sim.truth import uniform_rotation


def test_random_mountings_are_uniform_rotations() -> None:
    rng = np.random.default_rng(0)
    rots = np.array([uniform_rotation(rng) for _ in range(4000)])
    np.testing.assert_allclose(
        rots @ rots.transpose(0, 2, 1), np.broadcast_to(np.eye(3), rots.shape), atol=1e-12
    )
    assert np.allclose(np.linalg.det(rots), 1.0)
    # Haar measure: E[R] = 0 and the trace (1 + 2 cos angle) has mean 0 and variance 1
    assert np.abs(rots.mean(axis=0)).max() < 0.05
    trace = np.trace(rots, axis1=1, axis2=2)
    assert abs(trace.mean()) < 0.06
    assert trace.var() == pytest.approx(1.0, abs=0.08)


def test_truth_spread_random_mounting_and_default_still_small() -> None:
    wide = SimBench.stepped(4, seed=1, spread=TruthSpread(mounting="random"))
    narrow = SimBench.stepped(4, seed=1)

    def angle(r: np.ndarray) -> float:
        return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))

    assert max(angle(wide.truth(d).mounting) for d in wide.device_ids) > 30
    assert max(angle(narrow.truth(d).mounting) for d in narrow.device_ids) < 15
    with pytest.raises(ValueError, match="mounting"):
        TruthSpread(mounting="sideways")  # type: ignore[arg-type]


def _stream(lookahead: int, monkeypatch: pytest.MonkeyPatch) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free decoded accel and mag of a short run, with a script added mid-run."""
    monkeypatch.setattr(chip_module, "FRAME_LOOKAHEAD", lookahead)
    bench = SimBench.stepped(2, seed=7, noise=False)
    drivers = bench.make_drivers()
    for d in drivers:
        d.initialise()
    accel, mag = [], []
    bench.operator.run([1], hold_s=0.5, transition_s=1.0)
    for i in range(150):
        if i == 40:  # frames computed ahead must not hide a script added now
            bench.operator.run([2, 8], hold_s=0.5, transition_s=1.0, dance_s=2.0)
        bench.clock.advance(0.02 + 0.01 * (i % 3))
        for d in drivers:
            b = d.read_block()
            accel.append(b.accel)
            mag.append(b.mag)
    return np.concatenate(accel), np.concatenate(mag)


def test_batched_frame_generation_gives_the_same_stream(monkeypatch: pytest.MonkeyPatch) -> None:
    per_drain = _stream(1, monkeypatch)
    batched = _stream(128, monkeypatch)
    assert per_drain[0].shape[0] > 4000
    np.testing.assert_array_equal(per_drain[0], batched[0])
    np.testing.assert_array_equal(per_drain[1], batched[1])
    assert np.ptp(per_drain[0], axis=0).max() > 5.0  # the fixture really moved
