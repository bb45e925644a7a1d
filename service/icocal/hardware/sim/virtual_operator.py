"""The simulated bench's operator as a session sees it: who turns the fixture once a session starts.

A real bench has a person at the fixture; the simulated one has this, and the daemon
reaches it only through the narrow hook it defines (`icocal.daemon.bench.FixtureOperator`),
so no session code imports the simulator. In auto mode the operator runs one script over
every face; then, like a person watching the session's progress, it goes back to the
faces not every device captured (a bump or a magnetic disturbance can spoil a hold), at
most `REVISIT_ROUNDS` times. It tells which faces those are as a person at the bench
would, by when the session says each capture was made: a hold during which no capture
was made is one to do again. The session's face numbers come from the mounting it
found, which in auto mode may differ from the fixture's own by a symmetry of the
icosahedron, so they cannot be compared with the operator's. It ends with the hand-held
rotation when the magnetometer is calibrated. In triggered mode it places one face at a
time and turns to the next only once every device has captured it, as a person who
declares each face and waits for the capture would: a client's declaration never races
a script. Like that person it does not wait forever: a face nobody captures within
`FACE_PATIENCE_HOLDS` more holds ends its script.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Literal

from icocal.hardware.bus import Timebase
from icocal.hardware.sim.operator import Operator, Script, ScriptHold
from icocal.hardware.sim.perturbations import Perturbations

# After the operator's last motion, devices get this much simulated time to finish
# their last hold before the session fails them as incomplete. It is counted in the
# samples the session has seen (`faces_captured`' seen_until), not on the bench's
# clock: a session that falls behind on a loaded machine still judges every sample
# up to it, as a person watching a slow screen waits for it to catch up.
GRACE_S = 3.0
# If the session's samples stop coming without its devices failing (a device whose
# reads all fail is failed by the session), the bench's own clock ends the grace, or
# judges a pass, this much later instead. Generous: a loaded 2-core machine running
# the e2e tests' 20x bench was seen 45 s of bench time behind.
STALLED_GRACE_S = 300.0
# The hand-held rotation for the magnetometer that ends a session's faces.
DANCE_S = 20.0
# The operator holds each face a little longer than the session's hold time, so that
# settling and a bump restart still fit inside one hold; in triggered mode the hold
# also covers the client's look at the fixture and its declaration.
AUTO_EXTRA_HOLD_S = 1.5
TRIGGERED_EXTRA_HOLD_S = 3.5
# From the session's start to the operator's first move, and from its decision to go
# back to a face or pick the fixture up for the rotation to the move. Besides being
# human, a move planned this far ahead leaves the chips' frames computed ahead standing
# (FRAME_LOOKAHEAD, 128 ticks: 0.256 s at 500 Hz, at most 1.5 times that); one starting
# at once discarded all of them together. In triggered mode the next face waits for a
# capture, which comes while the current face's hold still has seconds to run.
START_DELAY_S = 0.5
# Triggered mode: how many more holds of simulated time the operator keeps a face down
# after its own hold without every device capturing it, before it gives up and its
# script ends. Without a limit a client that stops declaring, or declares for only some
# of the devices, kept the session collecting until its timeout (an hour by default)
# instead of ending it incomplete. Six holds (35 s simulated after the turn with the
# e2e tests' 1.5 s hold, over 4 s of wall time at their 8x) leave a slow client ample
# time to see the face, declare it and have it captured.
FACE_PATIENCE_HOLDS = 6.0
# Auto mode: how many times the operator goes back over the faces that were not
# captured by every device. A pass is judged once the session has seen the samples
# to one transition after its last hold: a capture made during a hold (its session
# hold time ends 1.5 s before the operator's) has had the extra hold plus the turn,
# 3 s at the defaults, to be reported. A capture belongs to the hold it ended in, or
# to the turn after it (the stillness verdicts lag the samples a little).
REVISIT_ROUNDS = 3
# What a real hand adds to each hold: an occasional bump, a little vibration, now
# and then a magnetic disturbance (a phone, a screwdriver).
PERTURBATIONS = Perturbations(
    bumps_per_hold=0.5, vibration_ms2=0.01, mag_disturbances_per_hold=0.05
)


class SessionScript:
    """What the virtual operator does for one session."""

    def __init__(
        self,
        operator: Operator,
        clock: Timebase,
        faces: list[int],
        *,
        hold_s: float,
        transition_s: float,
        perturbations: Perturbations | None,
        dance_s: float,
        triggered: bool,
    ) -> None:
        self._operator = operator
        self._clock = clock
        self._hold_s = hold_s
        self._transition_s = transition_s
        self._perturbations = perturbations
        self._dance_s = dance_s
        self._end: float | None = None  # when the last motion ends, once it is scheduled
        self._current: int | None = None  # triggered mode: the face waiting for captures
        self._give_up_at = 0.0  # triggered mode: when the operator abandons `_current`
        self._waiting = faces if triggered else []
        self._triggered = triggered
        # The time up to which the session has seen every device's samples.
        self._seen_until = -math.inf
        # Auto mode: the holds of the current pass, judged once it is over.
        self._rounds_left = REVISIT_ROUNDS
        self._pass: tuple[ScriptHold, ...] = ()
        if triggered:
            self._place_next(START_DELAY_S)
        else:
            self._pass = self._run(faces, 0.0, START_DELAY_S).holds

    @property
    def finished(self) -> bool:
        """True once the operator's last motion, and the grace after it, are over in
        the samples the session has seen (see `faces_captured`)."""
        if self._end is None:
            return False
        end = self._end + GRACE_S
        return self._seen_until > end or self._clock.now() > end + STALLED_GRACE_S

    def faces_captured(self, captures: Mapping[int, float], seen_until: float) -> None:
        """The faces every device still collecting has captured from its samples up to
        `seen_until` (s, bench clock), each with when its capture ended (the latest
        device's), after every poll of the session. The operator judges by what the
        session has seen, not by its own clock, which runs ahead of the session when
        the machine is loaded."""
        self._seen_until = max(self._seen_until, seen_until)
        if not self._triggered:
            self._revisit(captures)
            return
        if self._current is None:
            return
        if self._current in captures:
            self._place_next(0.0)
        elif self._seen_until > self._give_up_at:
            # Nobody is capturing this face: the operator stops here, the fixture stays
            # on it, and once the grace is over the session ends incomplete.
            self._current = None
            self._waiting = []
            self._end = self._seen_until

    def _revisit(self, captures: Mapping[int, float]) -> None:
        """Auto mode: once a pass is over and its captures had time to be reported, the
        faces of the holds during which none was made again, else the end."""
        if self._end is not None:
            return
        if self._pass:
            due = self._pass[-1].t1 + self._transition_s
            if self._seen_until < due and self._clock.now() < due + STALLED_GRACE_S:
                return
        times = sorted(captures.values())
        missing = [
            hold.face
            for hold in self._pass
            if not any(hold.t0 <= t < hold.t1 + self._transition_s for t in times)
        ]
        if missing and self._rounds_left > 0:
            self._rounds_left -= 1
            self._pass = self._run(missing, 0.0, START_DELAY_S).holds
        else:
            delay_s = START_DELAY_S if self._dance_s > 0 else 0.0  # nothing to move
            self._end = self._run([], self._dance_s, delay_s).t_end

    def _place_next(self, delay_s: float) -> None:
        if self._waiting:
            self._current = self._waiting.pop(0)
            hold_end = self._run([self._current], 0.0, delay_s).t_end
            self._give_up_at = hold_end + FACE_PATIENCE_HOLDS * self._hold_s
        else:
            self._current = None
            self._end = self._run([], self._dance_s, delay_s).t_end

    def _run(self, faces: list[int], dance_s: float, delay_s: float) -> Script:
        script = self._operator.run(
            faces,
            hold_s=self._hold_s,
            transition_s=self._transition_s,
            perturbations=self._perturbations,
            dance_s=dance_s,
            start_delay_s=delay_s,
        )
        return script


class VirtualOperator:
    """Satisfies `icocal.daemon.bench.FixtureOperator` for a simulated bench."""

    def __init__(
        self,
        operator: Operator,
        clock: Timebase,
        *,
        face_order: Literal["sequential", "random"],
        transition_s: float,
        perturbations: bool,
    ) -> None:
        self._operator = operator
        self._clock = clock
        self._face_order: Literal["all", "random"] = "random" if face_order == "random" else "all"
        self._transition_s = transition_s
        self._perturbations = PERTURBATIONS if perturbations else None

    def session_started(
        self, *, hold_s: float, triggered: bool, magnetometer: bool
    ) -> SessionScript:
        extra = TRIGGERED_EXTRA_HOLD_S if triggered else AUTO_EXTRA_HOLD_S
        _, _, face = self._operator.motion.final_pose()
        return SessionScript(
            self._operator,
            self._clock,
            self._operator.plan(self._face_order, face),
            hold_s=hold_s + extra,
            transition_s=self._transition_s,
            perturbations=self._perturbations,
            dance_s=DANCE_S if magnetometer else 0.0,
            triggered=triggered,
        )
