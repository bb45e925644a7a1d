"""Calibration sessions: from "start" through collection and fits to stored results.

One asyncio task per session. Each poll it drains the devices' block queues (fed
by the bus threads), sends the blocks to the session's segmenters in a worker
process (`ProcessActor` hosting a `SessionTracker`), turns what comes back into
events and stored face captures, and when every device has collected, runs one
fit job per device in the worker pool. The event loop never waits on I2C or math.

This module holds the lifecycle and the public API (`SessionManager`); the
collection loop is `icocal.daemon.sessions.collection`, the fits and stored results
`icocal.daemon.sessions.fits`.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import functools
import logging
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, Literal

from icocal import __version__
from icocal.daemon.acquisition import BlockSource
from icocal.daemon.acquisition_facts import acquisition_setup
from icocal.daemon.bench import HardwareBench
from icocal.daemon.errors import (
    DeviceBusyError,
    DeviceUnavailableError,
    InvalidSessionRequestError,
    NoFieldReferenceError,
    SessionNotFoundError,
    SessionStateError,
    UnknownDeviceError,
)
from icocal.daemon.fitjob import FitJob, SensorOutcome, run_fit_job
from icocal.daemon.sessions.collection import SessionCollection
from icocal.daemon.sessions.events import DeclaredEvent, StateEvent
from icocal.daemon.sessions.fits import References, SessionFits
from icocal.daemon.sessions.model import (
    REGISTRY_STATE,
    CalibrationSession,
    DeviceRun,
    DeviceState,
    EventLog,
    SessionEvent,
    SessionSpec,
    SessionState,
)
from icocal.daemon.sessions.stored import load_stored_session, replay_events
from icocal.daemon.sessions.tracker import SessionTracker
from icocal.daemon.workers import ProcessActor, WorkerError, WorkerPool
from icocal.settings import Settings
from icocal.store import ChipIdentity, Registry, UnitAssignment
from icocal.vocabulary import Sensor

__all__ = [
    "Fit",
    "References",
    "SessionManager",
    "SessionRequest",
    "bound_finished_sessions",
]

log = logging.getLogger(__name__)

# Finished sessions held in memory (with their event logs) for GET and SSE; older
# ones are answered from the registry (icocal.daemon.sessions.stored). Each holds its
# face and result events with their quality records: about 1.4 MiB for 8 devices
# (gc census, 2026-12-18), so the 50 held until then grew the daemon by 49 MiB over
# the 1-hour soak's 31 sessions; eight keep a morning's sessions at hand, ~12 MiB.
FINISHED_SESSIONS_KEPT = 8
# Of those, the newest few keep their whole event log, so that a client reconnecting
# just after the end resumes with exactly the events it missed. The others keep only
# each device's last pose and coverage update (EventLog.drop_superseded): a session
# logs up to 4 pose events a second per device, 1.3 kB each in memory (tracemalloc),
# up to 8.6 MiB for 8 devices over a 212 s session.
FINISHED_SESSIONS_WHOLE = 2

# How long a cancel waits for the session's task to clean up before it records the
# end itself; well inside a client's usual 10 s request timeout.
CANCEL_WAIT_S = 3.0

# What fits one device's collected data, in a worker process: importable and picklable.
Fit = Callable[[FitJob], list[SensorOutcome]]


@dataclass(frozen=True)
class SessionRequest:
    """What a client asks for; a setting left None takes the bench's session default."""

    serials: dict[str, str]  # device id -> unit serial
    sensors: tuple[Sensor, ...]
    mode: Literal["auto", "triggered"]
    hold_s: float | None = None
    faces_required: int | None = None
    mag_coverage_required: float | None = None
    timeout_s: float | None = None
    # Devices whose unit may move to this chip from the one its serial is bound to.
    rebind: frozenset[str] = frozenset()
    requested_by: str | None = None  # who asked (a token name), for the binding history
    mag_reference: Literal["reference", "estimated"] = "reference"


def bound_finished_sessions(sessions: dict[str, CalibrationSession]) -> None:
    """Bound what finished sessions hold in memory, whatever the number of sessions run
    and however long each ran: the newest FINISHED_SESSIONS_KEPT stay (GET rebuilds
    older ones from the registry), and all but the newest FINISHED_SESSIONS_WHOLE of
    them keep only the last of each device's superseded progress updates."""
    finished = [s for s in sessions.values() if s.state.terminal]
    finished.sort(key=lambda s: s.finished_at or s.created_at, reverse=True)
    for session in finished[FINISHED_SESSIONS_KEPT:]:
        del sessions[session.session_id]
    for session in finished[FINISHED_SESSIONS_WHOLE:FINISHED_SESSIONS_KEPT]:
        if session.events.closed:  # a session ended by _finish; closed there
            session.events.drop_superseded()


class SessionManager:
    """Creates, runs, cancels and reports calibration sessions on one bench."""

    def __init__(
        self,
        settings: Settings,
        *,
        registry: Registry,
        bench: HardwareBench,
        acquisition: BlockSource,
        workers: WorkerPool,
        references: References,
        on_stored: Callable[[str], None] | None = None,
        on_event: Callable[[str, SessionEvent], None] | None = None,
        fit: Fit = run_fit_job,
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
        self.fit = fit
        # Told the unit serial after each stored calibration (e.g. to drop a cached export).
        self.on_stored = on_stored
        # Told (session id, event) for every event of a session this daemon runs.
        self.on_event = on_event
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
        running = {
            s.task: s
            for s in self.sessions.values()
            if s.task is not None and not s.task.done() and not s.state.terminal
        }
        for task, session in running.items():
            session.reason = "the daemon stopped during the session"
            task.cancel()
        if running:
            # Bounded like a client's cancel, so one stuck task cannot hold up shutdown;
            # asyncio.wait neither raises the tasks' errors nor hides our own cancel.
            await asyncio.wait(set(running), timeout=CANCEL_WAIT_S)
        for session in running.values():
            await self._finish(session, SessionState.INTERRUPTED, session.reason)

    def busy_devices(self) -> dict[str, str]:
        """Device id -> the session it is busy in."""
        return dict(self._busy)

    def counts(self) -> dict[str, int]:
        out = {s.value: 0 for s in SessionState}
        for session in self.sessions.values():
            out[session.state.value] += 1
        return out

    # ------------------------------------------------------------------ queries
    def recent(self) -> list[CalibrationSession]:
        """The sessions held in memory (running and recently finished), newest first."""
        return sorted(self.sessions.values(), key=lambda s: s.created_at, reverse=True)

    async def find(self, session_id: str) -> CalibrationSession:
        """A session held in memory, else what the registry kept of it (e.g. before a
        restart); SessionNotFoundError if neither knows it."""
        try:
            return self.get(session_id)
        except SessionNotFoundError:
            return await asyncio.to_thread(load_stored_session, self.registry, session_id)

    async def event_log(self, session_id: str, *, after: int = 0) -> EventLog:
        """The live event log of a session held in memory; otherwise a closed replay of
        what the registry kept, numbered after `after` (the client's last event id) so
        that a client resuming from the live stream still gets all of it."""
        try:
            return self.get(session_id).events
        except SessionNotFoundError:
            stored = await asyncio.to_thread(load_stored_session, self.registry, session_id)
            return replay_events(stored, after=after)

    # ------------------------------------------------------------------ commands
    def spec(self, request: SessionRequest) -> SessionSpec:
        """The request with every setting it left open filled in from the settings."""
        defaults = self.settings.sessions
        return SessionSpec(
            serials=request.serials,
            sensors=request.sensors,
            mode=request.mode,
            hold_s=request.hold_s if request.hold_s is not None else defaults.hold_s,
            faces_required=(
                request.faces_required
                if request.faces_required is not None
                else defaults.faces_required
            ),
            mag_coverage_required=(
                request.mag_coverage_required
                if request.mag_coverage_required is not None
                else defaults.mag_coverage_required
            ),
            timeout_s=request.timeout_s if request.timeout_s is not None else defaults.timeout_s,
            mag_reference=request.mag_reference,
        )

    async def create(self, request: SessionRequest) -> CalibrationSession:
        spec = self.spec(request)
        if (
            "mag" in spec.sensors
            and spec.mag_reference == "reference"
            and not self.references.has_field
        ):
            # Said now, not after the operator has turned all 20 faces.
            raise NoFieldReferenceError(
                "this bench has no Earth-field reference for the magnetometer: set "
                "calibration.field_ut (uT), or calibration.latitude_deg and "
                "calibration.longitude_deg (and calibration.height_m) for the World "
                'Magnetic Model; or ask for "mag_reference": "estimated" to have the '
                "fit find the field's magnitude itself (heading only, no absolute scale)"
            )
        known = sorted(self.bench.devices)
        for dev in spec.serials:
            if dev not in self.bench.devices:
                raise UnknownDeviceError(dev, known)
        async with self._lock:
            for dev in spec.serials:
                if dev in self._busy:
                    raise DeviceBusyError(dev, self._busy[dev])
            for dev in spec.serials:
                driver = self.bench.devices[dev]
                if driver.status != "ok":
                    raise DeviceUnavailableError(dev, driver.fault_reason or driver.status)
                if "mag" in spec.sensors and not driver.has_magnetometer:
                    raise InvalidSessionRequestError(
                        f"device {dev} ({driver.chip}) has no magnetometer; "
                        "leave 'mag' out of sensors"
                    )
            session_id = uuid.uuid4().hex
            assignments = [
                UnitAssignment(
                    serial,
                    dev,
                    ChipIdentity(
                        self.bench.devices[dev].who_am_i, self.bench.devices[dev].fingerprint
                    ),
                    rebind=dev in request.rebind,
                )
                for dev, serial in spec.serials.items()
            ]
            # First: a serial bound to another chip refuses the session before anything
            # (unit, device, session) is stored.
            await asyncio.to_thread(
                self.registry.create_session,
                self.settings.bench_id,
                self._stored_settings(spec),
                session_id=session_id,
                assignments=assignments,
                bound_by=request.requested_by,
            )
            runs = {}
            for dev, serial in spec.serials.items():
                driver = self.bench.devices[dev]
                fingerprint = driver.fingerprint or f"no-ak8963:{dev}"
                stored = await asyncio.to_thread(
                    self.registry.ensure_device, self.settings.bench_id, dev, fingerprint
                )
                runs[dev] = DeviceRun(
                    dev,
                    serial,
                    fingerprint,
                    stored.device_id,
                    acquisition=acquisition_setup(driver),
                )
            listener = self.on_event
            events = EventLog(
                on_append=None if listener is None else functools.partial(listener, session_id)
            )
            session = CalibrationSession(session_id, spec, runs, events=events)
            for dev in spec.serials:
                self._busy[dev] = session_id
            self.sessions[session_id] = session
        session.events.append(StateEvent(state=session.state))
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
        task = session.task
        if task is not None:
            task.cancel()
            # The task's own clean-up records the end; if that is slow (a stuck worker,
            # a busy database), the client still gets its answer and the devices back.
            done, _ = await asyncio.wait({task}, timeout=CANCEL_WAIT_S)
            if task in done:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    task.result()
            else:
                log.warning(
                    "session %s: its task still runs %g s after the cancel; "
                    "marking it cancelled now",
                    session_id,
                    CANCEL_WAIT_S,
                )
        if not session.state.terminal:
            # The task is stuck, or was cancelled before it ever ran (so its own
            # clean-up never did).
            await self._finish(session, SessionState.CANCELLED, "cancelled by a client")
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
                result = await actor.call(SessionTracker.declare, dev, face)
            except WorkerError as exc:  # collection ended (or the actor died) meanwhile
                raise SessionStateError(
                    f"session {session_id} is no longer collecting: {exc}"
                ) from None
            out[dev] = {
                "status": result.status.value,
                "code": result.code.value if result.code is not None else None,
                "reason": result.reason,
            }
            session.events.append(
                DeclaredEvent(
                    device_id=dev,
                    face=face,
                    status=result.status,
                    code=result.code,
                    reason=result.reason,
                )
            )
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
            "mag_reference": spec.mag_reference,
            "software_version": __version__,
            "simulated": self.bench.simulated,
        }

    async def _set_state(
        self, session: CalibrationSession, state: SessionState, reason: str | None = None
    ) -> None:
        if session.cancel_requested and not state.terminal:
            # A cancel whose CancelledError got lost (or that gave up waiting and ended
            # the session itself) must not let the task move the session on.
            raise asyncio.CancelledError
        session.state = state
        session.reason = reason
        if state is SessionState.COLLECTING:
            session.started_at = datetime.now(UTC)
        await asyncio.to_thread(
            self.registry.set_session_state,
            session.session_id,
            REGISTRY_STATE[state],
            reason=reason,
        )
        session.events.append(StateEvent(state=state, reason=reason))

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
        session.finished_at = datetime.now(UTC)
        # In memory first, with no await before it: the devices are free and SSE readers
        # get the last event even while the registry is slow (a locked SQLite file) or
        # the write fails; the end is then recorded in the registry.
        session.state = state
        session.reason = reason
        for dev in session.devices:
            if self._busy.get(dev) == session.session_id:
                del self._busy[dev]
        session.events.append(StateEvent(state=state, reason=reason))
        session.events.close()
        try:
            await asyncio.to_thread(
                self.registry.set_session_state,
                session.session_id,
                REGISTRY_STATE[state],
                reason=reason,
            )
        except Exception:  # the registry may be closing; the in-memory state still ends
            log.exception("could not record the end of session %s", session.session_id)
        finally:
            bound_finished_sessions(self.sessions)

    async def _run(self, session: CalibrationSession) -> None:
        try:
            collection = SessionCollection(
                session,
                settings=self.settings,
                registry=self.registry,
                bench=self.bench,
                acquisition=self.acquisition,
            )
            inputs = await collection.run(
                self._actors, lambda: self._set_state(session, SessionState.COLLECTING)
            )
            await self._set_state(session, SessionState.FITTING)
            fits = SessionFits(
                session,
                settings=self.settings,
                registry=self.registry,
                workers=self.workers,
                references=self.references,
                fit=self.fit,
                fit_seconds=self.fit_seconds,
                on_stored=self.on_stored,
            )
            await fits.run(inputs)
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
