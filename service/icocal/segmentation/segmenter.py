"""FaceSegmenter: one device's sample stream in, face captures and events out.

Pure streaming logic: no I/O, no clock (all times are the samples' own), all
state in plain attributes so the object pickles into and out of a worker
process. Work per block is a handful of numpy calls plus a Python loop over
state *changes* (run boundaries), never over samples.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
from numpy.typing import NDArray

from icocal.geometry import FACE_COUNT, Icosahedron
from icocal.samples import SampleBlock
from icocal.segmentation.config import SegmenterConfig, SegmenterMode
from icocal.segmentation.coverage import MagCoverage, MagReservoir
from icocal.segmentation.events import (
    Complete,
    CoverageUpdate,
    DeclareResult,
    DeclareStatus,
    FaceCapture,
    FaceCaptured,
    FaceRefused,
    PoseState,
    PoseUpdate,
    ProgressEvent,
    RefusalCode,
)
from icocal.segmentation.stats import RunningStats
from icocal.segmentation.stillness import (
    ACCEL,
    CAPTURE_CHANNELS,
    GYRO,
    JudgedSamples,
    StillnessDetector,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

MAG_BATCH = 256  # about 2.5 s of AK8963 samples at 100 Hz (AK8963 datasheet, continuous mode 2)


def _angle_deg(a: FloatArray, b: FloatArray) -> float:
    c = float(a @ b) / (float(np.linalg.norm(a)) * float(np.linalg.norm(b)))
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def _check_mounting(mounting: FloatArray | None) -> FloatArray:
    if mounting is None:
        return np.eye(3)
    m = np.asarray(mounting, dtype=np.float64)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise ValueError(f"mounting must be a finite 3x3 rotation matrix, got shape {m.shape}")
    if not np.allclose(m.T @ m, np.eye(3), atol=1e-6) or np.linalg.det(m) < 0:
        raise ValueError("mounting must be a proper rotation (orthonormal, determinant +1)")
    return m


@dataclass
class _Hold:
    """A capture being accumulated."""

    ident: int
    face: int
    t_start: float
    reference: FloatArray  # windowed gravity when the hold started (sensor frame)
    angle_deg: float
    stats: RunningStats = field(default_factory=lambda: RunningStats(7))
    mag: RunningStats = field(default_factory=lambda: RunningStats(3))
    t_end: float = math.nan
    excluded: int = 0
    # Times (first, last) of the runs of samples that went into the means; the
    # magnetometer samples falling inside them are added when the hold ends.
    runs: list[list[float]] = field(default_factory=list)
    run_open: bool = False

    def capture(self) -> FaceCapture:
        return FaceCapture(
            face=self.face,
            n=self.stats.n,
            t_start=self.t_start,
            t_end=self.t_end,
            accel=self.stats.result(ACCEL),
            gyro=self.stats.result(GYRO),
            mag=self.mag.result(),
            temp=self.stats.result(slice(6, 7)),
            excluded=self.excluded,
            angle_deg=self.angle_deg,
        )


@dataclass
class _Pass:
    """One block's released samples and what the state machine made of them."""

    judged: JudgedSamples
    events: list[ProgressEvent]
    finished: list[_Hold]
    edges: IntArray  # indices where the stillness verdict changes

    def run_end(self, i: int) -> int:
        """First index after i whose verdict differs from sample i's (or n)."""
        k = int(np.searchsorted(self.edges, i, side="right"))
        return int(self.edges[k]) if k < self.edges.shape[0] else len(self.judged)


def _merge(blocks: list[SampleBlock]) -> SampleBlock:
    """One block holding consecutive blocks' samples (the first one's gap flag)."""
    if len(blocks) == 1:
        return blocks[0]
    first = blocks[0]
    for b in blocks[1:]:
        if b.device_id != first.device_id or b.rate_hz != first.rate_hz:
            raise ValueError(
                f"feed_many got blocks of {first.device_id!r} at {first.rate_hz} Hz and of "
                f"{b.device_id!r} at {b.rate_hz} Hz; one segmenter serves one device"
            )
    return SampleBlock(
        first.device_id,
        np.concatenate([b.t for b in blocks]),
        np.concatenate([b.accel for b in blocks]),
        np.concatenate([b.gyro for b in blocks]),
        np.concatenate([b.temp for b in blocks]),
        np.concatenate([b.mag_t for b in blocks]),
        np.concatenate([b.mag for b in blocks]),
        first.first_index,
        first.rate_hz,
        discontinuity=first.discontinuity,
    )


class FaceSegmenter:
    """Streaming pose segmentation and face capture for one device."""

    def __init__(
        self,
        config: SegmenterConfig | None = None,
        *,
        fixture: Icosahedron | None = None,
        mounting: FloatArray | None = None,
    ) -> None:
        self.config = config if config is not None else SegmenterConfig()
        fixture = fixture if fixture is not None else Icosahedron()
        if self.config.face_numbering is not None:
            fixture = fixture.with_numbering(self.config.face_numbering)
        self.fixture = fixture
        self.mounting = _check_mounting(mounting)
        self._neighbours = {f: fixture.neighbours(f) for f in range(1, FACE_COUNT + 1)}
        self._device_id: str | None = None
        self._rate = 0.0
        self._hold_n = 0
        self._detector: StillnessDetector | None = None
        self._state = PoseState.MOVING
        self._state_face: int | None = None
        self._settle_start = 0.0
        self._hold: _Hold | None = None
        self._hold_counter = 0
        self._bump_start: float | None = None
        self._last_progress_t = -math.inf
        self._captures: dict[int, FaceCapture] = {}
        self._captured_faces: set[int] = set()
        self._last_gravity: FloatArray | None = None
        self._last_face: int | None = None
        self._current_face: int | None = None
        self._gyro_bias = np.zeros(3)
        self._bias_known = False
        self._declared: int | None = None
        self._declared_fresh = False
        # Recent magnetometer chunks (time, vectors), kept while a hold might need them.
        self._mag_recent: list[tuple[FloatArray, FloatArray]] = []
        self._mag = MagReservoir(
            self.config.mag_nside,
            self.config.mag_keep_per_cell,
            self.config.mag_cell_min_samples,
            np.asarray(self.config.mag_center_ut, dtype=np.float64),
            self.config.seed,
        )
        # Magnetometer samples wait here and enter the reservoir in batches of
        # MAG_BATCH: per-call numpy overhead, not arithmetic, dominates small blocks.
        self._mag_batch: list[tuple[FloatArray, FloatArray]] = []
        self._mag_batch_n = 0
        self._mag_unreported = 0  # samples since the last coverage report
        self._filled_reported = 0
        self._complete_sent = False
        self._last_t = math.nan
        self._released_t = -math.inf

    # ----------------------------------------------------------------- queries
    @property
    def state(self) -> PoseState:
        return self._state

    @property
    def current_face(self) -> int | None:
        """Face the fixture rests (or last rested) on, when known."""
        return self._current_face

    @property
    def captures(self) -> Mapping[int, FaceCapture]:
        return MappingProxyType(dict(self._captures))

    @property
    def coverage(self) -> MagCoverage:
        self._flush_mag()
        return self._mag.coverage()

    def mag_samples(self) -> FloatArray:
        """Kept magnetometer samples of the whole run, (M, 3) uT, in time order."""
        self._flush_mag()
        return self._mag.samples()[1]

    @property
    def gyro_bias(self) -> FloatArray | None:
        """Gyro mean of the latest capture (rad/s), None before the first one."""
        return self._gyro_bias.copy() if self._bias_known else None

    @property
    def is_complete(self) -> bool:
        cfg = self.config
        return (
            len(self._captured_faces) >= cfg.required_faces
            and self.coverage.fraction >= cfg.mag_coverage_required
        )

    @property
    def next_face(self) -> int | None:
        """An uncaptured neighbour of the current face (one roll over an edge away).

        Among several, the one with the fewest uncaptured neighbours of its own
        (Warnsdorff's rule, which avoids stranding faces); with none, the
        uncaptured face whose normal is nearest.
        """
        todo = set(range(1, FACE_COUNT + 1)) - self._captured_faces
        if not todo:
            return None
        here = self._current_face
        if here is None:
            return min(todo)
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
            raise ValueError("declare_face needs SegmenterConfig(mode=SegmenterMode.TRIGGERED)")
        if not isinstance(face, int) or not 1 <= face <= FACE_COUNT:
            raise ValueError(f"face number must be an integer 1..20, got {face!r}")
        if face in self._captured_faces:
            return DeclareResult(
                face,
                DeclareStatus.REFUSED,
                RefusalCode.ALREADY_CAPTURED,
                f"face {face} is already captured",
            )
        if self._state is PoseState.CAPTURING:
            held = self._hold.face if self._hold is not None else None
            return DeclareResult(
                face,
                DeclareStatus.REFUSED,
                RefusalCode.CAPTURE_IN_PROGRESS,
                f"face {held} is being captured; wait for it to finish",
            )
        self._declared = face
        self._declared_fresh = True
        return DeclareResult(face, DeclareStatus.PENDING)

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
                events.extend(self.feed(_merge(group)))
                group = []
            group.append(block)
        if group:
            events.extend(self.feed(_merge(group)))
        return events

    def feed(self, block: SampleBlock) -> list[ProgressEvent]:
        """Consume one block; return what happened, in order."""
        self._check_block(block)
        events: list[ProgressEvent] = []
        if self._detector is None:
            self._start(block)
        elif block.discontinuity:
            self._gap(events, float(block.t[0]) if len(block) else self._last_t)
        detector = self._detector
        assert detector is not None
        if block.mag_t.shape[0]:
            self._mag_batch.append((block.mag_t, block.mag))
            self._mag_batch_n += block.mag_t.shape[0]
            self._mag_unreported += block.mag_t.shape[0]
            self._mag_recent.append((block.mag_t, block.mag))
        finished: list[_Hold] = []
        if len(block):
            self._last_t = float(block.t[-1])
            limit_dps = (
                self.config.gyro_rate_limit_dps
                if self._bias_known
                else self.config.gyro_rate_limit_unknown_bias_dps
            )
            judged = detector.push(
                block.t,
                block.accel,
                block.gyro,
                block.temp,
                gyro_bias=self._gyro_bias,
                rate_limit=math.radians(limit_dps),
            )
            if len(judged):
                self._apply_declaration(float(judged.t[0]))
                still = judged.still
                edges = np.flatnonzero(still[1:] != still[:-1]) + 1
                self._run(_Pass(judged, events, finished, edges))
                self._released_t = float(judged.t[-1])
        for hold in finished:
            self._add_hold_mag(hold)
            capture = hold.capture()
            self._captures[hold.face] = capture
            events.append(
                FaceCaptured(self._dev(), capture.t_end, capture, len(self._captured_faces))
            )
        self._prune_mag_recent()
        if finished or self._mag_unreported >= MAG_BATCH:
            self._report_coverage(events)
        return events

    # --------------------------------------------------------------- internals
    def _dev(self) -> str:
        return self._device_id or ""

    def _check_block(self, block: SampleBlock) -> None:
        if not (math.isfinite(block.rate_hz) and block.rate_hz > 0):
            raise ValueError(f"block rate_hz must be positive, got {block.rate_hz}")
        if self._device_id is not None:
            if block.device_id != self._device_id:
                raise ValueError(
                    f"this segmenter belongs to device {self._device_id!r}, "
                    f"got a block of {block.device_id!r}"
                )
            if abs(block.rate_hz - self._rate) > 1e-9 * self._rate:
                raise ValueError(
                    f"device {self._device_id!r}: rate changed from {self._rate} Hz to "
                    f"{block.rate_hz} Hz; start a new segmenter"
                )
        total = float(block.accel.sum() + block.gyro.sum() + block.temp.sum() + block.mag.sum())
        if not math.isfinite(total):
            raise ValueError(f"device {block.device_id!r}: block has non-finite samples")

    def _start(self, block: SampleBlock) -> None:
        cfg = self.config
        self._device_id = block.device_id
        self._rate = float(block.rate_hz)
        self._hold_n = max(2, round(cfg.hold_s * self._rate))
        half = max(1, round(cfg.window_s * self._rate / 2))
        self._detector = StillnessDetector(half, cfg.accel_var_limit, cfg.gyro_var_limit)

    def _gap(self, events: list[ProgressEvent], t: float) -> None:
        """Samples were lost: no window spans the gap; a hold treats it as a bump."""
        assert self._detector is not None
        self._detector.reset()
        if self._state is PoseState.CAPTURING and self._hold is not None:
            self._hold.run_open = False
            if self._bump_start is None:
                self._bump_start = self._hold.t_end if self._hold.stats.n else self._hold.t_start
        else:
            self._set_state(PoseState.MOVING, None, t, events)

    def _apply_declaration(self, t0: float) -> None:
        if not self._declared_fresh:
            return
        self._declared_fresh = False
        if self._state in (PoseState.STILL, PoseState.CAPTURED):
            self._state = PoseState.SETTLING
            self._settle_start = t0
        elif self._state is PoseState.SETTLING:
            self._settle_start = max(self._settle_start, t0)

    def _set_state(
        self,
        state: PoseState,
        face: int | None,
        t: float,
        events: list[ProgressEvent],
        fraction: float = 0.0,
    ) -> None:
        if state is self._state and face == self._state_face:
            return
        self._state = state
        self._state_face = face
        events.append(PoseUpdate(self._dev(), t, state, face, fraction))

    def _run(self, ps: _Pass) -> None:
        judged, events = ps.judged, ps.events
        still = judged.still
        t = judged.t
        n = len(judged)
        cfg = self.config
        i = 0
        while i < n:
            state = self._state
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

    def _hold_step(self, ps: _Pass, i: int) -> int:
        """Advance the capture from sample i; returns the next sample to look at."""
        hold = self._hold
        assert hold is not None
        cfg = self.config
        judged, events = ps.judged, ps.events
        still = judged.still
        t = judged.t
        n = len(judged)
        if self._bump_start is None:
            if not still[i]:
                self._bump_start = float(t[i])
                hold.run_open = False
                return i
            stop = min(ps.run_end(i), i + self._hold_n - hold.stats.n)
            hold.stats.add(judged.rows[i:stop, CAPTURE_CHANNELS])
            hold.t_end = float(t[stop - 1])
            if hold.run_open:
                hold.runs[-1][1] = hold.t_end
            else:
                hold.runs.append([float(t[i]), hold.t_end])
                hold.run_open = True
            if hold.stats.n >= self._hold_n:
                self._finish(hold, events, ps.finished)
            elif hold.t_end - self._last_progress_t >= cfg.progress_interval_s:
                self._last_progress_t = hold.t_end
                fraction = hold.stats.n / self._hold_n
                events.append(
                    PoseUpdate(self._dev(), hold.t_end, PoseState.CAPTURING, hold.face, fraction)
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
        tilted = _angle_deg(judged.gravity[i], hold.reference) > cfg.bump_max_tilt_deg
        if too_long or tilted:
            # The fixture may not be in the pose the hold started in: start over.
            self._abort_hold()
            self._settle_start = float(t[i])
            self._set_state(PoseState.SETTLING, None, float(t[i]), events)
        else:
            self._bump_start = None
        return i

    def _abort_hold(self) -> None:
        self._hold = None
        self._bump_start = None

    def _start_hold(
        self, face: int, judged: JudgedSamples, j: int, angle: float, events: list[ProgressEvent]
    ) -> None:
        self._hold_counter += 1
        t0 = float(judged.t[j])
        self._hold = _Hold(self._hold_counter, face, t0, judged.gravity[j].copy(), angle)
        self._bump_start = None
        self._current_face = face
        self._last_progress_t = t0
        self._set_state(PoseState.CAPTURING, face, t0, events)

    def _finish(self, hold: _Hold, events: list[ProgressEvent], finished: list[_Hold]) -> None:
        finished.append(hold)
        self._captured_faces.add(hold.face)
        self._last_gravity = hold.stats.mean[ACCEL].copy()
        self._last_face = hold.face
        self._gyro_bias = hold.stats.mean[GYRO].copy()
        self._bias_known = True
        self._hold = None
        self._set_state(PoseState.CAPTURED, hold.face, hold.t_end, events, 1.0)

    def _decide(self, judged: JudgedSamples, j: int, events: list[ProgressEvent]) -> None:
        """The fixture has settled at sample j: capture, refuse, or just wait."""
        cfg = self.config
        g = judged.gravity[j]
        t = float(judged.t[j])
        face, residual = self.fixture.down_face(g, self.mounting)
        if cfg.mode is SegmenterMode.TRIGGERED:
            declared = self._declared
            if declared is None:
                self._set_state(PoseState.STILL, None, t, events)
                return
            self._declared = None
            down = -(self.mounting @ g)
            angle = _angle_deg(down, self.fixture.normal(declared))
            code: RefusalCode | None = None
            if declared in self._captured_faces:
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
                events.append(FaceRefused(self._dev(), t, declared, code, reason, face, angle))
                self._set_state(PoseState.STILL, None, t, events)
                return
            self._start_hold(declared, judged, j, residual, events)
            return
        if residual > cfg.face_match_max_deg:
            self._set_state(PoseState.STILL, None, t, events)
            return
        if (
            self._last_gravity is not None
            and _angle_deg(g, self._last_gravity) <= cfg.pose_change_deg
        ):
            # Peng et al. 2022 III-B: no pose change since the last captured face.
            self._current_face = self._last_face
            self._set_state(PoseState.CAPTURED, self._last_face, t, events, 1.0)
            return
        self._current_face = face
        if face in self._captured_faces:
            self._set_state(PoseState.CAPTURED, face, t, events, 1.0)
            return
        self._start_hold(face, judged, j, residual, events)

    def _add_hold_mag(self, hold: _Hold) -> None:
        """Magnetometer samples inside the hold's accepted runs go into its mag stats."""
        chunks = [c for c in self._mag_recent if c[0].shape[0] and c[0][-1] >= hold.t_start]
        if not chunks:
            return
        t = np.concatenate([c[0] for c in chunks])
        mag = np.concatenate([c[1] for c in chunks])
        period = 1.0 / self._rate
        inside = np.zeros(t.shape[0], dtype=bool)
        for first, last in hold.runs:  # a few runs per hold (one more per bump)
            inside |= (t >= first) & (t < last + period)
        hold.mag.add(mag[inside])

    def _prune_mag_recent(self) -> None:
        """Drop chunks no current or future hold can use (bounds this buffer)."""
        keep_from = self._hold.t_start if self._hold is not None else self._released_t
        recent = self._mag_recent
        drop = 0
        while drop < len(recent) and (
            recent[drop][0].shape[0] == 0 or recent[drop][0][-1] < keep_from
        ):
            drop += 1
        if drop:
            del recent[:drop]

    def _flush_mag(self) -> None:
        if not self._mag_batch:
            return
        if len(self._mag_batch) == 1:
            t, mag = self._mag_batch[0]
        else:
            t = np.concatenate([b[0] for b in self._mag_batch])
            mag = np.concatenate([b[1] for b in self._mag_batch])
        self._mag.add(t, mag)
        self._mag_batch = []
        self._mag_batch_n = 0

    def _report_coverage(self, events: list[ProgressEvent]) -> None:
        self._mag_unreported = 0
        coverage = self.coverage
        t = self._last_t
        if coverage.cells_filled != self._filled_reported:
            self._filled_reported = coverage.cells_filled
            events.append(CoverageUpdate(self._dev(), t, coverage))
        if not self._complete_sent and self.is_complete:
            self._complete_sent = True
            faces = tuple(sorted(self._captured_faces))
            events.append(Complete(self._dev(), t, faces, coverage))
