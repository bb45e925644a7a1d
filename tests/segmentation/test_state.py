"""Pickling mid-run, stillness defaults, gaps, and bad input."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from icocal.samples import SampleBlock
from icocal.segmentation import (
    FaceCaptured,
    FaceSegmenter,
    PoseState,
    RunningStats,
    SegmenterConfig,
    StillnessDetector,
)
from tests.segmentation.stream import StreamBuilder


def test_pickle_round_trip_mid_run_continues_identically() -> None:
    builder = StreamBuilder(seed=51)
    builder.rest(1, 2.0).roll_to(2, 1.5).rest(2, 2.5).tumble(5.0).roll_to(9, 1.0).rest(9, 2.0)
    stream = builder.build()
    blocks = list(stream.blocks(50))
    seg = FaceSegmenter(SegmenterConfig(hold_s=1.0))
    cut = 0
    for k, block in enumerate(blocks):
        seg.feed(block)
        if seg.state is PoseState.CAPTURING and seg.captures:
            cut = k + 1
            break
    assert cut, "the stream should reach a second hold"
    clone = pickle.loads(pickle.dumps(seg))
    rest_a = [e for b in blocks[cut:] for e in seg.feed(b)]
    rest_b = [e for b in blocks[cut:] for e in clone.feed(b)]
    assert repr(rest_a) == repr(rest_b)
    assert sorted(clone.captures) == sorted(seg.captures) == [1, 2, 9]
    assert np.array_equal(seg.mag_samples(), clone.mag_samples())
    assert any(isinstance(e, FaceCaptured) for e in rest_b)


def test_datasheet_noise_is_still_and_a_roll_is_not() -> None:
    config = SegmenterConfig()
    builder = StreamBuilder(seed=52)  # noise at the config's datasheet levels
    builder.rest(1, 20.0).roll_to(2, 1.5)
    stream = builder.build()
    det = StillnessDetector(50, config.accel_var_limit, config.gyro_var_limit)
    out = det.push(
        stream.t,
        stream.accel,
        stream.gyro,
        stream.temp,
        gyro_bias=np.zeros(3),
        rate_limit=np.radians(config.gyro_rate_limit_unknown_bias_dps),
    )
    at_rest = out.t < 19.9
    assert np.all(out.still[at_rest])
    rolling = (out.t > 20.2) & (out.t < 21.3)
    assert not np.any(out.still[rolling])
    # Twice the datasheet noise still passes; ten times does not.
    assert config.accel_var_limit > 3 * (2 * config.accel_noise_std) ** 2
    assert config.accel_var_limit < 3 * (10 * config.accel_noise_std) ** 2


def test_no_window_bridges_a_discontinuity() -> None:
    # Two still stretches that disagree by a step: bridged, the step looks like
    # motion; after reset (what the segmenter does on a discontinuity) it does not.
    config = SegmenterConfig()
    builder = StreamBuilder(seed=53)
    builder.rest(1, 4.0)
    s = builder.build()
    accel = s.accel.copy()
    accel[1000:] += np.array([1.0, 0.0, 0.0])
    zero = np.zeros(3)
    limit = np.radians(config.gyro_rate_limit_unknown_bias_dps)

    def verdicts(gap: bool) -> np.ndarray:
        det = StillnessDetector(50, config.accel_var_limit, config.gyro_var_limit)
        still = []
        for start in range(0, 2000, 50):
            if gap and start == 1000:
                det.reset()
            sl = slice(start, start + 50)
            out = det.push(
                s.t[sl], accel[sl], s.gyro[sl], s.temp[sl], gyro_bias=zero, rate_limit=limit
            )
            still.append(out.still)
        return np.concatenate(still)

    assert not np.all(verdicts(gap=False))
    assert np.all(verdicts(gap=True))


def test_a_gap_while_resting_on_a_captured_face_does_not_recapture() -> None:
    builder = StreamBuilder(seed=56)
    builder.rest(6, 5.0).lose(3.0, 0.5)
    seg = FaceSegmenter(SegmenterConfig(hold_s=1.0))
    events = [e for b in builder.build().blocks(50) for e in seg.feed(b)]
    assert sum(isinstance(e, FaceCaptured) for e in events) == 1
    assert seg.state is PoseState.CAPTURED


def test_running_stats_match_numpy_over_uneven_batches() -> None:
    rng = np.random.default_rng(54)
    data = rng.normal(9.8, 0.05, size=(1234, 4)) + np.array([0.0, 100.0, -3.0, 1e4])
    stats = RunningStats(4)
    for chunk in np.array_split(data, [1, 2, 50, 51, 700, 1200]):
        stats.add(chunk)
    result = stats.result()
    assert result.n == 1234
    assert np.allclose(result.mean, data.mean(axis=0), rtol=0, atol=1e-10)
    assert np.allclose(result.var, data.var(axis=0, ddof=1), rtol=1e-9)


def test_bad_input_is_refused_with_a_clear_error() -> None:
    with pytest.raises(ValueError, match="hold_s"):
        SegmenterConfig(hold_s=0.0)
    with pytest.raises(ValueError, match="mag_nside"):
        SegmenterConfig(mag_nside=2)
    with pytest.raises(ValueError, match="rotation"):
        FaceSegmenter(mounting=np.diag([1.0, 1.0, -1.0]))
    builder = StreamBuilder(seed=55)
    builder.rest(1, 0.5)
    blocks = list(builder.build().blocks(100))
    seg = FaceSegmenter()
    seg.feed(blocks[0])
    other = SampleBlock(
        "imu1",
        blocks[1].t,
        blocks[1].accel,
        blocks[1].gyro,
        blocks[1].temp,
        blocks[1].mag_t,
        blocks[1].mag,
        blocks[1].first_index,
        500.0,
    )
    with pytest.raises(ValueError, match="imu0"):
        seg.feed(other)
    faster = SampleBlock(
        "imu0",
        blocks[1].t,
        blocks[1].accel,
        blocks[1].gyro,
        blocks[1].temp,
        blocks[1].mag_t,
        blocks[1].mag,
        blocks[1].first_index,
        1000.0,
    )
    with pytest.raises(ValueError, match="rate changed"):
        seg.feed(faster)
    broken = blocks[1].accel.copy()
    broken[3, 1] = np.nan
    nan_block = SampleBlock(
        "imu0",
        blocks[1].t,
        broken,
        blocks[1].gyro,
        blocks[1].temp,
        blocks[1].mag_t,
        blocks[1].mag,
        blocks[1].first_index,
        500.0,
    )
    with pytest.raises(ValueError, match="non-finite"):
        seg.feed(nan_block)


def test_feed_many_gives_the_same_captures_as_feeding_one_by_one() -> None:
    builder = StreamBuilder(seed=57)
    builder.rest(2, 2.0).bump(1.5).roll_to(5, 1.5).rest(5, 2.0).lose(4.2, 0.1).tumble(4.0)
    stream = builder.build()
    blocks = list(stream.blocks(40))
    one = FaceSegmenter(SegmenterConfig(hold_s=1.0))
    many = FaceSegmenter(SegmenterConfig(hold_s=1.0))
    for b in blocks:
        one.feed(b)
    for k in range(0, len(blocks), 7):
        many.feed_many(blocks[k : k + 7])
    assert sorted(one.captures) == sorted(many.captures) == [2, 5]
    for face, cap in one.captures.items():
        other = many.captures[face]
        assert (cap.n, cap.t_start, cap.t_end, cap.excluded) == (
            other.n,
            other.t_start,
            other.t_end,
            other.excluded,
        )
        assert np.allclose(cap.accel.mean, other.accel.mean, rtol=0, atol=1e-12)
        assert np.allclose(cap.mag.mean, other.mag.mean, rtol=0, atol=1e-12)
    assert np.array_equal(one.mag_samples(), many.mag_samples())


def test_a_constant_channel_has_zero_variance_not_a_negative_one() -> None:
    # Found by search: this value in batches of 8 leaves the running m2 at -6e-29 by
    # rounding, and a negative variance would make the standard error NaN.
    stats = RunningStats(1)
    samples = np.full((54, 1), -56.60163946254444)
    for i in range(0, 54, 8):
        stats.add(samples[i : i + 8])
    result = stats.result()
    assert result.var[0] >= 0.0
    assert np.isfinite(result.std_error).all()


def test_a_backlog_fed_as_one_keeps_the_same_transitions_as_feeding_one_by_one() -> None:
    # A segmenter that fell behind (a loaded machine) gets its queued blocks at once:
    # here all of them after its first capture, three holds spanning more than
    # transition_max_s. Every span between captures must still be kept, sample for
    # sample.
    builder = StreamBuilder(seed=58)
    builder.rest(1, 2.0)
    for face in (2, 3, 4):
        builder.roll_to(face, 1.5).rest(face, 2.0)
    blocks = list(builder.build().blocks(10))
    config = SegmenterConfig(hold_s=1.0, transition_max_s=4.0)
    one = FaceSegmenter(config)
    backlog = FaceSegmenter(config)
    for b in blocks:
        one.feed(b)
    k = 0
    while not backlog.captures:
        backlog.feed(blocks[k])
        k += 1
    backlog.feed_many(blocks[k:])
    assert sorted(one.captures) == sorted(backlog.captures) == [1, 2, 3, 4]
    assert len(one.transitions()) == len(backlog.transitions()) == 3
    for a, b in zip(one.transitions(), backlog.transitions(), strict=True):
        assert (a.before.face, a.after.face, a.t_first) == (b.before.face, b.after.face, b.t_first)
        np.testing.assert_array_equal(a.gyro, b.gyro)
    assert backlog.transition_counts == one.transition_counts
