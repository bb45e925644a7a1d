"""The collection phase of one session: from subscribed queues to each device's fit inputs.

Each poll drains the devices' block queues (fed by the bus threads), sends the
blocks to the session's segmenters in a worker process (`ProcessActor` hosting a
`SessionTracker`), and turns what comes back into events and stored face captures,
until every device has collected or failed.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Awaitable, Callable, MutableMapping
from datetime import UTC, datetime
from typing import Any

from icocal.daemon.acquisition import BlockSource
from icocal.daemon.bench import HardwareBench, OperatorSession
from icocal.daemon.sessions.events import (
    CoverageEvent,
    DeviceEvent,
    FaceEvent,
    FaceStatistics,
    PoseEvent,
    RefusedEvent,
)
from icocal.daemon.sessions.model import (
    CalibrationSession,
    DeviceRun,
    DeviceState,
    SessionSpec,
)
from icocal.daemon.sessions.tracker import DeviceView, FitInputs, FloatArray, SessionTracker
from icocal.daemon.workers import ProcessActor
from icocal.hardware.config import DLPF_BANDWIDTH_HZ
from icocal.segmentation import (
    ChannelStats,
    Complete,
    FaceCapture,
    FaceCaptured,
    FaceRefused,
    PoseUpdate,
    ProgressEvent,
    SegmenterConfig,
    SegmenterMode,
)
from icocal.settings import Settings
from icocal.store import FaceCapture as StoredCapture
from icocal.store import Registry

POLL_INTERVAL_S = 0.1  # how often a session hands its queued blocks to the segmenters
POSE_EVENT_INTERVAL_S = 0.25  # at most 4 pose events per second per device (SSE budget)
# A segmenter call that takes longer than this has hung: the actor is killed and
# restarted from its snapshot (one poll's blocks take milliseconds).
SEGMENTER_CALL_TIMEOUT_S = 60.0


def configured_mountings(settings: Settings, devices: list[str]) -> dict[str, FloatArray | None]:
    """Each device's configured mounting (`[[hardware.mountings]]`), None to find it."""
    configured = {m.slot: m.matrix() for m in settings.hardware.mountings}
    return {dev: configured.get(dev) for dev in devices}


def _capture_stats(capture: FaceCapture) -> dict[str, Any]:
    def ch(stats: ChannelStats) -> dict[str, Any]:
        return {
            "mean": [float(v) for v in stats.mean],
            "std_error": [float(v) if math.isfinite(v) else None for v in stats.std_error],
            "n": int(stats.n),
        }

    return {
        "face": capture.face,
        "n": capture.n,
        "t_start": capture.t_start,
        "t_end": capture.t_end,
        "excluded": capture.excluded,
        "angle_deg": capture.angle_deg if math.isfinite(capture.angle_deg) else None,
        "accel": ch(capture.accel),
        "gyro": ch(capture.gyro),
        "mag": ch(capture.mag),
        "temp": ch(capture.temp),
    }


class SessionCollection:
    """Collects one session's devices until each has collected or failed."""

    def __init__(
        self,
        session: CalibrationSession,
        *,
        settings: Settings,
        registry: Registry,
        bench: HardwareBench,
        acquisition: BlockSource,
    ) -> None:
        self.session = session
        self.settings = settings
        self.registry = registry
        self.bench = bench
        self.acquisition = acquisition
        # Each device's newest sample time handed to its segmenter (bench clock).
        self._seen_until: dict[str, float] = {}

    async def run(
        self,
        actors: MutableMapping[str, ProcessActor[SessionTracker]],
        mark_collecting: Callable[[], Awaitable[None]],
    ) -> dict[str, FitInputs]:
        """Collect, and return the fit inputs of every device that collected.

        The segmenter actor is in `actors` (by session id) while it runs, for declares;
        `mark_collecting` is awaited once the devices' queues are subscribed.
        """
        session = self.session
        spec = session.spec
        configs = {dev: self._segmenter_config(spec, dev) for dev in session.devices}
        mountings = configured_mountings(self.settings, list(session.devices))
        tracker = SessionTracker(configs, mountings)
        actor: ProcessActor[SessionTracker] = ProcessActor(
            tracker,
            name=f"segmenter-{session.session_id[:8]}",
            snapshot_every=self.settings.workers.snapshot_every,
            call_timeout_s=SEGMENTER_CALL_TIMEOUT_S,
        )
        async with actor:
            actors[session.session_id] = actor
            try:
                for run in session.devices.values():
                    run.queue = self.acquisition.subscribe(run.device_id)
                await mark_collecting()
                operator = self._start_operator()
                deadline = time.monotonic() + spec.timeout_s if spec.timeout_s else None
                while not self._collection_over(operator):
                    if session.cancel_requested:
                        # The cancel itself arrives as CancelledError; this is for
                        # one that a library swallowed on its way.
                        raise asyncio.CancelledError
                    if deadline is not None and time.monotonic() > deadline:
                        self._fail_collecting("timeout", "session timed out")
                        break
                    await asyncio.sleep(POLL_INTERVAL_S)
                    await self._poll(actor)
                    if operator is not None:
                        operator.faces_captured(self._captured_by_all(), self._seen_by_all())
                await self._poll(actor)
                inputs = {}
                for dev, run in session.devices.items():
                    if run.queue is not None:
                        self.acquisition.unsubscribe(run.queue)
                        run.queue = None
                    if run.state is DeviceState.COLLECTED:
                        inputs[dev] = await actor.call(SessionTracker.fit_inputs, dev)
                return inputs
            finally:
                actors.pop(session.session_id, None)
                for run in session.devices.values():  # also when left by an error
                    if run.queue is not None:
                        self.acquisition.unsubscribe(run.queue)
                        run.queue = None

    def _segmenter_config(self, spec: SessionSpec, dev: str) -> SegmenterConfig:
        driver = self.bench.devices[dev]
        wants_mag = "mag" in spec.sensors
        numbering = self.settings.fixture.face_numbering
        return SegmenterConfig(
            mode=SegmenterMode.TRIGGERED if spec.mode == "triggered" else SegmenterMode.AUTO,
            hold_s=spec.hold_s,
            dlpf_bandwidth_hz=DLPF_BANDWIDTH_HZ[driver.config.dlpf_cfg],
            required_faces=spec.faces_required,
            mag_coverage_required=spec.mag_coverage_required if wants_mag else 0.0,
            progress_interval_s=POSE_EVENT_INTERVAL_S,
            face_numbering=tuple(numbering) if numbering is not None else None,
        )

    def _start_operator(self) -> OperatorSession | None:
        """Hand the session to the bench's own operator, if it has one (a simulated bench)."""
        operator = self.bench.operator
        if operator is None:
            return None
        spec = self.session.spec
        return operator.session_started(
            hold_s=spec.hold_s,
            triggered=spec.mode == "triggered",
            magnetometer="mag" in spec.sensors,
        )

    def _captured_by_all(self) -> dict[int, float]:
        """The faces every device still collecting has captured, each with when the
        last of them ended its capture (s, bench clock)."""
        collecting = [r for r in self.session.devices.values() if r.state is DeviceState.COLLECTING]
        if not collecting:
            return {}
        faces = set.intersection(*(set(r.faces) for r in collecting))
        return {f: max(float(r.faces[f]["t_end"]) for r in collecting) for f in sorted(faces)}

    def _seen_by_all(self) -> float:
        """The time up to which every device still collecting has had its samples
        segmented (-inf before each has had some)."""
        collecting = [r for r in self.session.devices.values() if r.state is DeviceState.COLLECTING]
        return min(
            (self._seen_until.get(r.device_id, -math.inf) for r in collecting), default=-math.inf
        )

    def _collection_over(self, operator: OperatorSession | None) -> bool:
        runs = self.session.devices.values()
        collecting = [r for r in runs if r.state is DeviceState.COLLECTING]
        if not collecting:
            return True
        if operator is not None and operator.finished:
            self._fail_collecting(
                "incomplete", "the virtual operator finished before collection did"
            )
            return True
        return False

    def _fail_collecting(self, code: str, why: str) -> None:
        session = self.session
        for run in session.devices.values():
            if run.state is DeviceState.COLLECTING:
                missing = session.spec.faces_required - len(run.faces)
                run.state = DeviceState.FAILED
                run.reason = (
                    f"{code}: {why} ({len(run.faces)} faces, {missing} missing, "
                    f"magnetometer coverage {run.coverage:.0%})"
                )
                if run.mounting is None and run.mounting_status:
                    run.reason += f"; mounting not determined: {run.mounting_status}"
                session.events.append(
                    DeviceEvent(device_id=run.device_id, state=run.state, reason=run.reason)
                )

    async def _poll(self, actor: ProcessActor[SessionTracker]) -> None:
        session = self.session
        blocks = {}
        for dev, run in session.devices.items():
            if run.queue is None or run.state is not DeviceState.COLLECTING:
                continue
            driver = self.bench.devices[dev]
            if driver.status == "faulty":
                run.state = DeviceState.FAILED
                run.reason = f"device_faulty: {driver.fault_reason}"
                session.events.append(
                    DeviceEvent(device_id=dev, state=run.state, reason=run.reason)
                )
                continue
            blocks[dev] = drained = run.queue.drain()
            for block in reversed(drained):
                if len(block):
                    self._seen_until[dev] = float(block.t[-1])
                    break
        if not blocks:
            return
        progress = await actor.call(SessionTracker.feed, blocks)
        if session.cancel_requested:
            raise asyncio.CancelledError  # see the collection loop; nothing more is stored
        for dev, (events, view) in progress.items():
            await self._apply(session.devices[dev], events, view)

    async def _apply(self, run: DeviceRun, events: list[ProgressEvent], view: DeviceView) -> None:
        session = self.session
        run.pose, run.face, run.next_face = view.state, view.face, view.next_face
        run.coverage, run.samples = view.coverage, view.samples
        run.mag_cells = view.mag_cells
        run.mounting, run.mounting_status = view.mounting, view.mounting_status
        if view.failure is not None and run.state is DeviceState.COLLECTING:
            # Its captures no longer fit one rigid mounting: this device stops here,
            # the others go on.
            run.state = DeviceState.FAILED
            run.reason = view.failure
            session.events.append(
                DeviceEvent(device_id=run.device_id, state=run.state, reason=run.reason)
            )
            return
        for event in events:
            if isinstance(event, PoseUpdate):
                run.fraction = event.fraction
                # Only the newest pose matters to a client; it goes out below, rate-limited.
                run.pending_pose = PoseEvent(
                    device_id=run.device_id,
                    state=event.state,
                    face=event.face,
                    fraction=round(event.fraction, 3),
                    next_face=run.next_face,
                )
            elif isinstance(event, FaceCaptured):
                if session.cancel_requested:
                    raise asyncio.CancelledError
                stats = _capture_stats(event.capture)
                # Stored first: a face the API reports as captured survives a crash.
                await asyncio.to_thread(
                    self.registry.add_face_capture,
                    StoredCapture(
                        session.session_id,
                        run.registry_id,
                        event.capture.face,
                        stats,
                        datetime.now(UTC),
                    ),
                )
                run.faces[event.capture.face] = stats
                session.events.append(
                    FaceEvent(
                        device_id=run.device_id,
                        face=event.capture.face,
                        faces_captured=event.faces_captured,
                        next_face=run.next_face,
                        statistics=FaceStatistics.model_validate(stats),
                    )
                )
            elif isinstance(event, FaceRefused):
                session.events.append(
                    RefusedEvent(
                        device_id=run.device_id,
                        face=event.face,
                        code=event.code,
                        reason=event.reason,
                        measured_face=event.measured_face,
                    )
                )
            elif isinstance(event, Complete):
                run.complete = True
        # At most one pose event per device per interval of wall time, state changes
        # included: on a fast-forwarded bench state changes alone come faster than
        # that. Face captures have their own events, so no capture is ever missed.
        now = time.monotonic()
        if run.pending_pose is not None and now - run.last_pose_event >= POSE_EVENT_INTERVAL_S:
            run.last_pose_event = now
            session.events.append(run.pending_pose)
            run.pending_pose = None
        if run.complete and run.state is DeviceState.COLLECTING:
            run.state = DeviceState.COLLECTED
            session.events.append(DeviceEvent(device_id=run.device_id, state=run.state))
        if round(run.coverage, 2) != run.reported_coverage:
            run.reported_coverage = round(run.coverage, 2)
            session.events.append(
                CoverageEvent(device_id=run.device_id, fraction=run.reported_coverage)
            )
