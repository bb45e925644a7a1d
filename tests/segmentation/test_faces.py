"""Face identity, capture statistics, repeats and the suggested next face."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from icocal.geometry import Icosahedron
from icocal.segmentation import (
    FaceCaptured,
    FaceSegmenter,
    PoseState,
    PoseUpdate,
    SegmenterConfig,
)
from tests.segmentation.helpers import feed_all
from tests.segmentation.stream import StreamBuilder, random_rotation

QUICK = SegmenterConfig(hold_s=1.0, mag_coverage_required=0.0)


def _tour(builder: StreamBuilder, faces: list[int], rest_s: float = 1.8) -> None:
    builder.rest(faces[0], rest_s)
    for face in faces[1:]:
        builder.roll_to(face, 1.5).rest(face, rest_s)


@settings(max_examples=4, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_all_20_faces_identified_with_random_mounting_and_order(seed: int) -> None:
    rng = np.random.default_rng(seed)
    mounting = random_rotation(rng)
    order = [int(f) for f in rng.permutation(20) + 1]
    builder = StreamBuilder(mounting=mounting, seed=seed % 1000)
    _tour(builder, order)
    stream = builder.build()
    seg = FaceSegmenter(QUICK, mounting=mounting)
    events = feed_all(seg, stream)

    captured = [e.capture.face for e in events if isinstance(e, FaceCaptured)]
    assert captured == order
    assert seg.is_complete
    for rest in stream.rests:
        cap = seg.captures[rest.face]
        assert cap.n == 500
        # Capture lies inside the rest (shifted by nothing but the settle time).
        assert stream.t[rest.start] < cap.t_start < cap.t_end <= stream.t[rest.stop - 1]
        z = (cap.accel.mean - rest.accel) / cap.accel.std_error
        assert np.all(np.abs(z) < 5)
        # Gyro mean is the bias the stream was given.
        assert np.allclose(cap.gyro.mean, builder.gyro_bias, atol=5 * cap.gyro.std_error.max())
        assert cap.mag.n > 0
        assert cap.angle_deg < 1.0


def test_wrong_mounting_gives_wrong_faces() -> None:
    # The mounting really is used: the same stream read with identity mounting
    # names other faces.
    mounting = random_rotation(np.random.default_rng(11))
    builder = StreamBuilder(mounting=mounting, seed=4)
    _tour(builder, [1, 2, 3])
    stream = builder.build()
    right = FaceSegmenter(QUICK, mounting=mounting)
    wrong = FaceSegmenter(QUICK)
    feed_all(right, stream)
    feed_all(wrong, stream)
    assert sorted(right.captures) == [1, 2, 3]
    assert sorted(wrong.captures) != [1, 2, 3]


def test_custom_numbering_labels_faces_by_the_fixture_print() -> None:
    labels = [int(x) for x in np.random.default_rng(5).permutation(20) + 1]
    printed = Icosahedron().with_numbering(labels)
    builder = StreamBuilder(fixture=printed, seed=5)
    _tour(builder, [labels[0], labels[5], labels[9]])
    stream = builder.build()
    seg = FaceSegmenter(SegmenterConfig(hold_s=1.0, face_numbering=tuple(labels)))
    feed_all(seg, stream)
    assert sorted(seg.captures) == sorted([labels[0], labels[5], labels[9]])


def test_repeated_face_is_not_captured_twice() -> None:
    fx = Icosahedron()
    a, b = 1, fx.neighbours(1)[0]
    c = fx.neighbours(1)[1]
    builder = StreamBuilder(seed=6)
    builder.rest(a, 1.8).roll_to(b, 1.5).rest(b, 1.8).roll_to(a, 1.5).rest(a, 3.0)
    builder.roll_to(c, 1.5).rest(c, 1.8)
    stream = builder.build()
    seg = FaceSegmenter(QUICK)
    events = feed_all(seg, stream)
    captured = [e.capture.face for e in events if isinstance(e, FaceCaptured)]
    assert captured == [a, b, c]
    first_rest = stream.rests[0]
    assert seg.captures[a].t_end < stream.t[first_rest.stop - 1] + 1e-9
    # While back on face a the state says "captured", not "capturing".
    back_on_a = stream.t[stream.rests[2].start], stream.t[stream.rests[2].stop - 1]
    during = [e for e in events if isinstance(e, PoseUpdate) and back_on_a[0] < e.t < back_on_a[1]]
    assert PoseState.CAPTURED in {e.state for e in during}
    assert PoseState.CAPTURING not in {e.state for e in during}


def test_next_face_is_an_uncaptured_neighbour_then_the_nearest() -> None:
    fx = Icosahedron()
    builder = StreamBuilder(seed=7)
    _tour(builder, [1])
    seg = FaceSegmenter(QUICK)
    feed_all(seg, builder.build())
    assert seg.next_face in fx.neighbours(1)
    # Capture face 1's neighbours too; then none is left next to face 1.
    builder = StreamBuilder(seed=7)
    _tour(builder, [1, *fx.neighbours(1), 1])
    seg = FaceSegmenter(QUICK)
    feed_all(seg, builder.build())
    assert seg.current_face == 1
    nxt = seg.next_face
    assert nxt is not None and nxt not in seg.captures
    todo = [f for f in range(1, 21) if f not in seg.captures]
    best = max(float(fx.normal(f) @ fx.normal(1)) for f in todo)
    assert float(fx.normal(nxt) @ fx.normal(1)) == best


def test_moving_fixture_never_captures() -> None:
    builder = StreamBuilder(seed=8)
    builder.rest(1, 0.3).tumble(20.0)
    seg = FaceSegmenter(QUICK)
    events = feed_all(seg, builder.build())
    assert not seg.captures
    assert not any(isinstance(e, FaceCaptured) for e in events)
