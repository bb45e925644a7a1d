"""Benches, devices, units, sessions and face captures."""

from __future__ import annotations

import pytest

from icocal.store import (
    FaceCapture,
    IdempotencyConflictError,
    InvalidRecordError,
    InvalidTransitionError,
    Registry,
    UnknownBenchError,
    UnknownDeviceError,
    UnknownSessionError,
)
from tests.store.factories import BENCH, at, seed


def test_ensure_is_create_once_and_returns_the_same_row(registry: Registry) -> None:
    bench = registry.ensure_bench(BENCH, "line 3")
    assert registry.ensure_bench(BENCH, "ignored on the second call") == bench
    unit = registry.ensure_unit("SN-9")
    assert registry.ensure_unit("SN-9") == unit == registry.get_unit("SN-9")
    d1 = registry.ensure_device(BENCH, "slot-0", "fp-a")
    assert registry.ensure_device(BENCH, "slot-0", "fp-a") == d1
    # A different chip in the same slot is a different device.
    d2 = registry.ensure_device(BENCH, "slot-0", "fp-b")
    assert d2.device_id != d1.device_id and registry.get_device(d2.device_id) == d2
    with pytest.raises(UnknownBenchError, match="bench-404"):
        registry.ensure_device("bench-404", "slot-0", "fp-a")
    with pytest.raises(UnknownDeviceError, match="999"):
        registry.get_device(999)


def test_session_life_cycle_sets_timestamps(registry: Registry) -> None:
    seed(registry)
    session = registry.create_session(BENCH, {"face_hold_s": 10, "devices": [0, 1]})
    assert session.state == "pending" and session.started_at is None
    assert registry.get_session(session.session_id).settings == {
        "face_hold_s": 10,
        "devices": [0, 1],
    }
    running = registry.set_session_state(session.session_id, "running")
    assert running.started_at is not None and running.finished_at is None
    assert registry.set_session_state(session.session_id, "running") == running  # no-op
    done = registry.set_session_state(session.session_id, "completed", reason="all faces")
    assert done.finished_at is not None and done.state_reason == "all faces"
    with pytest.raises(InvalidTransitionError, match="'completed' to 'running'"):
        registry.set_session_state(session.session_id, "running")
    with pytest.raises(InvalidRecordError, match="paused"):
        registry.set_session_state(session.session_id, "paused")
    with pytest.raises(UnknownSessionError, match="nope"):
        registry.set_session_state("nope", "running")


def test_create_session_with_a_chosen_id_is_idempotent(registry: Registry) -> None:
    seed(registry)
    first = registry.create_session(BENCH, {"a": 1}, session_id="s-42")
    assert registry.create_session(BENCH, {"a": 1}, session_id="s-42") == first
    with pytest.raises(IdempotencyConflictError, match="s-42"):
        registry.create_session(BENCH, {"a": 2}, session_id="s-42")


def test_list_sessions_filters_and_mark_interrupted_after_restart(registry: Registry) -> None:
    seed(registry)
    registry.ensure_bench("bench-2")
    pending = registry.create_session(BENCH, {})
    running = registry.create_session(BENCH, {})
    registry.set_session_state(running.session_id, "running")
    finished = registry.create_session(BENCH, {})
    registry.set_session_state(finished.session_id, "failed", reason="fifo overflow")
    other = registry.create_session("bench-2", {})
    registry.set_session_state(other.session_id, "running")

    assert {s.session_id for s in registry.list_sessions(bench_id=BENCH)} == {
        pending.session_id,
        running.session_id,
        finished.session_id,
    }
    assert [s.session_id for s in registry.list_sessions(state="failed")] == [finished.session_id]
    assert len(registry.list_sessions(limit=2)) == 2

    marked = registry.mark_interrupted_sessions(BENCH)
    assert {s.session_id for s in marked} == {pending.session_id, running.session_id}
    assert all(s.state == "interrupted" and s.finished_at is not None for s in marked)
    assert registry.get_session(finished.session_id).state == "failed"  # finished stays
    assert registry.get_session(other.session_id).state == "running"  # other bench untouched
    assert registry.mark_interrupted_sessions(BENCH) == []


def test_face_capture_redelivery_and_recapture(registry: Registry) -> None:
    seed(registry)
    device = registry.ensure_device(BENCH, "slot-1", "fp-a")
    session = registry.create_session(BENCH, {})
    capture = FaceCapture(
        session.session_id, device.device_id, 7, {"n": 4000, "mean": [0.1, 0.2, 9.8]}, at(0)
    )
    stored = registry.add_face_capture(capture)
    assert stored.attempt == 1
    assert registry.add_face_capture(capture) == stored  # delivered twice, stored once
    again = FaceCapture(
        session.session_id, device.device_id, 7, {"n": 4000, "mean": [0.1, 0.2, 9.7]}, at(1)
    )
    assert registry.add_face_capture(again).attempt == 2
    other = FaceCapture(session.session_id, device.device_id, 8, {"n": 10}, at(2))
    registry.add_face_capture(other)
    listed = registry.face_captures(session.session_id, device_id=device.device_id)
    assert [(c.capture.face, c.attempt) for c in listed] == [(7, 1), (7, 2), (8, 1)]
    assert listed[0].capture == capture


def test_face_capture_checks_session_device_and_face(registry: Registry) -> None:
    seed(registry)
    registry.ensure_bench("bench-2")
    foreign = registry.ensure_device("bench-2", "slot-1", "fp-a")
    session = registry.create_session(BENCH, {})
    with pytest.raises(InvalidRecordError, match="bench-2"):
        registry.add_face_capture(FaceCapture(session.session_id, foreign.device_id, 1, {}, at(0)))
    with pytest.raises(UnknownSessionError, match="ghost"):
        registry.add_face_capture(FaceCapture("ghost", foreign.device_id, 1, {}, at(0)))
    with pytest.raises(InvalidRecordError, match=r"face must be in 1\.\.20, got 21"):
        FaceCapture(session.session_id, foreign.device_id, 21, {}, at(0))
