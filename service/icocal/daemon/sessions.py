"""Calibration sessions: from "start" through collection and fits to stored results.

One asyncio task per session. Each poll it drains the devices' block queues (fed
by the bus threads), sends the blocks to the session's segmenters in a worker
process (`ProcessActor` hosting a `SessionTracker`), turns what comes back into
events and stored face captures, and when every device has collected, runs one
fit job per device in the worker pool. The event loop never waits on I2C or math.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import math
import time
import uuid
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

import numpy as np

from icocal import __version__
from icocal.daemon.acquisition import Acquisition
from icocal.daemon.bench import HardwareBench
from icocal.daemon.errors import (
    DeviceBusyError,
    DeviceUnavailableError,
    InvalidSessionRequestError,
    SessionNotFoundError,
    SessionStateError,
    UnknownDeviceError,
)
from icocal.daemon.fitjob import FitJob, SensorOutcome, run_fit_job
from icocal.daemon.session_model import (
    REGISTRY_STATE,
    CalibrationSession,
    DeviceRun,
    DeviceState,
    SensorResult,
    SessionSpec,
    SessionState,
)
from icocal.daemon.tracker import DeviceView, FitInputs, SessionTracker
from icocal.daemon.workers import ProcessActor, WorkerError, WorkerPool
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
from icocal.store import CalibrationRecord, Provenance, Registry, as_matrix3, as_vector3
from icocal.store import FaceCapture as StoredCapture

log = logging.getLogger(__name__)

POLL_INTERVAL_S = 0.1  # how often a session hands its queued blocks to the segmenters
POSE_EVENT_INTERVAL_S = 0.25  # at most 4 pose events per second per device (SSE budget)
# After the virtual operator's script ends, devices get this much simulated time to
# finish their last hold before they are failed as incomplete.
SIM_GRACE_S = 3.0
# The simulated operator ends its script with a hand-held rotation for the magnetometer.
SIM_DANCE_S = 20.0
# Finished sessions held in memory (with their event logs) for GET and SSE; older
# ones are answered from the registry (icocal.daemon.stored_sessions).
FINISHED_SESSIONS_KEPT = 50
# A segmenter call that takes longer than this has hung: the actor is killed and
# restarted from its snapshot (one poll's blocks take milliseconds).
SEGMENTER_CALL_TIMEOUT_S = 60.0


@dataclass(frozen=True)
class References:
    """Magnitudes the fits aim for: local gravity (m/s^2) and the Earth field (uT)."""

    gravity_ms2: float
    field_ut: float | None


def _now() -> datetime:
    return datetime.now(UTC)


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


class SessionManager:
    """Creates, runs, cancels and reports calibration sessions on one bench."""

    def __init__(
        self,
        settings: Settings,
        *,
        registry: Registry,
        bench: HardwareBench,
        acquisition: Acquisition,
        workers: WorkerPool,
        references: References,
        on_stored: Callable[[str], None] | None = None,
    ) -> None:
        self.settings = settings
        self.registry = registry
        self.bench = bench
        self.acquisition = acquisition
        self.workers = workers
        self.sessions: dict[str, CalibrationSession] = {}
        self._busy: dict[str, str] = {}  # device id -> session id
        self._lock = asyncio.Lock()
        self._actors: dict[str, ProcessActor[SessionTracker]] = {}
        self.references = references
        # Told the unit serial after each stored calibration (e.g. to drop a cached export).
        self.on_stored = on_stored
        # (sensor, seconds) of finished fits, drained by the metrics reporter.
        self.fit_seconds: collections.deque[tuple[str, float]] = collections.deque(maxlen=10_000)

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        bench_id = self.settings.bench_id
        await asyncio.to_thread(self.registry.ensure_bench, bench_id)
        interrupted = await asyncio.to_thread(self.registry.mark_interrupted_sessions, bench_id)
        for s in interrupted:
            log.warning("session %s was interrupted by a restart", s.session_id)

    async def aclose(self) -> None:
        running = [s for s in self.sessions.values() if s.task is not None and not s.task.done()]
        for session in running:
            session.reason = "the daemon stopped during the session"
            session.task.cancel()  # type: ignore[union-attr]
        for session in running:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await session.task  # type: ignore[misc]
            await self._finish(session, SessionState.INTERRUPTED, session.reason)

    def _forget_old_sessions(self) -> None:
        """Keep only the newest finished sessions in memory; GET rebuilds older ones."""
        finished = [s for s in self.sessions.values() if s.state.terminal]
        finished.sort(key=lambda s: s.finished_at or s.created_at)
        for session in finished[: max(0, len(finished) - FINISHED_SESSIONS_KEPT)]:
            del self.sessions[session.session_id]

    def busy_devices(self) -> dict[str, str]:
        """Device id -> the session it is busy in."""
        return dict(self._busy)

    def counts(self) -> dict[str, int]:
        out = {s.value: 0 for s in SessionState}
        for session in self.sessions.values():
            out[session.state.value] += 1
        return out

    # ------------------------------------------------------------------ commands
    async def create(self, spec: SessionSpec) -> CalibrationSession:
        known = sorted(self.bench.drivers)
        for dev in spec.serials:
            if dev not in self.bench.drivers:
                raise UnknownDeviceError(dev, known)
        async with self._lock:
            for dev in spec.serials:
                if dev in self._busy:
                    raise DeviceBusyError(dev, self._busy[dev])
            for dev in spec.serials:
                driver = self.bench.drivers[dev]
                if driver.status != "ok":
                    raise DeviceUnavailableError(dev, driver.fault_reason or driver.status)
                if "mag" in spec.sensors and not driver.has_magnetometer:
                    raise InvalidSessionRequestError(
                        f"device {dev} ({driver.chip}) has no magnetometer; "
                        "leave 'mag' out of sensors"
                    )
            session_id = uuid.uuid4().hex
            runs = {}
            for dev, serial in spec.serials.items():
                driver = self.bench.drivers[dev]
                fingerprint = driver.fingerprint or f"no-ak8963:{dev}"
                stored = await asyncio.to_thread(
                    self.registry.ensure_device, self.settings.bench_id, dev, fingerprint
                )
                await asyncio.to_thread(self.registry.ensure_unit, serial)
                runs[dev] = DeviceRun(dev, serial, fingerprint, stored.device_id)
            session = CalibrationSession(session_id, spec, runs)
            await asyncio.to_thread(
                self.registry.create_session,
                self.settings.bench_id,
                self._stored_settings(spec),
                session_id=session_id,
            )
            for dev in spec.serials:
                self._busy[dev] = session_id
            self.sessions[session_id] = session
        session.events.append("state", {"state": session.state.value})
        session.task = asyncio.create_task(self._run(session), name=f"session-{session_id[:8]}")
        return session

    def get(self, session_id: str) -> CalibrationSession:
        try:
            return self.sessions[session_id]
        except KeyError:
            raise SessionNotFoundError(session_id) from None

    async def cancel(self, session_id: str) -> CalibrationSession:
        session = self.get(session_id)
        if session.state.terminal:
            raise SessionStateError(
                f"session {session_id} is already {session.state.value}; nothing to cancel"
            )
        if session.state is SessionState.FITTING:
            # The data is collected and results are being stored; a cancel now would
            # leave some units stored and others not. Fits take seconds.
            raise SessionStateError(
                f"session {session_id} is fitting; it cannot be cancelled, wait for its results"
            )
        session.cancel_requested = True
        if session.task is not None:
            session.task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await session.task
        return session

    async def declare(
        self, session_id: str, face: int, devices: list[str] | None
    ) -> dict[str, dict[str, Any]]:
        session = self.get(session_id)
        if session.spec.mode != "triggered":
            raise SessionStateError(
                f"session {session_id} runs in auto mode; captures are declared only in "
                "triggered mode"
            )
        if session.state is not SessionState.COLLECTING:
            raise SessionStateError(
                f"session {session_id} is {session.state.value}, not collecting"
            )
        targets = devices or list(session.devices)
        for dev in targets:
            if dev not in session.devices:
                raise UnknownDeviceError(dev, sorted(session.devices))
        actor = self._actors.get(session_id)
        if actor is None:
            raise SessionStateError(f"session {session_id} is not collecting yet; try again")
        out: dict[str, dict[str, Any]] = {}
        for dev in targets:
            if session.devices[dev].state is not DeviceState.COLLECTING:
                out[dev] = {
                    "status": "refused",
                    "code": "device_not_collecting",
                    "reason": f"device {dev} is {session.devices[dev].state.value}",
                }
                continue
            try:
                result = await actor.call("declare", dev, face)
            except WorkerError as exc:  # collection ended (or the actor died) meanwhile
                raise SessionStateError(
                    f"session {session_id} is no longer collecting: {exc}"
                ) from None
            out[dev] = {
                "status": result.status.value,
                "code": result.code.value if result.code is not None else None,
                "reason": result.reason,
            }
            session.events.append("declared", {"device_id": dev, "face": face, **out[dev]})
        return out

    # ------------------------------------------------------------------ the run
    def _stored_settings(self, spec: SessionSpec) -> dict[str, Any]:
        return {
            "serials": spec.serials,
            "sensors": list(spec.sensors),
            "mode": spec.mode,
            "hold_s": spec.hold_s,
            "faces_required": spec.faces_required,
            "mag_coverage_required": spec.mag_coverage_required,
            "timeout_s": spec.timeout_s,
            "software_version": __version__,
            "simulated": self.bench.simulated,
        }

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

    async def _set_state(
        self, session: CalibrationSession, state: SessionState, reason: str | None = None
    ) -> None:
        session.state = state
        session.reason = reason
        if state is SessionState.COLLECTING:
            session.started_at = _now()
        await asyncio.to_thread(
            self.registry.set_session_state,
            session.session_id,
            REGISTRY_STATE[state],
            reason=reason,
        )
        session.events.append("state", {"state": state.value, "reason": reason})

    async def _finish(
        self, session: CalibrationSession, state: SessionState, reason: str | None
    ) -> None:
        if session.state.terminal:
            return
        for run in session.devices.values():
            if run.queue is not None:
                self.acquisition.unsubscribe(run.queue)
                run.queue = None
            if run.state in (DeviceState.COLLECTING, DeviceState.COLLECTED, DeviceState.FITTING):
                run.state = DeviceState.FAILED
                run.reason = run.reason or f"session {state.value}"
        session.finished_at = _now()
        try:
            await self._set_state(session, state, reason)
        except Exception:  # the registry may be closing; the in-memory state still ends
            log.exception("could not record the end of session %s", session.session_id)
        finally:
            # Also when cancelled mid-way: the devices are freed and SSE readers released.
            session.state = state
            session.reason = reason
            for dev in session.devices:
                if self._busy.get(dev) == session.session_id:
                    del self._busy[dev]
            session.events.close()
            self._forget_old_sessions()

    async def _run(self, session: CalibrationSession) -> None:
        try:
            inputs = await self._collect(session)
            await self._set_state(session, SessionState.FITTING)
            await self._fit_all(session, inputs)
        except asyncio.CancelledError:
            if session.cancel_requested:
                await self._finish(session, SessionState.CANCELLED, "cancelled by a client")
            else:
                await self._finish(session, SessionState.INTERRUPTED, session.reason)
            raise
        except Exception as exc:
            log.exception("session %s failed", session.session_id)
            await self._finish(session, SessionState.FAILED, f"{type(exc).__name__}: {exc}")
            return
        failed = all(r.state is DeviceState.FAILED for r in session.devices.values())
        if failed:
            await self._finish(session, SessionState.FAILED, "no device produced a calibration")
        else:
            await self._finish(session, SessionState.COMPLETED, None)

    async def _collect(self, session: CalibrationSession) -> dict[str, FitInputs]:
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
            self._actors[session.session_id] = actor
            try:
                for run in session.devices.values():
                    run.queue = self.acquisition.subscribe(run.device_id)
                await self._set_state(session, SessionState.COLLECTING)
                script_end = self._start_virtual_operator(session)
                deadline = time.monotonic() + spec.timeout_s if spec.timeout_s else None
                while not self._collection_over(session, script_end):
                    if deadline is not None and time.monotonic() > deadline:
                        self._fail_collecting(session, "timeout", "session timed out")
                        break
                    await asyncio.sleep(POLL_INTERVAL_S)
                    await self._poll(session, actor)
                await self._poll(session, actor)
                inputs = {}
                for dev, run in session.devices.items():
                    if run.queue is not None:
                        self.acquisition.unsubscribe(run.queue)
                        run.queue = None
                    if run.state is DeviceState.COLLECTED:
                        inputs[dev] = await actor.call("fit_inputs", dev)
                return inputs
            finally:
                self._actors.pop(session.session_id, None)

    def _start_virtual_operator(self, session: CalibrationSession) -> float | None:
        sim = self.bench.sim
        if sim is None:
            return None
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
        hold = session.spec.hold_s + (3.5 if session.spec.mode == "triggered" else 1.5)
        wants_mag = "mag" in session.spec.sensors
        script = sim.operator.run(
            faces,
            hold_s=hold,
            transition_s=op.transition_s,
            perturbations=perturb,
            dance_s=SIM_DANCE_S if wants_mag else 0.0,
            start_delay_s=0.5,
        )
        return script.t_end

    def _collection_over(self, session: CalibrationSession, script_end: float | None) -> bool:
        collecting = [r for r in session.devices.values() if r.state is DeviceState.COLLECTING]
        if not collecting:
            return True
        if script_end is not None and self.bench.timebase.now() > script_end + SIM_GRACE_S:
            self._fail_collecting(
                session, "incomplete", "the virtual operator finished before collection did"
            )
            return True
        return False

    def _fail_collecting(self, session: CalibrationSession, code: str, why: str) -> None:
        for run in session.devices.values():
            if run.state is DeviceState.COLLECTING:
                missing = session.spec.faces_required - len(run.faces)
                run.state = DeviceState.FAILED
                run.reason = (
                    f"{code}: {why} ({len(run.faces)} faces, {missing} missing, "
                    f"magnetometer coverage {run.coverage:.0%})"
                )
                session.events.append(
                    "device",
                    {"device_id": run.device_id, "state": run.state.value, "reason": run.reason},
                )

    async def _poll(self, session: CalibrationSession, actor: ProcessActor[SessionTracker]) -> None:
        blocks = {}
        for dev, run in session.devices.items():
            if run.queue is None or run.state is not DeviceState.COLLECTING:
                continue
            driver = self.bench.drivers[dev]
            if driver.status == "faulty":
                run.state = DeviceState.FAILED
                run.reason = f"device_faulty: {driver.fault_reason}"
                session.events.append(
                    "device", {"device_id": dev, "state": run.state.value, "reason": run.reason}
                )
                continue
            blocks[dev] = run.queue.drain()
        if not blocks:
            return
        progress: Mapping[str, tuple[list[Any], DeviceView]] = await actor.call("feed", blocks)
        for dev, (events, view) in progress.items():
            await self._apply(session, session.devices[dev], events, view)

    async def _apply(
        self, session: CalibrationSession, run: DeviceRun, events: list[Any], view: DeviceView
    ) -> None:
        run.pose, run.face, run.next_face = view.state, view.face, view.next_face
        run.coverage, run.samples = view.coverage, view.samples
        for event in events:
            if isinstance(event, PoseUpdate):
                run.fraction = event.fraction
                # Only the newest pose matters to a client; it goes out below, rate-limited.
                run.pending_pose = {
                    "device_id": run.device_id,
                    "state": event.state.value,
                    "face": event.face,
                    "fraction": round(event.fraction, 3),
                    "next_face": run.next_face,
                }
            elif isinstance(event, FaceCaptured):
                stats = _capture_stats(event.capture)
                # Stored first: a face the API reports as captured survives a crash.
                await asyncio.to_thread(
                    self.registry.add_face_capture,
                    StoredCapture(
                        session.session_id, run.registry_id, event.capture.face, stats, _now()
                    ),
                )
                run.faces[event.capture.face] = stats
                session.events.append(
                    "face",
                    {
                        "device_id": run.device_id,
                        "face": event.capture.face,
                        "faces_captured": event.faces_captured,
                        "next_face": run.next_face,
                        "statistics": stats,
                    },
                )
            elif isinstance(event, FaceRefused):
                session.events.append(
                    "refused",
                    {
                        "device_id": run.device_id,
                        "face": event.face,
                        "code": event.code.value,
                        "reason": event.reason,
                        "measured_face": event.measured_face,
                    },
                )
            elif isinstance(event, Complete):
                run.complete = True
        # At most one pose event per device per interval of wall time, state changes
        # included: on a fast-forwarded bench state changes alone come faster than
        # that. Face captures have their own events, so no capture is ever missed.
        now = time.monotonic()
        if run.pending_pose is not None and now - run.last_pose_event >= POSE_EVENT_INTERVAL_S:
            run.last_pose_event = now
            session.events.append("pose", run.pending_pose)
            run.pending_pose = None
        if run.complete and run.state is DeviceState.COLLECTING:
            run.state = DeviceState.COLLECTED
            session.events.append("device", {"device_id": run.device_id, "state": "collected"})
        if round(run.coverage, 2) != run.reported_coverage:
            run.reported_coverage = round(run.coverage, 2)
            session.events.append(
                "coverage", {"device_id": run.device_id, "fraction": run.reported_coverage}
            )

    # ------------------------------------------------------------------ fits
    def _fit_job(self, session: CalibrationSession, dev: str, inputs: FitInputs) -> FitJob:
        caps = inputs.captures
        accel_ref = self.references.gravity_ms2
        mag_ref = self.references.field_ut
        return FitJob(
            device_id=dev,
            sensors=session.spec.sensors,
            face_numbers=np.array([c.face for c in caps], dtype=np.float64),
            face_accel=np.array([c.accel.mean for c in caps]).reshape(-1, 3),
            face_counts=np.array([c.accel.n for c in caps], dtype=np.float64),
            face_gyro=np.array([c.gyro.mean for c in caps]).reshape(-1, 3),
            mag_samples=inputs.mag_samples,
            accel_reference=accel_ref,
            mag_reference=mag_ref,
            mag_coverage=inputs.mag_coverage,
            faces_required=session.spec.faces_required,
            mag_coverage_required=session.spec.mag_coverage_required,
            accel_model=self.settings.calibration.accel_model,
            mag_model=self.settings.calibration.mag_model,
            method=self.settings.calibration.method,
            kappa=self.settings.calibration.kappa,
        )

    async def _fit_all(self, session: CalibrationSession, inputs: dict[str, FitInputs]) -> None:
        jobs = {dev: self._fit_job(session, dev, inp) for dev, inp in inputs.items()}
        for dev in jobs:
            session.devices[dev].state = DeviceState.FITTING
        outcomes = await asyncio.gather(
            *(self.workers.run(run_fit_job, job) for job in jobs.values()),
            return_exceptions=True,
        )
        for (dev, job), outcome in zip(jobs.items(), outcomes, strict=True):
            run = session.devices[dev]
            if isinstance(outcome, asyncio.CancelledError):
                raise outcome
            try:
                if isinstance(outcome, BaseException):
                    raise outcome
                # Shielded: a cancel arriving now must not leave half a device stored.
                await asyncio.shield(self._store_results(session, run, job, inputs[dev], outcome))
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # one device's failure never fails its neighbours
                if not isinstance(exc, WorkerError):
                    log.exception("fit or store of %s in %s failed", dev, session.session_id)
                run.state = DeviceState.FAILED
                run.reason = f"fit_failed: {type(exc).__name__}: {exc}"
                session.events.append(
                    "device", {"device_id": dev, "state": "failed", "reason": run.reason}
                )

    async def _store_results(
        self,
        session: CalibrationSession,
        run: DeviceRun,
        job: FitJob,
        inputs: FitInputs,
        outcomes: list[SensorOutcome],
    ) -> None:
        digest = job.digest()
        gyro = next((o for o in outcomes if o.sensor == "gyro" and o.b is not None), None)
        # Stored with every sensor's record: the bias a still gyro reads (calibrated = raw + b).
        gyro_bias = as_vector3(-gyro.b) if gyro is not None and gyro.b is not None else None
        for outcome in outcomes:
            self.fit_seconds.append((outcome.sensor, outcome.seconds))
            reference = None
            if outcome.sensor == "accel":
                reference = job.accel_reference
            elif outcome.sensor == "mag":
                reference = job.mag_reference
            fitted = outcome.K is not None and outcome.b is not None
            K = outcome.K if outcome.K is not None else np.eye(3)
            b = outcome.b if outcome.b is not None else np.zeros(3)
            quality = dict(outcome.quality)
            if outcome.error:
                quality["error"] = outcome.error
            record = CalibrationRecord(
                idempotency_key=f"{session.session_id}/{run.device_id}/{outcome.sensor}",
                serial=run.serial,
                sensor=outcome.sensor,
                model=outcome.model,
                K=as_matrix3(K),
                b=as_vector3(b),
                accepted=outcome.accepted,
                reasons=outcome.reasons,
                quality=quality,
                provenance=Provenance(
                    software_version=__version__,
                    bench_id=self.settings.bench_id,
                    fixture_id=self.settings.fixture_id or "default",
                    device_fingerprint=run.fingerprint,
                    input_digest=digest,
                    temp_min_c=inputs.temp_min_c,
                    temp_max_c=inputs.temp_max_c,
                    reference_magnitude=reference,
                ),
                calibrated_at=_now(),
                session_id=session.session_id,
                device_id=run.registry_id,
                gyro_bias=gyro_bias,
            )
            calibration_id = await asyncio.to_thread(self.registry.store_calibration, record)
            if self.on_stored is not None:
                self.on_stored(run.serial)
            run.results.append(
                SensorResult(
                    outcome.sensor,
                    outcome.model,
                    [list(map(float, row)) for row in K] if fitted else None,
                    [float(v) for v in b] if fitted else None,
                    outcome.accepted,
                    outcome.reasons,
                    quality,
                    outcome.error,
                    calibration_id,
                )
            )
        run.state = DeviceState.DONE
        session.events.append("result", run.result_event())
