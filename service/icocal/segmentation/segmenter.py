"""FaceSegmenter: one device's sample stream in, face captures and events out.

Pure streaming logic: no I/O, no clock (all times are the samples' own), all
state in plain attributes so the object pickles into and out of a worker
process. Work per block is a handful of numpy calls plus a Python loop over
state *changes* (run boundaries), never over samples.

This module wires the parts together: the stillness detector judges each
sample (stillness.py), the pose machine turns the verdicts into holds and pose
events (pose_machine.py, hold.py), and the magnetometer buffer feeds the
coverage reservoir (mag_buffer.py, coverage.py).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from types import MappingProxyType

import numpy as np
from numpy.typing import NDArray

from icocal.geometry import Icosahedron
from icocal.samples import SampleBlock
from icocal.segmentation.config import SegmenterConfig, SegmenterMode
from icocal.segmentation.coverage import MagCoverage, MagReservoir
from icocal.segmentation.errors import SegmentationError
from icocal.segmentation.events import (
    Complete,
    CoverageUpdate,
    DeclareResult,
    FaceCapture,
    FaceCaptured,
    PoseState,
    ProgressEvent,
)
from icocal.segmentation.hold import Hold
from icocal.segmentation.inputs import check_block, check_mounting, merge_blocks
from icocal.segmentation.mag_buffer import MAG_BATCH, MagBuffer
from icocal.segmentation.pose_machine import PoseMachine
from icocal.segmentation.stillness import StillnessDetector
from icocal.segmentation.transitions import GyroTransition, TransitionBuffer, TransitionCounts
from icocal.vocabulary import FACE_COUNT

__all__ = ["MAG_BATCH", "FaceSegmenter"]

FloatArray = NDArray[np.float64]


def _angle(accel: FloatArray, mounting: FloatArray, normal: FloatArray) -> float:
    """Degrees between the measured down direction (fixture frame) and a face normal."""
    down = -(mounting @ accel)
    c = float(down @ normal) / float(np.linalg.norm(down))
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


class FaceSegmenter:
    """Streaming pose segmentation and face capture for one device."""

    def __init__(
        self,
        config: SegmenterConfig | None = None,
        *,
        fixture: Icosahedron | None = None,
        mounting: FloatArray | None = None,
        mounting_unknown: bool = False,
    ) -> None:
        """mounting maps the sensor frame into the fixture frame (None: identity).

        mounting_unknown: the mounting is to be found during the session (see
        `set_mounting`); until then holds are told apart by their gravity directions
        in the sensor's frame, and auto-mode captures carry provisional negative labels.
        """
        self.config = config if config is not None else SegmenterConfig()
        fixture = fixture if fixture is not None else Icosahedron()
        if self.config.face_numbering is not None:
            fixture = fixture.with_numbering(self.config.face_numbering)
        self.fixture = fixture
        self.mounting: FloatArray | None = None if mounting_unknown else check_mounting(mounting)
        self._neighbours = {f: fixture.neighbours(f) for f in range(1, FACE_COUNT + 1)}
        self._device_id: str | None = None
        self._rate = 0.0
        self._detector: StillnessDetector | None = None
        self._pose = PoseMachine(self.config, fixture, self.mounting)
        self._captures: dict[int, FaceCapture] = {}
        self._mag = MagBuffer(
            MagReservoir(
                self.config.mag_nside,
                self.config.mag_keep_per_cell,
                self.config.mag_cell_min_samples,
                np.asarray(self.config.mag_center_ut, dtype=np.float64),
                self.config.seed,
            )
        )
        self._transitions = TransitionBuffer(self.config.transition_max_s)
        self._mag_unreported = 0  # samples since the last coverage report
        self._filled_reported = 0
        self._complete_sent = False
        self._last_t = math.nan
        self._released_t = -math.inf

    # ----------------------------------------------------------------- queries
    @property
    def state(self) -> PoseState:
        return self._pose.state

    @property
    def current_face(self) -> int | None:
        """Face the fixture rests (or last rested) on, when known."""
        return self._pose.current_face

    @property
    def captures(self) -> Mapping[int, FaceCapture]:
        return MappingProxyType(dict(self._captures))

    @property
    def mounting_known(self) -> bool:
        return self.mounting is not None

    @property
    def coverage(self) -> MagCoverage:
        return self._mag.coverage()

    @property
    def coverage_cells(self) -> NDArray[np.bool_]:
        """Per equal-area cell (HEALPix RING order), whether it counts as covered."""
        return self._mag.filled_cells()

    def mag_samples(self) -> FloatArray:
        """Kept magnetometer samples of the whole run, (M, 3) uT, in time order."""
        return self._mag.samples()

    def transitions(self) -> tuple[GyroTransition, ...]:
        """The gyroscope's samples between consecutive captures, in time order."""
        return tuple(self._transitions.kept)

    @property
    def transition_counts(self) -> TransitionCounts:
        """Spans between consecutive captures that were not kept, and why."""
        return self._transitions.counts

    @property
    def gyro_bias(self) -> FloatArray | None:
        """Gyro mean of the latest capture (rad/s), None before the first one."""
        return self._pose.gyro_bias.copy() if self._pose.bias_known else None

    @property
    def is_complete(self) -> bool:
        cfg = self.config
        return (
            len(self._pose.captured_faces) >= cfg.required_faces
            and self.coverage.fraction >= cfg.mag_coverage_required
        )

    @property
    def next_face(self) -> int | None:
        """An uncaptured neighbour of the current face (one roll over an edge away).

        Among several, the one with the fewest uncaptured neighbours of its own
        (Warnsdorff's rule, which avoids stranding faces); with none, the
        uncaptured face whose normal is nearest.
        """
        todo = set(range(1, FACE_COUNT + 1)) - self._pose.captured_faces
        if not todo or self.mounting is None:
            return None
        here = self._pose.current_face
        if here is None:
            return min(todo)
        if here not in self._neighbours:
            # A provisional label (a pose held before the mounting is known): which
            # face it is, and so its neighbours, is not known yet.
            return None
        near = [f for f in self._neighbours[here] if f in todo]
        if near:
            return min(near, key=lambda f: (sum(g in todo for g in self._neighbours[f]), f))
        normal = self.fixture.normal(here)
        return max(sorted(todo), key=lambda f: float(self.fixture.normal(f) @ normal))

    # ---------------------------------------------------------------- commands
    def declare_face(self, face: int) -> DeclareResult:
        """Triggered mode: the operator says face is placed now.

        The check against gravity happens once the fixture has settled (a
        FaceRefused event reports a mismatch); immediate refusals are returned.
        """
        if self.config.mode is not SegmenterMode.TRIGGERED:
            raise SegmentationError(
                "declare_face needs SegmenterConfig(mode=SegmenterMode.TRIGGERED)"
            )
        if not isinstance(face, int) or not 1 <= face <= FACE_COUNT:
            raise SegmentationError(f"face number must be an integer 1..{FACE_COUNT}, got {face!r}")
        return self._pose.declare(face)

    def set_mounting(self, mounting: FloatArray) -> dict[int, int]:
        """The mounting is now known: name the faces of the captures made without it.

        Returns provisional label -> face. A provisional capture that lands on no face
        (beyond face_match_max_deg), or on a face captured before it, is dropped: its
        pose counts as uncaptured and is captured again when next held.
        """
        m = check_mounting(mounting)
        labels: dict[int, int] = {}
        captures: dict[int, FaceCapture] = {}
        for label, capture in sorted(self._captures.items(), key=lambda c: c[1].t_start):
            face, residual = self.fixture.down_face(capture.accel.mean, m)
            if label > 0:  # declared (triggered mode): the operator named it
                face = label
                residual = _angle(capture.accel.mean, m, self.fixture.normal(label))
            elif residual > self.config.face_match_max_deg or face in captures:
                continue
            labels[label] = face
            captures[face] = dataclasses.replace(capture, face=face, angle_deg=residual)
        dropped = set(self._captures) - set(labels)
        self._pose.captured_faces -= dropped
        for label in dropped:
            self._pose.captured_gravity.pop(label, None)
        self._captures = captures
        self.mounting = m
        self._pose.relabel(m, labels)
        return labels

    def feed_many(self, blocks: Iterable[SampleBlock]) -> list[ProgressEvent]:
        """Feed a backlog of blocks, merging contiguous ones into one pass.

        The result is the same as feeding them one by one (the verdicts, holds
        and kept magnetometer samples depend only on the samples), except that
        progress and coverage events come at the merged blocks' granularity.
        Per-call overhead dominates small blocks, so a worker that drains its
        queue this way runs several times faster on 50-sample FIFO drains.
        """
        events: list[ProgressEvent] = []
        group: list[SampleBlock] = []
        for block in blocks:
            if group and block.discontinuity:
                events.extend(self.feed(merge_blocks(group)))
                group = []
            group.append(block)
        if group:
            events.extend(self.feed(merge_blocks(group)))
        return events

    def feed(self, block: SampleBlock) -> list[ProgressEvent]:
        """Consume one block; return what happened, in order."""
        check_block(block, self._device_id, self._rate)
        events: list[ProgressEvent] = []
        if self._detector is None:
            self._start(block)
        elif block.discontinuity:
            # Samples were lost: no window may span the gap.
            self._detector.reset()
            self._pose.gap(float(block.t[0]) if len(block) else self._last_t, events)
        detector = self._detector
        assert detector is not None
        self._transitions.add(block.t, block.gyro, block.rate_hz, gap=block.discontinuity)
        if block.mag_t.shape[0]:
            self._mag.add(block.mag_t, block.mag)
            self._mag_unreported += block.mag_t.shape[0]
        finished: list[Hold] = []
        if len(block):
            self._last_t = float(block.t[-1])
            limit_dps = (
                self.config.gyro_rate_limit_dps
                if self._pose.bias_known
                else self.config.gyro_rate_limit_unknown_bias_dps
            )
            judged = detector.push(
                block.t,
                block.accel,
                block.gyro,
                block.temp,
                gyro_bias=self._pose.gyro_bias,
                rate_limit=math.radians(limit_dps),
            )
            if len(judged):
                self._pose.advance(judged, events, finished)
                self._released_t = float(judged.t[-1])
        for hold in finished:
            self._add_hold_mag(hold)
            capture = hold.capture()
            self._transitions.close(capture)
            self._captures[hold.face] = capture
            events.append(
                FaceCaptured(self._dev(), capture.t_end, capture, len(self._pose.captured_faces))
            )
        if len(block):
            self._transitions.judged_until(self._released_t)
        # No current or future hold can use magnetometer chunks older than this.
        hold_now = self._pose.hold
        self._mag.prune(hold_now.t_start if hold_now is not None else self._released_t)
        if finished or self._mag_unreported >= MAG_BATCH:
            self._report_coverage(events)
        return events

    # --------------------------------------------------------------- internals
    def _dev(self) -> str:
        return self._device_id or ""

    def _start(self, block: SampleBlock) -> None:
        cfg = self.config
        self._device_id = block.device_id
        self._rate = float(block.rate_hz)
        self._pose.start(self._dev(), max(2, round(cfg.hold_s * self._rate)))
        half = max(1, round(cfg.window_s * self._rate / 2))
        self._detector = StillnessDetector(half, cfg.accel_var_limit, cfg.gyro_var_limit)

    def _add_hold_mag(self, hold: Hold) -> None:
        """Magnetometer samples inside the hold's accepted runs go into its mag stats."""
        recent = self._mag.recent_since(hold.t_start)
        if recent is not None:
            hold.add_mag(recent[0], recent[1], 1.0 / self._rate)

    def _report_coverage(self, events: list[ProgressEvent]) -> None:
        self._mag_unreported = 0
        coverage = self.coverage
        t = self._last_t
        if coverage.cells_filled != self._filled_reported:
            self._filled_reported = coverage.cells_filled
            events.append(CoverageUpdate(self._dev(), t, coverage))
        if not self._complete_sent and self.is_complete:
            self._complete_sent = True
            faces = tuple(sorted(self._pose.captured_faces))
            events.append(Complete(self._dev(), t, faces, coverage))
