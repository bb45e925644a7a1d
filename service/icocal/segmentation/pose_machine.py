"""The pose state machine: stillness verdicts in, holds and pose events out.

The states and transitions are those of docs/segmentation.md (MOVING,
SETTLING, CAPTURING, CAPTURED, STILL). A block's verdicts are walked run by
run (a run is a stretch of equal verdicts), so the Python loop is over state
changes, never over samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icocal.geometry import Icosahedron
from icocal.segmentation.config import SegmenterConfig, SegmenterMode
from icocal.segmentation.events import (
    DeclareResult,
    DeclareStatus,
    FaceRefused,
    PoseState,
    PoseUpdate,
    ProgressEvent,
    RefusalCode,
)
from icocal.segmentation.hold import Hold
from icocal.segmentation.stillness import ACCEL, CAPTURE_CHANNELS, GYRO, JudgedSamples

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def angle_deg(a: FloatArray, b: FloatArray) -> float:
    """Included angle between two vectors, in degrees."""
    c = float(a @ b) / (float(np.linalg.norm(a)) * float(np.linalg.norm(b)))
    # Rounding can put the cosine of (anti)parallel vectors just outside [-1, 1].
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


@dataclass
class BlockPass:
    """One block's released samples and what the state machine made of them."""

    judged: JudgedSamples
    events: list[ProgressEvent]
    finished: list[Hold]
    edges: IntArray  # indices where the stillness verdict changes

    def run_end(self, i: int) -> int:
        """First index after i whose verdict differs from sample i's (or n)."""
        k = int(np.searchsorted(self.edges, i, side="right"))
        return int(self.edges[k]) if k < self.edges.shape[0] else len(self.judged)


class PoseMachine:
    """Pose state of one device: settling, the face decision, holds, bumps, declarations.

    The public attributes are read by FaceSegmenter; everything else is internal.
    """

    def __init__(
        self, config: SegmenterConfig, fixture: Icosahedron, mounting: FloatArray | None
    ) -> None:
        self.config = config
        self.fixture = fixture
        # None: not known yet. Holds are then told apart by their gravity directions in
        # the sensor's own frame and carry provisional labels (-1, -2, ...) in auto mode,
        # or the declared face in triggered mode, until `relabel` names their faces.
        self.mounting = mounting
        self.captured_gravity: dict[int, FloatArray] = {}  # face label -> mean gravity
        self._provisional = 0
        self.device_id = ""  # set by start(); names the device in events
        self.hold_n = 0  # accepted samples a hold needs, set by start()
        self.state = PoseState.MOVING
        self._state_face: int | None = None
        self._settle_start = 0.0
        self.hold: Hold | None = None
        self._hold_counter = 0
        self._bump_start: float | None = None
        self._last_progress_t = -math.inf
        self.captured_faces: set[int] = set()
        self._last_gravity: FloatArray | None = None
        self._last_face: int | None = None
        self.current_face: int | None = None
        self.gyro_bias = np.zeros(3)
        self.bias_known = False
        self._declared: int | None = None
        self._declared_fresh = False

    def start(self, device_id: str, hold_n: int) -> None:
        """The first block has fixed the device and its sample rate."""
        self.device_id = device_id
        self.hold_n = hold_n

    # ---------------------------------------------------------------- commands
    def declare(self, face: int) -> DeclareResult:
        """Triggered mode: face is placed now (the caller has validated the number)."""
        if face in self.captured_faces:
            return DeclareResult(
                face,
                DeclareStatus.REFUSED,
                RefusalCode.ALREADY_CAPTURED,
                f"face {face} is already captured",
            )
        if self.state is PoseState.CAPTURING:
            held = self.hold.face if self.hold is not None else None
            return DeclareResult(
                face,
                DeclareStatus.REFUSED,
                RefusalCode.CAPTURE_IN_PROGRESS,
                f"face {held} is being captured; wait for it to finish",
            )
        self._declared = face
        self._declared_fresh = True
        return DeclareResult(face, DeclareStatus.PENDING)

    def gap(self, t: float, events: list[ProgressEvent]) -> None:
        """Samples were lost (the detector has been reset): a hold treats it as a bump."""
        if self.state is PoseState.CAPTURING and self.hold is not None:
            self.hold.break_run()
            if self._bump_start is None:
                self._bump_start = self.hold.t_end if self.hold.stats.n else self.hold.t_start
        else:
            self._set_state(PoseState.MOVING, None, t, events)

    def advance(
        self, judged: JudgedSamples, events: list[ProgressEvent], finished: list[Hold]
    ) -> None:
        """Walk a block's released samples; completed holds are appended to finished."""
        self._apply_declaration(float(judged.t[0]))
        still = judged.still
        edges = np.flatnonzero(still[1:] != still[:-1]) + 1
        self._run(BlockPass(judged, events, finished, edges))

    # --------------------------------------------------------------- internals
    def _apply_declaration(self, t0: float) -> None:
        # The settle time counts from the first sample after the declaration.
        if not self._declared_fresh:
            return
        self._declared_fresh = False
        if self.state in (PoseState.STILL, PoseState.CAPTURED):
            self.state = PoseState.SETTLING
            self._settle_start = t0
        elif self.state is PoseState.SETTLING:
            self._settle_start = max(self._settle_start, t0)

    def _set_state(
        self,
        state: PoseState,
        face: int | None,
        t: float,
        events: list[ProgressEvent],
        fraction: float = 0.0,
    ) -> None:
        if state is self.state and face == self._state_face:
            return
        self.state = state
        self._state_face = face
        events.append(PoseUpdate(self.device_id, t, state, face, fraction))

    def _run(self, ps: BlockPass) -> None:
        judged, events = ps.judged, ps.events
        still = judged.still
        t = judged.t
        n = len(judged)
        cfg = self.config
        i = 0
        while i < n:
            state = self.state
            if state is PoseState.MOVING:
                if still[i]:
                    self._settle_start = float(t[i])
                    self._set_state(PoseState.SETTLING, None, float(t[i]), events)
                else:
                    i = ps.run_end(i)
            elif state is PoseState.SETTLING:
                if not still[i]:
                    self._set_state(PoseState.MOVING, None, float(t[i]), events)
                    continue
                end = ps.run_end(i)
                due = self._settle_start + cfg.settle_s
                j = i + int(np.searchsorted(t[i:end], due, side="left"))
                if j >= end:
                    i = end
                else:
                    self._decide(judged, j, events)
                    i = j
            elif state is PoseState.CAPTURING:
                i = self._hold_step(ps, i)
            elif still[i]:  # CAPTURED or STILL: wait for movement
                i = ps.run_end(i)
            else:
                self._set_state(PoseState.MOVING, None, float(t[i]), events)

    def _hold_step(self, ps: BlockPass, i: int) -> int:
        """Advance the capture from sample i; returns the next sample to look at."""
        hold = self.hold
        assert hold is not None
        cfg = self.config
        judged, events = ps.judged, ps.events
        still = judged.still
        t = judged.t
        n = len(judged)
        if self._bump_start is None:
            if not still[i]:
                self._bump_start = float(t[i])
                hold.break_run()
                return i
            stop = min(ps.run_end(i), i + self.hold_n - hold.stats.n)
            hold.accept(judged.rows[i:stop, CAPTURE_CHANNELS], float(t[i]), float(t[stop - 1]))
            if hold.stats.n >= self.hold_n:
                self._finish(hold, events, ps.finished)
            elif hold.t_end - self._last_progress_t >= cfg.progress_interval_s:
                self._last_progress_t = hold.t_end
                fraction = hold.stats.n / self.hold_n
                events.append(
                    PoseUpdate(self.device_id, hold.t_end, PoseState.CAPTURING, hold.face, fraction)
                )
            return stop
        # Inside a disturbance: its samples never reach the means.
        if not still[i]:
            k = ps.run_end(i)
            hold.excluded += k - i
            if k == n and float(t[n - 1]) - self._bump_start > cfg.bump_max_s:
                self._abort_hold()
                self._set_state(PoseState.MOVING, None, float(t[n - 1]), events)
            return k
        too_long = float(t[i]) - self._bump_start > cfg.bump_max_s
        tilted = angle_deg(judged.gravity[i], hold.reference) > cfg.bump_max_tilt_deg
        if too_long or tilted:
            # The fixture may not be in the pose the hold started in: start over.
            self._abort_hold()
            self._settle_start = float(t[i])
            self._set_state(PoseState.SETTLING, None, float(t[i]), events)
        else:
            self._bump_start = None
        return i

    def _abort_hold(self) -> None:
        self.hold = None
        self._bump_start = None

    def _start_hold(
        self, face: int, judged: JudgedSamples, j: int, angle: float, events: list[ProgressEvent]
    ) -> None:
        self._hold_counter += 1
        t0 = float(judged.t[j])
        self.hold = Hold(self._hold_counter, face, t0, judged.gravity[j].copy(), angle)
        self._bump_start = None
        self.current_face = face
        self._last_progress_t = t0
        self._set_state(PoseState.CAPTURING, face, t0, events)

    def _finish(self, hold: Hold, events: list[ProgressEvent], finished: list[Hold]) -> None:
        finished.append(hold)
        self.captured_faces.add(hold.face)
        self.captured_gravity[hold.face] = hold.stats.mean[ACCEL].copy()
        self._last_gravity = hold.stats.mean[ACCEL].copy()
        self._last_face = hold.face
        # The capture's gyro mean is the bias estimate; the stillness rate test
        # subtracts it from now on.
        self.gyro_bias = hold.stats.mean[GYRO].copy()
        self.bias_known = True
        self.hold = None
        self._set_state(PoseState.CAPTURED, hold.face, hold.t_end, events, 1.0)

    def _decide(self, judged: JudgedSamples, j: int, events: list[ProgressEvent]) -> None:
        """The fixture has settled at sample j: capture, refuse, or just wait."""
        cfg = self.config
        g = judged.gravity[j]
        t = float(judged.t[j])
        if self.mounting is None:
            self._decide_unmounted(judged, j, events)
            return
        face, residual = self.fixture.down_face(g, self.mounting)
        if cfg.mode is SegmenterMode.TRIGGERED:
            declared = self._declared
            if declared is None:
                self._set_state(PoseState.STILL, None, t, events)
                return
            self._declared = None
            down = -(self.mounting @ g)
            angle = angle_deg(down, self.fixture.normal(declared))
            code: RefusalCode | None = None
            if declared in self.captured_faces:
                code, reason = RefusalCode.ALREADY_CAPTURED, f"face {declared} is already captured"
            elif residual > cfg.face_match_max_deg:
                code = RefusalCode.NOT_ON_A_FACE
                reason = (
                    f"gravity is {residual:.1f} deg from the nearest face normal "
                    f"(limit {cfg.face_match_max_deg} deg)"
                )
            elif face != declared:
                code = RefusalCode.WRONG_FACE
                reason = (
                    f"declared face {declared} but gravity says face {face} is down "
                    f"({angle:.1f} deg from face {declared}'s normal)"
                )
            if code is not None:
                events.append(FaceRefused(self.device_id, t, declared, code, reason, face, angle))
                self._set_state(PoseState.STILL, None, t, events)
                return
            self._start_hold(declared, judged, j, residual, events)
            return
        if residual > cfg.face_match_max_deg:
            self._set_state(PoseState.STILL, None, t, events)
            return
        if (
            self._last_gravity is not None
            and angle_deg(g, self._last_gravity) <= cfg.pose_change_deg
        ):
            # Peng et al. 2022 III-B: no pose change since the last captured face.
            self.current_face = self._last_face
            self._set_state(PoseState.CAPTURED, self._last_face, t, events, 1.0)
            return
        self.current_face = face
        if face in self.captured_faces:
            self._set_state(PoseState.CAPTURED, face, t, events, 1.0)
            return
        self._start_hold(face, judged, j, residual, events)

    # ------------------------------------------------------ before the mounting is known
    def _same_pose(self, g: FloatArray) -> int | None:
        """The captured label whose gravity (sensor frame) g matches, if any."""
        for label, seen in self.captured_gravity.items():
            if angle_deg(g, seen) <= self.config.face_match_max_deg:
                return label
        return None

    def _decide_unmounted(self, judged: JudgedSamples, j: int, events: list[ProgressEvent]) -> None:
        """As `_decide`, with the face unknown: a pose is new or one already captured."""
        cfg = self.config
        g = judged.gravity[j]
        t = float(judged.t[j])
        seen = self._same_pose(g)
        if cfg.mode is SegmenterMode.TRIGGERED:
            declared = self._declared
            if declared is None:
                self._set_state(PoseState.STILL, None, t, events)
                return
            self._declared = None
            code: RefusalCode | None = None
            if declared in self.captured_faces:
                code, reason = RefusalCode.ALREADY_CAPTURED, f"face {declared} is already captured"
            elif seen is not None:
                code = RefusalCode.WRONG_FACE
                reason = (
                    f"declared face {declared} but gravity says face {seen} is down "
                    "(the pose it was captured in)"
                )
            if code is not None:
                events.append(
                    FaceRefused(self.device_id, t, declared, code, reason, seen, math.nan)
                )
                self._set_state(PoseState.STILL, None, t, events)
                return
            self._start_hold(declared, judged, j, math.nan, events)
            return
        if seen is not None:
            self.current_face = seen
            self._set_state(PoseState.CAPTURED, seen, t, events, 1.0)
            return
        self._provisional += 1
        self._start_hold(-self._provisional, judged, j, math.nan, events)

    def relabel(self, mounting: FloatArray, labels: dict[int, int]) -> None:
        """The mounting is known: provisional labels become the faces in `labels`."""
        self.mounting = mounting

        def name(label: int | None) -> int | None:
            return labels.get(label, label) if label is not None else None

        self.captured_faces = {labels.get(f, f) for f in self.captured_faces}
        self.captured_gravity = {labels.get(f, f): g for f, g in self.captured_gravity.items()}
        self._last_face = name(self._last_face)
        self.current_face = name(self.current_face)
        self._state_face = name(self._state_face)
        if self.hold is not None and self.hold.face < 0:
            self.hold.face, self.hold.angle_deg = self.fixture.down_face(
                self.hold.reference, mounting
            )
