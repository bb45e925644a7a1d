"""Disturbances inside a hold: excluded, or the hold restarts."""

from __future__ import annotations

import numpy as np

from icocal.segmentation import FaceSegmenter, PoseState, PoseUpdate, SegmenterConfig
from tests.segmentation.helpers import feed_all
from tests.segmentation.stream import StreamBuilder, random_rotation

CONFIG = SegmenterConfig(hold_s=4.0, mag_coverage_required=0.0)


def _naive_mean(stream_accel: np.ndarray, t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    sel = (t >= t0) & (t <= t1)
    mean: np.ndarray = stream_accel[sel].mean(axis=0)
    return mean


def test_bumps_do_not_move_the_face_mean() -> None:
    mounting = random_rotation(np.random.default_rng(21))
    builder = StreamBuilder(mounting=mounting, seed=21)
    builder.rest(5, 8.0)
    for at in (2.0, 3.1, 4.0):  # all inside the hold (settle ends at 0.6 s)
        builder.bump(at, seconds=0.1, peak=1.5)
    stream = builder.build()
    seg = FaceSegmenter(CONFIG, mounting=mounting)
    feed_all(seg, stream)

    cap = seg.captures[5]
    truth = stream.rests[0].accel
    z = (cap.accel.mean - truth) / cap.accel.std_error
    assert np.all(np.abs(z) < 3), z
    assert cap.excluded > 0
    assert cap.n == round(CONFIG.hold_s * stream.rate_hz)
    # The hold ran through the bumps (excluded, not restarted) ...
    assert cap.t_start < 2.0
    assert cap.t_end > 4.0
    # ... and the same interval averaged naively is visibly pulled by them,
    # so the assertion above is a real test of the exclusion.
    naive = _naive_mean(stream.accel, stream.t, cap.t_start, cap.t_end)
    assert np.max(np.abs((naive - truth) / cap.accel.std_error)) > 6


def test_a_bump_that_tilts_the_fixture_restarts_the_hold() -> None:
    builder = StreamBuilder(seed=22)
    builder.rest(3, 2.0).tilt(4.0, seconds=0.3).hold_pose(6.0)
    stream = builder.build()
    seg = FaceSegmenter(CONFIG)
    events = feed_all(seg, stream)
    cap = seg.captures[3]
    assert cap.t_start > 2.3  # the hold after the tilt, not before it
    tilted_truth = stream.accel[-2000:].mean(axis=0)
    assert np.all(np.abs(cap.accel.mean - tilted_truth) < 5 * cap.accel.std_error + 0.002)
    states = [e.state for e in events if isinstance(e, PoseUpdate)]
    assert states.count(PoseState.CAPTURING) >= 2  # started, restarted


def test_a_long_disturbance_restarts_the_hold() -> None:
    builder = StreamBuilder(seed=23)
    builder.rest(3, 9.0)
    for k in range(8):  # knocking for about 1.6 s
        builder.bump(2.0 + 0.2 * k, seconds=0.15, peak=2.0)
    stream = builder.build()
    seg = FaceSegmenter(CONFIG)
    feed_all(seg, stream)
    cap = seg.captures[3]
    assert cap.t_start > 3.5
    assert cap.excluded == 0


def test_lost_samples_inside_a_hold_act_as_a_short_bump() -> None:
    builder = StreamBuilder(seed=24)
    builder.rest(7, 8.0).lose(2.5, 0.2)
    stream = builder.build()
    seg = FaceSegmenter(CONFIG)
    feed_all(seg, stream)
    cap = seg.captures[7]
    assert cap.t_start < 2.5 < cap.t_end
    assert cap.t_end - cap.t_start > CONFIG.hold_s + 0.2
    z = (cap.accel.mean - stream.rests[0].accel) / cap.accel.std_error
    assert np.all(np.abs(z) < 4)
