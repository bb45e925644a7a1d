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
from collections.abc import Awaitable, Callable, Mapping, MutableMapping
from datetime import UTC, datetime
from typing import Any

from icocal.daemon.acquisition import Acquisition
from icocal.daemon.bench import HardwareBench
from icocal.daemon.session_events import (
    CoverageEvent,
    DeviceEvent,
    FaceEvent,
    FaceStatistics,
    PoseEvent,
    RefusedEvent,
)
from icocal.daemon.session_model import (
    CalibrationSession,
    DeviceRun,
    DeviceState,
    SessionSpec,
)
from icocal.daemon.tracker import DeviceView, FitInputs, SessionTracker
from icocal.daemon.workers import ProcessActor
from icocal.hardware.config import DLPF_BANDWIDTH_HZ
from icocal.hardware.sim import Perturbations
from icocal.segmentation import (
    Complete,
    FaceCaptured,
    FaceRefused,
    PoseUpdate,
    SegmenterConfig,
    SegmenterMode,
)
from icocal.settings import Settings
from icocal.store import FaceCapture as StoredCapture
from icocal.store import Registry

POLL_INTERVAL_S = 0.1  # how often a session hands its queued blocks to the segmenters
POSE_EVENT_INTERVAL_S = 0.25  # at most 4 pose events per second per device (SSE budget)
# After the virtual operator's script ends, devices get this much simulated time to
# finish their last hold before they are failed as incomplete.
SIM_GRACE_S = 3.0
# The simulated operator ends its script with a hand-held rotation for the magnetometer.
SIM_DANCE_S = 20.0
# A segmenter call that takes longer than this has hung: the actor is killed and
# restarted from its snapshot (one poll's blocks take milliseconds).
SEGMENTER_CALL_TIMEOUT_S = 60.0


def _capture_stats(capture: Any) -> dict[str, Any]:
    def ch(stats: Any) -> dict[str, Any]:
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
        "angle_deg": capture.angle_deg,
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
        acquisition: Acquisition,
    ) -> None:
        self.session = session
        self.settings = settings
        self.registry = registry
        self.bench = bench
        self.acquisition = acquisition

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
        mountings: dict[str, Any] = {dev: None for dev in session.devices}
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
                script_end = self._start_virtual_operator()
                deadline = time.monotonic() + spec.timeout_s if spec.timeout_s else None
                while not self._collection_over(script_end):
                    if session.cancel_requested:
                        # The cancel itself arrives as CancelledError; this is for
                        # one that a library swallowed on its way.
                        raise asyncio.CancelledError
                    if deadline is not None and time.monotonic() > deadline:
                        self._fail_collecting("timeout", "session timed out")
                        break
                    await asyncio.sleep(POLL_INTERVAL_S)
                    await self._poll(actor)
                await self._poll(actor)
                inputs = {}
                for dev, run in session.devices.items():
                    if run.queue is not None:
                        self.acquisition.unsubscribe(run.queue)
                        run.queue = None
                    if run.state is DeviceState.COLLECTED:
                        inputs[dev] = await actor.call("fit_inputs", dev)
                return inputs
            finally:
                actors.pop(session.session_id, None)
                for run in session.devices.values():  # also when left by an error
                    if run.queue is not None:
                        self.acquisition.unsubscribe(run.queue)
                        run.queue = None

    def _segmenter_config(self, spec: SessionSpec, dev: str) -> SegmenterConfig:
        driver = self.bench.drivers[dev]
        wants_mag = "mag" in spec.sensors
        return SegmenterConfig(
            mode=SegmenterMode.TRIGGERED if spec.mode == "triggered" else SegmenterMode.AUTO,
            hold_s=spec.hold_s,
            dlpf_bandwidth_hz=DLPF_BANDWIDTH_HZ[driver.config.dlpf_cfg],
            required_faces=spec.faces_required,
            mag_coverage_required=spec.mag_coverage_required if wants_mag else 0.0,
            progress_interval_s=POSE_EVENT_INTERVAL_S,
        )

    def _start_virtual_operator(self) -> float | None:
        sim = self.bench.sim
        if sim is None:
            return None
        spec = self.session.spec
        op = self.settings.simulation.operator
        faces: Any = "random" if op.face_order == "random" else "all"
        perturb = (
            Perturbations(bumps_per_hold=0.5, vibration_ms2=0.01, mag_disturbances_per_hold=0.05)
            if op.perturbations
            else None
        )
        # The operator holds each face a little longer than the session's hold time,
        # so that settling and a bump restart still fit inside one hold.
        # In triggered mode the client declares each face after seeing it placed
        # (GET /v1/simulation/fixture), so the hold also covers that round trip.
        hold = spec.hold_s + (3.5 if spec.mode == "triggered" else 1.5)
        wants_mag = "mag" in spec.sensors
        script = sim.operator.run(
            faces,
            hold_s=hold,
            transition_s=op.transition_s,
            perturbations=perturb,
            dance_s=SIM_DANCE_S if wants_mag else 0.0,
            start_delay_s=0.5,
        )
        return script.t_end

    def _collection_over(self, script_end: float | None) -> bool:
        runs = self.session.devices.values()
        collecting = [r for r in runs if r.state is DeviceState.COLLECTING]
        if not collecting:
            return True
        if script_end is not None and self.bench.timebase.now() > script_end + SIM_GRACE_S:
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
                session.events.append(
                    DeviceEvent(device_id=run.device_id, state=run.state, reason=run.reason)
                )

    async def _poll(self, actor: ProcessActor[SessionTracker]) -> None:
        session = self.session
        blocks = {}
        for dev, run in session.devices.items():
            if run.queue is None or run.state is not DeviceState.COLLECTING:
                continue
            driver = self.bench.drivers[dev]
            if driver.status == "faulty":
                run.state = DeviceState.FAILED
                run.reason = f"device_faulty: {driver.fault_reason}"
                session.events.append(
                    DeviceEvent(device_id=dev, state=run.state, reason=run.reason)
                )
                continue
            blocks[dev] = run.queue.drain()
        if not blocks:
            return
        progress: Mapping[str, tuple[list[Any], DeviceView]] = await actor.call("feed", blocks)
        if session.cancel_requested:
            raise asyncio.CancelledError  # see the collection loop; nothing more is stored
        for dev, (events, view) in progress.items():
            await self._apply(session.devices[dev], events, view)

    async def _apply(self, run: DeviceRun, events: list[Any], view: DeviceView) -> None:
        session = self.session
        run.pose, run.face, run.next_face = view.state, view.face, view.next_face
        run.coverage, run.samples = view.coverage, view.samples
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
