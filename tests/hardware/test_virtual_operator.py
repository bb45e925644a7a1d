"""The simulated bench's virtual operator as a session drives it (the daemon's hook)."""

from __future__ import annotations

from collections.abc import Iterable

from icocal.hardware.sim import SimBench
from icocal.hardware.sim.virtual_operator import (
    DANCE_S,
    FACE_PATIENCE_HOLDS,
    GRACE_S,
    REVISIT_ROUNDS,
    STALLED_GRACE_S,
    START_DELAY_S,
    TRIGGERED_EXTRA_HOLD_S,
    SessionScript,
    VirtualOperator,
)

HOLD_S = 1.5
TRANSITION_S = 1.5


def operator(bench: SimBench) -> VirtualOperator:
    return VirtualOperator(
        bench.operator,
        bench.clock,
        face_order="sequential",
        transition_s=TRANSITION_S,
        perturbations=False,
    )


def _label(face: int) -> int:
    """The session's number for a face: in auto mode its mounting may be off by a
    symmetry of the fixture, so its numbers need not be the operator's."""
    return face % 20 + 1


Captures = dict[int, float]  # the session's face -> when its capture ended


def _tell(bench: SimBench, session: SessionScript, captures: Captures) -> None:
    """What a session that keeps up reports after a poll: its samples reach the clock."""
    session.faces_captured(captures, bench.clock.now())


def _now(bench: SimBench, faces: Iterable[int]) -> Captures:
    """Those faces, captured just now (triggered mode does not look at the times)."""
    return {face: bench.clock.now() for face in faces}


def _report_holds(bench: SimBench, session: SessionScript, spoiled: set[int]) -> Captures:
    """Report the captures of the current pass hold by hold, as the session would: every
    face but the spoiled ones, each ending inside its hold, reported one transition
    after it."""
    captured: Captures = {}
    for hold in bench.operator.scripts[-1].holds:
        if hold.face not in spoiled:
            captured[_label(hold.face)] = hold.t1 - 0.5
        bench.clock.advance(hold.t1 + TRANSITION_S + 0.01 - bench.clock.now())
        _tell(bench, session, captured)
    return captured


def test_in_auto_mode_one_pass_visits_every_face_and_the_rotation_follows() -> None:
    bench = SimBench.stepped(1)
    session = operator(bench).session_started(hold_s=HOLD_S, triggered=False, magnetometer=True)
    faces = bench.operator.scripts[-1]
    assert faces.faces == list(range(1, 21))
    assert len(_report_holds(bench, session, set())) == 20
    rotation = bench.operator.scripts[-1]  # every face captured: the hand-held rotation
    assert rotation.faces == [] and rotation.t_end - rotation.t_start >= DANCE_S
    assert bench.operator.end_time == rotation.t_end
    bench.clock.advance(rotation.t_end + GRACE_S - 0.1 - bench.clock.now())
    _tell(bench, session, {})
    assert not session.finished
    bench.clock.advance(0.2)
    _tell(bench, session, {})
    assert session.finished


def test_in_auto_mode_the_operator_goes_back_to_faces_a_perturbation_spoiled() -> None:
    bench = SimBench.stepped(1)
    session = operator(bench).session_started(hold_s=HOLD_S, triggered=False, magnetometer=False)
    captured = _report_holds(bench, session, {4, 17})
    again = bench.operator.scripts[-1]
    # The operator's own faces 4 and 17, whatever the session calls them.
    assert again.faces == [4, 17]
    assert not session.finished
    bench.clock.advance(again.holds[0].t0 + 0.1 - bench.clock.now())
    assert bench.operator.face() == 4
    for hold in again.holds:
        captured[_label(hold.face)] = hold.t1 - 0.5
        bench.clock.advance(hold.t1 + TRANSITION_S + 0.01 - bench.clock.now())
        _tell(bench, session, captured)
    assert len(captured) == 20
    bench.clock.advance(GRACE_S + 0.1)
    _tell(bench, session, captured)
    assert session.finished  # no magnetometer: nothing after the last face


def test_in_auto_mode_the_operator_stops_revisiting_after_its_rounds() -> None:
    bench = SimBench.stepped(1)
    session = operator(bench).session_started(hold_s=HOLD_S, triggered=False, magnetometer=False)
    _report_holds(bench, session, {2})
    for _ in range(REVISIT_ROUNDS):
        assert bench.operator.scripts[-1].faces == [2]
        _report_holds(bench, session, {2})  # face 2 never captured
    assert bench.operator.scripts[-1].faces == []
    bench.clock.advance(GRACE_S + 0.1)
    _tell(bench, session, {})
    assert session.finished


def test_in_triggered_mode_the_operator_leaves_a_face_only_once_it_is_captured() -> None:
    bench = SimBench.stepped(1)
    session = operator(bench).session_started(hold_s=HOLD_S, triggered=True, magnetometer=False)
    hold_end = START_DELAY_S + HOLD_S + TRIGGERED_EXTRA_HOLD_S
    patience = FACE_PATIENCE_HOLDS * (HOLD_S + TRIGGERED_EXTRA_HOLD_S)
    bench.clock.advance(hold_end + patience / 2)  # long after the hold: nobody captured it
    assert bench.operator.face() == 1
    _tell(bench, session, {})
    bench.clock.advance(patience / 2 - 0.1)
    _tell(bench, session, {})
    assert bench.operator.face() == 1 and not session.finished
    _tell(bench, session, _now(bench, [1]))
    bench.clock.advance(TRANSITION_S + 0.1)
    assert bench.operator.face() == 2
    for face in range(2, 21):
        assert bench.operator.face() == face
        _tell(bench, session, _now(bench, range(1, face + 1)))
        bench.clock.advance(HOLD_S + TRIGGERED_EXTRA_HOLD_S + TRANSITION_S + 0.1)
    _tell(bench, session, _now(bench, range(1, 21)))
    assert session.finished  # no magnetometer: no rotation after the last face


def test_in_triggered_mode_the_operator_gives_up_on_a_face_nobody_captures() -> None:
    # A client that stops declaring, or declares for only some devices: the session
    # must end incomplete rather than wait for its timeout.
    bench = SimBench.stepped(1)
    session = operator(bench).session_started(hold_s=HOLD_S, triggered=True, magnetometer=True)
    hold = HOLD_S + TRIGGERED_EXTRA_HOLD_S
    bench.clock.advance(START_DELAY_S + hold)
    _tell(bench, session, _now(bench, [1]))  # face 1 captured: the operator turns to face 2
    face_2 = bench.operator.scripts[-1]
    assert face_2.faces == [2]
    bench.clock.advance(face_2.t_end + FACE_PATIENCE_HOLDS * hold - 0.1 - bench.clock.now())
    _tell(bench, session, _now(bench, [1]))
    assert not session.finished
    bench.clock.advance(0.2)
    _tell(bench, session, _now(bench, [1]))  # still not face 2: the operator gives up
    given_up = bench.clock.now()
    assert bench.operator.scripts[-1] is face_2  # no next face, no hand-held rotation
    bench.clock.advance(GRACE_S - 0.1)
    _tell(bench, session, _now(bench, [1]))
    assert not session.finished
    bench.clock.advance(0.2)
    _tell(bench, session, _now(bench, [1]))
    assert session.finished and bench.operator.face() == 2
    _tell(bench, session, _now(bench, [1, 2]))  # a capture after giving up changes nothing
    assert bench.operator.scripts[-1] is face_2 and given_up + GRACE_S < bench.clock.now()


def test_the_operator_judges_by_the_samples_the_session_has_seen_not_by_its_clock() -> None:
    # A loaded machine: the bench's clock runs ahead of the samples the session has
    # segmented, and a whole pass of captures is reported in one poll. A capture not
    # yet reported is no reason to go back to its face; each reported one is matched
    # to its hold by its time, so only the face that was spoiled is done again; and
    # the grace only ends once the session's samples reach it.
    bench = SimBench.stepped(1)
    session = operator(bench).session_started(hold_s=HOLD_S, triggered=False, magnetometer=False)
    holds = bench.operator.scripts[-1].holds
    bench.clock.advance(holds[-1].t1 + 60.0 - bench.clock.now())
    session.faces_captured({}, holds[0].t0)  # the session is far behind
    assert not session.finished and len(bench.operator.scripts) == 1
    captured = {_label(h.face): h.t1 - 0.5 for h in holds if h.face != 7}
    session.faces_captured(captured, holds[-1].t1 + TRANSITION_S)  # caught up at once
    again = bench.operator.scripts[-1]
    assert again.faces == [7]
    captured[_label(7)] = again.holds[0].t1 - 0.5
    session.faces_captured(captured, again.holds[0].t1 + TRANSITION_S)
    assert bench.operator.scripts[-1].faces == []  # nothing to go back to: the end
    end = bench.operator.scripts[-1].t_end + GRACE_S  # the empty script: the end
    session.faces_captured(captured, end - 0.1)
    assert not session.finished
    session.faces_captured(captured, end + 0.1)
    assert session.finished


def test_when_the_sessions_samples_stop_the_benchs_clock_ends_the_grace() -> None:
    bench = SimBench.stepped(1)
    session = operator(bench).session_started(hold_s=HOLD_S, triggered=False, magnetometer=False)
    captured = _report_holds(bench, session, set())
    seen = bench.clock.now()
    end = bench.operator.scripts[-1].t_end + GRACE_S  # the empty script: the end
    assert seen < end  # the session saw the last capture, not the grace's end
    bench.clock.advance(end + STALLED_GRACE_S - 0.1 - bench.clock.now())
    session.faces_captured(captured, seen)
    assert not session.finished
    bench.clock.advance(0.2)
    assert session.finished
