"""Triggered mode: the caller declares the face, gravity must agree."""

from __future__ import annotations

import numpy as np
import pytest

from icocal.geometry import Icosahedron
from icocal.segmentation import (
    DeclareStatus,
    FaceCaptured,
    FaceRefused,
    FaceSegmenter,
    PoseState,
    RefusalCode,
    SegmenterConfig,
    SegmenterMode,
)
from tests.segmentation.stream import Stream, StreamBuilder, random_rotation

CONFIG = SegmenterConfig(mode=SegmenterMode.TRIGGERED, hold_s=1.0, mag_coverage_required=0.0)


def _feed_until(seg: FaceSegmenter, blocks: list, t_stop: float) -> list:  # type: ignore[type-arg]
    events = []
    while blocks and blocks[0].t[0] < t_stop:
        events.extend(seg.feed(blocks.pop(0)))
    return events


def _two_faces(mounting: np.ndarray) -> tuple[Stream, int, int]:
    fx = Icosahedron()
    a, b = 4, fx.neighbours(4)[2]
    builder = StreamBuilder(mounting=mounting, seed=31)
    builder.rest(a, 6.0).roll_to(b, 1.5).rest(b, 3.0)
    return builder.build(), a, b


def test_declared_face_that_matches_gravity_is_captured() -> None:
    mounting = random_rotation(np.random.default_rng(31))
    stream, a, _ = _two_faces(mounting)
    seg = FaceSegmenter(CONFIG, mounting=mounting)
    blocks = list(stream.blocks(50))
    events = _feed_until(seg, blocks, 1.0)
    assert not seg.captures  # nothing without a declaration
    assert seg.state is PoseState.STILL
    result = seg.declare_face(a)
    assert result.status is DeclareStatus.PENDING
    events = _feed_until(seg, blocks, 2.9)
    captured = [e for e in events if isinstance(e, FaceCaptured)]
    assert [e.capture.face for e in captured] == [a]
    # Capture starts no earlier than the settle time after the declaration.
    assert captured[0].capture.t_start >= 1.0 + CONFIG.settle_s - 0.15


def test_declared_face_that_disagrees_is_refused_with_a_reason() -> None:
    mounting = random_rotation(np.random.default_rng(32))
    stream, a, b = _two_faces(mounting)
    seg = FaceSegmenter(CONFIG, mounting=mounting)
    blocks = list(stream.blocks(50))
    _feed_until(seg, blocks, 1.0)
    wrong = 17 if a != 17 else 18
    assert seg.declare_face(wrong).status is DeclareStatus.PENDING
    events = _feed_until(seg, blocks, 2.9)
    refused = [e for e in events if isinstance(e, FaceRefused)]
    assert len(refused) == 1
    assert refused[0].code is RefusalCode.WRONG_FACE
    assert refused[0].measured_face == a
    assert str(wrong) in refused[0].reason and str(a) in refused[0].reason
    assert not seg.captures
    # The right declaration afterwards still works, on the next face too.
    seg.declare_face(a)
    _feed_until(seg, blocks, 7.8)
    assert sorted(seg.captures) == [a]
    seg.declare_face(b)
    _feed_until(seg, blocks, 99.0)
    assert sorted(seg.captures) == sorted([a, b])


def test_already_captured_and_busy_are_refused_immediately() -> None:
    stream, a, _ = _two_faces(np.eye(3))
    seg = FaceSegmenter(CONFIG)
    blocks = list(stream.blocks(50))
    seg.declare_face(a)
    _feed_until(seg, blocks, 1.0)
    assert seg.state is PoseState.CAPTURING
    busy = seg.declare_face(9)
    assert busy.status is DeclareStatus.REFUSED
    assert busy.code is RefusalCode.CAPTURE_IN_PROGRESS
    _feed_until(seg, blocks, 2.9)
    again = seg.declare_face(a)
    assert again.code is RefusalCode.ALREADY_CAPTURED


def test_declare_needs_triggered_mode_and_a_valid_face() -> None:
    with pytest.raises(ValueError, match="TRIGGERED"):
        FaceSegmenter(SegmenterConfig()).declare_face(1)
    with pytest.raises(ValueError, match=r"1\.\.20"):
        FaceSegmenter(CONFIG).declare_face(21)
